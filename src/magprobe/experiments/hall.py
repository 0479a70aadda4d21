"""Hall sensing under hysteresis: the inner flux loop and trapping offsets (Fig. 4.23–4.26).

Soft-iron remanence leaves flux in the poles at zero current, so a current-driven
trap carries a force offset and the bead sits off its set-point (a steady error
ΔF/K_p).  With the Hall inner loop the electronics drive each pole's Hall voltage
(hence its flux) to the set-point of a Hall-based allocator, which removes the offset.

Protocol of :func:`hall_vs_current_trapping`: estimate the Hall sensor offsets from
two opposite degausses (:func:`symmetric_hall_offsets`: the remanence an incomplete
degauss leaves cancels), magnetize the iron with a current excursion (as an earlier experiment
would), put the bead at the centre, then trap at a few set-points with current drive;
repeat from the same magnetized state with the Hall inner loop; and once more with
current drive after a complete degauss (``residual=0``: no remanence; the twin's
default degauss leaves some, as the lab's did), which leaves only the offset of the
controller's flux-matrix (model) error, so the remanence part is the difference.

The Hall loop's PI gains are designed, not configured: :func:`identify_hall_plant`
steps each coil's current command on the twin (the inner loop's actuator path) and
fits a first-order-plus-dead-time model K e^{−θs}/(τs + 1) of current → Hall voltage
with scipy; :func:`design_hall_pi` applies Skogestad's SIMC rule (Skogestad 2003,
"Simple analytic rules for model reduction and PID controller tuning"):
k_p = τ/(K(τ_c + θ)), τ_I = min(τ, 4(τ_c + θ)), k_i = k_p/τ_I, with τ_c = θ ("tight
control") by default.  The rise time is then measured from a step
(:func:`hall_step_response`); the seed's 0.32 ms (Long, 2016, Ch. 4.5) is a comparison.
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

#: The seed's measured 10–90 % rise time of the Hall inner loop, s (a comparison).
SEED_RISE_TIME = 0.32e-3


@dataclass
class HallPlantModel:
    """First-order-plus-dead-time fits of current → Hall voltage, one per pole (SI).

    Attributes
    ----------
    gain : (n,) V/A; time_constant : (n,) s; dead_time : (n,) s
    rms_residual : (n,) V — rms of the fit residual (the Hall noise, ≈ 1 mV)
    sample_period : float, s — the inner-loop period (the PI acts on the previous
        sample: one more period of dead time in the loop)
    """

    gain: np.ndarray
    time_constant: np.ndarray
    dead_time: np.ndarray
    rms_residual: np.ndarray
    sample_period: float

    def to_dict(self) -> dict:
        return {"gain_V_per_A": self.gain.tolist(), "time_constant_s": self.time_constant.tolist(),
                "dead_time_s": self.dead_time.tolist(),
                "rms_residual_V": self.rms_residual.tolist(),
                "sample_period_s": self.sample_period}


def _fopdt(t, k, tau, theta):
    return k * -np.expm1(-np.clip(t - theta, 0.0, None) / tau)


def identify_hall_plant(config=None, step=0.5, duration=0.4e-3, seed=0) -> HallPlantModel:
    """Step each coil's current command by ``step`` A (one fresh, unmagnetized full-mode
    twin per pole) and fit K (1 − e^{−(t−θ)/τ}) to its Hall voltage (offset from 20
    zero-current samples removed) with :func:`scipy.optimize.curve_fit`."""
    from scipy.optimize import curve_fit

    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    if config.mode != "full":
        config = config.replace(mode="full", hysteresis=None)
    n = config.n_poles
    k = int(round(duration * config.inner_rate))
    dt = config.inner_period
    t = np.arange(1, k + 1) * dt
    out = np.empty((4, n))
    for i in range(n):
        plant = Twin(config, seed=seed + i)
        zero = plant.play_currents(np.zeros((20, n)))[:, i].mean()
        wave = np.zeros((k, n))
        wave[:, i] = step
        y = (plant.play_currents(wave)[:, i] - zero) / step
        p0 = (float(np.mean(y[-k // 5:])), 20e-6, dt)
        (gain, tau, theta), _ = curve_fit(_fopdt, t, y, p0=p0,
                                          bounds=([-np.inf, 1e-7, 0.0], [np.inf, 1e-2, 1e-3]))
        out[:, i] = gain, tau, theta, np.sqrt(np.mean((y - _fopdt(t, gain, tau, theta)) ** 2))
    out[3] *= abs(step)
    return HallPlantModel(gain=out[0], time_constant=out[1], dead_time=out[2],
                          rms_residual=out[3], sample_period=dt)


def design_hall_pi(model: HallPlantModel, tau_c=None):
    """SIMC PI gains (kp (n,) A/V, ki (n,) A/(V·s)) for the identified ``model``.

    k_p = τ/(K(τ_c + θ)), τ_I = min(τ, 4(τ_c + θ)), k_i = k_p/τ_I, with θ the identified
    dead time plus one sample period (the PI reads the previous ADC sample); ``tau_c``
    (s, scalar or (n,)) defaults to θ (SIMC "tight control")."""
    theta = np.asarray(model.dead_time, float) + model.sample_period
    tc = theta if tau_c is None else np.broadcast_to(np.asarray(tau_c, float), theta.shape)
    if np.any(~np.isfinite(tc)) or np.any(tc <= 0):
        raise ValueError(f"tau_c: expected positive closed-loop time constants (s), got {tc}")
    tau = np.asarray(model.time_constant, float)
    kp = tau / (np.abs(model.gain) * (tc + theta))
    ti = np.minimum(tau, 4 * (tc + theta))
    return kp, kp / ti


def estimate_hall_offsets(plant, duration=0.05):
    """Mean Hall voltages (n,) V read at zero current: the sensor offsets plus what the
    remanence leaves after the last degauss (with the twin's default incomplete degauss
    0.1–0.17 V, against offsets of a few mV; :func:`symmetric_hall_offsets` separates
    them).  Used as the Hall drive's starting set-point, where holding the present flux
    is what is wanted."""
    plant.zero_currents()
    n = max(1, int(round(duration / plant.camera_period)))
    vals = []
    for _ in range(n):
        plant.advance(plant.camera_period)
        vals.append(plant.measure().hall_voltages)
    return np.mean(vals, axis=0)


def symmetric_hall_offsets(plant, duration=0.05):
    """Hall sensor offsets (n,) V from two opposite degausses, robust to the remanence.

    An incomplete degauss leaves remanent flux (``HysteresisParams.degauss_residual``;
    the seed's Fig. 4.5 and 4.25), which the Hall sensors read on top of their offsets,
    so the zero-current voltages after one degauss are offset + remanence.  The
    degauss is run with the opposite pattern (every pole's sign flipped: the mirrored
    remanence), the zero-current voltages read, then the default degauss again and
    read; the mean of the two cancels the remanence (exactly for a symmetric
    hysteresis, to the sensor noise otherwise).  The plant ends degaussed with the
    default pattern, at zero current, in current drive.  Measured on the default twin
    (seed 0): 1.92, −1.42, 0.93, −2.50, 0.53, 1.62 mV against the configured 2.0, −1.5,
    1.0, −2.5, 0.5, 1.5 mV, where one degauss reads 108, −158, 115, −152, 166, −101 mV.
    In fast mode (no hysteresis) the degauss only zeroes the currents and this is
    :func:`estimate_hall_offsets` twice.
    """
    from ..twin.magnetics import degauss_pattern
    plant.degauss(pattern=-degauss_pattern(plant.config.n_poles))
    mirrored = estimate_hall_offsets(plant, duration)
    plant.degauss()
    return 0.5 * (mirrored + estimate_hall_offsets(plant, duration))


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
    #: (k, 3) m: current drive after a complete degauss (no remanence): the offset of the
    #: flux-matrix (model) error alone
    offset_model: np.ndarray = None
    hall_kp: np.ndarray = None         # (6,) A/V, designed Hall PI gains
    hall_ki: np.ndarray = None         # (6,) A/(V·s)
    dwell: float = None                # s per set-point
    settle: float = None               # s at the start of each dwell left out of the means

    @property
    def offset_remanence(self) -> np.ndarray:
        """(k, 3) m: the part of the current-drive offset caused by remanence
        (magnetized minus degaussed, same seed and set-points)."""
        return self.offset_current - self.offset_model

    @property
    def mean_offset_nm(self) -> dict:
        def nm(a):
            return float(np.mean(np.linalg.norm(a, axis=1)) * 1e9)
        out = {"current": nm(self.offset_current), "hall": nm(self.offset_hall)}
        if self.offset_model is not None:
            out.update(current_no_remanence=nm(self.offset_model),
                       remanence=nm(self.offset_remanence))
        return out

    def to_dict(self) -> dict:
        return {"setpoints_m": self.setpoints.tolist(),
                "offset_current_m": self.offset_current.tolist(),
                "offset_hall_m": self.offset_hall.tolist(),
                "std_current_m": self.std_current.tolist(), "std_hall_m": self.std_hall.tolist(),
                "remanent_flux_Wb": self.remanent_flux.tolist(),
                "full_scale_flux_Wb": self.full_scale_flux, "kp_N_per_m": self.kp.tolist(),
                "mean_offset_nm": self.mean_offset_nm,
                "offset_model_m": None if self.offset_model is None
                else self.offset_model.tolist(),
                "hall_kp_A_per_V": None if self.hall_kp is None else self.hall_kp.tolist(),
                "hall_ki_A_per_Vs": None if self.hall_ki is None else self.hall_ki.tolist()}


def hall_vs_current_trapping(config=None, setpoints=SETPOINTS, dwell=3.0, settle=1.0,
                             kp_fraction=0.4, seed=0, log_dir=None,
                             progress=False, settings: TrapSettings | None = None
                             ) -> HallComparison:
    """Trap at ``setpoints`` with current drive and with the Hall inner loop (designed
    gains, :func:`designed_hall_gains`), after the iron has been magnetized, and with
    current drive after a complete degauss; return the steady errors (means over the
    last ``dwell − settle`` s of each set-point).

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
    hall_kp, hall_ki, _ = designed_hall_gains(config, seed=seed + 1)
    for run in ("current", "hall", "model"):
        drive = "hall" if run == "hall" else "current"
        plant = Twin(config, seed=seed)
        hall_offsets = symmetric_hall_offsets(plant)      # ends degaussed
        if run != "model":
            magnetize(plant)
        else:
            # the reference: a complete degauss (no final pulse), so that only the
            # controller model's error is left; the default degauss leaves remanence
            plant.degauss(residual=0.0)
        if remanent is None:
            remanent = plant.measure().flux.copy()
        place_bead(plant, setpoints[0])
        alloc = make_allocator("optimal", models[drive])
        if drive == "hall":
            plant.set_drive("hall", kp=hall_kp, ki=hall_ki)
            alloc = OffsetAllocator(alloc, hall_offsets)
        attrs = config_attrs(config, experiment="hall_vs_current", drive=drive, kp=kp,
                             magnetized=run != "model")
        name = "hall_trapping_current_degaussed" if run == "model" else f"hall_trapping_{drive}"
        with maybe_log(log_dir, name, attrs, seed) as log:
            res = run_loop(plant, PController(kp), alloc, path, path.duration, log=log,
                           safety=SafetyMonitor(max_radius=60e-6),
                           max_input=models[drive].input_limit + np.max(np.abs(hall_offsets)),
                           progress=progress, desc=f"trapping ({drive} drive)")
        results[run] = res
        mean, sd = [], []
        for i in range(len(setpoints)):
            w = res.window(i * dwell + settle, (i + 1) * dwell)
            err = res.tracking_error(true=True)[w]
            mean.append(err.mean(axis=0) if err.size else np.full(3, np.nan))
            sd.append(err.std(axis=0) if err.size else np.full(3, np.nan))
        offsets[run] = np.array(mean)
        stds[run] = np.array(sd)
    act = config.actuator
    full_scale = float(act.current_limit * act.mmf_gain * np.max(np.abs(np.diag(
        act.flux_matrix))))
    return HallComparison(setpoints=setpoints, offset_current=offsets["current"],
                          offset_hall=offsets["hall"], std_current=stds["current"],
                          std_hall=stds["hall"], remanent_flux=remanent,
                          full_scale_flux=full_scale, kp=np.asarray(kp), results=results,
                          dwell=float(dwell), settle=float(settle),
                          offset_model=offsets["model"], hall_kp=hall_kp, hall_ki=hall_ki)


@dataclass
class StepResponse:
    """Hall-voltage step responses of the inner loop, sampled at the inner rate (SI)."""

    t: np.ndarray              # (n,) s from the step
    hall: np.ndarray           # (n, 6) V, offsets removed
    setpoint: np.ndarray       # (6,) V, the step size per pole
    rise_time: np.ndarray      # (6,) s, 10–90 % (NaN for poles without a step)
    overshoot: np.ndarray      # (6,) fraction
    kp: np.ndarray = None      # (6,) A/V, the PI gains used
    ki: np.ndarray = None      # (6,) A/(V·s)
    model: HallPlantModel = None   # the identified plant the gains were designed on

    def to_dict(self) -> dict:
        out = {"rise_time_s": self.rise_time.tolist(), "overshoot": self.overshoot.tolist(),
               "setpoint_V": self.setpoint.tolist(), "seed_rise_time_s": SEED_RISE_TIME}
        if self.kp is not None:
            out.update(kp_A_per_V=np.asarray(self.kp).tolist(),
                       ki_A_per_Vs=np.asarray(self.ki).tolist())
        if self.model is not None:
            out["model"] = self.model.to_dict()
        return out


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


def designed_hall_gains(config=None, seed=0, tau_c=None):
    """(kp, ki, model): SIMC gains on the plant identified from the twin's current steps."""
    model = identify_hall_plant(config, seed=seed)
    kp, ki = design_hall_pi(model, tau_c)
    return kp, ki, model


def hall_step_response(config=None, step=None, duration=3e-3, seed=0,
                       gains="designed") -> StepResponse:
    """Step every pole's Hall set-point at once and record the inner loop (Fig. 4.24).

    Parameters
    ----------
    step : array (6,), V
        Set-point steps (default: the Hall voltage of 0.5 A in each coil).
    duration : float, s
        Recorded time after the step.
    gains : "designed", "default" or (kp, ki)
        "designed": :func:`designed_hall_gains` (identified plant, SIMC); "default": the
        twin's configured gains; or explicit gains (A/V, A/(V·s)).
    """
    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    model = None
    if isinstance(gains, str):
        if gains not in ("designed", "default"):
            raise ValueError(f"gains: expected 'designed', 'default' or (kp, ki), got "
                             f"{gains!r}")
        if gains == "designed":
            kp, ki, model = designed_hall_gains(config, seed=seed + 1)
            gains = {"kp": kp, "ki": ki}
        else:
            gains = {}
    else:
        kp, ki = gains
        gains = {"kp": kp, "ki": ki}
    plant = Twin(config, seed=seed)
    plant.degauss()
    # the zero-current reading (offsets + remanence): the step is taken from the flux
    # the poles hold, so the remanence does not enter the response
    offsets = estimate_hall_offsets(plant, duration=0.01)
    if step is None:
        act = config.actuator
        step = 0.5 * act.mmf_gain * np.abs(np.diag(act.flux_matrix)) / act.hall_gains
        step = step * np.array([1, -1, 1, -1, 1, -1])
    step = np.asarray(step, dtype=float)
    plant.set_drive("hall", **gains)
    plant.apply(offsets)
    plant.advance(plant.camera_period)
    plant.apply(offsets + step)
    # the command takes effect after the twin's command latency: time the step from then
    plant.advance_steps(round(plant.command_latency / plant.inner_period))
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
    kp, ki = plant.hall_gains
    return StepResponse(t=t, hall=hall, setpoint=step, rise_time=rt, overshoot=over, kp=kp,
                        ki=ki, model=model)
