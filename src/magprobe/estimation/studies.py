"""The seed's force-sensing studies (§5.3–5.4) on the digital twin.

Every run traps the bead at the centre with P control (K_p a fraction of the
calibrated stability limit πγ̂/(2τ̂_D), the calibrated current model in the optimal
allocator) and runs the :class:`JointEstimator` filter over the recorded samples
(the compiled batch path, identical to the online observer; ``twin_run(online=True)``
runs it in the loop).  The estimator sees only what a user has (truth-blind):

* a calibration (:class:`~magprobe.experiments.settings.TrapSettings`): the force
  model of the measured currents or Hall voltages (with a saturating bead,
  :func:`estimator_model`), the initial drag γ̂ and the loop
  delay τ̂_D (``d = τ̂_D·rate − 1/2`` samples, :func:`~.joint.delay_samples`).  Inside
  ``magprobe run`` it is the calibration stage's; as a library function the default
  is :func:`calibrate_settings` — a PSD fit on the twin's data (drag, delay) with the
  *nominal* force models (no steered calibration: a gain error of the nominal model
  shows up one-to-one in the Kalman drag);
* the tracking noise of a stuck bead (:func:`tracking_noise`), the camera exposure
  and the temperature (the user's settings).

The twin's truth (drag schedule, external force, its base drag) only defines the
scenario and scores (:mod:`magprobe.experiments.twin_truth`).

* :func:`drag_step_study` — drag stepping every ``period`` s (water or glycerol);
  the Kalman drag, the thermal-variance drag (Eq. 5.11–5.12) and the Allan drag.
* :func:`force_drag_step_study` — drag change and a 1 pN external step at once;
  :func:`first_order_bandwidth` of both responses, the force noise against the
  thermal limit √(4k_BTγB), NIS consistency, and the adaptive variant on the
  same data.
* :func:`hall_vs_current_study` — hysteretic poles: Hall-based vs current-based
  model inside the estimator on the same steered run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..constants import BOLTZMANN
from .allan import allan_drag_of_motion
from .joint import JointEstimator, delay_samples, measured_input_delay
from .offline import estimate_force_and_drag, nis_in_band_fraction

#: The seed's estimation bandwidths (§5.3.3), Hz.
SEED_FORCE_BANDWIDTH = 4.42
SEED_DRAG_BANDWIDTH = 1.0
GLYCEROL_DRAG = 8.5e-6


@dataclass
class StudyRun:
    """One twin run with the estimator online (SI; arrays (n, 3) unless noted)."""

    t: np.ndarray                  # (n,) s
    position: np.ndarray           # measured, NaN where the frame was dropped
    model_force: np.ndarray        # fed to the estimator, N
    force: np.ndarray              # Kalman F̂_E, N
    drag: np.ndarray               # Kalman γ̂, N·s/m
    thermal_drag: np.ndarray       # Eq. 5.11–5.12, N·s/m
    nis: np.ndarray
    twin_drag: np.ndarray          # twin's schedule, N·s/m (scores only)
    twin_force: np.ndarray         # twin's external force, N (scores only)
    rate: float
    delay: int
    temperature: float
    settings: dict                 # the estimator's parameters
    extras: dict = field(default_factory=dict)


def calibrate_settings(config, seed=0, duration=10.0, prior=None, models=True):
    """A calibration made from the twin's data with the calibration code (no truth).

    Drag per axis and loop delay: a
    :func:`magprobe.experiments.calibration_studies.psd_settings` run of ``duration``
    s at 0.3 of the ``prior``'s stability limit (default: nominal priors for the
    twin's stated fluid).  ``models=True``: the force models fitted to steered water
    circles (:func:`~magprobe.experiments.calibration_studies.water_circles_study`,
    quick tour, on the hysteretic full twin; what the ``calibration`` stage of
    ``magprobe run`` does, minutes of simulation); ``models=False`` keeps the prior's
    models (nominal: their gain and bias errors then show up one-to-one in the
    Kalman drag and as a constant "external" force).  Returns a TrapSettings.
    """
    from ..experiments.calibration_studies import psd_settings
    st, _ = psd_settings(config, seed=seed, duration=duration, prior=prior,
                         log_name="estimation_psd")
    if not models:
        return st
    from ..calibration import Calibration
    from ..experiments.calibration_studies import water_circles_study
    from ..experiments.settings import TrapSettings
    from ..experiments.stage_calibration import CONTROLLER_CURRENT_MODEL
    study = water_circles_study(config.replace(mode="full", hysteresis=True), settings=st,
                                quick=True, seed=seed + 1,
                                current_model=CONTROLLER_CURRENT_MODEL)
    # the current model fitted on I + I_r (the remanence as equivalent currents)
    cal = {k: Calibration.from_fit(study.controller_fit(k), drag=st.drag,
                                   loop_delay=st.delay, seed=seed)
           for k in (CONTROLLER_CURRENT_MODEL, "hall")}
    out = TrapSettings.from_calibration(cal[CONTROLLER_CURRENT_MODEL], cal["hall"])
    return TrapSettings(out.drag, out.delay, out.current_model, out.hall_model,
                        source="calibration (PSD fit, steered water circles)")


def liquid_settings(config, settings, seed=0, duration=10.0, stated_drag=GLYCEROL_DRAG):
    """``settings`` (the setup's calibration) with the drag re-measured in another
    liquid: a PSD fit on ``config`` (the twin filled with it) trapped at 0.3 of the
    limit for the stated drag ``stated_drag`` (N·s/m, scalar or (3,)).  The delay
    and the force models stay those of ``settings`` (same hardware)."""
    from ..experiments.settings import TrapSettings
    prior = TrapSettings(drag=np.broadcast_to(np.asarray(stated_drag, float), (3,)),
                         delay=settings.delay, current_model=settings.current_model,
                         hall_model=settings.hall_model, source="stated liquid drag")
    fit = calibrate_settings(config, seed=seed, duration=duration, prior=prior,
                             models=False)
    return TrapSettings(drag=fit.drag, delay=settings.delay,
                        current_model=settings.current_model,
                        hall_model=settings.hall_model,
                        source=f"{settings.source}; drag: PSD fit in the liquid")


def tracking_noise(config, seed=0, duration=1.0) -> np.ndarray:
    """Rms tracking noise per camera axis (3,), m, measured on a stuck bead.

    The user's calibration of the tracker: a bead immobilised on the glass (here the
    twin with a drag of 1 N·s/m, so thermal motion is below 1e-13 m per frame) and
    the coils off; σ_v = the std of ``duration`` s of measured positions.
    """
    from ..twin import Twin
    plant = Twin(config.replace(drag=np.ones(3)), seed=seed)
    plant.zero_currents()
    n = max(int(round(duration / plant.camera_period)), 10)
    x = np.empty((n, 3))
    for k in range(n):
        x[k] = plant.measure().position
        plant.advance(plant.camera_period)
    keep = x[config.camera_delay_samples + 1:]        # frames before the first delivery
    t = np.arange(keep.shape[0], dtype=float)
    trend = np.polynomial.polynomial.polyfit(t, keep, 1)     # stage drift, as a user would
    return np.std(keep - np.polynomial.polynomial.polyval(t, trend).T, axis=0)


def estimator_model(model):
    """The estimator's force model: a calibrated ``model`` with a saturating (Langevin)
    bead of the same nominal parameters, the fitted actuator and gains kept.

    The calibration fits a linear bead at water forces, where the two agree; the stiff
    glycerol trap needs ~0.3 A rms, where the linear bead overestimates the force and
    the Kalman drag read 10–20 % high (measured on the twin; with this model within
    5 %).  The Langevin parameters are the bead's catalogue values, not the twin's.
    """
    from ..force import ForceModel
    return ForceModel(model.actuator, model.bead, inputs=model.inputs,
                      magnetization="langevin", gain=model.gain, frame=model.frame)


def _model_forces(model, res, hall_offsets=None):
    """Model forces (n, 3) N of a Hall- or current-input model for a loop's samples."""
    if model.inputs == "hall":
        u = res.hall_voltages - (0.0 if hall_offsets is None else np.asarray(hall_offsets))
    else:
        u = res.currents
    return model.force(res.position, u)


