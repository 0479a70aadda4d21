"""Drag from the Allan variance of the force-free residual motion.

tweezepy (Lansdorp & Saleh's approach) fits the Allan variance of a tethered bead's
positions to the model of its motion; the model parameters then carry the drag with
error bars that account for the correlated samples.  Here the bead is steered, so
the motion caused by the modelled magnetic force is removed first:

    r[k] = x_m[k] − Σ_{j<=k} τ_s F_model[j−1−d] / γ̂[j−1]

leaving free diffusion (D = k_BT/γ), white measurement noise σ_v and the slow motion
of an external force.  The overlapping Allan variance of r over windows of m
samples (τ = m τ_s) is, for these three parts,

    σ²(m) = D τ_s (2m² + 1)/(3m) + b/m + c m²

(b = σ_v² plus the exposure-blur correction, c from a drift), linear in (D, b, c): a
weighted least-squares fit separates diffusion from noise, so — unlike the thermal
variance of Eq. 5.11–5.12 — the measurement noise does not bias γ = k_BT/D.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, as_int, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE
from ..results import Quantity


def allan_variance(x, m) -> np.ndarray:
    """Overlapping Allan variance of ``x`` (n,) or (n, A) for window lengths ``m`` (samples).

    Returns (len(m),) or (len(m), A), in the unit of x squared.
    """
    x = as_array(x, "x")
    if x.ndim == 0 or x.shape[0] < 3 or x.size == 0:
        raise ValueError(f"x: expected a series (n,) or (n, A) of n >= 3 samples, got "
                         f"shape {x.shape}")
    x2 = x.reshape(x.shape[0], -1)
    n = x2.shape[0]
    mf = np.atleast_1d(as_array(m, "m"))
    if mf.ndim != 1 or mf.size == 0 or np.any(mf != np.round(mf)) or np.any(mf < 1) \
            or np.any(3 * mf > n):
        raise ValueError(f"m: expected window lengths (integers) in [1, n/3 = {n // 3}], "
                         f"got {mf if mf.size <= 8 else mf[:8]}")
    m = mf.astype(np.int64)
    c = np.vstack([np.zeros((1, x2.shape[1])), np.cumsum(x2, axis=0)])
    out = np.empty((m.size, x2.shape[1]))
    for i, w in enumerate(m):
        means = (c[w:] - c[:-w]) / w                    # window means starting at each k
        dif = means[w:] - means[:-w]
        out[i] = 0.5 * np.mean(dif**2, axis=0)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"x: its Allan variance overflows float64 (max |x| = "
                         f"{np.max(np.abs(x2)):.3g}); expected values in SI units (m)")
    return out.reshape((m.size,) + x.shape[1:])


def residual_motion(positions, model_forces, drag, rate, delay) -> np.ndarray:
    """x_m minus the motion of the modelled magnetic force (see the module docstring).

    positions, model_forces : (n,) or (n, A), m and N; drag : scalar, (A,) or the
    per-sample estimate (n, A), N·s/m; rate : Hz; delay : samples.  NaN positions are
    filled by holding the previous residual.
    """
    x = as_array(positions, "positions", finite=False)
    f = as_array(model_forces, "model_forces")
    if f.shape != x.shape:
        raise ValueError(f"model_forces: expected shape {x.shape}, got {f.shape}")
    dl = as_positive(delay, "delay", allow_zero=True)
    d, w = int(np.floor(dl)), dl - np.floor(dl)
    tau = 1.0 / as_positive(rate, "rate")
    g = np.broadcast_to(as_array(drag, "drag"), x.shape).astype(float)
    if np.any(g <= 0):
        raise ValueError("drag: expected positive values (N·s/m)")
    fd = f.copy()                                    # F at k − 1 − d, interpolated
    fd[1:] = (1 - w) * f[1:] + w * f[:-1]
    step = np.zeros_like(x)
    step[d + 1:] = tau * fd[: x.shape[0] - d - 1] / g[d: x.shape[0] - 1]
    r = x - np.cumsum(step, axis=0)
    if np.any(np.isnan(r)):
        r2 = r.reshape(r.shape[0], -1)
        for a in range(r2.shape[1]):
            col = r2[:, a]
            ok = np.isfinite(col)
            idx = np.where(ok, np.arange(col.size), 0)
            np.maximum.accumulate(idx, out=idx)
            r2[:, a] = col[idx]
        r = r2.reshape(r.shape)
    return r


def allan_fit(residual, rate, *, max_window=None, n_windows=24):
    """Weighted least-squares fit of σ²(m) = D τ_s (2m² + 1)/(3m) + b/m + c m².

    Parameters
    ----------
    residual : (n,) or (n, A), m — e.g. :func:`residual_motion`
    rate : float, Hz
    max_window : int, samples — longest window (default n/10)
    n_windows : int — log-spaced window lengths from 1 to ``max_window``

    Returns
    -------
    (coef, cov) : arrays (A, 3) and (A, 3, 3)
        [D (m²/s), b (m²), c (m²)] per axis and their covariance (weights: the Allan
        variance's relative error ≈ √(2/(n/m))).
    """
    r = as_array(residual, "residual")
    if r.ndim == 0 or r.shape[0] < 6:
        raise ValueError(f"residual: expected a series (n,) or (n, A) of n >= 6 samples, "
                         f"got shape {r.shape}")
    n = r.shape[0]
    rate = as_positive(rate, "rate")
    n_windows = as_int(n_windows, "n_windows", minimum=1)
    if n_windows > 10_000:
        raise ValueError(f"n_windows: expected at most 10000 window lengths, got {n_windows}")
    top = n // 10 if max_window is None else as_int(max_window, "max_window", minimum=2)
    if max_window is not None and 3 * top > n:
        raise ValueError(f"max_window: expected at most n/3 = {n // 3} samples, got {top}")
    m = np.unique(np.round(np.logspace(0, np.log10(max(top, 2)), n_windows)).astype(int))
    av = allan_variance(r, m).reshape(m.size, -1)
    if np.any(av <= 0):
        axes = np.flatnonzero(np.any(av <= 0, axis=0)).tolist()
        raise ValueError(f"residual: axes {axes} do not vary over some window (a zero "
                         f"Allan variance): expected a measured trajectory")
    tau = 1.0 / rate
    design = np.column_stack([tau * (2 * m**2 + 1) / (3 * m), 1.0 / m, m.astype(float)**2])
    rel = np.sqrt(2.0 * m / n)                              # relative error of each point
    coef = np.empty((av.shape[1], 3))
    cov = np.empty((av.shape[1], 3, 3))
    for a in range(av.shape[1]):
        dw = design / (rel * av[:, a])[:, None]
        coef[a], *_ = np.linalg.lstsq(dw, 1.0 / rel, rcond=None)
        cov[a] = np.linalg.inv(dw.T @ dw)
    return coef, cov


def allan_drag(residual, rate, temperature=ROOM_TEMPERATURE, *, max_window=None,
               n_windows=24) -> Quantity:
    """Drag γ = k_BT/D, N·s/m, from the Allan variance of a residual trajectory.

    Parameters are those of :func:`allan_fit` and the temperature (K).  Returns a
    Quantity (per axis for 2-D input) whose stderr comes from the weighted fit.
    """
    coef, cov = allan_fit(residual, rate, max_window=max_window, n_windows=n_windows)
    kt = BOLTZMANN * as_positive(temperature, "temperature")
    dcoef = coef[:, 0]
    ok = dcoef > 0
    g = np.where(ok, kt / np.where(ok, dcoef, 1.0), np.nan)
    se = np.where(ok, kt * np.sqrt(cov[:, 0, 0]) / np.where(ok, dcoef, 1.0) ** 2, np.nan)
    if np.ndim(residual) == 1:
        return Quantity(float(g[0]), float(se[0]), "N*s/m")
    return Quantity(g, se, "N*s/m")


def measurement_noise(residual, rate, exposure=0.0, *, max_window=16,
                      n_windows=12) -> Quantity:
    """Rms white position-measurement noise σ_v (m) from the Allan fit of a residual.

    With a camera that integrates over a fraction ``exposure`` of the frame, the
    fitted ``b`` of :func:`allan_fit` is σ_v² − D τ_s e/3 (the exposure blur lowers the
    short-window variance: the lag-1 Allan variance of box-averaged diffusion is
    D τ_s (1 − e/3)), so σ_v² = b + D τ_s e/3, clipped at 0.  Short windows
    (``max_window``) carry the information and keep a slow drift or a drag error in
    the residual out of the fit.  Returns a Quantity (per axis for 2-D input); the
    stderr is that of σ_v by the delta method (inf at σ_v = 0); like the fit's, it
    treats the overlapping Allan points as independent and is optimistic (on simulated
    glycerol data the errors were about twice it).
    """
    e = float(as_positive(exposure, "exposure", allow_zero=True))
    if e > 1.0:
        raise ValueError(f"exposure: expected a fraction of the frame in [0, 1], got {e}")
    coef, cov = allan_fit(residual, rate, max_window=max_window, n_windows=n_windows)
    tau = 1.0 / as_positive(rate, "rate")
    lin = np.array([tau * e / 3.0, 1.0, 0.0])
    var = coef @ lin
    var_se = np.sqrt(np.einsum("i,aij,j->a", lin, cov, lin))
    sig = np.sqrt(np.maximum(var, 0.0))
    with np.errstate(divide="ignore"):
        se = np.where(sig > 0, var_se / (2.0 * np.where(sig > 0, sig, 1.0)), np.inf)
    if np.ndim(residual) == 1:
        return Quantity(float(sig[0]), float(se[0]), "m")
    return Quantity(sig, se, "m")


def allan_drag_of_motion(positions, model_forces, rate, delay, drag0,
                         temperature=ROOM_TEMPERATURE, *, iterations=6, max_window=64,
                         skip=0) -> Quantity:
    """Allan drag of a steered bead, self-consistent in the drag used to remove the
    magnetic motion.

    The residual :func:`residual_motion` depends on the drag: a drag too low removes
    too much of the (restoring) magnetic motion, the residual then diffuses less and
    the Allan drag comes out high, and the other way round.  Starting from ``drag0``
    (scalar or per axis, e.g. the Kalman estimate), γ ← allan_drag(residual(γ)) is
    iterated ``iterations`` times; it does not inherit the start value's bias.
    ``skip`` leading samples are left out of the fit (not of the residual).
    """
    g = np.atleast_1d(as_array(drag0, "drag0")).astype(float)
    q = None
    for _ in range(as_int(iterations, "iterations", minimum=1)):
        r = residual_motion(positions, model_forces, g if np.ndim(positions) > 1 else g[0],
                            rate, delay)
        q = allan_drag(r[skip:], rate, temperature, max_window=max_window)
        new = np.atleast_1d(q.value)
        g = np.where(np.isfinite(new) & (new > 0), new, g)
    return q


__all__ = ["allan_drag", "allan_drag_of_motion", "allan_fit", "allan_variance",
           "measurement_noise", "residual_motion"]
