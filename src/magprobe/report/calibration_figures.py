"""Figures of the calibration results (matplotlib object API; each returns a Figure).

* :func:`psd_fit_figure` — blocked position spectrum and fitted model per axis
  (:meth:`magprobe.calibration.PSDFit.plot`);
* :func:`fieldmap_error_figure` — relative error of a field-map fit per point
  (:meth:`magprobe.calibration.fieldmap.FieldMapFit.plot`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure


def psd_fit_figure(fit, fig=None):
    """Blocked spectrum (m²/Hz) and fitted model per axis vs frequency (Hz), log–log.

    Parameters
    ----------
    fit : PSDFit
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (default: a new one).
    """
    n = fit.n_axes
    if fig is None:
        fig = Figure(figsize=(6.0, 2.4 * n + 0.6), layout="constrained")
    axs = fig.subplots(n, 1, squeeze=False, sharex=True)[:, 0]
    names = ["x", "y", "z"] if n == 3 else [str(i) for i in range(n)]
    for i, ax in enumerate(axs):
        ax.loglog(fit.frequency, fit.psd[i], ".", ms=3, color="0.4", label="data")
        ax.loglog(fit.frequency, fit.model_psd[i], "-", color="C3", label=fit.model)
        k = np.atleast_1d(fit.stiffness.value)[i]
        g = np.atleast_1d(fit.drag.value)[i]
        tau = np.atleast_1d(fit.delay.value)[i]
        ax.set_ylabel(f"S_{names[i]} (m²/Hz)")
        ax.set_title(f"K_p = {k * 1e6:.3g} pN/µm, γ = {g:.3g} N·s/m, "
                     f"τ_D = {tau * 1e3:.3g} ms", fontsize=8)
        for a, b in fit.exclude:
            ax.axvspan(a, b, color="C0", alpha=0.15, lw=0)
        ax.legend(fontsize=7, loc="lower left")
    axs[-1].set_xlabel("frequency (Hz)")
    return fig


def fieldmap_error_figure(fit):
    """Relative field error |B_fit − B|/|B| (%) per measured point, over x, y (µm)."""
    fig = Figure(figsize=(4.8, 4), layout="constrained")
    ax = fig.subplots()
    sc = ax.scatter(fit.points[:, 0] * 1e6, fit.points[:, 1] * 1e6,
                    c=100 * fit.relative_error, s=12, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="|B_fit − B| / |B|  (%)")
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    ax.set_title(f"Field-map fit: ρ = {fit.rho * 1e6:.0f} µm")
    return fig


__all__ = ["fieldmap_error_figure", "psd_fit_figure"]