def twin_run(config, duration, *, settings=None, tracking_noise_m=None, drag_schedule=None,
             external_force=None, seed=0, kp_fraction=0.6, trajectory=None, estimators=None,
             allocator="optimal", online=False, prepare=None, progress=False):
    """Trap (or steer) on the twin for ``duration`` s and run the estimators.

    ``settings``: the calibration (TrapSettings; default :func:`calibrate_settings`
    on the twin's data with nominal force models); ``tracking_noise_m``: rms tracking
    noise (3,) m (default :func:`tracking_noise`, a stuck-bead measurement);
    ``drag_schedule``: a :class:`magprobe.twin.dynamics.DragSteps` (or None);
    ``external_force``: a twin force spec; ``estimators``: dict name → keyword
    arguments of :class:`JointEstimator` (default: one estimator on the calibrated
    current model of the measured currents); ``allocator``: "optimal" or "constant".
    K_p is ``kp_fraction`` of the calibrated stability limit (the joint filter's γ̂
    has a closed-loop bias that grows as the trap softens: see
    :mod:`magprobe.estimation.joint`).  ``online=True`` runs the estimators as loop
    observers; the default runs the same filter over the recorded samples with the
    compiled batch path afterwards (the same numbers to 1e-12, see the tests; it
    saves the per-sample model-force call in the loop).  ``prepare(plant) -> dict``
    runs on the fresh twin before the loop (e.g. measure Hall offsets, magnetize the
    iron); the dict it returns updates every estimator's keyword arguments.
    Returns (StudyRun of the first estimator, LoopResult).
    """
    from ..control.controllers import PController
    from ..experiments.common import make_allocator, run_standard_loop
    from ..experiments.twin_truth import twin_truth_drag
    from ..twin import Twin
    from ..twin.dynamics import evaluate_drag_schedule
    if settings is None:
        settings = calibrate_settings(config, seed=seed + 1)
    if tracking_noise_m is None:
        tracking_noise_m = tracking_noise(config, seed=seed + 2)
    plant = Twin(config, seed=seed)
    if drag_schedule is not None:
        plant.set_drag_schedule(drag_schedule)
    if external_force is not None:
        plant.set_external_force(external_force)
    rate = config.camera_rate
    d = delay_samples(settings.delay, rate)
    g0 = np.asarray(settings.drag, dtype=float)
    base = dict(rate=rate, delay=d, drag=g0, temperature=config.temperature,
                noise=np.asarray(tracking_noise_m, float), exposure=plant.effective_exposure,
                model=estimator_model(settings.current_model))
    extra = prepare(plant) if prepare is not None else None
    specs = {name: base | kw for name, kw in (estimators or {"kalman": {}}).items()}
    if extra:
        specs = {name: kw | {k: v for k, v in extra.items()
                             if k != "hall_offsets" or kw["model"].inputs == "hall"}
                 for name, kw in specs.items()}
    obs = [JointEstimator(**(kw | {"name": name})) for name, kw in specs.items()]
    traj = np.zeros(3) if trajectory is None else trajectory
    # the compiled loop when no observer runs in it (experiments.common.loop_engine)
    res = run_standard_loop(plant, PController(settings.kp(kp_fraction)),
                            make_allocator(allocator, settings.current_model), traj,
                            duration, observers=obs if online else (), progress=progress,
                            desc="estimator study")
    if res.stopped:
        raise RuntimeError(f"twin_run: the loop stopped at t = {res.t[-1]:.3f} s "
                           f"({res.stop_reason})")
    t = res.t
    dropped = (res.flags & 1) != 0
    x = res.position.copy()
    x[dropped] = np.nan
    ex = dict(res.extras)
    if not online:
        for name, kw in specs.items():
            f = _model_forces(kw["model"], res, kw.get("hall_offsets"))
            tuning = {k: v for k, v in kw.items()
                      if k not in ("model", "hall_offsets", "rate", "delay", "drag",
                                   "temperature")}
            est = estimate_force_and_drag(x, f, rate, measured_input_delay(d),
                                          config.temperature, drag=kw["drag"], **tuning)
            ex.update({f"{name}_force": est.force, f"{name}_drag": est.drag,
                       f"{name}_thermal_drag": est.thermal_drag, f"{name}_nis": est.nis,
                       f"{name}_model_force": f, f"{name}_innovation": est.innovation})
    # scores only: the twin's drag and external force
    true_drag = (evaluate_drag_schedule(drag_schedule, t) if drag_schedule is not None
                 else np.broadcast_to(twin_truth_drag(config), (t.size, 3)).copy())
    fe = np.zeros((t.size, 3))
    if external_force is not None:
        fe = np.array([external_force(tt, p) for tt, p in zip(t, res.true_position,
                                                              strict=True)])
    name = obs[0].name
    run = StudyRun(t=t, position=x, model_force=ex[f"{name}_model_force"],
                   force=ex[f"{name}_force"], drag=ex[f"{name}_drag"],
                   thermal_drag=ex[f"{name}_thermal_drag"], nis=ex[f"{name}_nis"],
                   twin_drag=true_drag, twin_force=fe, rate=rate,
                   delay=obs[0].settings["delay"],
                   temperature=config.temperature, settings=obs[0].settings,
                   extras=ex | {"calibration": settings.to_dict(),
                                "kp": settings.kp(kp_fraction), "loop_delay": d})
    return run, res


