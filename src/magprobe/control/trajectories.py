"""Desired-position trajectories for the closed loop (seed Fig. 2.14, 3.8, 3.12, 4.6, 4.16, 4.31).

A trajectory is a callable ``traj(t) -> p_d`` (t in s, any shape; p_d in m, shape
``t.shape + (3,)``) with an exact ``duration`` (s) and an analytic ``velocity(t)`` (m/s).
Times outside [0, duration] hold the first / last position.  Pieces:

* :class:`Hold` — a set-point held for a dwell time;
* :class:`Line` — a straight move at constant speed;
* :class:`Circle` — a circle in the xy, yz or xz plane by centre, diameter and speed;
* :class:`Sequence` — concatenation (``a + b``, :func:`concatenate`).

The builders reproduce the seed's experiments: :func:`setpoints`, :func:`point_to_point`
(Fig. 4.16 b), :func:`stabilization_grid` (Fig. 3.8), :func:`circle` and
:func:`tracking_tour` (Fig. 3.12, 4.6, 4.31), :func:`star_lines` (Fig. 2.14), and
:func:`repeat_reversed` for a second pass with every current negated.

``reversed_currents`` is a flag the loop reads: when set, the loop negates every
commanded current (the quadratic force model predicts the same force; hysteresis does
not).  :meth:`Trajectory.current_sign` gives ±1 per time for sequences that mix passes.
Every :class:`Hold` may carry a ``label``; :meth:`Trajectory.holds` lists the dwell
windows (e.g. the 75 grid points of Fig. 3.8) for the analysis of each point.
"""

from __future__ import annotations

import bisect
import copy
import dataclasses
import math

import numpy as np

from .._validation import as_array, as_choice, as_int, as_positive

_PLANES = {"xy": (0, 1), "yz": (1, 2), "xz": (0, 2)}


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def _point(p, name):
    return as_array(p, name, shape=(3,)).copy()


