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

import time
from dataclasses import dataclass, field

import numpy as np

from .. import progress as _progress
from .._validation import as_array, as_positive
from ..schema import LOOP_FIELDS, FieldSpec, Flags, default_fields
from .safety import (
    FLAG_FRAME_DROPPED,
    FLAG_INFEASIBLE,
    FLAG_SATURATED,
    FLAG_STOPPED,
    SafetyMonitor,
)

#: Run-log field names of the LoopResult fields (one definition: magprobe.schema).
LOG_NAMES = LOOP_FIELDS

#: Run-log field of the per-sample latency of a real-time run (see ``run_loop(realtime=)``).
LATENCY_FIELD = "loop_latency"
FLAG_DEADLINE_MISSED = int(Flags.DEADLINE_MISSED)
FLAG_PLANT_TIMEOUT = int(Flags.PLANT_TIMEOUT)
#: Errors of a plant call that stop the loop cleanly (a remote plant's timeout or lost
#: connection is an OSError; a plant that cannot reach its actuators raises RuntimeError).
PLANT_ERRORS = (RuntimeError, OSError)
#: Sleep until this long before a real-time deadline, then spin (s).
SPIN_WINDOW = 300e-6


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


def prime_for_set_point(allocator, trajectory) -> bool:
    """Prime a fresh fast allocation tracker at a fixed set-point before a loop runs.

    For a set-point ``trajectory`` (not callable) and an ``AllocationTracker`` in mode
    "fast" (also inside an ``OffsetAllocator``) that has not run yet, calls its
    :meth:`~magprobe.allocation.optimal.AllocationTracker.prime` at the set-point, so
    that a held bead's jumps find stored searches instead of running full searches in
    the loop.  Both loop engines call this, so they make the same decisions.  Returns
    whether it primed."""
    if callable(trajectory):
        return False
    trk = getattr(allocator, "inner", allocator)
    if getattr(trk, "mode", None) != "fast" or not getattr(trk, "fresh", False):
        return False
    try:
        trk.prime(as_array(trajectory, "trajectory", shape=(3,)))
    except ValueError:          # e.g. a set-point outside the model's valid region: the
        return False            # loop runs unprimed (it checks the bead, not the goal)
    return True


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
    latency : (n,) s — real-time runs: wall time from a sample's deadline (its start on
        the schedule) to its inputs applied; NaN otherwise.  ``timing()`` summarizes it.
    lateness : (n,) s — real-time runs: how late each sample started; NaN otherwise.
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
    latency: np.ndarray | None = None
    lateness: np.ndarray | None = None

    def __len__(self):
        return self.t.size

    def timing(self) -> dict:
        """Jitter statistics of a real-time run (s; empty dict for an unpaced run).

        ``latency_*``: deadline → inputs applied; ``lateness_*``: deadline → sample start
        (the pacing jitter); ``deadline_misses``: samples whose inputs were applied
        after the next deadline (flag ``DEADLINE_MISSED``), also as a fraction.
        """
        if self.latency is None or not np.isfinite(self.latency).any():
            return {}
        lat = self.latency[np.isfinite(self.latency)]
        late = self.lateness[np.isfinite(self.lateness)]
        misses = int(np.count_nonzero(self.flags & FLAG_DEADLINE_MISSED))
        out = {"samples": int(lat.size), "period": 1.0 / self.rate}
        for name, v in (("latency", lat), ("lateness", late)):
            out |= {f"{name}_median": float(np.median(v)),
                    f"{name}_p99": float(np.percentile(v, 99)),
                    f"{name}_max": float(np.max(v)), f"{name}_std": float(np.std(v))}
        return out | {"deadline_misses": misses, "deadline_miss_fraction": misses / lat.size}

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


