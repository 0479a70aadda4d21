"""Figure of a stability-map sweep: measured stable region against π/(2τ_D)."""

from __future__ import annotations

import numpy as np


def stability_map_figure(summary, fig=None):
    """Measured stable (o) / unstable (x) points in (τ̂_D, K_p/γ̂) against
    K_p/γ̂ = π/(2τ̂_D) (the controller's calibrated values), with the twin's own limit
    πγ/(2τ_D) per column as grey bars (a score).

    Parameters
    ----------
    summary : magprobe.sweeps.stability.StabilityMapResult
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        Axes: loop delay τ̂_D (ms, log) and K_p/γ̂ (1/s, log).
    """
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.4, 4.4)) if fig is None else fig
    ax = fig.add_subplot(1, 1, 1)
    stable = np.asarray(summary.stable, bool)
    tau = np.broadcast_to(np.asarray(summary.delay)[None], stable.shape) * 1e3
    y = np.asarray(summary.kp_over_drag)
    ax.scatter(tau[stable], y[stable], marker="o", s=28, color="tab:blue",
               label="measured stable")
    ax.scatter(tau[~stable], y[~stable], marker="x", s=32, color="tab:red",
               label="measured unstable")
    t = np.geomspace(0.8 * np.min(tau), 1.2 * np.max(tau), 200)
    ax.plot(t, 0.5 * np.pi / (t * 1e-3), color="k", lw=1.2,
            label=r"theory $K_p/\hat\gamma = \pi/(2\hat\tau_D)$ (calibrated)")
    tf = getattr(summary, "true_fraction", None)
    if tf is not None:
        # the twin's own limit in the same coordinates: K_p/γ̂ at true fraction 1
        with np.errstate(invalid="ignore", divide="ignore"):
            per_frac = y / np.asarray(tf)
        ax.scatter(tau[0].ravel(), np.nanmean(per_frac, axis=0).ravel(), marker="_",
                   s=260, lw=2.0, color="0.45", zorder=1,
                   label=r"twin's own limit $\pi\gamma/(2\tau_D)$ (truth, score)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"controller's loop delay $\hat\tau_D$ (ms)")
    ax.set_ylabel(r"$K_p/\hat\gamma$ (1/s)")
    ax.set_title("Stability map of the delayed P loop (twin)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