class Trajectory:
    """Base class: a desired position p_d(t) (m) with an exact duration (s)."""

    duration: float = 0.0
    reversed_currents: bool = False
    label: object = None

    # --- to implement: positions / velocities at local times in [0, duration]
    def _pos(self, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def _vel(self, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def _times(self, t):
        t = as_array(t, "t")
        return np.clip(t, 0.0, self.duration)

    def __call__(self, t):
        """Desired position (m), shape ``np.shape(t) + (3,)``."""
        return self._pos(self._times(t))

    def velocity(self, t):
        """Desired velocity (m/s), shape ``np.shape(t) + (3,)`` (zero outside the span)."""
        t = as_array(t, "t")
        v = self._vel(np.clip(t, 0.0, self.duration))
        outside = (t < 0) | (t > self.duration)
        return np.where(outside[..., None], 0.0, v)

    def current_sign(self, t):
        """+1 where currents are commanded as computed, −1 where they are reversed."""
        t = as_array(t, "t")
        return np.full(t.shape, -1.0 if self.reversed_currents else 1.0)

    @property
    def start(self):
        """Position at t = 0, m."""
        return self(0.0)

    @property
    def end(self):
        """Position at t = duration, m."""
        return self(self.duration)

    def sample(self, rate):
        """Times ``arange(0, duration, 1/rate)`` (s) and the positions there (m)."""
        rate = as_positive(rate, "rate")
        n = int(math.floor(self.duration * rate + 1e-9)) + 1
        t = np.arange(n) / rate
        return t, self(t)

    def with_reversed_currents(self, flag=True):
        """A copy whose ``reversed_currents`` flag is ``flag``."""
        new = copy.copy(self)
        object.__setattr__(new, "reversed_currents", bool(flag))
        return new

    def holds(self):
        """Dwell windows: list of (t_start, t_end, position, label) for every Hold."""
        return [(0.0, self.duration, self.start, self.label)] if isinstance(self, Hold) else []

    def to_dict(self):
        """JSON-able description (type, duration and defining parameters, SI units)."""
        out = {"type": type(self).__name__, "duration": float(self.duration),
               "reversed_currents": bool(self.reversed_currents)}
        if self.label is not None:
            out["label"] = _plain(self.label)
        for f in dataclasses.fields(self):
            if f.name in out or f.name in ("starts", "segments", "label"):
                continue
            out[f.name] = _plain(getattr(self, f.name))
        if isinstance(self, Sequence):
            out["segments"] = [s.to_dict() for s in self.segments]
        return out

    def then(self, *others):
        """This trajectory followed by ``others`` (a :class:`Sequence`)."""
        return Sequence([self, *others])

    def __add__(self, other):
        if not isinstance(other, Trajectory):
            return NotImplemented
        return Sequence([self, other])


@dataclasses.dataclass(frozen=True, eq=False)
class Hold(Trajectory):
    """Set-point ``position`` (m) held for ``duration`` (s)."""

    position: np.ndarray
    duration: float
    reversed_currents: bool = False
    label: object = None

    def __post_init__(self):
        object.__setattr__(self, "position", _point(self.position, "position"))
        object.__setattr__(self, "duration", as_positive(self.duration, "duration",
                                                         allow_zero=True))

    def _pos(self, t):
        return np.broadcast_to(self.position, t.shape + (3,)).copy()

    def _vel(self, t):
        return np.zeros(t.shape + (3,))


@dataclasses.dataclass(frozen=True, init=False, eq=False)
class Line(Trajectory):
    """Straight move from ``start`` to ``end`` (m) at constant ``speed`` (m/s).

    Give either ``speed`` or ``duration`` (s); the other follows exactly.
    """

    a: np.ndarray
    b: np.ndarray
    duration: float
    reversed_currents: bool = False
    label: object = None

    def __init__(self, start, end, speed=None, *, duration=None, reversed_currents=False,
                 label=None):
        a, b = _point(start, "start"), _point(end, "end")
        length = float(np.linalg.norm(b - a))
        if (speed is None) == (duration is None):
            raise ValueError("Line: expected exactly one of speed (m/s) or duration (s)")
        if speed is not None:
            dur = length / as_positive(speed, "speed")
        else:
            dur = as_positive(duration, "duration", allow_zero=length == 0)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "duration", dur)
        object.__setattr__(self, "reversed_currents", bool(reversed_currents))
        object.__setattr__(self, "label", label)

    @property
    def speed(self):
        """Speed along the line, m/s."""
        return float(np.linalg.norm(self.b - self.a)) / self.duration if self.duration else 0.0

    def _pos(self, t):
        s = t / self.duration if self.duration > 0 else np.ones_like(t)
        return self.a + s[..., None] * (self.b - self.a)

    def _vel(self, t):
        v = (self.b - self.a) / self.duration if self.duration > 0 else np.zeros(3)
        return np.broadcast_to(v, t.shape + (3,)).copy()


@dataclasses.dataclass(frozen=True, init=False, eq=False)
class Circle(Trajectory):
    """Circle of ``diameter`` (m) about ``center`` (m) in ``plane``, at ``speed`` (m/s).

    Starts at angle ``start_angle`` (rad, from the plane's first axis toward its second)
    and runs ``turns`` turns, counter-clockwise in that plane unless ``clockwise``.
    Duration = turns·π·diameter/speed exactly.
    """

    center: np.ndarray
    radius: float
    speed: float
    plane: str
    turns: float
    start_angle: float
    direction: float
    duration: float
    reversed_currents: bool = False
    label: object = None

    def __init__(self, center, diameter, speed, plane="xy", *, turns=1.0, start_angle=0.0,
                 clockwise=False, reversed_currents=False, label=None):
        vals = dict(center=_point(center, "center"),
                    radius=0.5 * as_positive(diameter, "diameter"),
                    speed=as_positive(speed, "speed"), plane=as_choice(plane, "plane", _PLANES),
                    turns=as_positive(turns, "turns"),
                    start_angle=float(as_array(start_angle, "start_angle", shape=())),
                    direction=-1.0 if clockwise else 1.0,
                    reversed_currents=bool(reversed_currents), label=label)
        vals["duration"] = vals["turns"] * 2.0 * np.pi * vals["radius"] / vals["speed"]
        for k, v in vals.items():
            object.__setattr__(self, k, v)

    @property
    def diameter(self):
        return 2.0 * self.radius

    def _angle(self, t):
        return self.start_angle + self.direction * self.speed / self.radius * t

    def _pos(self, t):
        i, j = _PLANES[self.plane]
        phi = self._angle(t)
        p = np.broadcast_to(self.center, t.shape + (3,)).copy()
        p[..., i] += self.radius * np.cos(phi)
        p[..., j] += self.radius * np.sin(phi)
        return p

    def _vel(self, t):
        i, j = _PLANES[self.plane]
        phi = self._angle(t)
        v = np.zeros(t.shape + (3,))
        w = self.direction * self.speed
        v[..., i] = -w * np.sin(phi)
        v[..., j] = w * np.cos(phi)
        return v


@dataclasses.dataclass(frozen=True, init=False, eq=False)
class Sequence(Trajectory):
    """Concatenation of trajectories, played one after the other (sequences may nest).

    Jumps between pieces are allowed (step set-points); :meth:`max_jump` reports them.
    The sequence's own ``reversed_currents`` flips the sign of every piece.
    """

    segments: tuple
    starts: np.ndarray
    duration: float
    reversed_currents: bool = False
    label: object = None

    def __init__(self, segments, *, reversed_currents=False, label=None):
        flat = []
        for s in segments:
            if not isinstance(s, Trajectory):
                raise TypeError(f"segments: expected Trajectory objects, got {type(s).__name__}")
            flat.append(s)
        if not flat:
            raise ValueError("segments: expected at least one trajectory, got none")
        durs = np.array([s.duration for s in flat])
        object.__setattr__(self, "segments", tuple(flat))
        object.__setattr__(self, "starts", np.concatenate([[0.0], np.cumsum(durs)[:-1]]))
        object.__setattr__(self, "_starts_list", self.starts.tolist())
        object.__setattr__(self, "duration", float(durs.sum()))
        object.__setattr__(self, "reversed_currents", bool(reversed_currents))
        object.__setattr__(self, "label", label)

    def _index(self, t):
        return np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0,
                       len(self.segments) - 1)

    def _eval(self, t, what):
        if t.ndim == 0:  # fast path for the per-sample loop
            k = bisect.bisect_right(self._starts_list, float(t)) - 1
            k = min(max(k, 0), len(self.segments) - 1)
            seg = self.segments[k]
            return getattr(seg, what)(np.clip(t - self.starts[k], 0.0, seg.duration))
        idx = self._index(t)
        out = np.empty(t.shape + (3,))
        for k in np.unique(idx):
            m = idx == k
            seg = self.segments[k]
            out[m] = getattr(seg, what)(np.clip(t[m] - self.starts[k], 0.0, seg.duration))
        return out

    def _pos(self, t):
        return self._eval(t, "_pos")

    def _vel(self, t):
        return self._eval(t, "_vel")

    def current_sign(self, t):
        t = np.clip(as_array(t, "t"), 0.0, self.duration)
        idx = self._index(t)
        out = np.empty(t.shape)
        for k in np.unique(idx):
            m = idx == k
            out[m] = self.segments[k].current_sign(t[m] - self.starts[k])
        return -out if self.reversed_currents else out

    def holds(self):
        out = []
        for t0, seg in zip(self.starts, self.segments, strict=True):
            out += [(t0 + a, t0 + b, p, lab) for a, b, p, lab in seg.holds()]
        return out

    def max_jump(self):
        """Largest position jump between consecutive pieces, m (0 for a continuous path)."""
        jumps = [np.linalg.norm(b.start - a.end) for a, b in
                 zip(self.segments[:-1], self.segments[1:], strict=True)]
        return float(max(jumps, default=0.0))