def closed_loop_drag_bias(kp, drag, rate, delay, temperature=295.0, *, duration=30.0,
                          seed=0, **tuning) -> np.ndarray:
    """The joint filter's closed-loop drag bias γ̂/γ − 1 (3,) for a trap, by simulation.

    :func:`magprobe.estimation.simulate_trap` with P control ``kp`` (N/m, (3,)), drag
    ``drag`` (N·s/m), ``delay`` (samples from the applied force, rounded) and the
    tracking noise ``tuning["noise"]``; the filter runs with the same ``tuning``
    (point samples: no exposure) and starts at the true drag.  Everything here is known
    to a user (the controller's gain, the calibrated delay, the current γ̂), so
    ``γ̂/(1 + bias)`` is a bias-corrected drag (see :mod:`magprobe.estimation.joint`
    for the cause).  The statistical error is ≈ 1 % for 30 s.

    Raises ``ValueError`` naming ``rate`` (not finite and > 0) or ``kp`` (not finite
    and > 0 per axis) first, then naming ``drag`` when a drag is not finite and > 0 or
    when the simulated loop x[k] = x[k−1] − (K_p τ_s/γ) x[k−1−d] is unstable (a root of
    z^(d+1) − z^d + K_pτ_s/γ on or outside the unit circle): a trapped bead cannot
    have that drag, and its simulation would only diverge to inf.
    """
    from .._validation import as_array
    from .simulate import simulate_trap
    kpa, rate = _trap_gains(kp, rate)
    d = int(round(float(delay)))
    g = np.broadcast_to(as_array(drag, "drag"), (3,)).astype(float)
    if np.any(g <= 0):
        raise ValueError(f"drag: expected positive drags (N·s/m), got {g}")
    radius = delayed_loop_radius(kpa / (rate * g), d)
    if np.any(radius >= 1.0):
        raise ValueError(
            f"drag: {g.tolist()} N·s/m makes the trap (kp = {kpa.tolist()} N/m, delay {d} "
            f"samples at {rate:g} Hz) unstable (spectral radius {np.round(radius, 3).tolist()},"
            f" K_p at {np.round(kpa / (np.pi * g * rate / (2 * (d + 0.5))), 2).tolist()} of "
            "πγ/(2τ_D)); a trapped bead cannot have this drag (a biased estimate?)")
    tune = {k: v for k, v in tuning.items() if k not in ("exposure", "adaptive")}
    run = simulate_trap(duration, rate, g, delay=d, stiffness=kpa,
                        noise=tune.get("noise", 0.0), temperature=temperature, seed=seed)
    est = estimate_force_and_drag(run.position, run.model_force, rate, d, temperature,
                                  drag=g, **tune)
    m = run.t >= min(2.0, duration / 4)
    return np.nanmean(est.drag[m], axis=0) / g - 1


