"""Raster and adaptive topography scans with the force-clamped bead.

Each pixel: move the lateral set-point there (in contact, at ``speed``), let the force
loop settle for ``settle`` s and, with the diffusion height method, until the bead is
back in contact (:meth:`~magprobe.scanning.probe.ScanProbe.settle_contact`: after a
climb it flies off the step), then record ``dwell`` s; the pixel height is
:func:`magprobe.scanning.probe.contact_height` (by the probe's method: the mean height
minus the gap read from the wall-slowed diffusion, or the lower edge of the height
distribution without wall hydrodynamics) with its block standard error.  ``lift`` (m)
raises the bead between lines and re-approaches at the next line's start.  The
adaptive scan measures every other pixel first, then only the pixels next to a coarse
difference larger than ``threshold`` (the gradient criterion) and interpolates the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_int, as_positive
from ..results import FitResult
from .probe import _check_force


@dataclass
class ScanResult(FitResult):
    """A height map (ny, nx) with per-pixel uncertainty, mean F̂_z and instrument time
    (SI: m, m, N, s); ``x`` (nx,), ``y`` (ny,) in m; ``truth`` (ny, nx) when known;
    ``measured`` (ny, nx) bool (False: interpolated by the adaptive scan)."""

    x: np.ndarray
    y: np.ndarray
    height: np.ndarray
    uncertainty: np.ndarray
    force: np.ndarray
    time: np.ndarray
    measured: np.ndarray
    force_set: float
    mode: str
    truth: np.ndarray | None = None
    true_force: np.ndarray | None = None

    def height_rmse(self) -> float:
        """Rms of (measured − truth) after removing the mean offset, m."""
        if self.truth is None:
            raise ValueError("truth: this scan has no ground truth")
        e = self.height - self.truth
        return float(np.sqrt(np.nanmean((e - np.nanmean(e)) ** 2)))

    @property
    def seconds_per_pixel(self) -> float:
        """Instrument (simulated) time per measured pixel, s."""
        return float(np.sum(self.time) / max(1, int(self.measured.sum())))

    def to_dict(self) -> dict:
        d = {"mode": self.mode, "force_set": self.force_set, "shape": list(self.height.shape),
             "mean_force": float(np.nanmean(self.force[self.measured])),
             "force_std": float(np.nanstd(self.force[self.measured])),
             "seconds_per_pixel": self.seconds_per_pixel,
             "median_uncertainty": float(np.nanmedian(self.uncertainty)),
             "measured_fraction": float(self.measured.mean())}
        if self.truth is not None:
            d["height_rmse"] = self.height_rmse()
        return d

    def report(self) -> str:
        d = self.to_dict()
        s = (f"{self.mode} scan {d['shape'][1]}×{d['shape'][0]}: F̂ = "
             f"{d['mean_force'] * 1e12:.3f} ± {d['force_std'] * 1e12:.3f} pN, "
             f"{d['seconds_per_pixel']:.3f} s/pixel, median σ_h "
             f"{d['median_uncertainty'] * 1e9:.1f} nm")
        if "height_rmse" in d:
            s += f", height RMSE {d['height_rmse'] * 1e9:.1f} nm"
        return s

    def plot(self):
        from .output import scan_figure
        return scan_figure(self)


def _grid(pixels, extent):
    n = as_int(pixels, "pixels", minimum=2)
    if n > 512:
        raise ValueError(f"pixels: expected 2..512 per side, got {n}")
    e = as_positive(extent, "extent")
    return np.linspace(-e / 2, e / 2, n)


def _measure(probe, xy, force_set, speed, settle, dwell, radius, method):
    t0 = probe.t
    travel = float(np.hypot(*(np.asarray(xy) - probe.setpoint[:2])))
    probe.run(travel / speed + settle, force_set=force_set, move_to=xy, speed=speed)
    if hasattr(probe, "settle_contact"):
        probe.settle_contact(force_set, 3 * probe.relaxation_time(force_set, radius),
                             radius=radius)
    s = probe.run(dwell, force_set=force_set)
    try:
        h, err = probe.height(s, radius, method)
    except ValueError:      # no contact during the dwell (e.g. on a step edge): no height
        h, err = np.nan, np.nan
    return (h, err, float(np.mean(s.force[:, 2])), probe.t - t0,
            float(np.nanmean(s.true_force[:, 2])))


def raster_scan(probe, pixels=16, extent=8e-6, force_set=0.15e-12, *, settle=0.15,
                dwell=0.3, speed=5e-6, lift=None, radius=2.25e-6, surface=None,
                progress=False, height_method=None) -> ScanResult:
    """Line-by-line scan (rows along x, serpentine) of a square ``extent`` (m) centred on
    the origin with ``pixels`` per side; the probe must be in contact (after
    :meth:`ScanProbe.approach`).  ``surface``: the twin's truth, for scoring only;
    ``height_method``: the ``method`` of :func:`~magprobe.scanning.probe.contact_height`
    (default: the probe's ``height_method``)."""
    return _scan(probe, _grid(pixels, extent), force_set, settle, dwell, speed, lift,
                 radius, surface, None, progress, height_method)


def adaptive_scan(probe, pixels=16, extent=8e-6, force_set=0.15e-12, *, threshold=10e-9,
                  settle=0.15, dwell=0.3, speed=5e-6, radius=2.25e-6, surface=None,
                  progress=False, height_method=None) -> ScanResult:
    """Coarse scan of every other pixel, then the full-resolution pixels beside coarse
    height differences above ``threshold`` (m); each remaining pixel is the mean of the
    measured neighbour pair (left–right, up–down or diagonal) that differs least, so
    that no fill averages across an edge (uncertainty: the pair's larger one plus half
    their difference)."""
    thr = as_positive(threshold, "threshold")
    return _scan(probe, _grid(pixels, extent), force_set, settle, dwell, speed, None,
                 radius, surface, thr, progress, height_method)


def _scan(probe, x, force_set, settle, dwell, speed, lift, radius, surface, thr, progress,
          method=None):
    force_set = _check_force(force_set)
    settle = as_positive(settle, "settle")
    dwell = as_positive(dwell, "dwell")
    speed = as_positive(speed, "speed")
    n = x.size
    shape = (n, n)
    H, U, F, T, FT = (np.full(shape, np.nan) for _ in range(5))
    meas = np.zeros(shape, bool)

    def visit(order):
        for iy, row in order:
            if lift is not None and iy > 0:
                probe.setpoint[2] = probe.position[2] + as_positive(lift, "lift")
                probe.run(0.1, move_to=(x[row[0]], x[iy]), speed=speed)
                probe.approach(force_set=force_set, dwell=settle, radius=radius,
                               backoff=lift)
            for ix in row:
                H[iy, ix], U[iy, ix], F[iy, ix], T[iy, ix], FT[iy, ix] = _measure(
                    probe, (x[ix], x[iy]), force_set, speed, settle, dwell, radius, method)
                meas[iy, ix] = np.isfinite(H[iy, ix])

    def serpentine(rows):
        return [(iy, cols if k % 2 == 0 else cols[::-1]) for k, (iy, cols) in
                enumerate(rows) if len(cols)]
    if thr is None:
        visit(serpentine([(iy, list(range(n))) for iy in range(n)]))
        mode = "raster"
    else:
        coarse = np.arange(0, n, 2)
        visit(serpentine([(iy, list(coarse)) for iy in coarse]))
        want = np.zeros(shape, bool)
        hc = H[np.ix_(coarse, coarse)]
        big_x = np.abs(np.diff(hc, axis=1)) > thr
        big_y = np.abs(np.diff(hc, axis=0)) > thr
        for a, b in zip(*np.nonzero(big_x), strict=True):
            want[coarse[a], coarse[b]:coarse[b + 1] + 1] = True
            want[max(0, coarse[a] - 1):coarse[a] + 2, coarse[b] + 1] = True
        for a, b in zip(*np.nonzero(big_y), strict=True):
            want[coarse[a]:coarse[a + 1] + 1, coarse[b]] = True
            want[coarse[a] + 1, max(0, coarse[b] - 1):coarse[b] + 2] = True
        want &= ~meas
        visit(serpentine([(iy, list(np.nonzero(want[iy])[0])) for iy in range(n)]))
        _fill(H, U, F, meas)
        mode = "adaptive"
    truth = None
    if surface is not None:
        xx, yy = np.meshgrid(x, x)
        truth = surface.height(xx, yy)
    T[~meas] = 0.0
    return ScanResult(x=x, y=x.copy(), height=H, uncertainty=U, force=F, time=T,
                      measured=meas, force_set=force_set, mode=mode, truth=truth,
                      true_force=FT)


def _fill(H, U, F, meas):
    """Fill the unmeasured pixels of an adaptive scan in place from measured neighbour
    pairs (the one with the smallest height difference), else the nearest measured
    pixel (Manhattan distance)."""
    if not np.any(meas):
        raise ValueError("adaptive scan: no pixel was measured (no contact anywhere); "
                         "nothing to fill the height map from")
    ny, nx = H.shape
    pairs = (((0, -1), (0, 1)), ((-1, 0), (1, 0)), ((-1, -1), (1, 1)), ((-1, 1), (1, -1)))

    def ok(i, j):
        return 0 <= i < ny and 0 <= j < nx and meas[i, j]
    for i, j in zip(*np.nonzero(~meas), strict=True):
        best = None
        for (a, b), (c, d) in pairs:
            if ok(i + a, j + b) and ok(i + c, j + d):
                diff = abs(H[i + a, j + b] - H[i + c, j + d])
                if best is None or diff < best[0]:
                    best = (diff, (i + a, j + b), (i + c, j + d))
        if best is None:
            near = [(abs(i - p) + abs(j - q), p, q) for p, q in zip(*np.nonzero(meas),
                                                                     strict=True)]
            _, p, q = min(near)
            H[i, j], F[i, j], U[i, j] = H[p, q], F[p, q], U[p, q]
            continue
        diff, p, q = best
        H[i, j] = 0.5 * (H[p] + H[q])
        F[i, j] = 0.5 * (F[p] + F[q])
        U[i, j] = max(U[p], U[q]) + 0.5 * diff


def step_heights(scan, heights, edge_margin=0.3e-6):
    """Measured terrace-to-base heights (m) of a :meth:`Surface.steps` scan: terraces
    are equal bands along x; pixels within ``edge_margin`` (m) of an edge are dropped;
    each terrace level is the median of its pixels minus the base terrace's."""
    x = scan.x
    k = len(heights) + 1
    e = x[-1] - x[0]
    w = e / k
    lev = []
    for i in range(k):
        lo, hi = x[0] + i * w + edge_margin, x[0] + (i + 1) * w - edge_margin
        cols = (x >= lo - 1e-12) & (x <= hi + 1e-12)
        if not cols.any():
            raise ValueError("edge_margin: no pixels left inside a terrace")
        lev.append(np.nanmedian(scan.height[:, cols]))
    return np.array(lev[1:]) - lev[0]