# --------------------------------------------------------------------------- builders


def concatenate(*trajectories):
    """Play ``trajectories`` one after the other (a :class:`Sequence`)."""
    return Sequence(trajectories)


def repeat_reversed(trajectory):
    """``trajectory`` followed by the same path with every current reversed (seed §4.4.2)."""
    again = trajectory.with_reversed_currents(not trajectory.reversed_currents)
    return Sequence([trajectory, again])


def setpoints(points, dwell):
    """Step set-points: hold each of ``points`` (n, 3) m for ``dwell`` (s, scalar or (n,))."""
    pts = as_array(points, "points", last_shape=(3,))
    if pts.ndim != 2 or pts.shape[0] < 1:
        raise ValueError(f"points: expected shape (n, 3) with n >= 1, got {pts.shape}")
    dw = np.broadcast_to(as_array(dwell, "dwell"), (pts.shape[0],))
    return Sequence([Hold(p, d, label=i) for i, (p, d) in enumerate(zip(pts, dw, strict=True))])


def _connect(pieces, speed):
    """Insert straight moves at ``speed`` wherever a piece does not start where the last ended."""
    out = []
    for p in pieces:
        if out and np.linalg.norm(p.start - out[-1].end) > 1e-15:
            out.append(Line(out[-1].end, p.start, speed))
        out.append(p)
    return out


