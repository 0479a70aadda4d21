"""Bead dynamics: exact overdamped Langevin steps, drag schedules, external forces.

Per axis of the camera frame {m} the bead obeys (docs/physics.md §7; Long 2016,
Eq. 2.18 and Ch. 5)

    γ ṗ = F_MT + F_E + F_T,   F_T white with one-sided PSD 4 k_B T γ.

Over a step of length h the magnetic force and the nonlinear external forces are
held (zero-order hold, evaluated at the step's start); a linear spring
−k (p − anchor) is integrated exactly.  The step is then an Ornstein–Uhlenbeck
(OU) transition, sampled exactly together with the step's time average
p̄ = (1/h)∫p dt (needed for camera exposure averaging):

    p(h) − p0 = (F(p0)/γ) h φ1(x) + X,       p̄ − p0 = (F(p0)/γ) h φ2(x) + Y,

with x = k h/γ, φ1 = (1 − e^{−x})/x, φ2 = (x − 1 + e^{−x})/x² and (X, Y) jointly
Gaussian (σ² = 2 k_B T/γ):

    Var X = σ² h (1 − e^{−2x})/(2x),
    Var Y = σ² h (x − 2(1 − e^{−x}) + (1 − e^{−2x})/2)/x³,
    Cov   = σ² h ((1 − e^{−x}) − (1 − e^{−2x})/2)/x².

At k = 0 these reduce to the exact Brownian increment (Var X = σ²h, Var Y = σ²h/3,
Cov = σ²h/2).  Series are used for x < 0.5 (no cancellation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .._validation import as_array, as_finite, as_positive

# ---------------------------------------------------------------------------- kernels

_NSERIES = 24


@numba.njit(cache=True)
def ou_coefficients(gamma, k, h, kt, out):
    """Exact OU step coefficients for one axis.

    Parameters
    ----------
    gamma : float
        Drag, N·s/m.
    k : float
        Stiffness of the exactly integrated spring, N/m (>= 0).
    h : float
        Step, s.
    kt : float
        k_B T, J.
    out : array (5,)
        Receives (h φ1/γ, h φ2/γ, L11, L21, L22): drift factors (m/N) and the
        Cholesky factor (m) of the covariance of (X, Y).
    """
    s2h = 2.0 * kt / gamma * h
    x = k * h / gamma
    if x < 0.5:
        # with q = (−x)^m, m >= 0:
        # φ1 = Σ q/(m+1)!,  φ2 = Σ q/(m+2)!,  vx/(σ²h) = Σ 2^m q/(m+1)!,
        # c/(σ²h) = Σ (2^{m+1} − 1) q/(m+2)!,  vy/(σ²h) = Σ (2^{m+2} − 2) q/(m+3)!
        phi1 = 0.0
        phi2 = 0.0
        vx = 0.0
        vy = 0.0
        cv = 0.0
        q = 1.0
        p2 = 1.0          # 2^m
        f1 = 1.0          # (m+1)!
        f2 = 2.0          # (m+2)!
        f3 = 6.0          # (m+3)!
        for m in range(_NSERIES):
            phi1 += q / f1
            phi2 += q / f2
            vx += p2 * q / f1
            cv += (2.0 * p2 - 1.0) * q / f2
            vy += (4.0 * p2 - 2.0) * q / f3
            q *= -x
            p2 *= 2.0
            f1 *= m + 2
            f2 *= m + 3
            f3 *= m + 4
        vx *= s2h
        vy *= s2h
        cv *= s2h
    else:
        a = -math.expm1(-x)
        b = -math.expm1(-2.0 * x)
        phi1 = a / x
        phi2 = (x - a) / (x * x)
        vx = s2h * b / (2.0 * x)
        vy = s2h * (x - 2.0 * a + 0.5 * b) / (x * x * x)
        cv = s2h * (a - 0.5 * b) / (x * x)
    out[0] = h * phi1 / gamma
    out[1] = h * phi2 / gamma
    l11 = math.sqrt(vx)
    out[2] = l11
    l21 = cv / l11 if l11 > 0.0 else 0.0
    out[3] = l21
    rest = vy - l21 * l21
    out[4] = math.sqrt(rest) if rest > 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def ou_step(p0, force, k, anchor, coef, off, z1, z2):
    """One exact OU step on one axis; returns (p(h), p̄).

    ``force`` is the held force (N) without the spring; the spring −k(p − anchor)
    is included exactly through ``coef[off:off + 5]`` (from :func:`ou_coefficients`);
    z1, z2 are independent standard normals.
    """
    ftot = force - k * (p0 - anchor)
    p1 = p0 + ftot * coef[off] + coef[off + 2] * z1
    pbar = p0 + ftot * coef[off + 1] + coef[off + 3] * z1 + coef[off + 4] * z2
    return p1, pbar


@numba.njit(cache=True)
def contact_force(p, hmap, x0, y0, dx, dy, stiffness, radius, out):
    """Penalty force (N, {m}) of a sample surface z = H(x, y) below the bead.

    ``hmap`` (nx, ny) holds H (m) at x0 + i dx, y0 + j dy (bilinear, clamped at the
    edges).  When the gap g = n·(p − (x, y, H)) − radius along the surface normal n
    (n_z > 0) is negative, the force is −stiffness · g · n; else zero.

    Returns (in_contact (1.0 or 0.0), n_x, n_y, n_z, g): the plant uses stiffness·n_a²
    as the local contact stiffness of axis a in its exact OU step.
    """
    nx = hmap.shape[0]
    ny = hmap.shape[1]
    fx = (p[0] - x0) / dx
    fy = (p[1] - y0) / dy
    if nx > 1:
        fx = min(max(fx, 0.0), nx - 1.0)
        i = min(int(math.floor(fx)), nx - 2)
        tx = fx - i
    else:
        i = 0
        tx = 0.0
    if ny > 1:
        fy = min(max(fy, 0.0), ny - 1.0)
        j = min(int(math.floor(fy)), ny - 2)
        ty = fy - j
    else:
        j = 0
        ty = 0.0
    i1 = min(i + 1, nx - 1)
    j1 = min(j + 1, ny - 1)
    h00 = hmap[i, j]
    h10 = hmap[i1, j]
    h01 = hmap[i, j1]
    h11 = hmap[i1, j1]
    hz = (h00 * (1 - tx) * (1 - ty) + h10 * tx * (1 - ty) + h01 * (1 - tx) * ty
          + h11 * tx * ty)
    gx = ((h10 - h00) * (1 - ty) + (h11 - h01) * ty) / dx if nx > 1 else 0.0
    gy = ((h01 - h00) * (1 - tx) + (h11 - h10) * tx) / dy if ny > 1 else 0.0
    inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
    n0 = -gx * inv
    n1 = -gy * inv
    n2 = inv
    gap = (p[2] - hz) * n2 - radius
    if gap < 0.0:
        out[0] = -stiffness * gap * n0
        out[1] = -stiffness * gap * n1
        out[2] = -stiffness * gap * n2
        return (1.0, n0, n1, n2, gap)
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    return (0.0, n0, n1, n2, gap)


@numba.njit(cache=True)
def wall_factors(gap, radius, min_gap):
    """Near-wall drag factors of a sphere ``gap`` (m) above a plane (closed forms).

    Returns (f_par, f_perp, dinv): γ∥/γ0 (Faxén), γ⊥/γ0 (Schäffer et al. 2007, within
    0.1 % of Brenner's series for h/r ≥ 1.1) at the centre height h = radius +
    max(gap, min_gap), and d(γ0/γ⊥)/dh (1/m; zero below the floor, where the drag is
    held), so that the perpendicular diffusivity D⊥ = k_BT/(γ0 f_perp) has the
    gradient k_BT·dinv/γ0 (the Itô drift of the Brownian step).
    """
    g = gap if gap > min_gap else min_gap
    e = radius / (radius + g)
    e2 = e * e
    e3 = e2 * e
    e4 = e3 * e
    e5 = e4 * e
    e10 = e5 * e5
    f_par = 1.0 / (1.0 - 9.0 / 16.0 * e + e3 / 8.0 - 45.0 / 256.0 * e4 - e5 / 16.0)
    pp = (1.0 - 9.0 / 8.0 * e + 0.5 * e3 - 0.57 * e4 + 0.2 * e5 + 0.035 * e10 * e
          - 0.04 * e10 * e2)
    dp = -9.0 / 8.0 + 1.5 * e2 - 2.28 * e3 + e4 + 0.385 * e10 - 0.48 * e10 * e
    dinv = 0.0 if gap <= min_gap else -dp * e2 / radius
    return f_par, 1.0 / pp, dinv


# ---------------------------------------------------------------------------- drag

def _as_drag(value, name):
    d = as_array(value, name)
    if d.shape == ():
        d = np.full(3, float(d))
    if d.shape != (3,):
        raise ValueError(f"{name}: expected a scalar or shape (3,), got {d.shape}")
    if np.any(d <= 0):
        raise ValueError(f"{name}: expected positive drags (N·s/m), got {d}")
    return d


@dataclass(frozen=True)
class DragSteps:
    """Piecewise-constant drag: ``values[i]`` from ``times[i]`` on (values[0] before).

    Parameters
    ----------
    times : array (n,), s, increasing
    values : array (n, 3) or (n,), N·s/m in {m} (a scalar per row is isotropic)
    """

    times: np.ndarray
    values: np.ndarray

    def __post_init__(self):
        t = as_array(self.times, "times")
        if t.ndim != 1 or t.size < 1 or np.any(np.diff(t) <= 0):
            raise ValueError(f"times: expected a non-empty increasing 1-D array, got {t}")
        v = as_array(self.values, "values")
        if v.ndim == 1:
            v = np.repeat(v[:, None], 3, axis=1)
        if v.shape != (t.size, 3):
            raise ValueError(f"values: expected shape ({t.size}, 3) or ({t.size},), got "
                             f"{np.shape(self.values)}")
        if np.any(v <= 0):
            raise ValueError("values: expected positive drags (N·s/m)")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)

    @classmethod
    def every(cls, period, values, start=0.0) -> DragSteps:
        """Drag ``values[i]`` on [start + i·period, start + (i+1)·period)."""
        period = as_positive(period, "period")
        v = np.asarray(values, dtype=float)
        return cls(start + period * np.arange(len(v)), v)

    def __call__(self, t):
        """Drag (..., 3) at times t (s)."""
        t = np.asarray(t, dtype=float)
        idx = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.times.size - 1)
        return self.values[idx]


@dataclass(frozen=True)
class DragRamp:
    """Drag changing linearly from ``start_value`` at ``t0`` to ``end_value`` at ``t1``."""

    t0: float
    t1: float
    start_value: np.ndarray
    end_value: np.ndarray

    def __post_init__(self):
        t0 = as_finite(self.t0, "t0")
        t1 = as_finite(self.t1, "t1")
        if t1 <= t0:
            raise ValueError(f"t1: expected > t0 ({t0} s), got {t1}")
        object.__setattr__(self, "t0", t0)
        object.__setattr__(self, "t1", t1)
        object.__setattr__(self, "start_value", _as_drag(self.start_value, "start_value"))
        object.__setattr__(self, "end_value", _as_drag(self.end_value, "end_value"))

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        w = np.clip((t - self.t0) / (self.t1 - self.t0), 0.0, 1.0)[..., None]
        return (1 - w) * self.start_value + w * self.end_value


def evaluate_drag_schedule(schedule, times) -> np.ndarray:
    """Drag (n, 3) of ``schedule`` (a spec or any callable t -> (3,)) at ``times``."""
    times = np.asarray(times, dtype=float)
    if isinstance(schedule, (DragSteps, DragRamp)):
        out = schedule(times)
    else:
        out = np.array([np.broadcast_to(np.asarray(schedule(float(t)), float), (3,))
                        for t in times]).reshape(times.size, 3)
    if not np.all(np.isfinite(out)) or np.any(out <= 0):
        raise ValueError("schedule: the drag schedule returned non-positive or non-finite drag")
    return out


# ---------------------------------------------------------------------------- forces

class ExternalForce:
    """Base class of the external-force specs (N in {m}); ``a + b`` sums specs."""

    def __call__(self, t, p):  # pragma: no cover - abstract
        raise NotImplementedError

    def __add__(self, other):
        return ForceSum.of(self, other)

    def terms(self):
        return (self,)


@dataclass(frozen=True)
class ConstantForce(ExternalForce):
    """A constant force (3,), N in {m}."""

    force: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "force", as_array(self.force, "force", shape=(3,)))

    def __call__(self, t, p):
        return self.force.copy()


@dataclass(frozen=True)
class StepForce(ExternalForce):
    """A force (3,) N in {m} switched on at ``time`` (s): 0 before, ``force`` after."""

    force: np.ndarray
    time: float

    def __post_init__(self):
        object.__setattr__(self, "force", as_array(self.force, "force", shape=(3,)))
        object.__setattr__(self, "time", as_finite(self.time, "time"))

    def __call__(self, t, p):
        return self.force.copy() if t >= self.time else np.zeros(3)


@dataclass(frozen=True)
class SpringForce(ExternalForce):
    """A spring −k (p − anchor) per axis; stiffness (3,) or scalar N/m, anchor (3,) m.

    Integrated exactly (OU) by the twin.
    """

    stiffness: np.ndarray
    anchor: np.ndarray = None

    def __post_init__(self):
        k = as_array(self.stiffness, "stiffness")
        if k.shape == ():
            k = np.full(3, float(k))
        if k.shape != (3,) or np.any(k < 0):
            raise ValueError(f"stiffness: expected a non-negative scalar or (3,) N/m, got {k}")
        object.__setattr__(self, "stiffness", k)
        a = np.zeros(3) if self.anchor is None else as_array(self.anchor, "anchor", shape=(3,))
        object.__setattr__(self, "anchor", a)

    def __call__(self, t, p):
        return -self.stiffness * (np.asarray(p, float) - self.anchor)


@dataclass(frozen=True)
class SurfaceContact(ExternalForce):
    """A sample surface z = H(x, y) in {m} below the bead, as a penalty force.

    Parameters
    ----------
    height_map : array (nx, ny), m
        Surface heights on the grid x0 + i·dx, y0 + j·dy (bilinear; clamped outside).
    x0, y0 : float, m
    dx, dy : float, m
    stiffness : float, N/m
        Penalty stiffness along the surface normal; ``math.inf``: a hard wall (the twin
        reflects each bead step exactly at the local plane, so a bead pushed against it
        by a constant force has the one-sided Boltzmann height distribution; the wall
        force is then a constraint and ``__call__`` returns zero).
    radius : float, m, optional
        Contact radius (default: the twin's bead radius).
    wall_drag : bool
        The bead's drag grows near the surface: each bead step uses the twin's drag
        (taken as the bulk drag) times the wall factors of :func:`wall_factors` at the
        step's gap along the local normal n (γ_a = γ_a,bulk (f∥ (1 − n_a²) + f⊥ n_a²)),
        and adds the Itô drift k_BT ∇·D = (dD⊥/dg) n of the position-dependent
        diffusivity, so that the height distribution stays Boltzmann.
    min_gap : float, m
        Floor of the gap in the wall factors (the series diverge at contact; the floor
        stands for surface roughness).
    wall_drift : bool
        False drops the Itô drift (wrong: the bead then samples e^{−U/k_BT}/D instead
        of Boltzmann; kept to show the term's effect).
    """

    height_map: np.ndarray
    x0: float = 0.0
    y0: float = 0.0
    dx: float = 1e-6
    dy: float = 1e-6
    stiffness: float = 1e-4
    radius: float | None = None
    wall_drag: bool = False
    min_gap: float = 1e-8
    wall_drift: bool = True

    def __post_init__(self):
        h = as_array(self.height_map, "height_map")
        if h.ndim == 0:
            h = h.reshape(1, 1)
        if h.ndim != 2:
            raise ValueError(f"height_map: expected a 2-D array, got shape {h.shape}")
        object.__setattr__(self, "height_map", h)
        object.__setattr__(self, "x0", as_finite(self.x0, "x0"))
        object.__setattr__(self, "y0", as_finite(self.y0, "y0"))
        object.__setattr__(self, "dx", as_positive(self.dx, "dx"))
        object.__setattr__(self, "dy", as_positive(self.dy, "dy"))
        if not (isinstance(self.stiffness, (int, float)) and math.isinf(self.stiffness)
                and self.stiffness > 0):
            object.__setattr__(self, "stiffness", as_positive(self.stiffness, "stiffness"))
        if self.radius is not None:
            object.__setattr__(self, "radius", as_positive(self.radius, "radius"))
        object.__setattr__(self, "min_gap", as_positive(self.min_gap, "min_gap"))

    @classmethod
    def flat(cls, z, stiffness=1e-4, radius=None, **kwargs) -> SurfaceContact:
        """A flat surface at height z (m, {m}); ``kwargs``: the wall-drag fields."""
        return cls(np.full((1, 1), float(z)), stiffness=stiffness, radius=radius, **kwargs)

    def __call__(self, t, p, radius=None):
        r = self.radius if self.radius is not None else radius
        if r is None:
            raise ValueError("radius: SurfaceContact needs a radius (none given)")
        out = np.empty(3)
        k = 0.0 if math.isinf(self.stiffness) else self.stiffness
        contact_force(np.asarray(p, float), self.height_map, self.x0, self.y0, self.dx,
                      self.dy, k, float(r), out)
        return out


@dataclass(frozen=True)
class ForceSum(ExternalForce):
    """Sum of external-force specs."""

    parts: tuple

    @classmethod
    def of(cls, *items) -> ForceSum:
        parts = []
        for it in items:
            if not isinstance(it, ExternalForce):
                raise TypeError(f"force: expected an ExternalForce spec, got "
                                f"{type(it).__name__}")
            parts.extend(it.terms())
        return cls(tuple(parts))

    def terms(self):
        return self.parts

    def __call__(self, t, p):
        return sum((part(t, p) for part in self.parts), np.zeros(3))


@dataclass
class PackedForce:
    """The compiled representation of a spec sum (see :func:`pack_external_force`)."""

    constant: np.ndarray          # (3,) N
    steps: np.ndarray             # (n, 4): time, fx, fy, fz
    stiffness: np.ndarray         # (3,) N/m
    anchor: np.ndarray            # (3,) m
    contact: bool
    hmap: np.ndarray              # (nx, ny) m
    contact_params: np.ndarray    # x0, y0, dx, dy, stiffness, radius, wall mode, min gap
    callable_: object | None      # a plain callable held per frame, or None


def pack_external_force(f, bead_radius: float) -> PackedForce:
    """Flatten ``f`` (None, a spec, a sum of specs or a callable (t, p) -> (3,) N)."""
    out = PackedForce(np.zeros(3), np.zeros((0, 4)), np.zeros(3), np.zeros(3), False,
                      np.zeros((1, 1)), np.array([0.0, 0.0, 1.0, 1.0, 0.0, bead_radius, 0.0, 1e-8]),
                      None)
    if f is None:
        return out
    if not isinstance(f, ExternalForce):
        if not callable(f):
            raise TypeError(f"f: expected an ExternalForce spec or a callable (t, p) -> (3,), "
                            f"got {type(f).__name__}")
        out.callable_ = f
        return out
    steps = []
    ka = np.zeros(3)
    for part in f.terms():
        if isinstance(part, ConstantForce):
            out.constant = out.constant + part.force
        elif isinstance(part, StepForce):
            steps.append([part.time, *part.force])
        elif isinstance(part, SpringForce):
            out.stiffness = out.stiffness + part.stiffness
            ka = ka + part.stiffness * part.anchor
        elif isinstance(part, SurfaceContact):
            if out.contact:
                raise ValueError("f: expected at most one SurfaceContact, got several")
            out.contact = True
            out.hmap = part.height_map
            r = part.radius if part.radius is not None else bead_radius
            wall = (1.0 if part.wall_drift else 2.0) if part.wall_drag else 0.0
            out.contact_params = np.array([part.x0, part.y0, part.dx, part.dy,
                                           part.stiffness, r, wall, part.min_gap])
        else:
            raise TypeError(f"f: unsupported spec {type(part).__name__}")
    out.steps = np.array(steps, dtype=float).reshape(-1, 4)
    nz = out.stiffness > 0
    out.anchor = np.where(nz, ka / np.where(nz, out.stiffness, 1.0), 0.0)
    return out
