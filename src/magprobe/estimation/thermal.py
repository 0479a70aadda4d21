"""Drag from the thermal variance of the innovations (the seed's Eq. 5.11–5.12).

The innovation of the joint filter is the part of the measured increment that the
model does not explain: the thermal step (variance 2k_BTτ_s(1 − e/3)/γ, e the
exposure fraction) plus the measurement-noise increment (2σ_v²).  A recursive
variance with forgetting factor λ,

    σ_T²[k] = λ σ_T²[k−1] + (1 − λ) y[k]²,          γ_T[k] = 2k_BTτ_s(1 − e/3) / σ_T²[k],

follows drag changes within ~1/(1 − λ) samples.  The noise increments inflate σ_T²,
so γ_T is biased low — badly in viscous liquids (glycerol), where the thermal step
is comparable to the noise; with zero noise it is unbiased.  The joint filter keeps
the same recursion online (``thermal_drag`` of its outputs); this function runs it
on any innovation series.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._validation import as_array, as_finite, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE


@njit(cache=True)
def _recursive_variance(y, lam, s0, out):
    """σ²[k] over axis 0 of y (n, A); NaN samples hold the previous value."""
    n, m = y.shape
    for a in range(m):
        s = s0[a]
        for k in range(n):
            v = y[k, a]
            if np.isfinite(v):
                s = lam * s + (1.0 - lam) * v * v
            out[k, a] = s


def thermal_variance_drag(innovations, rate, temperature=ROOM_TEMPERATURE, *,
                          forgetting=0.998, exposure=0.0, initial_variance=None) -> np.ndarray:
    """Drag (same shape as ``innovations``), N·s/m, from their recursive variance.

    Parameters
    ----------
    innovations : array (n,) or (n, n_axes), m
        Innovations y = O − H X̂ (or raw increments of a force-free bead); NaN: skipped.
    rate : float, Hz
    temperature : float, K
    forgetting : float in (0, 1)
        λ of the recursion.
    exposure : float in [0, 1]
        Camera exposure fraction (0: point samples).
    initial_variance : float or (n_axes,), m², optional
        σ_T²[−1]; default: the mean square of the first 1/(1 − λ) finite innovations.
    """
    y = as_array(innovations, "innovations", finite=False)
    if y.ndim not in (1, 2) or y.shape[0] == 0 or y.size == 0:
        raise ValueError(f"innovations: expected shape (n,) or (n, n_axes) with n >= 1, "
                         f"got {y.shape}")
    if np.any(np.isinf(y)):
        raise ValueError("innovations: expected finite values or NaN, got inf")
    rate = as_positive(rate, "rate")
    lam = as_finite(forgetting, "forgetting")
    if not 0.0 < lam < 1.0:
        raise ValueError(f"forgetting: expected 0 < forgetting < 1, got {lam}")
    e = as_finite(exposure, "exposure")
    if not 0.0 <= e <= 1.0:
        raise ValueError(f"exposure: expected a fraction in [0, 1], got {e}")
    y2 = np.ascontiguousarray(y.reshape(y.shape[0], -1))
    if initial_variance is None:
        head = y2[: max(2, int(round(1.0 / (1.0 - lam))))]
        s0 = np.nanmean(head**2, axis=0)
        if not np.all(np.isfinite(s0)):
            raise ValueError("innovations: no finite values to start the variance from")
    else:
        s0 = as_array(initial_variance, "initial_variance")
        if s0.shape not in ((), (y2.shape[1],)) or np.any(s0 < 0):
            raise ValueError(f"initial_variance: expected a variance >= 0 (m²), scalar or "
                             f"shape ({y2.shape[1]},), got {s0 if s0.size < 8 else s0.shape}")
        s0 = np.broadcast_to(s0, (y2.shape[1],)).astype(float)
    out = np.empty_like(y2)
    _recursive_variance(y2, lam, np.ascontiguousarray(s0), out)
    kt2 = 2.0 * BOLTZMANN * as_positive(temperature, "temperature") / rate * (1 - e / 3)
    with np.errstate(divide="ignore", over="ignore"):
        drag = kt2 / out
    if np.any(np.isinf(drag)) or np.any(np.isnan(drag) & ~np.isnan(out)):
        raise ValueError("innovations: their variance reaches zero or leaves float64's "
                         "range (constant or out-of-range values); expected positions in m")
    return drag.reshape(y.shape)


__all__ = ["thermal_variance_drag"]
