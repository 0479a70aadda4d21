"""Figures of force-model calibration (matplotlib object API, no pyplot state)."""

from __future__ import annotations

import numpy as np


def force_fit_figure(result, fig=None):
    """Measured vs model force per camera axis (pN over s) and residual histograms.

    Parameters
    ----------
    result : ForceErrors or ForceModelFit
    fig : matplotlib.figure.Figure, optional
    """
    from matplotlib.figure import Figure
    if fig is None:
        fig = Figure(figsize=(9.0, 6.5), layout="constrained")
    axs = fig.subplots(3, 2, gridspec_kw={"width_ratios": [3, 1]})
    t = np.arange(result.n_points)    # samples from several segments: plot by point index
    for k, name in enumerate("xyz"):
        ax = axs[k, 0]
        ax.plot(t, result.measured[:, k] * 1e12, lw=0.8, label="measured γ·LPF(v)")
        ax.plot(t, result.predicted[:, k] * 1e12, lw=0.8, label="model LPF(F)")
        ax.set_ylabel(f"F_{name} (pN)")
        h = axs[k, 1]
        r = result.residuals[:, k] * 1e12
        h.hist(r, bins=40, density=True, color="0.5")
        sd = r.std()
        if sd > 0:
            x = np.linspace(r.min(), r.max(), 200)
            h.plot(x, np.exp(-0.5 * ((x - r.mean()) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)),
                   "k-", lw=1)
        h.set_xlabel(f"residual {name} (pN)")
        h.set_ylabel("density (1/pN)")
    axs[0, 0].legend(loc="upper right", fontsize="small")
    axs[2, 0].set_xlabel("kept point index (filtered samples, all segments)")
    title = getattr(result, "variant", "") or result.label
    fig.suptitle(f"{title}: error per point {result.error_per_point * 1e12:.3g} pN")
    return fig


__all__ = ["force_fit_figure"]
