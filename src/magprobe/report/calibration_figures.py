"""Figures of the calibration studies (matplotlib object API; each returns a Figure)."""

from __future__ import annotations

import numpy as np

AXES = ("x", "y", "z")
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _figure(width, height):
    from matplotlib.figure import Figure
    return Figure(figsize=(width, height), layout="constrained")


def delivered_figure(comparison, fig=None):
    """Delivered/commanded force per direction and PSD/commanded stiffness per axis."""
    labels = list(comparison.forces)
    fig = _figure(10, 3.6) if fig is None else fig
    ncols = 2 if comparison.stiffness_ratio else 1
    axs = fig.subplots(1, ncols, squeeze=False)[0]
    width = 0.8 / max(1, len(labels))
    for j, lab in enumerate(labels):
        d = comparison.forces[lab]
        x = np.arange(len(d.directions))
        axs[0].bar(x + (j - (len(labels) - 1) / 2) * width, d.ratio, width,
                   color=COLORS[j % len(COLORS)], label=lab)
        axs[0].set_xticks(x, d.directions)
    axs[0].axhspan(0.95, 1.05, color="0.85", zorder=0)
    axs[0].axhline(1.0, color="k", lw=0.8)
    f = next(iter(comparison.forces.values())).force if labels else 0.0
    axs[0].set_ylabel("delivered / commanded force (1)")
    axs[0].set_xlabel(f"direction (camera frame), |F| = {f * 1e12:g} pN at the centre")
    axs[0].legend(fontsize=7)
    if ncols == 2:
        ax = axs[1]
        labs = list(comparison.stiffness_ratio)
        w = 0.8 / max(1, len(labs))
        for j, lab in enumerate(labs):
            r = np.asarray(comparison.stiffness_ratio[lab])
            e = np.asarray(comparison.stiffness_stderr.get(lab, np.zeros(3)))
            ax.bar(np.arange(3) + (j - (len(labs) - 1) / 2) * w, r, w, yerr=e,
                   color=COLORS[j % len(COLORS)], label=lab)
        ax.set_xticks(np.arange(3), AXES)
        ax.axhspan(0.95, 1.05, color="0.85", zorder=0)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_ylabel("PSD-fitted / commanded stiffness (1)")
        ax.set_xlabel("axis (camera frame)")
        ax.legend(fontsize=7)
    return fig
