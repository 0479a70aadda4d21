"""Figure of a stability-map sweep: measured stable region against π/(2τ_D)."""

from __future__ import annotations

import numpy as np


def stability_map_figure(summary, fig=None):
    """Measured stable (o) / unstable (x) points in (τ_D, K_p/γ) against K_p/γ = π/(2τ_D).

    Parameters
    ----------
    summary : magprobe.sweeps.stability.StabilityMapResult
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        Axes: loop delay τ_D (ms, log) and K_p/γ (1/s, log).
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
            label=r"theory $K_p/\gamma = \pi/(2\tau_D)$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"loop delay $\tau_D$ (ms)")
    ax.set_ylabel(r"$K_p/\gamma$ (1/s)")
    ax.set_title("Stability map of the delayed P loop (twin)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
