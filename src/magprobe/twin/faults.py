"""Fault injection: a wrapper around any plant that breaks sensors and actuators on cue.

:class:`FaultyPlant` implements the plant contract (:class:`magprobe.plant.Plant`)
around another plant and changes what crosses the boundary — the measurement going out
and the inputs coming in — so it works for the twin, a replay or a remote plant
without touching the twin's compiled kernel.  Two faults act on the bead itself and
use the plant's own set-up API (the twin's :meth:`~magprobe.twin.Twin.set_drag_schedule`
and :meth:`~magprobe.twin.Twin.set_external_force`).

=====================  ============================================================
kind (TOML)            effect (all times in s of plant time; ``stop`` default: never)
=====================  ============================================================
``hall_dropout``       Hall sensor ``pole`` reads NaN
``hall_stuck``         Hall sensor ``pole`` repeats its value at ``start``
``frame_loss``         no camera frame for ``duration`` s (``FRAME_DROPPED``; the
                       position repeats the last delivered one)
``open_coil``          amplifier ``pole`` gives zero current (its input is zeroed)
``saturation``         amplifier(s) ``pole`` (default all) clip at ±``limit`` A
``drag_jump``          the drag becomes ``factor`` × the configured one at ``start``
``escape``             an external force ``force`` (3,) N pulls the bead from ``start``
=====================  ============================================================

Configure in Python::

    faults = FaultSchedule([OpenCoil(pole=2, start=1.0), FrameLoss(start=2.0,
                                                                   duration=0.005)])
    plant = faults.wrap(Twin(cfg, seed=1))

or in TOML (``FaultSchedule.load("faults.toml")``, ``magprobe simulate --faults``)::

    [[faults]]
    kind = "open_coil"
    pole = 2
    start = 1.0

The safety monitor (:mod:`magprobe.control.safety`) detects each kind; its module
docstring gives the samples to detection.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._validation import as_array, as_finite, as_int, as_positive
from ..plant import Plant
from ..schema import Flags


def _time(v, name):
    v = as_finite(v, name)
    if v < 0:
        raise ValueError(f"{name}: expected a time >= 0 s, got {v}")
    return v


def _stop(v, start):
    if v is None or (isinstance(v, float) and math.isinf(v) and v > 0):
        return math.inf
    v = as_finite(v, "stop")
    if v <= start:
        raise ValueError(f"stop: expected a time after start = {start} s, got {v}")
    return v


@dataclass(frozen=True)
class _Fault:
    start: float = 0.0

    def _check_start(self):
        object.__setattr__(self, "start", _time(self.start, "start"))

    def active(self, t) -> bool:
        return self.start <= t < getattr(self, "stop", math.inf)

    def to_dict(self) -> dict:
        out = {"kind": self.kind}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and math.isinf(v):
                continue
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def _pole(v, name="pole"):
    return as_int(v, name, minimum=0)


@dataclass(frozen=True)
class HallDropout(_Fault):
    """Hall sensor ``pole`` gives NaN from ``start`` to ``stop`` (s)."""

    pole: int = 0
    stop: float = math.inf
    kind = "hall_dropout"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "pole", _pole(self.pole))
        object.__setattr__(self, "stop", _stop(self.stop, self.start))


@dataclass(frozen=True)
class HallStuck(_Fault):
    """Hall sensor ``pole`` repeats the value it read at ``start`` until ``stop`` (s)."""

    pole: int = 0
    stop: float = math.inf
    kind = "hall_stuck"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "pole", _pole(self.pole))
        object.__setattr__(self, "stop", _stop(self.stop, self.start))


@dataclass(frozen=True)
class FrameLoss(_Fault):
    """No camera frame from ``start`` for ``duration`` s (a burst of dropped frames)."""

    duration: float = 0.01
    kind = "frame_loss"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "duration", as_positive(self.duration, "duration"))

    @property
    def stop(self):
        return self.start + self.duration


@dataclass(frozen=True)
class OpenCoil(_Fault):
    """Amplifier ``pole`` gives zero current from ``start`` on (an open coil)."""

    pole: int = 0
    stop: float = math.inf
    kind = "open_coil"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "pole", _pole(self.pole))
        object.__setattr__(self, "stop", _stop(self.stop, self.start))


@dataclass(frozen=True)
class AmplifierSaturation(_Fault):
    """Amplifier(s) ``pole`` (None: all) clip at ±``limit`` A from ``start`` on."""

    limit: float = 0.05
    pole: int | None = None
    stop: float = math.inf
    kind = "saturation"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "limit", as_positive(self.limit, "limit"))
        if self.pole is not None:
            object.__setattr__(self, "pole", _pole(self.pole))
        object.__setattr__(self, "stop", _stop(self.stop, self.start))

    def to_dict(self) -> dict:
        out = super().to_dict()
        if self.pole is None:
            out.pop("pole")
        return out


@dataclass(frozen=True)
class DragJump(_Fault):
    """The drag becomes ``factor`` × the configured drag at ``start`` (e.g. a wall)."""

    factor: float = 3.0
    kind = "drag_jump"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "factor", as_positive(self.factor, "factor"))


@dataclass(frozen=True)
class BeadEscape(_Fault):
    """An external force ``force`` (3,) N in the plant's frame pulls from ``start`` on."""

    force: np.ndarray = dataclasses.field(default_factory=lambda: np.array([2e-9, 0, 0]))
    kind = "escape"

    def __post_init__(self):
        self._check_start()
        object.__setattr__(self, "force", as_array(self.force, "force", shape=(3,)))