def loop_fields(n_poles: int = 6, observers=(), truth: bool = True,
                realtime: bool = False) -> dict[str, FieldSpec]:
    """The run-log fields a loop writes: the standard ones plus every observer's.

    Pass the result as ``fields=`` to :meth:`magprobe.io.RunLog.create`;
    ``realtime=True`` adds the per-sample latency field of a paced run.
    """
    specs = default_fields(n_poles)
    if not truth:
        specs.pop("position_true")
    if realtime:
        specs[LATENCY_FIELD] = FieldSpec((), "s", description="real-time loop: deadline to "
                                         "inputs applied")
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
             observers=(), realtime=False, engine="python") -> LoopResult:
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
        ``position_true`` is written only when the plant reports truth and the log has
        the field; an observer's outputs only for the fields the log has (a log made
        without them, e.g. for a scores-only observer, keeps them out; they stay in
        ``LoopResult.extras``).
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
    realtime : bool
        Pace the samples to the wall clock at the camera rate: sample k starts at
        ``t0 + k * camera_period`` of the monotonic clock (``time.perf_counter``; sleep
        until ``SPIN_WINDOW`` before, then spin).  A sample late by less than a period
        starts at once; after a longer overrun the schedule is re-anchored to now (the
        delay does not cascade into every later sample).  Each sample's latency
        (deadline → inputs applied) goes to ``LoopResult.latency`` and, as
        ``loop_latency``, to the log when it has that field (create it with
        ``loop_fields(..., realtime=True)``); a latency above one period flags
        ``DEADLINE_MISSED``.  ``LoopResult.timing()`` gives the jitter statistics.
        For a plant whose ``advance`` does not wait (twin, remote twin); a hardware
        plant that blocks on its camera paces itself.

    Plant errors: a ``RuntimeError`` or ``OSError`` (``TimeoutError``,
    ``ConnectionError``) from ``measure``/``apply``/``advance`` stops the loop in that
    sample: ``zero_currents()`` is tried, the sample is flagged ``STOPPED`` (plus
    ``PLANT_TIMEOUT`` for an ``OSError``) and ``stop_reason`` says which call failed.
    A failed ``measure``/``advance`` adds one last row with NaN measurements and zero
    inputs carrying those flags.
    """
    if engine not in ("python", "compiled"):
        raise ValueError(f"engine: expected 'python' or 'compiled', got {engine!r}")
    if engine == "compiled":
        if observers or realtime or progress:
            raise ValueError("engine: the compiled loop takes no observers, realtime or "
                             "progress; use engine='python'")
        from .fastloop import run_loop_compiled
        return run_loop_compiled(plant, controller, allocator, trajectory, duration, log=log,
                                 safety=safety, reverse=reverse, max_input=max_input)
    if engine != "python":
        raise ValueError(f"engine: expected 'python' or 'compiled', got {engine!r}")
    dt = as_positive(plant.camera_period, "plant.camera_period")
    duration = as_positive(duration, "duration")
    n_poles = int(getattr(plant, "n_poles", 6))
    pos_of_t, sign_of_t = as_trajectory(trajectory)
    prime_for_set_point(allocator, trajectory)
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
    nb = n + 1                          # room for the stop row of a failed plant call
    buf = {k: np.zeros((nb, 3)) for k in ("position", "true_position", "desired_position",
                                          "desired_force")}
    buf.update({k: np.zeros((nb, n_poles)) for k in ("inputs", "currents", "hall_voltages")})
    extras = {name: np.zeros((nb, *spec.shape), dtype=spec.dtype)
              for specs in ob_specs for name, spec in specs.items()}
    t_arr = np.zeros(nb)
    flags = np.zeros(nb, dtype=np.int64)
    latency = np.full(nb, np.nan) if realtime else None
    lateness = np.full(nb, np.nan) if realtime else None
    clock = time.perf_counter
    log_latency = realtime and LATENCY_FIELD in getattr(log, "fields", ())
    # truth goes to the log when the plant reports it and the log has the field
    log_truth = LOG_NAMES["true_position"] in getattr(log, "fields", (LOG_NAMES["true_position"],))
    # observer outputs go to the log when it has their fields (a scores-only observer's
    # outputs may stay in LoopResult.extras)
    log_extras = getattr(log, "fields", None)
    if log_extras is None:
        log_extras = {name for specs in ob_specs for name in specs}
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
    sim_progress = _progress.active()   # simulated seconds to a run-level bar, if any
    sim_reported = 0                    # samples reported to it
    failed = None                       # (flags, reason) of a failed measure/advance
    t0 = clock()
    try:
        for k in range(n):
            if realtime:
                deadline = t0 + k * dt
                late = clock() - deadline
                if late > dt:           # overrun: re-anchor, do not cascade the delay
                    t0 += late
                    deadline += late
                _wait_until(deadline, clock)
                lateness[k] = clock() - deadline
            try:
                m = plant.measure()
            except PLANT_ERRORS as exc:
                failed = _plant_failure(plant, "measure", exc)
                break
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
                                    commanded=u if current_drive else None,
                                    setpoints=None if current_drive else u)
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
                    try:
                        plant.apply(u)
                    except PLANT_ERRORS as exc:
                        bits, reason = _plant_failure(plant, "apply", exc)
                        fl |= bits
                        u = zero_u.copy()
                        stopped = True
            if realtime:
                latency[k] = clock() - deadline
                if latency[k] > dt:
                    fl |= FLAG_DEADLINE_MISSED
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
                       if key != "true_position" or (has_truth and log_truth)}
                row.update({name: v[k] for name, v in extras.items()
                            if name in log_extras})
                if log_latency:
                    row[LATENCY_FIELD] = latency[k]
                log.append_row(row | {"time": t, "flags": fl})
            if bar is not None and k % 256 == 0:
                bar.update(min(256, n - bar.n))
            if sim_progress and k % 256 == 255:
                _progress.advance(256 * dt)
                sim_reported += 256
            if stopped:
                break
            try:
                plant.advance(dt)
            except PLANT_ERRORS as exc:
                failed = _plant_failure(plant, "advance", exc)
                k += 1
                break
    finally:
        if bar is not None:
            bar.close()
        if sim_progress:                # the planned duration counts, even after a stop
            _progress.advance((n - sim_reported) * dt)
    end = k + 1 if n else 0
    if failed is not None:              # the stop row: no measurement, zero inputs
        stopped, (fl, reason) = True, failed
        t = t_arr[k - 1] + dt if k else 0.0
        _stop_row(buf, extras, t_arr, flags, k, t, fl, np.asarray(pos_of_t(t), dtype=float))
        if realtime:
            latency[k] = lateness[k] = np.nan
        if log is not None:
            row = {LOG_NAMES[key]: v[k] for key, v in buf.items()
                   if has_truth or key != "true_position"}
            row.update({name: v[k] for name, v in extras.items()})
            if log_latency:
                row[LATENCY_FIELD] = np.nan
            log.append_row(row | {"time": t, "flags": fl})
    sl = slice(0, end)
    return LoopResult(t=t_arr[sl], flags=flags[sl], rate=1.0 / dt, stopped=stopped,
                      stop_reason=reason, extras={name: v[sl] for name, v in extras.items()},
                      has_truth=bool(has_truth) if has_truth is not None else False,
                      latency=None if latency is None else latency[sl],
                      lateness=None if lateness is None else lateness[sl],
                      **{key: v[sl] for key, v in buf.items()})


def _wait_until(deadline, clock):
    """Sleep until ``SPIN_WINDOW`` before ``deadline`` (clock seconds), then spin."""
    ahead = deadline - clock() - SPIN_WINDOW
    if ahead > 0:
        time.sleep(ahead)
    while clock() < deadline:
        pass


def _plant_failure(plant, op, exc):
    """Safe state after a failed plant call → (flags, stop reason)."""
    bits = FLAG_STOPPED | (FLAG_PLANT_TIMEOUT if isinstance(exc, OSError) else 0)
    reason = f"plant {op} failed: {type(exc).__name__}: {exc}"
    try:
        plant.zero_currents()
    except PLANT_ERRORS as exc2:
        reason += f"; zero_currents failed too: {type(exc2).__name__}: {exc2}"
    return bits, reason


def _stop_row(buf, extras, t_arr, flags, k, t, fl, desired):
    """Fill row k with a stop sample: NaN measurements, zero inputs and force."""
    for key in ("position", "true_position", "currents", "hall_voltages"):
        buf[key][k] = np.nan
    buf["desired_position"][k] = desired
    buf["desired_force"][k] = 0.0
    buf["inputs"][k] = 0.0
    for v in extras.values():
        v[k] = np.nan if v.dtype.kind == "f" else 0
    t_arr[k] = t
    flags[k] = fl
