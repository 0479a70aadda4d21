"""Drift and tilt removal of height maps (as Gwyddion and TopoStats do): plane fit and
row alignment.  Maps are (ny, nx) arrays, rows along x, in m; NaN pixels are ignored."""

from __future__ import annotations

import numpy as np


def _map(h):
    h = np.asarray(h, dtype=float)
    if h.ndim != 2:
        raise ValueError(f"height: expected a 2-D map (ny, nx), got shape {h.shape}")
    return h


def plane_fit(height, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Subtract the least-squares plane a + b x + c y (pixel units) fitted over ``mask``
    (default all finite pixels); returns (levelled map, (a, b, c))."""
    h = _map(height)
    ny, nx = h.shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    ok = np.isfinite(h) if mask is None else (np.asarray(mask, bool) & np.isfinite(h))
    if ok.sum() < 3:
        raise ValueError("height: a plane fit needs at least 3 finite pixels")
    A = np.column_stack([np.ones(ok.sum()), xx[ok], yy[ok]])
    coef, *_ = np.linalg.lstsq(A, h[ok], rcond=None)
    return h - (coef[0] + coef[1] * xx + coef[2] * yy), coef


def align_rows(height, method="median") -> tuple[np.ndarray, np.ndarray]:
    """Subtract each row's median (or mean) minus the overall one (scan-line drift);
    returns (aligned map, per-row offsets (ny,))."""
    h = _map(height)
    if method not in ("median", "mean"):
        raise ValueError(f"method: expected 'median' or 'mean', got {method!r}")
    f = np.nanmedian if method == "median" else np.nanmean
    off = f(h, axis=1)
    off = off - f(off)
    return h - off[:, None], off