#: TOML ``kind`` → fault class.
KINDS = {c.kind: c for c in (HallDropout, HallStuck, FrameLoss, OpenCoil,
                             AmplifierSaturation, DragJump, BeadEscape)}


def fault_from_dict(d) -> _Fault:
    """One fault from ``{"kind": ..., **parameters}`` (as in a TOML ``[[faults]]`` table)."""
    if not isinstance(d, dict):
        raise TypeError(f"faults: expected a table with a 'kind' key, got {type(d).__name__}")
    d = dict(d)
    kind = d.pop("kind", None)
    if kind not in KINDS:
        raise ValueError(f"faults: kind: expected one of {sorted(KINDS)}, got {kind!r}")
    cls = KINDS[kind]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"faults[{kind}]: unknown keys {unknown}; expected {sorted(names)}")
    return cls(**d)


class FaultSchedule:
    """The faults of one run; :meth:`wrap` puts them around a plant.

    Parameters
    ----------
    faults : sequence of fault objects (:data:`KINDS`) or dicts with a ``kind`` key
    """

    def __init__(self, faults=()):
        if isinstance(faults, (dict, str, bytes)):
            raise TypeError(f"faults: expected a sequence of faults, got "
                            f"{type(faults).__name__}")
        out = []
        for f in faults:
            out.append(f if isinstance(f, _Fault) else fault_from_dict(f))
        self.faults = tuple(out)

    def __len__(self):
        return len(self.faults)

    def __repr__(self):
        return f"FaultSchedule({list(self.faults)!r})"

    def to_dict(self) -> dict:
        return {"faults": [f.to_dict() for f in self.faults]}

    @classmethod
    def from_dict(cls, d) -> FaultSchedule:
        if not isinstance(d, dict) or not isinstance(d.get("faults", []), list):
            raise ValueError("faults: expected {'faults': [ {kind: ..., ...}, ... ]}")
        return cls(d.get("faults", []))

    @classmethod
    def load(cls, path) -> FaultSchedule:
        """Read ``[[faults]]`` tables from a TOML file."""
        from .._toml import read_table
        data = read_table(path, "faults")
        if isinstance(data, dict):
            if data:
                raise ValueError(f"path: {path} has no [[faults]] tables")
            data = []
        return cls(data)

    def save(self, path):
        """Write the schedule as ``[[faults]]`` tables (TOML)."""
        import tomli_w

        from ..results import write_text_atomic
        return write_text_atomic(path, "# magprobe faults (SI: s, A, N)\n"
                                 + tomli_w.dumps(self.to_dict()))

    def wrap(self, plant) -> FaultyPlant:
        """A :class:`FaultyPlant` injecting these faults into ``plant``."""
        return FaultyPlant(plant, self)