def _trap_gains(kp, rate):
    """``kp`` (3,) N/m and ``rate`` Hz checked finite and > 0 (ValueError naming them)."""
    from .._validation import as_array, as_positive
    rate = as_positive(rate, "rate")
    kpa = np.broadcast_to(as_array(kp, "kp"), (3,)).astype(float)
    if np.any(kpa <= 0):
        raise ValueError(f"kp: expected positive stiffnesses (N/m), got {kpa.tolist()}")
    return kpa, rate


def _window_bias(window, failures, kp, drag, rate, delay, temperature, *, seed, **tuning):
    """:func:`closed_loop_drag_bias` for one study window, NaN (3,) when it fails.

    A window whose γ̂ is not a drag a trapped bead can have (NaN, or one that makes the
    trap unstable) raises ``ValueError`` there; the study goes on, and the failure is
    appended to ``failures`` as ``{"window": window, "error": message}``.  A bad ``kp``
    or ``rate`` is the caller's, not the window's: it raises.
    """
    _trap_gains(kp, rate)
    try:
        return closed_loop_drag_bias(kp, drag, rate, delay, temperature, seed=seed,
                                     **tuning)
    except ValueError as exc:
        failures.append({"window": int(window), "error": str(exc)})
        return np.full(3, np.nan)


