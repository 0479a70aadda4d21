"""Hall sensing under hysteresis: the inner flux loop and trapping offsets (Fig. 4.23–4.26).

Soft-iron remanence leaves flux in the poles at zero current, so a current-driven
trap carries a force offset and the bead sits off its set-point (a steady error
ΔF/K_p).  With the Hall inner loop the electronics drive each pole's Hall voltage
(hence its flux) to the set-point of a Hall-based allocator, which removes the offset.

Protocol of :func:`hall_vs_current_trapping`: degauss, estimate the Hall offsets at
zero current, magnetize the iron with a current excursion (as an earlier experiment
would), put the bead at the centre, then trap at a few set-points with current drive;
repeat from the same magnetized state with the Hall inner loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..allocation.wrappers import OffsetAllocator
from ..control.controllers import PController
from ..control.loop import run_loop
from ..control.safety import SafetyMonitor
from .common import config_attrs, make_allocator, maybe_log
from .settings import TrapSettings

SETPOINTS = ((0.0, 0.0, 0.0), (10e-6, 0.0, 0.0), (0.0, -10e-6, 5e-6))


def estimate_hall_offsets(plant, duration=0.05):
    """Mean Hall voltages (6,) V at zero current after a degauss: the sensor offsets."""
    plant.zero_currents()
    n = max(1, int(round(duration / plant.camera_period)))
    vals = []
    for _ in range(n):
        plant.advance(plant.camera_period)
        vals.append(plant.measure().hall_voltages)
    return np.mean(vals, axis=0)


def magnetize(plant, pattern=None, amplitude=2.0, duration=0.05):
    """Drive a current excursion and return to zero current (leaves remanence)."""
    if pattern is None:
        pattern = np.array([1.0, -0.6, 0.8, -0.4, -1.0, 0.5])
    plant.apply(amplitude * np.asarray(pattern, dtype=float))
    plant.advance(round(duration / plant.camera_period) * plant.camera_period)
    plant.zero_currents()
    plant.advance(round(duration / plant.camera_period) * plant.camera_period)


def place_bead(plant, p):
    """Put the bead at ``p`` (m, {m}) and let the camera pipeline catch up with it."""
    frames = int(plant.config.camera_delay_samples) + 2
    plant.set_position(p)
    plant.advance(frames * plant.camera_period)
    plant.set_position(p)


@dataclass
class HallComparison:
    """Steady trapping error per set-point with current drive and with the Hall loop (SI)."""

    setpoints: np.ndarray
    offset_current: np.ndarray         # (k, 3) m, mean error per set-point
    offset_hall: np.ndarray            # (k, 3) m
    std_current: np.ndarray            # (k, 3) m
    std_hall: np.ndarray               # (k, 3) m
    remanent_flux: np.ndarray          # (6,) Wb after magnetizing
    full_scale_flux: float             # Wb
    kp: np.ndarray
    results: dict = field(default_factory=dict, repr=False)

    @property
    def mean_offset_nm(self) -> dict:
        return {"current": float(np.mean(np.linalg.norm(self.offset_current, axis=1)) * 1e9),
                "hall": float(np.mean(np.linalg.norm(self.offset_hall, axis=1)) * 1e9)}

    def to_dict(self) -> dict:
        return {"setpoints_m": self.setpoints.tolist(),
                "offset_current_m": self.offset_current.tolist(),
                "offset_hall_m": self.offset_hall.tolist(),
                "std_current_m": self.std_current.tolist(), "std_hall_m": self.std_hall.tolist(),
                "remanent_flux_Wb": self.remanent_flux.tolist(),
                "full_scale_flux_Wb": self.full_scale_flux, "kp_N_per_m": self.kp.tolist(),
                "mean_offset_nm": self.mean_offset_nm}


def hall_vs_current_trapping(config=None, setpoints=SETPOINTS, dwell=3.0, settle=1.0,
                             kp_fraction=0.4, seed=0, log_dir=None,
                             progress=False, settings: TrapSettings | None = None
                             ) -> HallComparison:
    """Trap at ``setpoints`` with current drive and with the Hall inner loop, after the
    iron has been magnetized; return the steady errors (means over the last
    ``dwell − settle`` s of each set-point).

    ``settings`` (default: nominal priors) supply K_p = ``kp_fraction`` πγ̂/(2τ̂_D) and
    the current- and Hall-input controller models.
    """
    from ..control import trajectories as tj
    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    if not config.hysteresis:
        config = config.replace(hysteresis=True)
    setpoints = np.asarray(setpoints, dtype=float)
    path = tj.setpoints(setpoints, dwell)
    offsets, stds, results = {}, {}, {}
    remanent = None
    if settings is None:
        settings = TrapSettings.nominal(config.camera_rate)
    models = {"current": settings.current_model, "hall": settings.hall_model}
    kp = settings.kp(kp_fraction)
    for drive in ("current", "hall"):
        plant = Twin(config, seed=seed)
        plant.degauss()
        hall_offsets = estimate_hall_offsets(plant)
        magnetize(plant)
        if remanent is None:
            remanent = plant.measure().flux.copy()
        place_bead(plant, setpoints[0])
        alloc = make_allocator("optimal", models[drive])
        if drive == "hall":
            plant.set_drive("hall")
            alloc = OffsetAllocator(alloc, hall_offsets)
        attrs = config_attrs(config, experiment="hall_vs_current", drive=drive, kp=kp)
        with maybe_log(log_dir, f"hall_trapping_{drive}", attrs, seed) as log:
            res = run_loop(plant, PController(kp), alloc, path, path.duration, log=log,
                           safety=SafetyMonitor(max_radius=60e-6),
                           max_input=models[drive].input_limit + np.max(np.abs(hall_offsets)),
                           progress=progress, desc=f"trapping ({drive} drive)")
        results[drive] = res
        mean, sd = [], []
        for i in range(len(setpoints)):
            w = res.window(i * dwell + settle, (i + 1) * dwell)
            err = res.tracking_error(true=True)[w]
            mean.append(err.mean(axis=0) if err.size else np.full(3, np.nan))
            sd.append(err.std(axis=0) if err.size else np.full(3, np.nan))
        offsets[drive] = np.array(mean)
        stds[drive] = np.array(sd)
    act = config.actuator
    full_scale = float(act.current_limit * act.mmf_gain * np.max(np.abs(np.diag(
        act.flux_matrix))))
    return HallComparison(setpoints=setpoints, offset_current=offsets["current"],
                          offset_hall=offsets["hall"], std_current=stds["current"],
                          std_hall=stds["hall"], remanent_flux=remanent,
                          full_scale_flux=full_scale, kp=np.asarray(kp), results=results)


@dataclass
class StepResponse:
    """Hall-voltage step responses of the inner loop, sampled at the inner rate (SI)."""

    t: np.ndarray              # (n,) s from the step
    hall: np.ndarray           # (n, 6) V, offsets removed
    setpoint: np.ndarray       # (6,) V, the step size per pole
    rise_time: np.ndarray      # (6,) s, 10–90 % (NaN for poles without a step)
    overshoot: np.ndarray      # (6,) fraction

    def to_dict(self) -> dict:
        return {"rise_time_s": self.rise_time.tolist(), "overshoot": self.overshoot.tolist(),
                "setpoint_V": self.setpoint.tolist()}


def rise_time(t, y, final):
    """10–90 % rise time (s) of a response ``y`` toward ``final`` (linear interpolation)."""
    y = np.asarray(y, dtype=float) / final
    out = []
    for level in (0.1, 0.9):
        k = int(np.argmax(y >= level))
        if y[k] < level:
            return np.nan
        if k == 0:
            out.append(t[0])
            continue
        f = (level - y[k - 1]) / (y[k] - y[k - 1])
        out.append(t[k - 1] + f * (t[k] - t[k - 1]))
    return out[1] - out[0]


def hall_step_response(config=None, step=None, duration=3e-3, seed=0) -> StepResponse:
    """Step every pole's Hall set-point at once and record the inner loop (Fig. 4.24).

    Parameters
    ----------
    step : array (6,), V
        Set-point steps (default: the Hall voltage of 0.5 A in each coil).
    duration : float, s
        Recorded time after the step.
    """
    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    plant = Twin(config, seed=seed)
    plant.degauss()
    offsets = estimate_hall_offsets(plant, duration=0.01)
    if step is None:
        act = config.actuator
        step = 0.5 * act.mmf_gain * np.abs(np.diag(act.flux_matrix)) / act.hall_gains
        step = step * np.array([1, -1, 1, -1, 1, -1])
    step = np.asarray(step, dtype=float)
    plant.set_drive("hall")
    plant.apply(offsets)
    plant.advance(plant.camera_period)
    plant.apply(offsets + step)
    n = int(round(duration / plant.inner_period))
    hall = np.empty((n + 1, 6))
    hall[0] = plant.measure().hall_voltages - offsets
    for k in range(1, n + 1):
        plant.advance_steps(1)
        hall[k] = plant.measure().hall_voltages - offsets
    t = np.arange(n + 1) * plant.inner_period
    # average over the last 20 % for the settled value, robust to sensor noise
    tail = hall[int(0.8 * n):].mean(axis=0)
    rt = np.array([rise_time(t, hall[:, i], tail[i]) if step[i] else np.nan
                   for i in range(6)])
    over = np.array([np.max(hall[:, i] / tail[i]) - 1 if step[i] else np.nan
                     for i in range(6)])
    return StepResponse(t=t, hall=hall, setpoint=step, rise_time=rt, overshoot=over)
