"""Figures of the calibration studies (matplotlib object API; each returns a Figure)."""

from __future__ import annotations

import numpy as np

AXES = ("x", "y", "z")
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _figure(width, height):
    from matplotlib.figure import Figure
    return Figure(figsize=(width, height), layout="constrained")


def delivered_figure(comparison, fig=None):
    """Delivered/commanded force per direction (bars: the operating state; open black
    markers on each model's bar: the comparison's other magnetic states; crosses in the
    model's colour: its Hall model driving the Hall loop, per state) and
    PSD/commanded stiffness per axis."""
    labels = list(comparison.forces)
    fig = _figure(10, 3.6) if fig is None else fig
    ncols = 2 if comparison.stiffness_ratio else 1
    axs = fig.subplots(1, ncols, squeeze=False)[0]
    width = 0.8 / max(1, len(labels))
    shown = set()
    for j, lab in enumerate(labels):
        d = comparison.forces[lab]
        x = np.arange(len(d.directions))
        axs[0].bar(x + (j - (len(labels) - 1) / 2) * width, d.ratio, width,
                   color=COLORS[j % len(COLORS)], label=lab)
        axs[0].set_xticks(x, d.directions)
        for k, (state, forces) in enumerate(getattr(comparison, "other_states", {}).items()):
            if lab in forces:
                axs[0].plot(x + (j - (len(labels) - 1) / 2) * width, forces[lab].ratio,
                            "os^"[k % 3], mfc="none", mec="k", zorder=3,
                            label=None if state in shown else state)
                shown.add(state)
        for k, (state, forces) in enumerate(getattr(comparison, "hall", {}).items()):
            if lab in forces:
                axs[0].plot(x + (j - (len(labels) - 1) / 2) * width, forces[lab].ratio,
                            "x+*"[k % 3], color=COLORS[j % len(COLORS)], mew=1.5, zorder=4,
                            label=f"{lab}, Hall drive, {state}")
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
            states = getattr(comparison, "stiffness_states", {})
            for k, (state, runs) in enumerate(states.items()):
                if lab in runs:
                    ax.plot(np.arange(3) + (j - (len(labs) - 1) / 2) * w,
                            np.asarray(runs[lab][0]), "os^"[k % 3], mfc="none", mec="k",
                            zorder=3, label=f"{lab}, {state}")
        ax.set_xticks(np.arange(3), AXES)
        ax.axhspan(0.95, 1.05, color="0.85", zorder=0)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_ylabel("PSD-fitted / commanded stiffness (1)")
        ax.set_xlabel("axis (camera frame)")
        ax.legend(fontsize=7)
    return fig


def _results(study):
    """name -> ForceErrors shown for a study (held-out predictions when present)."""
    return dict(study.predictions) if study.predictions else dict(study.fits)


def study_fit_figure(study, fig=None, max_points=4000):
    """Measured (γ̂ v, low-passed) and modelled force against time, one row per axis."""
    res = _results(study)
    fig = _figure(10, 6) if fig is None else fig
    axs = fig.subplots(3, 1, sharex=True)
    first = next(iter(res.values()))
    step = max(1, first.n_points // max_points)
    t = np.arange(first.n_points)[::step]
    for a in range(3):
        ax = axs[a]
        ax.plot(t, first.measured[::step, a] * 1e12, color="k", lw=0.8, label="measured γ̂v")
        for j, (name, r) in enumerate(res.items()):
            ax.plot(t, r.predicted[::step, a] * 1e12, color=COLORS[j % len(COLORS)], lw=0.7,
                    label=f"{name} ({r.error_per_point * 1e12:.3g} pN/point)")
        ax.set_ylabel(f"F_{AXES[a]} (pN)")
    axs[0].legend(fontsize=7, ncol=2)
    axs[-1].set_xlabel("kept sample (concatenated runs, ~100 per second)")
    fig.suptitle(study.name, fontsize=9)
    return fig


def study_histogram_figure(study, fig=None, bins=60):
    """Histograms of the force residuals (all axes) per model, with a Gaussian of the
    same standard deviation."""
    res = _results(study)
    fig = _figure(4.2 * len(res), 3.4) if fig is None else fig
    axs = fig.subplots(1, len(res), squeeze=False)[0]
    for j, (ax, (name, r)) in enumerate(zip(axs, res.items(), strict=True)):
        e = r.residuals.ravel() * 1e12
        ax.hist(e, bins=bins, density=True, color=COLORS[j % len(COLORS)], alpha=0.7)
        sd = float(np.std(e))
        x = np.linspace(e.min(), e.max(), 200)
        if sd > 0:
            ax.plot(x, np.exp(-0.5 * ((x - e.mean()) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)),
                    "k-", lw=1)
        n = r.normality
        ax.set_title(f"{name}: skew {n['skew']:.2f}, ex. kurt. {n['excess_kurtosis']:.2f}",
                     fontsize=8)
        ax.set_xlabel("model − measured force (pN)")
        ax.set_ylabel("density (1/pN)")
    return fig