def delayed_loop_radius(gain, delay) -> np.ndarray:
    """Spectral radius of x[k] = x[k−1] − g x[k−1−d] per loop gain g = K_pτ_s/γ (array),
    ``delay`` d samples (≥ 0): the largest |root| of z^(d+1) − z^d + g (< 1: stable)."""
    d = int(delay)
    if d < 0:
        raise ValueError(f"delay: expected >= 0 samples, got {delay}")
    out = []
    for gi in np.atleast_1d(np.asarray(gain, dtype=float)):
        c = np.zeros(d + 2)
        c[0], c[1] = 1.0, -1.0
        c[-1] += gi
        out.append(np.max(np.abs(np.roots(c))))
    return np.asarray(out)


def _filter_tuning(settings):
    return {k: settings[k] for k in ("noise", "beta", "force_bandwidth", "drag_walk",
                                     "forgetting")}


# ----------------------------------------------------------------------------- fits

def first_order_bandwidth(t, y, t0, window) -> tuple[float, float, float]:
    """Bandwidth (Hz), time constant (s) and the bandwidth's stderr (Hz) of y's
    response to a step at t0.

    Fits y = a + b (1 − exp(−(t − t0)/τ)) on [t0 − window/4, t0 + window] (y before
    t0 is ``a``); B = 1/(2πτ), the seed's "method of evaluating a 1st order system".
    """
    from scipy.optimize import curve_fit
    m = (t >= t0 - window / 4) & (t <= t0 + window) & np.isfinite(y)
    tt, yy = t[m] - t0, y[m]

    def f(s, a, b, tau):
        return a + b * np.where(s > 0, 1 - np.exp(-np.maximum(s, 0) / tau), 0.0)

    pre, post = yy[tt < 0].mean(), yy[tt > window / 2].mean()
    scale = abs(post - pre) or 1.0          # fit in units of the step (tolerances)
    p, cov = curve_fit(f, tt, (yy - pre) / scale, p0=(0.0, np.sign(post - pre), window / 6),
                       bounds=([-np.inf, -np.inf, 1e-4], [np.inf, np.inf, 10 * window]))
    bw = 1 / (2 * np.pi * p[2])
    return float(bw), float(p[2]), float(bw * np.sqrt(cov[2, 2]) / p[2])


def thermal_limit(drag, bandwidth, temperature) -> np.ndarray:
    """√(4 k_B T γ B), N: the thermal force noise in a bandwidth B (Hz)."""
    return np.sqrt(4 * BOLTZMANN * temperature * np.asarray(drag) * bandwidth)


def _drag_estimates(run, start):
    """Kalman, thermal-variance and Allan drag over t >= start (per axis)."""
    m = run.t >= start
    allan = allan_drag_of_motion(run.position, run.model_force, run.rate, run.delay,
                                 np.nanmean(run.drag[m], axis=0), run.temperature,
                                 skip=int(np.argmax(m)))
    return {"kalman": np.nanmean(run.drag[m], axis=0),
            "thermal": np.nanmean(run.thermal_drag[m], axis=0),
            "allan": np.asarray(allan.value), "true": run.twin_drag[m].mean(axis=0)}


# ----------------------------------------------------------------------------- studies

@dataclass
class DragStepStudy:
    """Drag stepping every ``period`` s; per-step estimates relative to the truth."""

    run: StudyRun
    liquid: str
    period: float
    factors: np.ndarray
    relative: dict                  # estimator -> (n_steps, 3) estimate/true − 1
    bandwidth: float = np.nan       # Hz, first-order fit of the Kalman drag at step 1
    bandwidth_stderr: float = np.nan
    #: (n_steps, 3) closed-loop bias expected at each level (:func:`closed_loop_drag_bias`
    #: at the controller's K_p and the level's γ̂); relative["kalman_corrected"] uses it
    predicted_bias: np.ndarray | None = None
    #: steps whose bias could not be simulated (their γ̂ NaN or making the trap
    #: unstable): ``{"window": step index, "error": message}``; their predicted_bias and
    #: relative["kalman_corrected"] rows are NaN
    bias_failures: list = field(default_factory=list)

    def plot(self):
        from .figures import drag_steps_figure
        return drag_steps_figure(self)


