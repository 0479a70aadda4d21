"""Sample surfaces for the twin: height maps z = H(x, y) in {m}, contact and wall drag.

A :class:`Surface` is a height map on a regular grid (m) with generators for the
test samples of a scanning probe (flat, tilted plane, steps of known heights, a
sinusoid, a grid of bumps, an array or a ``.npy`` image).  :meth:`Surface.contact`
turns it into the twin's contact (:class:`magprobe.twin.dynamics.SurfaceContact`: the
exact one-sided hard wall with the bead radius by default, a soft penalty sample for a
finite stiffness, optionally with the near-wall drag and its Itô drift inside the
twin's Brownian step), and :func:`wall_drag` gives the drag of the bead near it
(Faxén parallel, Brenner's exact series perpendicular, :mod:`magprobe.fluid`), floored
at a lubrication gap because the series diverge at contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validation import as_array, as_finite, as_positive
from ..fluid import brenner_factor, faxen_factor
from .dynamics import SurfaceContact


@dataclass(frozen=True)
class Surface:
    """A height map H (nx, ny), m, at x0 + i·dx, y0 + j·dy (m, {m}); bilinear between."""

    height_map: np.ndarray
    x0: float = 0.0
    y0: float = 0.0
    dx: float = 1e-7
    dy: float = 1e-7

    def __post_init__(self):
        h = as_array(self.height_map, "height_map")
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"height_map: expected a 2-D array of at least 2 × 2, got shape "
                             f"{h.shape}")
        object.__setattr__(self, "height_map", h)
        for n in ("x0", "y0"):
            object.__setattr__(self, n, as_finite(getattr(self, n), n))
        for n in ("dx", "dy"):
            object.__setattr__(self, n, as_positive(getattr(self, n), n))

    # ------------------------------------------------------------ generators
    @classmethod
    def from_function(cls, fn, extent, base=0.0, resolution=2e-8) -> Surface:
        """Sample ``fn(x, y) -> height`` (m) on a square of side ``extent`` (m) centred on
        the origin, plus ``base`` (m), every ``resolution`` (m)."""
        extent = as_positive(extent, "extent")
        resolution = as_positive(resolution, "resolution")
        n = max(2, int(round(extent / resolution)) + 1)
        x = np.linspace(-extent / 2, extent / 2, n)
        xx, yy = np.meshgrid(x, x, indexing="ij")
        h = np.asarray(fn(xx, yy), dtype=float) + as_finite(base, "base")
        d = x[1] - x[0]
        return cls(np.broadcast_to(h, xx.shape).copy(), x[0], x[0], d, d)

    @classmethod
    def flat(cls, extent, base=0.0) -> Surface:
        """A flat surface at ``base`` (m)."""
        return cls.from_function(lambda x, y: 0 * x, extent, base, resolution=extent / 4)

    @classmethod
    def tilted(cls, extent, slope=(0.0, 0.0), base=0.0) -> Surface:
        """A plane H = base + s_x x + s_y y (slopes dimensionless)."""
        s = as_array(slope, "slope", shape=(2,))
        return cls.from_function(lambda x, y: s[0] * x + s[1] * y, extent, base,
                                 resolution=extent / 8)

    @classmethod
    def steps(cls, extent, heights=(20e-9, 50e-9, 100e-9), base=0.0, edge=1e-7,
              resolution=2e-8) -> Surface:
        """Terraces along x: level 0 then each of ``heights`` (m, above ``base``), equal
        widths, edges smoothed over ``edge`` (m, a tanh ramp)."""
        hs = np.concatenate([[0.0], as_array(heights, "heights").ravel()])
        if hs.size < 2:
            raise ValueError("heights: expected at least one step height")
        edge = as_positive(edge, "edge")
        w = extent / hs.size
        bounds = -extent / 2 + w * np.arange(1, hs.size)

        def fn(x, y):
            out = np.full_like(x, hs[0])
            for b, lo, hi in zip(bounds, hs[:-1], hs[1:], strict=True):
                out = out + (hi - lo) * 0.5 * (1 + np.tanh((x - b) / (edge / 2)))
            return out
        return cls.from_function(fn, extent, base, resolution)

    @classmethod
    def sinusoid(cls, extent, amplitude=50e-9, period=4e-6, base=0.0,
                 resolution=2e-8) -> Surface:
        """H = base + a sin(2πx/P) cos(2πy/P)."""
        a = as_finite(amplitude, "amplitude")
        k = 2 * np.pi / as_positive(period, "period")
        return cls.from_function(lambda x, y: a * np.sin(k * x) * np.cos(k * y), extent, base,
                                 resolution)

    @classmethod
    def bumps(cls, extent, height=60e-9, pitch=3e-6, width=6e-7, base=0.0,
              resolution=2e-8) -> Surface:
        """A square grid of Gaussian bumps (height m, pitch m, 1/e half-width m)."""
        h = as_finite(height, "height")
        p = as_positive(pitch, "pitch")
        w = as_positive(width, "width")

        def fn(x, y):
            dx = (x + p / 2) % p - p / 2
            dy = (y + p / 2) % p - p / 2
            return h * np.exp(-(dx**2 + dy**2) / w**2)
        return cls.from_function(fn, extent, base, resolution)

    @classmethod
    def from_array(cls, heights, extent, base=0.0) -> Surface:
        """An image (nx, ny) of heights (m) spread over a square of side ``extent`` (m)."""
        h = as_array(heights, "heights")
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"heights: expected a 2-D image of at least 2 × 2, got shape "
                             f"{h.shape}")
        extent = as_positive(extent, "extent")
        return cls(h + as_finite(base, "base"), -extent / 2, -extent / 2,
                   extent / (h.shape[0] - 1), extent / (h.shape[1] - 1))

    @classmethod
    def from_file(cls, path, extent, base=0.0) -> Surface:
        """A ``.npy`` file of heights (m), as :meth:`from_array`."""
        path = Path(path)
        if path.suffix != ".npy":
            raise ValueError(f"path: expected a .npy file of heights in m, got {path}")
        return cls.from_array(np.load(path, allow_pickle=False), extent, base)

    # ------------------------------------------------------------ queries
    @property
    def extent(self) -> tuple[float, float]:
        """(width along x, width along y), m."""
        nx, ny = self.height_map.shape
        return (nx - 1) * self.dx, (ny - 1) * self.dy

    def height(self, x, y) -> np.ndarray:
        """Bilinear H (m) at x, y (m, broadcast), clamped at the edges (as the twin)."""
        h = self.height_map
        nx, ny = h.shape
        fx = np.clip((np.asarray(x, float) - self.x0) / self.dx, 0, nx - 1)
        fy = np.clip((np.asarray(y, float) - self.y0) / self.dy, 0, ny - 1)
        i = np.minimum(np.floor(fx).astype(int), nx - 2)
        j = np.minimum(np.floor(fy).astype(int), ny - 2)
        tx, ty = fx - i, fy - j
        return (h[i, j] * (1 - tx) * (1 - ty) + h[i + 1, j] * tx * (1 - ty)
                + h[i, j + 1] * (1 - tx) * ty + h[i + 1, j + 1] * tx * ty)

    def contact(self, stiffness=math.inf, radius=None, wall_drag=False,
                min_gap=1e-8) -> SurfaceContact:
        """The twin's contact spec: by default the exact one-sided hard wall
        (``stiffness=math.inf``); a finite ``stiffness`` (N/m) makes a soft (penalty)
        sample.  ``radius`` (m) defaults to the twin's bead radius; ``wall_drag``: the
        drag grows near the surface (Faxén/Brenner, with the Itô drift k_BT ∇·D; see
        :class:`~magprobe.twin.dynamics.SurfaceContact`), floored at ``min_gap`` (m)."""
        return SurfaceContact(self.height_map, self.x0, self.y0, self.dx, self.dy,
                              stiffness, radius, wall_drag=bool(wall_drag), min_gap=min_gap)


def wall_drag(gap, radius, bulk_drag, min_gap=1e-8) -> np.ndarray:
    """Drag (..., 3), N·s/m, of a sphere whose surface is ``gap`` (m) above a plane wall.

    x, y: Faxén's parallel factor; z: the perpendicular (Brenner) factor; both at the
    centre height radius + max(gap, min_gap) (the series diverge at contact; the floor
    stands for surface roughness).  ``bulk_drag``: scalar or (3,), N·s/m.
    """
    r = as_positive(radius, "radius")
    g = np.maximum(as_array(gap, "gap"), as_positive(min_gap, "min_gap"))
    h = r + g
    par = faxen_factor(h, r)
    perp = brenner_factor(h, r)
    fac = np.stack([par, par, perp], axis=-1)
    return fac * np.broadcast_to(as_array(bulk_drag, "bulk_drag"), (3,))


def surface_by_name(name, extent, base=0.0) -> Surface:
    """``"flat" | "steps" | "sinus" | "bumps"`` or a path to a ``.npy`` file."""
    gens = {"flat": Surface.flat, "steps": Surface.steps, "sinus": Surface.sinusoid,
            "bumps": Surface.bumps}
    if str(name).endswith(".npy"):
        return Surface.from_file(name, extent, base)
    if name not in gens:
        raise ValueError(f"surface: expected one of {sorted(gens)} or a .npy file, got "
                         f"{name!r}")
    return gens[name](extent, base=base)


__all__ = ["Surface", "surface_by_name", "wall_drag"]
