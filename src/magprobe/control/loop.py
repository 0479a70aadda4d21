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

The plant is anything with ``measure()``, ``apply(u)``, ``advance(dt)``,
``zero_currents()`` and ``camera_period`` (the digital twin, or a hardware backend).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_array, as_positive
from .safety import (
    FLAG_FRAME_DROPPED,
    FLAG_INFEASIBLE,
    FLAG_SATURATED,
    FLAG_STOPPED,
    SafetyMonitor,
)

#: Run-log field names (magprobe.io schema) for the LoopResult fields.
LOG_NAMES = {"t": "time", "position": "position_measured", "true_position": "position_true",
             "desired_position": "position_desired", "desired_force": "force_desired",
             "inputs": "current_commanded", "currents": "current_actual",
             "hall_voltages": "hall_voltage", "flags": "flags"}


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
    true_position : (n, 3) m
    desired_position : (n, 3) m
    desired_force : (n, 3) N
    inputs : (n, 6) A or V — commanded
    currents : (n, 6) A — amplifier outputs
    hall_voltages : (n, 6) V
    flags : (n,) int — bit field, see :mod:`magprobe.control.safety`
    stopped : bool; stop_reason : str
    rate : float, Hz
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

    def __len__(self):
        return self.t.size

    def window(self, start=0.0, stop=None) -> np.ndarray:
        """Boolean mask of samples with start <= t < stop (s)."""
        stop = np.inf if stop is None else stop
        return (self.t >= start) & (self.t < stop)

    def tracking_error(self, true=True) -> np.ndarray:
        """(n, 3) m: true (or measured) position minus the desired position."""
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


def run_loop(plant, controller, allocator, trajectory, duration, *, log=None, safety=None,
             reverse=None, progress=False, desc="loop", max_input=None) -> LoopResult:
    """Run the closed loop for ``duration`` seconds at the plant's camera rate.

    Parameters
    ----------
    plant : Plant-like
        ``measure()``, ``apply(u)``, ``advance(dt)``, ``zero_currents()``, ``camera_period``.
    controller : PController or PIController
    allocator : object with ``solve(p, F_d) -> inputs (6,)``
        Built on a model in the plant's position frame (the twin's camera frame {m}).
    trajectory : callable, trajectory object, or (3,) set-point, m
    duration : float, s
    log : object with ``append_row(row: dict)``, optional
        Receives every sample as it happens (e.g. :class:`magprobe.io.RunLog`), with
        the run-log field names of :data:`LOG_NAMES`.  With a Hall-drive allocator
        ``current_commanded`` holds the Hall set-points (V).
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
    """
    dt = as_positive(plant.camera_period, "plant.camera_period")
    duration = as_positive(duration, "duration")
    pos_of_t, sign_of_t = as_trajectory(trajectory)
    if reverse is not None:
        fixed = -1.0 if reverse else 1.0
        sign_of_t = lambda t: fixed  # noqa: E731
    if safety is None:
        safety = SafetyMonitor()
    if max_input is None:
        model = getattr(allocator, "model", None)
        max_input = getattr(model, "input_limit", np.inf)
    n = int(round(duration / dt))
    buf = {k: np.zeros((n, 3)) for k in ("position", "true_position", "desired_position",
                                         "desired_force")}
    buf.update({k: np.zeros((n, 6)) for k in ("inputs", "currents", "hall_voltages")})
    t_arr = np.zeros(n)
    flags = np.zeros(n, dtype=np.int64)
    saturated_flag = hasattr(controller, "saturated")
    stopped, reason = False, ""
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=n, desc=desc, unit="sample", leave=False, mininterval=0.5)
    u = np.zeros(6)
    k = 0
    try:
        for k in range(n):
            m = plant.measure()
            t = m.t
            pd = np.asarray(pos_of_t(t), dtype=float)
            err = pd - m.position
            fl = 0 if m.frame_ok else FLAG_FRAME_DROPPED
            trip = safety.check(m.position, err, m.frame_ok) if safety else 0
            f_d = np.zeros(3)
            if trip:
                fl |= trip | FLAG_STOPPED
                plant.zero_currents()
                u = np.zeros(6)
                stopped, reason = True, safety.reason
            else:
                f_d = controller.update(err, dt)
                try:
                    u = np.asarray(allocator.solve(m.position, f_d), dtype=float)
                except ValueError as exc:       # infeasible or outside the model's region
                    fl |= FLAG_INFEASIBLE | FLAG_STOPPED
                    plant.zero_currents()
                    u = np.zeros(6)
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
            buf["true_position"][k] = m.true_position
            buf["desired_position"][k] = pd
            buf["desired_force"][k] = f_d
            buf["inputs"][k] = u
            buf["currents"][k] = m.currents
            buf["hall_voltages"][k] = m.hall_voltages
            flags[k] = fl
            if log is not None:
                log.append_row({LOG_NAMES[key]: v[k] for key, v in buf.items()}
                               | {"time": t, "flags": fl})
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
                      stop_reason=reason, **{key: v[sl] for key, v in buf.items()})