def drag_step_study(config, *, settings=None, liquid="water", period=10.0,
                    factors=(1.0, 2.0, 1.5), settle=0.5, seed=0, noise=None,
                    tracking_noise_m=None, progress=False) -> DragStepStudy:
    """The seed's §5.3.1–5.3.2: drag × ``factors`` every ``period`` s, no external force.

    The drag bandwidth is the first-order fit of the axis-mean γ̂/γ response to the
    first step (at ``period``).

    ``liquid``: "water" (the config's drag) or "glycerol" (8.5e-6 N·s/m);
    ``noise``: the twin's camera noise override (m; 0 for the seed's Fig. 5.6).
    ``settings``: the calibration for the study's liquid (default in water:
    :func:`calibrate_settings`; in glycerol: :func:`liquid_settings` on nominal priors —
    the glycerol drag re-measured by a PSD fit, the nominal delay and models);
    ``tracking_noise_m``: the estimator's tracking noise (default:
    :func:`tracking_noise` of this twin).  Each step is scored over its last
    ``period − settle`` s (the Allan fit needs the window).
    """
    from ..experiments.twin_truth import twin_truth_drag
    from ..twin.dynamics import DragSteps
    if liquid == "glycerol":
        config = config.replace(drag=np.full(3, GLYCEROL_DRAG))
    elif liquid != "water":
        raise ValueError(f"liquid: expected 'water' or 'glycerol', got {liquid!r}")
    if noise is not None:
        config = config.replace(camera_noise=np.broadcast_to(noise, (3,)).astype(float))
    if settings is None and liquid == "glycerol":
        from ..experiments.settings import TrapSettings
        settings = liquid_settings(config, TrapSettings.nominal(config.camera_rate),
                                   seed=seed + 1)
    g0 = twin_truth_drag(config)                     # the scenario: the twin's drag × factors
    factors = np.asarray(factors, dtype=float)
    sched = DragSteps.every(period, factors[:, None] * g0[None, :])
    run, _ = twin_run(config, period * factors.size, settings=settings,
                      tracking_noise_m=tracking_noise_m, drag_schedule=sched, seed=seed,
                      progress=progress)
    rel = {k: [] for k in ("kalman", "thermal", "allan", "kalman_corrected")}
    bias, failures = [], []
    for i in range(factors.size):
        sub = _window_run(run, i * period + settle, (i + 1) * period)
        est = _drag_estimates(sub, sub.t[0])
        bias.append(_window_bias(i, failures, run.extras["kp"], est["kalman"], run.rate,
                                 run.extras["loop_delay"], run.temperature,
                                 seed=seed + 100 + i, **_filter_tuning(run.settings)))
        est["kalman_corrected"] = est["kalman"] / (1 + bias[-1])
        for k in rel:
            rel[k].append(est[k] / est["true"] - 1)
    bw = se = np.nan
    if factors.size > 1:
        rel_drag = np.nanmean(run.drag / run.twin_drag[0], axis=1)   # steps 1 → factor
        bw, _, se = first_order_bandwidth(run.t, rel_drag, period, 0.9 * period)
    return DragStepStudy(run=run, liquid=liquid, period=period, factors=factors,
                         relative={k: np.array(v) for k, v in rel.items()},
                         bandwidth=bw, bandwidth_stderr=se, predicted_bias=np.array(bias),
                         bias_failures=failures)


def _window_run(run, start, stop):
    m = (run.t >= start) & (run.t < stop)
    kw = {k: getattr(run, k)[m] for k in ("t", "position", "model_force", "force", "drag",
                                          "thermal_drag", "nis", "twin_drag", "twin_force")}
    return StudyRun(**kw, rate=run.rate, delay=run.delay, temperature=run.temperature,
                    settings=run.settings)


@dataclass
class ForceDragStudy:
    """Simultaneous drag change and external-force step (the seed's §5.3.3, Fig. 5.7)."""

    run: StudyRun
    step_time: float
    force_step: float
    force_bandwidth: float          # Hz, first-order fit (mean of the axes' responses)
    drag_bandwidth: float           # Hz
    bandwidth_stderr: tuple         # (force, drag) Hz, from the fits
    force_step_error: np.ndarray    # (3,) N, mean after settling − true step
    drag_rel_error: np.ndarray      # (3,), mean after settling / true − 1
    force_noise: np.ndarray         # (3,) N, std of F̂_E before the step
    noise_to_thermal_limit: np.ndarray   # (3,)
    nis_in_band_fraction: np.ndarray     # (3,) from 6 s before the step to the end
    adaptive: dict                  # bandwidth, noise ratio and NIS of the adaptive variant
    nis_steady: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: (3,) the same over the stationary window before the step
    innovation_lag1: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: (3,) lag-1 autocorrelation of the innovations before the step (0 if white)
    drag_bias_predicted: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: (3,) closed-loop bias expected after the step (:func:`closed_loop_drag_bias`)
    drag_rel_error_corrected: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: (3,) drag_rel_error of γ̂/(1 + predicted bias)
    bias_failures: list = field(default_factory=list)
    #: the bias simulation's failure after the step (γ̂ NaN or making the trap unstable):
    #: ``[{"window": 1, "error": message}]`` (window 1: after the step), else empty;
    #: drag_bias_predicted and drag_rel_error_corrected are then NaN

    def plot(self):
        from .figures import force_drag_figure
        return force_drag_figure(self)


