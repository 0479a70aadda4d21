"""The multi-rate control loop: controller + allocator + plant (+ Hall inner loop).

One call of :func:`run_loop` runs the outer (camera-rate) loop of the seed's
feedback-linearized controller (Fig. 3.7): each camera period it

1. reads the plant's measurement (delayed, noisy camera position),
2. forms the position error and the desired force with the controller,
3. asks the allocator for the inputs that produce that force at the measured
   position (currents, or Hall-voltage set-points when the plant's Hall inner loop
   runs at its own rate inside the electronics),
4. applies them (zero-order hold) and advances the plant by one period,

while the safety monitor may stop the run (currents zeroed within the same sample)
and every sample goes to an optional run log as it happens.

The plant is anything that implements the plant contract
(:class:`magprobe.plant.Plant`: the digital twin, a replay, a remote plant, hardware);
observers (:class:`magprobe.plant.Observer`, e.g. the Kalman force estimator) see every
sample and add their declared outputs to the log.  Truth (the true position) is
recorded only when the plant's measurements carry it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import as_array, as_positive
from ..schema import LOOP_FIELDS, FieldSpec, default_fields
from .safety import (
    FLAG_FRAME_DROPPED,
    FLAG_INFEASIBLE,
    FLAG_SATURATED,
    FLAG_STOPPED,
    SafetyMonitor,
)

#: Run-log field names of the LoopResult fields (one definition: magprobe.schema).
LOG_NAMES = LOOP_FIELDS


def as_trajectory(trajectory):
    """Return (position_of_time, sign_of_time) for a trajectory-like object.

    Accepts a trajectory of :mod:`magprobe.control.trajectories` (callable, with
    ``current_sign(t)`` = −1 where every current is to be reversed), any callable
    t -> (3,) m, or a fixed set-point (3,) m.
    """
    if callable(trajectory):
        sign = getattr(trajectory, "current_sign", None)
        if sign is None:
            return trajectory, (lambda t: 1.0)
        return trajectory, (lambda t: float(sign(t)))
    p = as_array(trajectory, "trajectory", shape=(3,))
    return (lambda t: p), (lambda t: 1.0)


@dataclass
class LoopResult:
    """Samples of one closed-loop run (SI; positions and forces in the plant's frame).

    Attributes
    ----------
    t : (n,) s
    position : (n, 3) m — measured (camera)
    true_position : (n, 3) m — NaN when the plant reports no truth
    desired_position : (n, 3) m
    desired_force : (n, 3) N
    inputs : (n, n_poles) A or V — commanded
    currents : (n, n_poles) A — amplifier outputs
    hall_voltages : (n, n_poles) V
    flags : (n,) int — bit field, see :mod:`magprobe.control.safety`
    stopped : bool; stop_reason : str
    rate : float, Hz
    extras : dict name -> (n, ...) array — observer outputs
    has_truth : bool — whether the plant reported its truth
    """

    t: np.ndarray
    position: np.ndarray
    true_position: np.ndarray
    desired_position: np.ndarray
    desired_force: np.ndarray
    inputs: np.ndarray
    currents: np.ndarray
    hall_voltages: np.ndarray
    flags: np.ndarray
    rate: float
    stopped: bool = False
    stop_reason: str = ""
    extras: dict = field(default_factory=dict)
    has_truth: bool = True

    def __len__(self):
        return self.t.size

    def window(self, start=0.0, stop=None) -> np.ndarray:
        """Boolean mask of samples with start <= t < stop (s)."""
        stop = np.inf if stop is None else stop
        return (self.t >= start) & (self.t < stop)

    def tracking_error(self, true=True) -> np.ndarray:
        """(n, 3) m: true (or measured) position minus the desired position.

        ``true=True`` needs a plant that reports its truth (ValueError otherwise).
        """
        if true and not self.has_truth:
            raise ValueError("true: this run has no true positions (the plant reports no "
                             "truth); use true=False for the measured positions")
        p = self.true_position if true else self.position
        return p - self.desired_position

    def error_std(self, start=0.0, stop=None, true=True) -> np.ndarray:
        """Per-axis standard deviation of the tracking error over a window, m."""
        m = self.window(start, stop)
        return np.std(self.tracking_error(true)[m], axis=0)

    def error_mean(self, start=0.0, stop=None, true=True) -> np.ndarray:
        """Per-axis mean tracking error (steady offset) over a window, m."""
        m = self.window(start, stop)
        return np.mean(self.tracking_error(true)[m], axis=0)

    def current_norm(self, start=0.0, stop=None) -> float:
        """Mean 2-norm of the coil currents over a window, A."""
        m = self.window(start, stop)
        return float(np.mean(np.linalg.norm(self.currents[m], axis=1)))


def loop_fields(n_poles: int = 6, observers=(), truth: bool = True) -> dict[str, FieldSpec]:
    """The run-log fields a loop writes: the standard ones plus every observer's.

    Pass the result as ``fields=`` to :meth:`magprobe.io.RunLog.create`.
    """
    specs = default_fields(n_poles)
    if not truth:
        specs.pop("position_true")
    for ob in observers:
        for name, spec in _observer_fields(ob).items():
            if name in specs:
                raise ValueError(f"observers: field {name!r} of {type(ob).__name__} is "
                                 f"already a field")
            specs[name] = spec
    return specs


def _observer_fields(ob) -> dict[str, FieldSpec]:
    fields = getattr(ob, "fields", None)
    if not isinstance(fields, dict) or not callable(getattr(ob, "observe", None)):
        raise TypeError(f"observers: expected objects with a dict `fields` and an "
                        f"`observe(measurement, inputs, model_force)` method, got "
                        f"{type(ob).__name__}")
    out = {}
    for name, spec in fields.items():
        if not isinstance(spec, FieldSpec):
            shape, unit, *rest = spec
            shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
            spec = FieldSpec(shape, str(unit), *rest)
        out[str(name)] = spec
    return out


def _model_force_fn(allocator):
    # the allocator's model, or that of the allocator a tracker wraps
    model = getattr(allocator, "model", None)
    if model is None:
        model = getattr(getattr(allocator, "allocator", None), "model", None)
    force = getattr(model, "force", None)
    if force is None:
        return lambda p, u: np.full(3, np.nan)
    return force


def run_loop(plant, controller, allocator, trajectory, duration, *, log=None, safety=None,
             reverse=None, progress=False, desc="loop", max_input=None,
             observers=()) -> LoopResult:
    """Run the closed loop for ``duration`` seconds at the plant's camera rate.

    Parameters
    ----------
    plant : magprobe.plant.Plant
        ``measure()``, ``apply(u)``, ``advance(dt)``, ``zero_currents()``,
        ``camera_period`` (s) and ``n_poles`` (default 6 when absent).
    controller : PController or PIController
    allocator : object with ``solve(p, F_d) -> inputs (n_poles,)``
        Built on a model in the plant's position frame (the twin's camera frame {m}).
    trajectory : callable, trajectory object, or (3,) set-point, m
    duration : float, s
    log : object with ``append_row(row: dict)``, optional
        Receives every sample as it happens (e.g. :class:`magprobe.io.RunLog`), with
        the run-log field names of :data:`magprobe.schema.LOOP_FIELDS` plus the
        observers' fields (create the log with ``fields=loop_fields(n, observers)``).
        With a Hall-drive allocator ``current_commanded`` holds the Hall set-points (V).
        ``position_true`` is written only when the plant reports truth.
    safety : SafetyMonitor, optional
        Default: ``SafetyMonitor()``; pass ``False`` to disable.
    reverse : bool, optional
        Negate all inputs (the force model predicts the same force); default from the
        trajectory's ``current_sign(t)`` (its ``reversed_currents`` passes).
    progress : bool
        Show a tqdm progress bar.
    max_input : float, optional
        Input limit; an allocation above it is scaled down (direction kept) and
        flagged saturated.  Default: the allocator model's ``input_limit``.
    observers : sequence of magprobe.plant.Observer
        Each sample, ``observe(measurement, applied_inputs, model_force)`` is called
        (model force: the allocator model's force for the applied inputs at the measured
        position, N; NaN when the allocator has no model); the returned outputs go to
        ``LoopResult.extras`` and the log.
    """
    dt = as_positive(plant.camera_period, "plant.camera_period")
    duration = as_positive(duration, "duration")
    n_poles = int(getattr(plant, "n_poles", 6))
    pos_of_t, sign_of_t = as_trajectory(trajectory)
    if reverse is not None:
        fixed = -1.0 if reverse else 1.0
        sign_of_t = lambda t: fixed  # noqa: E731
    if safety is None:
        safety = SafetyMonitor()
    if max_input is None:
        model = getattr(allocator, "model", None)
        max_input = getattr(model, "input_limit", np.inf)
    observers = list(observers)
    ob_specs = [_observer_fields(ob) for ob in observers]
    model_force = _model_force_fn(allocator) if observers else None
    n = int(round(duration / dt))
    buf = {k: np.zeros((n, 3)) for k in ("position", "true_position", "desired_position",
                                         "desired_force")}
    buf.update({k: np.zeros((n, n_poles)) for k in ("inputs", "currents", "hall_voltages")})
    extras = {name: np.zeros((n, *spec.shape), dtype=spec.dtype)
              for specs in ob_specs for name, spec in specs.items()}
    t_arr = np.zeros(n)
    flags = np.zeros(n, dtype=np.int64)
    saturated_flag = hasattr(controller, "saturated")
    stopped, reason = False, ""
    has_truth = None
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=n, desc=desc, unit="sample", leave=False, mininterval=0.5)
    u = np.zeros(n_poles)
    zero_u = np.zeros(n_poles)
    k = 0
    try:
        for k in range(n):
            m = plant.measure()
            t = m.t
            if has_truth is None:
                has_truth = getattr(m, "truth", None) is not None or (
                    not hasattr(m, "truth") and getattr(m, "true_position", None) is not None)
            pd = np.asarray(pos_of_t(t), dtype=float)
            err = pd - m.position
            fl = int(getattr(m, "flags", 0)) if hasattr(m, "flags") else (
                0 if m.frame_ok else FLAG_FRAME_DROPPED)
            if safety:
                current_drive = getattr(plant, "drive", "current") == "current"
                seen = safety.check(m.position, err, m.frame_ok,
                                    hall_voltages=getattr(m, "hall_voltages", None),
                                    currents=m.currents if current_drive else None,
                                    commanded=u if current_drive else None)
                trip = seen & safety.stop_flags
                fl |= seen & ~safety.stop_flags
            else:
                trip = 0
            f_d = np.zeros(3)
            if trip:
                fl |= trip | FLAG_STOPPED
                plant.zero_currents()
                u = zero_u.copy()
                stopped, reason = True, safety.reason
            else:
                f_d = controller.update(err, dt)
                try:
                    u = np.asarray(allocator.solve(m.position, f_d), dtype=float)
                except ValueError as exc:       # infeasible or outside the model's region
                    fl |= FLAG_INFEASIBLE | FLAG_STOPPED
                    plant.zero_currents()
                    u = zero_u.copy()
                    stopped, reason = True, f"allocation failed: {exc}"
                else:
                    peak = np.max(np.abs(u))
                    sat = peak > max_input
                    if sat:
                        u = u * (max_input / peak)
                        fl |= FLAG_SATURATED
                    if saturated_flag:
                        controller.saturated = sat
                    u = sign_of_t(t) * u
                    plant.apply(u)
            t_arr[k] = t
            buf["position"][k] = m.position
            buf["true_position"][k] = m.true_position if has_truth else np.nan
            buf["desired_position"][k] = pd
            buf["desired_force"][k] = f_d
            buf["inputs"][k] = u
            buf["currents"][k] = m.currents
            buf["hall_voltages"][k] = m.hall_voltages
            flags[k] = fl
            for ob, specs in zip(observers, ob_specs, strict=True):
                out = ob.observe(m, u, np.asarray(model_force(m.position, u), dtype=float))
                for name in specs:
                    extras[name][k] = out[name]
            if log is not None:
                row = {LOG_NAMES[key]: v[k] for key, v in buf.items()
                       if has_truth or key != "true_position"}
                row.update({name: v[k] for name, v in extras.items()})
                log.append_row(row | {"time": t, "flags": fl})
            if bar is not None and k % 256 == 0:
                bar.update(min(256, n - bar.n))
            if stopped:
                break
            plant.advance(dt)
    finally:
        if bar is not None:
            bar.close()
    end = k + 1 if n else 0
    sl = slice(0, end)
    return LoopResult(t=t_arr[sl], flags=flags[sl], rate=1.0 / dt, stopped=stopped,
                      stop_reason=reason, extras={name: v[sl] for name, v in extras.items()},
                      has_truth=bool(has_truth) if has_truth is not None else False,
                      **{key: v[sl] for key, v in buf.items()})