def point_to_point(points, speed, dwell=0.0, *, dwell_first=False):
    """Straight moves through ``points`` (n, 3) m at ``speed`` (m/s), dwelling at each.

    Seed Fig. 4.16 b: from 0 to 1 (stay 2 s), then 2, 3, 4 and back to 0 —
    ``point_to_point([p0, p1, p2, p3, p4, p0], 10e-6, dwell=2.0)``.

    Parameters
    ----------
    dwell : float or (n,), s
        Hold after arriving at each point (entry 0 is used only if ``dwell_first``).
    """
    pts = as_array(points, "points", last_shape=(3,))
    if pts.ndim != 2 or pts.shape[0] < 2:
        raise ValueError(f"points: expected shape (n, 3) with n >= 2, got {pts.shape}")
    speed = as_positive(speed, "speed")
    dw = np.broadcast_to(as_array(dwell, "dwell"), (pts.shape[0],))
    if np.any(dw < 0):
        raise ValueError(f"dwell: expected values >= 0 s, got {dw}")
    segs = []
    if dwell_first and dw[0] > 0:
        segs.append(Hold(pts[0], dw[0], label=0))
    for i in range(1, pts.shape[0]):
        segs.append(Line(pts[i - 1], pts[i], speed))
        if dw[i] > 0:
            segs.append(Hold(pts[i], dw[i], label=i))
    return Sequence(segs)


def grid_points(center=(0.0, 0.0, 0.0), spacing=10e-6, shape=(5, 5, 3)):
    """Zig-zag visiting order of the stabilization grid: (nx·ny·nz, 3) m.

    Per layer (z from low to high) it starts at the lower-left corner (−x, −y), runs
    along x, steps in y and runs back (boustrophedon), ending at the upper-right corner
    (for odd ny).  The grid is centred on ``center``.
    """
    c = _point(center, "center")
    spacing = as_positive(spacing, "spacing")
    nx, ny, nz = (as_int(n, "shape", minimum=1) for n in shape)
    ax = [(np.arange(n) - (n - 1) / 2) * spacing for n in (nx, ny, nz)]
    out = []
    for z in ax[2]:
        for j, y in enumerate(ax[1]):
            xs = ax[0] if j % 2 == 0 else ax[0][::-1]
            out += [(x, y, z) for x in xs]
    return c + np.array(out)


def stabilization_grid(center=(0.0, 0.0, 0.0), spacing=10e-6, shape=(5, 5, 3), dwell=10.0,
                       speed=5e-6, *, return_to_start=True):
    """The seed's stabilization experiment (Fig. 3.8): 3 layers × 5×5 points.

    The bead is held ``dwell`` s (10 s) at each of the :func:`grid_points` (10 µm apart),
    moving between neighbours at ``speed`` (5 µm/s, 2 s per 10 µm); after the last point
    of a layer it is steered back to that layer's first (lower-left) point
    (``return_to_start``) and then up to the next layer.  Holds are labelled
    ``(layer, index_in_layer)``.
    """
    pts = grid_points(center, spacing, shape)
    dwell = as_positive(dwell, "dwell")
    speed = as_positive(speed, "speed")
    per_layer = int(shape[0]) * int(shape[1])
    pieces = []
    for i, p in enumerate(pts):
        layer, k = divmod(i, per_layer)
        pieces.append(Hold(p, dwell, label=(layer, k)))
        if return_to_start and k == per_layer - 1 and per_layer > 1:
            pieces.append(Line(p, pts[layer * per_layer], speed))
    return Sequence(_connect(pieces, speed))