def _lag1(innovation, mask):
    """Lag-1 autocorrelation per axis of the finite innovations in ``mask`` (NaN: none)."""
    if innovation is None:
        return np.full(3, np.nan)
    y = innovation[mask]
    ok = np.all(np.isfinite(y), axis=1)
    y = y[ok] - y[ok].mean(axis=0)
    return np.sum(y[1:] * y[:-1], axis=0) / np.sum(y * y, axis=0)


def _step_scores(t, force, drag, true_drag, step_time, force_step, settle_force, settle_drag,
                 temperature, pre_start):
    mf = np.nanmean(force, axis=1)
    bw_f, _, se_f = first_order_bandwidth(t, mf, step_time, 2.0)
    rel = drag / true_drag
    bw_d, _, se_d = first_order_bandwidth(t, np.nanmean(drag / true_drag[0], axis=1),
                                          step_time, min(6.0, t[-1] - step_time))
    after = t >= step_time + settle_force
    after_d = t >= step_time + settle_drag
    before = (t >= pre_start) & (t < step_time)
    err = np.nanmean(force[after], axis=0) - force_step
    drag_err = np.nanmean(rel[after_d], axis=0) - 1
    noise = np.nanstd(force[before], axis=0)
    ratio = noise / thermal_limit(true_drag[before].mean(axis=0), bw_f, temperature)
    return (bw_f, se_f), (bw_d, se_d), err, drag_err, noise, ratio


def force_drag_step_study(config, *, settings=None, tracking_noise_m=None, duration=20.0,
                          step_time=10.0, force_step=1e-12, drag_factor=1.5, seed=0,
                          adaptive=0.98, progress=False) -> ForceDragStudy:
    """Drag × ``drag_factor`` and a ``force_step`` (N, every axis) at ``step_time``.

    Bandwidths: first-order fits of the axis-mean force response and of the
    axis-mean relative drag response.  The adaptive variant (innovation-based q_E,
    factor ``adaptive``) runs offline on the same logged positions and model forces.
    ``settings``, ``tracking_noise_m``: as for :func:`twin_run`.
    """
    from ..experiments.twin_truth import twin_truth_drag
    from ..twin.dynamics import DragSteps, StepForce
    g0 = twin_truth_drag(config)                     # the scenario (scores only)
    sched = DragSteps(np.array([0.0, step_time]), np.vstack([g0, drag_factor * g0]))
    fe = StepForce(np.full(3, force_step), step_time)
    run, _ = twin_run(config, duration, settings=settings, tracking_noise_m=tracking_noise_m,
                      drag_schedule=sched, external_force=fe, seed=seed, progress=progress)
    settle_f, settle_d = 1.0, min(3.0, (duration - step_time) / 2)
    pre = max(1.0, step_time - 6.0)
    (bw_f, se_f), (bw_d, se_d), err, derr, noise, ratio = _step_scores(
        run.t, run.force, run.drag, run.twin_drag, step_time, force_step, settle_f,
        settle_d, run.temperature, pre)
    nis = nis_in_band_fraction(run.nis[run.t >= pre], window=100)
    steady = (run.t >= pre) & (run.t < step_time)
    nis_steady = nis_in_band_fraction(run.nis[steady], window=100)
    after = run.t >= step_time + settle_d
    g_after = np.nanmean(run.drag[after], axis=0)
    failures = []
    bias = _window_bias(1, failures, run.extras["kp"], g_after, run.rate,
                        run.extras["loop_delay"], run.temperature, seed=seed + 100,
                        **_filter_tuning(run.settings))
    corrected = (1 + derr) / (1 + bias) - 1
    st = run.settings
    tuning = {k: st[k] for k in ("noise", "exposure", "beta", "force_bandwidth",
                                 "drag_walk", "forgetting")}
    ad = estimate_force_and_drag(run.position, run.model_force, run.rate, run.delay,
                                 run.temperature, drag=st["drag"], adaptive=adaptive,
                                 **tuning)
    a_bw_f, a_bw_d, a_err, a_derr, a_noise, a_ratio = _step_scores(
        run.t, ad.force, ad.drag, run.twin_drag, step_time, force_step, settle_f, settle_d,
        run.temperature, pre)
    a_bw_f, a_bw_d = a_bw_f[0], a_bw_d[0]
    adaptive_out = {"factor": adaptive, "force_bandwidth": a_bw_f, "drag_bandwidth": a_bw_d,
                    "force_noise": a_noise, "noise_to_thermal_limit": a_ratio,
                    "bandwidth_gain": a_bw_f / bw_f, "noise_paid": a_noise / noise,
                    "force_step_error": a_err,
                    "nis_in_band_fraction": nis_in_band_fraction(ad.nis[ad.t >= pre], 100),
                    "force": ad.force}
    return ForceDragStudy(run=run, step_time=step_time, force_step=force_step,
                          force_bandwidth=bw_f, drag_bandwidth=bw_d,
                          bandwidth_stderr=(se_f, se_d), force_step_error=err,
                          drag_rel_error=derr, force_noise=noise,
                          noise_to_thermal_limit=ratio, nis_in_band_fraction=nis,
                          adaptive=adaptive_out, nis_steady=nis_steady,
                          drag_bias_predicted=bias, drag_rel_error_corrected=corrected,
                          bias_failures=failures,
                          innovation_lag1=_lag1(run.extras.get("kalman_innovation"),
                                                steady))