class FaultyPlant:
    """A plant with faults injected (implements :class:`magprobe.plant.Plant`).

    Every other attribute (``set_drive``, ``effective_loop_delay``, ``t``, ...) is the
    wrapped plant's.

    Parameters
    ----------
    plant : Plant
    faults : FaultSchedule or sequence of faults
    """

    def __init__(self, plant, faults):
        if not isinstance(plant, Plant):
            raise TypeError(f"plant: expected an object implementing magprobe.plant.Plant, "
                            f"got {type(plant).__name__}")
        sched = faults if isinstance(faults, FaultSchedule) else FaultSchedule(faults)
        n = int(plant.n_poles)
        for f in sched.faults:
            pole = getattr(f, "pole", None)
            if pole is not None and pole >= n:
                raise ValueError(f"faults[{f.kind}]: pole: expected 0..{n - 1}, got {pole}")
        self._plant = plant
        self.schedule = sched
        self._t = None
        self._held = {}
        self._last_pos = None
        self._setup_bead_faults()

    def _setup_bead_faults(self):
        drag = [f for f in self.schedule.faults if isinstance(f, DragJump)]
        esc = [f for f in self.schedule.faults if isinstance(f, BeadEscape)]
        p = self._plant
        if drag:
            if not hasattr(p, "set_drag_schedule"):
                raise TypeError(f"faults[drag_jump]: the plant {type(p).__name__} has no "
                                f"set_drag_schedule")
            from .dynamics import DragSteps
            base = np.asarray(p.config.true_drag, dtype=float)
            drag = sorted(drag, key=lambda f: f.start)
            times = [0.0] + [f.start for f in drag if f.start > 0]
            values = [base] + [base * f.factor for f in drag if f.start > 0]
            if drag[0].start == 0:
                values[0] = base * drag[0].factor
            p.set_drag_schedule(DragSteps(np.array(times), np.array(values)))
        if esc:
            if not hasattr(p, "set_external_force"):
                raise TypeError(f"faults[escape]: the plant {type(p).__name__} has no "
                                f"set_external_force")
            from .dynamics import ForceSum, StepForce
            parts = [StepForce(f.force, f.start) for f in esc]
            p.set_external_force(parts[0] if len(parts) == 1 else ForceSum.of(*parts))

    # ---------------------------------------------------------------- the contract
    @property
    def camera_period(self) -> float:
        return self._plant.camera_period

    @property
    def n_poles(self) -> int:
        return self._plant.n_poles

    @property
    def drive(self) -> str:
        return self._plant.drive

    @property
    def plant(self):
        """The wrapped plant."""
        return self._plant

    def __getattr__(self, name):
        if name.startswith("__") or name == "_plant":
            raise AttributeError(name)
        return getattr(self._plant, name)

    def measure(self):
        m = self._plant.measure()
        t = float(m.t)
        self._t = t
        pos = np.array(m.position, dtype=float)
        hall = np.array(m.hall_voltages, dtype=float)
        flags = int(m.flags)
        changed = False
        for i, f in enumerate(self.schedule.faults):
            if not f.active(t):
                continue
            if isinstance(f, HallDropout):
                hall[f.pole] = np.nan
                changed = True
            elif isinstance(f, HallStuck):
                hall[f.pole] = self._held.setdefault(i, float(hall[f.pole]))
                changed = True
            elif isinstance(f, FrameLoss):
                flags |= int(Flags.FRAME_DROPPED)
                if self._last_pos is not None:
                    pos = self._last_pos.copy()
                changed = True
        if not flags & int(Flags.FRAME_DROPPED):
            self._last_pos = pos.copy()
        if not changed:
            return m
        return dataclasses.replace(m, position=pos, hall_voltages=hall, flags=flags)

    def apply(self, inputs) -> None:
        u = np.array(inputs, dtype=float)
        t = self._t
        if t is not None and u.shape == (self.n_poles,):
            for f in self.schedule.faults:
                if not f.active(t):
                    continue
                if isinstance(f, OpenCoil):
                    u[f.pole] = 0.0
                elif isinstance(f, AmplifierSaturation):
                    sl = slice(None) if f.pole is None else f.pole
                    u[sl] = np.clip(u[sl], -f.limit, f.limit)
        self._plant.apply(u)

    def advance(self, dt) -> None:
        self._plant.advance(dt)

    def zero_currents(self) -> None:
        self._plant.zero_currents()


__all__ = ["AmplifierSaturation", "BeadEscape", "DragJump", "FaultSchedule", "FaultyPlant",
           "FrameLoss", "HallDropout", "HallStuck", "KINDS", "OpenCoil", "fault_from_dict"]