def circle(center, diameter, speed, plane="xy", *, turns=1.0, start_angle=0.0,
           clockwise=False, approach_from=None, approach_speed=None):
    """A :class:`Circle`, optionally preceded by a straight approach from ``approach_from``.

    ``approach_from`` (m) — e.g. the centre — is joined to the circle's start by a
    :class:`Line` at ``approach_speed`` (default ``speed``).
    """
    c = Circle(center, diameter, speed, plane, turns=turns, start_angle=start_angle,
               clockwise=clockwise)
    if approach_from is None:
        return c
    vs = speed if approach_speed is None else approach_speed
    return Sequence(_connect([Hold(approach_from, 0.0), c], as_positive(vs, "approach_speed")))


def tracking_tour(center=(0.0, 0.0, 0.0), speed=5e-6, *, diameter=40e-6, layer_spacing=5e-6,
                  small_diameter=10e-6, small_speed=None, small_centers=None):
    """The seed's 3-D tracking tour (Fig. 3.12; Fig. 4.6 / 4.31 with other sizes and speeds).

    Three xy circles of ``diameter`` at heights −``layer_spacing``, 0, +``layer_spacing``
    about ``center`` (lowest first), then, in the middle plane, a yz circle followed
    immediately by an xz circle of ``small_diameter`` about each of ``small_centers``
    (offsets in the middle plane; the seed's positions 0–4 are not given numerically,
    the default is the centre and ±10 µm along x and y: 0, +x, +y, −x, −y).  Circles
    start at angle 0 of their plane; straight moves at ``speed`` join the pieces.
    ``small_speed`` (default ``speed``) — the seed used 1.5 µm/s there in Fig. 4.31.
    Seed values: Fig. 3.12 40 µm at 5 µm/s; Fig. 4.6 50 µm at 10 µm/s; Fig. 4.31 50 µm
    at 2 µm/s (small circles 1.5 µm/s).
    """
    c = _point(center, "center")
    speed = as_positive(speed, "speed")
    vs = speed if small_speed is None else as_positive(small_speed, "small_speed")
    dz = as_positive(layer_spacing, "layer_spacing")
    if small_centers is None:
        d = 10e-6
        small_centers = [(0, 0, 0), (d, 0, 0), (0, d, 0), (-d, 0, 0), (0, -d, 0)]
    offs = as_array(small_centers, "small_centers", last_shape=(3,))
    pieces = [Hold(c + (0, 0, -dz), 0.0)]
    for k, z in enumerate((-dz, 0.0, dz)):
        pieces.append(Circle(c + (0, 0, z), diameter, speed, "xy", label=("xy", k)))
    for k, o in enumerate(offs.reshape(-1, 3)):
        for plane in ("yz", "xz"):
            pieces.append(Circle(c + o, small_diameter, vs, plane, label=(plane, k)))
    return Sequence(_connect(pieces, speed))


def star_lines(center=(0.0, 0.0, 0.0), length=40e-6, speed=6.5e-6, *, n_lines=12,
               plane="xy", dwell=0.0):
    """Straight lines through ``center`` in ``n_lines`` directions (seed Fig. 2.14).

    Directions θ_k = k·π/n_lines in ``plane`` (12 lines → 15° apart).  For each line the
    bead moves from the centre to one end (−length/2 along the direction), crosses to
    the other end, and returns to the centre, all at ``speed`` (6.5 µm/s in the seed),
    holding ``dwell`` s at the centre between lines.
    """
    c = _point(center, "center")
    half = 0.5 * as_positive(length, "length")
    speed = as_positive(speed, "speed")
    n = as_int(n_lines, "n_lines", minimum=1)
    i, j = _PLANES[as_choice(plane, "plane", _PLANES)]
    dwell = as_positive(dwell, "dwell", allow_zero=True)
    segs = []
    for k in range(n):
        th = k * np.pi / n
        u = np.zeros(3)
        u[i], u[j] = np.cos(th), np.sin(th)
        a, b = c - half * u, c + half * u
        segs += [Line(c, a, speed, label=(k, "out")), Line(a, b, speed, label=(k, "cross")),
                 Line(b, c, speed, label=(k, "back"))]
        if dwell > 0:
            segs.append(Hold(c, dwell, label=k))
    return Sequence(segs)