@dataclass
class HallCurrentStudy:
    """Hall-based vs current-based model inside the estimator, hysteretic poles."""

    run: StudyRun
    drag_rel: dict                 # model -> (3,) mean γ̂/γ − 1 after settling
    force_rms: dict                # model -> (3,) rms F̂_E, N (true F_E = 0)
    extras: dict

    def plot(self):
        from .figures import hall_current_figure
        return hall_current_figure(self)


def hall_vs_current_study(config, *, settings=None, tracking_noise_m=None, duration=8.0,
                          settle=2.0, seed=0, diameter=20e-6, speed=10e-6, magnetize=True,
                          progress=False) -> HallCurrentStudy:
    """Steer a circle on the hysteretic twin; two estimators on the same samples.

    "hall": the calibrated Hall-input model (``settings.hall_model``, with the
    :func:`estimator_model` bead) on
    ``hall_voltages − offsets`` (the sensor offsets from two opposite degausses,
    :func:`~magprobe.experiments.hall.symmetric_hall_offsets`, so that the remanence the
    degauss leaves is part of the Hall model's input); "current": the calibrated
    current-input model on the measured currents (it cannot see the iron's
    hysteresis).  ``magnetize``: drive a current excursion before the run
    (remanence, as in the seed's experiments between calibrations).  ``settings``,
    ``tracking_noise_m``: as for :func:`twin_run`
    (default :func:`calibrate_settings`: the PSD on the non-hysteretic twin, the force
    models fitted on the hysteretic one).
    """
    from ..control.trajectories import circle
    cfg = config.replace(mode="full", hysteresis=True)
    traj = circle(np.zeros(3), diameter, speed, "xy", turns=10.0,
                  approach_from=np.zeros(3))
    if settings is None:
        settings = calibrate_settings(cfg.replace(hysteresis=False), seed=seed + 1)
    specs = {"hall": {"model": estimator_model(settings.hall_model)},
             "current": {"model": estimator_model(settings.current_model)}}

    def prepare(plant):
        from ..experiments import hall as hx
        offsets = hx.symmetric_hall_offsets(plant)       # ends degaussed
        if magnetize:
            hx.magnetize(plant)
        hx.place_bead(plant, np.zeros(3))
        return {"hall_offsets": offsets}

    run, res = twin_run(cfg, duration, settings=settings, tracking_noise_m=tracking_noise_m,
                        seed=seed, trajectory=traj, estimators=specs, prepare=prepare,
                        progress=progress)
    m = run.t >= settle
    g = run.twin_drag[m].mean(axis=0)
    ex = run.extras
    drag_rel = {k: np.nanmean(ex[f"{k}_drag"][m], axis=0) / g - 1 for k in specs}
    force_rms = {k: np.sqrt(np.nanmean(ex[f"{k}_force"][m] ** 2, axis=0)) for k in specs}
    return HallCurrentStudy(run=run, drag_rel=drag_rel, force_rms=force_rms, extras=ex)


__all__ = ["DragStepStudy", "ForceDragStudy", "GLYCEROL_DRAG", "HallCurrentStudy",
           "SEED_DRAG_BANDWIDTH", "SEED_FORCE_BANDWIDTH", "StudyRun", "calibrate_settings",
           "drag_step_study", "estimator_model", "first_order_bandwidth", "force_drag_step_study",
           "hall_vs_current_study", "liquid_settings", "thermal_limit", "tracking_noise",
           "twin_run"]
