"""The seed's force-calibration studies on the twin (seed Ch. 2.5, 4.4.2, 4.6.3–4.6.4).

Every study steers the bead with P control and feedback linearization (the controller
knows only a :class:`~magprobe.experiments.settings.TrapSettings`), records the motion
and the inputs, and fits force models to the steered motion with
:func:`magprobe.calibration.fit_force_model` (F = γ̂ v, both sides low-passed, Eq. 4.9).
The drag given to the fits is the one a PSD fit of a trapped bead in the same fluid
measured (:func:`psd_settings`), never the twin's.

* :func:`glycerol_lines_study` — (i) 12 lines at 6.5 µm/s in the glycerol calibration
  liquid: nominal → measured → scaled K̂_I (seed 12.42 → 10.04 → 8.25 pN per point);
* :func:`water_circles_study` — (ii) water, circles at 10 µm/s, hysteresis on, two runs
  with all currents reversed: Hall-based against current-based models (seed 0.087 vs
  0.179 pN), the Hall residuals close to Gaussian;
* :func:`large_force_study` — (iii) glycerol, fields to ~260 G: Langevin-Hall against
  linear-Hall (seed 1.58 vs 2.83 pN);
* :func:`prediction_study` — (iv) the calibrated models on held-out runs (25 µm circles;
  lines 0→1→2→3→4→0 with 2 s dwell).

Each returns a :class:`CalibrationStudy` (fits by model name, thresholds, figures).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..control.controllers import PController
from ..control.loop import loop_fields
from ..control.safety import SafetyMonitor
from ..fluid import Fluid
from .common import config_attrs, make_allocator, maybe_log, run_standard_loop, spawn_seeds
from .settings import TrapSettings

#: The seed's errors per point (pN) per study and model, docs/physics.md.
SEED_ERROR_PN = {"lines": {"current-nominal": 12.42, "current-measured": 10.04,
                           "current-scaled": 8.25},
                 "water": {"hall": 0.087, "current": 0.179},
                 "large": {"hall": 2.83, "hall-langevin": 1.58}}

#: The viscous calibration liquid: Stokes drag 8.5e-6 N·s/m for the 2.25 µm bead, as the
#: seed's "glycerol" (a glycerol–water mixture, η ≈ 0.20 Pa·s).
CALIBRATION_LIQUID = Fluid(viscosity=8.5e-6 / (6 * np.pi * 2.25e-6), name="glycerol (seed)")

#: Low-pass time constant of the force fits, s (Eq. 4.9).
TAU = 0.05

#: Block-mean decimation of the recordings before a fit: 1606 Hz → ~400 Hz.  The fit
#: compares the signals after the τ = 0.05 s low-pass (band ≲ 3 Hz), so averaging
#: blocks of 4 samples (an anti-aliasing filter with its first zero at 400 Hz) leaves
#: the fitted signals unchanged to < 0.1 % and makes each fit four times cheaper.
DECIMATE = 4


def liquid_config(config=None, fluid=CALIBRATION_LIQUID, **changes):
    """The twin of ``config`` (default seed 1606 Hz) filled with ``fluid`` (bulk drag)."""
    from ..twin import TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    return config.replace(drag=None, fluid=fluid, height=None, **changes)


def psd_settings(config, seed=0, duration=10.0, kp_fraction=0.3, prior=None,
                 log_dir=None, log_name="psd_low_kp", passes=1):
    """Drag per axis and loop delay from the PSD of a bead trapped at a low K_p.

    The trap uses the ``prior`` settings (default: nominal priors for the camera rate
    and the twin's fluid as a user would state it) at ``kp_fraction`` of the prior's
    stability limit; :func:`~magprobe.calibration.fit_position_psd` then gives γ̂ per
    axis and τ̂_D (the stderr-weighted mean over the axes).

    ``passes=2`` traps a second time (another ``duration`` s, seed ``seed + 1``) at
    ``kp_fraction`` of each axis' own limit πγ̂_i/(2τ̂_D) from the first pass's fit.  The
    nominal prior states one Stokes drag for every axis, so an axis whose drag is
    larger (z, near the wall: 6.4e-8 against 3.7e-8 N·s/m) is trapped at a smaller
    fraction of its own limit, where the spectrum's delay resonance is weaker and the
    fitted τ_D drifts (200 Hz z: 12.77 ms, +6.4 % against the seed's 12 ms, with one
    pass).  The returned fit is the second pass's.

    Returns
    -------
    (TrapSettings, PSDRun)
        Settings with the fitted drag and delay and the prior's controller models.
    """
    from .._validation import as_int
    from .psd_run import psd_calibration_run
    passes = as_int(passes, "passes", minimum=1)
    if passes > 2:
        raise ValueError(f"passes: expected 1 or 2, got {passes}")
    if prior is None:
        prior = TrapSettings.nominal(config.camera_rate, fluid=config.fluid.medium)
    st, run = prior, None
    for k in range(passes):
        run = psd_calibration_run(config, duration=duration, kp_fraction=kp_fraction,
                                  seed=seed + k, settings=st, log_dir=log_dir,
                                  log_name=log_name if k == 0 else f"{log_name}_pass{k + 1}")
        st = TrapSettings(drag=np.atleast_1d(run.fit.drag.value).astype(float),
                          delay=_pooled_delay(run.fit), current_model=prior.current_model,
                          hall_model=prior.hall_model,
                          source="PSD fit" if passes == 1 else f"PSD fit ({passes} passes)")
    return st, run


def _pooled_delay(fit) -> float:
    """The stderr-weighted mean τ̂_D over the axes of a PSD fit, s."""
    d, e = np.atleast_1d(fit.delay.value), np.atleast_1d(fit.delay.stderr)
    w = 1.0 / np.where(np.isfinite(e) & (e > 0), e, np.inf) ** 2
    return float(np.sum(w * d) / np.sum(w)) if np.sum(w) > 0 else float(np.mean(d))


def steer(config, path, settings, seed=0, kp_fraction=0.48, name="steer", log_dir=None,
          drive="current", settle=0.2, observers=(), replay=None):
    """Degauss, hold ``settle`` s at the path's start, steer along ``path`` with P control.

    Returns ``(LoopResult, t0)``: the run (plant clock: the degauss takes time) and the
    time the path starts.  ``path.reversed_currents`` passes negate every input.
    ``drive="hall"`` uses the Hall model and the twin's Hall inner loop.  ``observers``
    go to :func:`~magprobe.control.loop.run_loop` (their outputs in ``LoopResult.extras``;
    they keep the run on the Python loop).  ``replay``: a
    :class:`~magprobe.experiments.twin_truth.TruthReplay` started on the degaussed plant
    and replayed on the result (the twin's truth on the compiled loop).
    """
    from ..control import trajectories as tj
    from ..twin import Twin
    plant = Twin(config, seed=seed, initial_position=np.asarray(path(0.0), float))
    plant.degauss()
    if replay is not None:
        replay.start(plant)
    t0 = plant.t + settle
    full = tj.concatenate(tj.Hold(path.start, t0), path)
    model = settings.model(drive)
    if drive == "hall":
        plant.set_drive("hall")
    kp = settings.kp(kp_fraction)
    attrs = config_attrs(config, experiment=name, kp=kp, settings=settings.source,
                         drive=drive)
    # scores-only observers (the twin's truth) stay in memory: the log keeps what an
    # instrument records, without position_true (docs/formats.md)
    logged = [ob for ob in observers if not getattr(ob, "scores_only", False)]
    fields = loop_fields(config.actuator.n_poles, logged, truth=False) if observers else None
    with maybe_log(log_dir, name, attrs, seed, fields=fields) as log:
        alloc = make_allocator("optimal", model, offset=settings.input_offset(drive))
        res = run_standard_loop(plant, PController(kp), alloc, full, path.duration + settle,
                                log=log, observers=observers,
                                safety=SafetyMonitor(max_radius=80e-6),
                                max_input=model.input_limit)
    if res.stopped:
        raise RuntimeError(f"{name}: the steered run stopped: {res.stop_reason}")
    if replay is not None:
        replay.replay(res)
    return res, t0


@dataclass
class CalibrationStudy:
    """Fits of one study: model name -> ForceModelFit, plus held-out predictions.

    Attributes
    ----------
    name : str
    fits : dict name -> ForceModelFit
    predictions : dict name -> prediction result (held-out data), optional
    drag : (3,) N·s/m given to the fits (from the PSD fit)
    checks : dict name -> (passed: bool, text)
    info : dict of plain data (speeds, field range, durations, …)
    """

    name: str
    fits: dict = field(default_factory=dict)
    predictions: dict = field(default_factory=dict)
    drag: np.ndarray | None = None
    checks: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    seed_errors: dict = field(default_factory=dict)
    recordings: list = field(default_factory=list, repr=False)
    settings: TrapSettings | None = field(default=None, repr=False)
    #: name -> ForceModelFit of a current model fitted on I + I_r (the runs' remanence
    #: as equivalent currents, :func:`remanence_current`); study (ii) only
    remanence_fits: dict = field(default_factory=dict)

    def controller_fit(self, name):
        """The fit a controller should use for ``name``: the remanence-aware one if the
        study made it (its gains are not shrunk by the unmodelled remanent force),
        else ``fits[name]``."""
        return self.remanence_fits.get(name, self.fits[name])

    def error_pN(self, name) -> float:
        """Error per point of the fit ``name``, pN."""
        return float(self.fits[name].error_per_point * 1e12)

    def prediction_pN(self, name) -> float:
        return float(self.predictions[name].error_per_point * 1e12)

    def report(self) -> str:
        lines = [f"{self.name}: drag given to the fits {np.round(self.drag, 12).tolist()} "
                 "N·s/m (PSD fit)"]
        for k in self.fits:
            seed = self.seed_errors.get(k)
            lines.append(f"  {k:24s} error per point {self.error_pN(k):8.4f} pN"
                         + (f"   (seed {seed} pN)" if seed is not None else ""))
        for k, f in self.remanence_fits.items():
            lines.append(f"  {k + ' on I + I_r':24s} error per point "
                         f"{float(f.error_per_point * 1e12):8.4f} pN   (gains "
                         f"{np.round(f.model.gain, 3).tolist()}; controller model)")
        for k in self.predictions:
            lines.append(f"  prediction {k:13s} error per point {self.prediction_pN(k):8.4f} pN")
        for k, (ok, text) in self.checks.items():
            lines.append(f"  [{'pass' if ok else 'FAIL'}] {k}: {text}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"name": self.name, "drag_Ns_per_m": None if self.drag is None else
                np.asarray(self.drag).tolist(),
                "error_per_point_N": {k: float(f.error_per_point) for k, f in self.fits.items()},
                "prediction_error_per_point_N": {k: float(p.error_per_point)
                                                 for k, p in self.predictions.items()},
                "remanence_error_per_point_N": {k: float(f.error_per_point)
                                                for k, f in self.remanence_fits.items()},
                "checks": {k: [bool(ok), t] for k, (ok, t) in self.checks.items()},
                "info": self.info}

    def figures(self) -> list:
        """(Figure, caption) pairs: fits against the measured force, residual histograms."""
        from ..report.study_figures import study_fit_figure, study_histogram_figure
        return [(study_fit_figure(self), f"{self.name}: measured (low-passed γ̂v) and "
                                         "modelled force, x/y/z"),
                (study_histogram_figure(self), f"{self.name}: residual histograms with "
                                               "the Gaussian of the same std")]


def _recording(res, t0, decimate=DECIMATE):
    """The measured part of a steered run from the path's start (a Recording), block-
    averaged over ``decimate`` samples (see :data:`DECIMATE`)."""
    from ..io import Recording
    rec = Recording.from_loop(res)
    rec = rec.window(start=t0 - float(rec.time[0]))
    return decimated(rec, decimate)


def decimated(rec, factor):
    """``rec`` block-averaged over ``factor`` samples (time: the block centres)."""
    from ..io import Recording
    factor = int(factor)
    if factor <= 1:
        return rec
    n = (len(rec) // factor) * factor

    def mean(a):
        return None if a is None else a[:n].reshape(n // factor, factor, *a.shape[1:]).mean(1)
    return Recording.from_arrays(mean(rec.time), mean(rec.position), mean(rec.currents),
                                 mean(rec.hall_voltages), mean(rec.temperature),
                                 attrs=dict(rec.attrs, decimated=factor),
                                 max_nan_run=len(rec))


def _fit_all(recordings, names, drag, delay, fit_bias=None, hall_actuator=None):
    from ..calibration import fit_force_model
    return {n: fit_force_model(recordings, n, drag=drag, delay=delay, tau=TAU,
                               fit_bias=fit_bias if n in _BIASED else None,
                               actuator=hall_actuator if n.startswith("hall") else None)
            for n in names}


def hall_actuator(recordings, actuator=None):
    """The nominal actuator with Hall gains measured from recordings (Wb/V).

    The Hall force model's overall scale is degenerate with its gain, so the absolute
    d_Hi come from the data: the slope G_ii of each Hall voltage against its own coil
    current (least squares of V_H on all six currents and an offset), and the flux per
    ampere of the measured K̂_I (Eq. 2.19): d_Hi = (N_c/ℜ_a) K̂_ii / G_ii.  This sets the
    Hall model's input limit right (the voltage 3 A gives), instead of the nominal one.
    """
    from ..actuator import MEASURED_FLUX_MATRIX, Actuator
    act = Actuator.hexapole() if actuator is None else actuator
    cur = np.concatenate([r.currents for r in recordings])
    hv = np.concatenate([r.hall_voltages for r in recordings])
    ok = np.all(np.isfinite(cur), axis=1) & np.all(np.isfinite(hv), axis=1)
    x = np.column_stack([cur[ok], np.ones(np.count_nonzero(ok))])
    g = np.linalg.lstsq(x, hv[ok], rcond=None)[0][:6].T           # V = G I + v0
    dh = act.mmf_gain * np.diag(MEASURED_FLUX_MATRIX) / np.diag(g)
    if not np.all(np.isfinite(dh) & (dh > 0)):
        raise ValueError(f"recordings: Hall gains from the V/I slopes are not positive: {dh}")
    return act.replace(hall_gains=dh)


def remanence_current(recording, hall_offsets, actuator) -> np.ndarray:
    """The mean remanent flux of a run as equivalent coil currents I_r (n,), A.

    The Hall sensors read the pole flux Φ = d_H (V_H − V_0) (``hall_offsets`` V_0 from
    :func:`~magprobe.experiments.hall.symmetric_hall_offsets`, so the remanence is not
    taken for an offset); the coils alone would give Φ = (N_c/ℜ_a) K̂_I I.  I_r is the
    mean over the finite samples of (N_c/ℜ_a K̂_I)⁻¹ Φ − I: the currents that would
    make the flux the iron holds.  ``actuator``: its ``mmf_gain`` and the Hall gains
    from the V/I slopes (:func:`hall_actuator`); K̂_I is the measured flux matrix
    (:data:`~magprobe.actuator.MEASURED_FLUX_MATRIX`, as in :func:`hall_actuator`).
    Measured on the default twin (quick water circles, seed 12): 0.026, −0.051, 0.025,
    −0.050, 0.051, −0.047 A (the degauss's remanence, about 3 % of full scale, reshaped
    by the run's minor loops; read at zero current right after the degauss, largest
    pole: 0.31 A, quick calibration seed 0, ``delivered_force(state="degaussed")``).
    """
    from ..actuator import MEASURED_FLUX_MATRIX
    if recording.hall_voltages is None:
        raise ValueError("recording: expected Hall voltages to measure the remanence")
    off = np.asarray(hall_offsets, dtype=float)
    cur, hv = recording.currents, recording.hall_voltages
    ok = np.all(np.isfinite(cur), axis=1) & np.all(np.isfinite(hv), axis=1)
    if not np.any(ok):
        raise ValueError("recording: no sample with finite currents and Hall voltages")
    flux = (hv[ok] - off) * actuator.hall_gains
    k = actuator.mmf_gain * MEASURED_FLUX_MATRIX
    return np.mean(np.linalg.solve(k, flux.T).T - cur[ok], axis=0)


def with_current_offset(recording, offset):
    """``recording`` with ``offset`` (n,) A added to every sample's currents."""
    from ..io import Recording
    rec = recording
    return Recording.from_arrays(rec.time, rec.position, rec.currents + np.asarray(offset),
                                 rec.hall_voltages, rec.temperature, attrs=dict(rec.attrs),
                                 max_nan_run=len(rec))


_BIASED = ("current-parametric", "hall", "hall-langevin")


def _ordered(values) -> bool:
    v = list(values)
    return all(a > b for a, b in zip(v, v[1:], strict=False))


def glycerol_lines_study(config=None, settings=None, *, quick=False, seed=0, log_dir=None,
                         models=("current-nominal", "current-measured", "current-scaled",
                                 "current-parametric")) -> CalibrationStudy:
    """(i) Glycerol, 12 lines at 6.5 µm/s (seed Fig. 2.14 / Ch. 2.5): current-based models.

    The bead crosses 40 µm lines in 12 directions of the xy plane (quick: 6 lines of
    20 µm), steered with the nominal model; the nominal, measured and scaled K̂_I
    variants (and the parametric one) are fitted to the motion.  The check: the error
    per point decreases nominal → measured → scaled (seed 12.42 → 10.04 → 8.25 pN).
    """
    from ..control import trajectories as tj
    config = liquid_config() if config is None else config
    s_psd, s_run = spawn_seeds(seed, 2)
    if settings is None:
        settings, _ = psd_settings(config, seed=s_psd, duration=8.0 if quick else 20.0,
                                   log_dir=log_dir, log_name="psd_glycerol_lines")
    path = (tj.star_lines(length=20e-6, speed=6.5e-6, n_lines=6) if quick
            else tj.star_lines(length=40e-6, speed=6.5e-6, n_lines=12))
    res, t0 = steer(config, path, settings, seed=s_run, name="glycerol_lines",
                    log_dir=log_dir)
    rec = _recording(res, t0)
    fits = _fit_all([rec], models, settings.drag, settings.delay)
    st = CalibrationStudy("(i) glycerol, lines at 6.5 µm/s", fits=fits, drag=settings.drag,
                          seed_errors=SEED_ERROR_PN["lines"])
    order = [m for m in ("current-nominal", "current-measured", "current-scaled")
             if m in fits]
    errs = [st.error_pN(m) for m in order]
    st.checks["nominal > measured > scaled"] = (
        _ordered(errs), " → ".join(f"{e:.3f}" for e in errs) + " pN (seed 12.42 → 10.04 → "
                                                                "8.25 pN)")
    st.info.update(_field_info(config, res), duration_s=float(path.duration),
                   n_lines=6 if quick else 12)
    return st


def _field_info(config, res) -> dict:
    """Field range the bead saw (the twin's truth: reported as the run's condition)."""
    from ..twin import Twin
    from .twin_truth import twin_truth_model
    tm = twin_truth_model(Twin(config.replace(hysteresis=False), seed=0))
    b = np.linalg.norm(tm.field(res.true_position, res.currents), axis=-1) * 1e4
    return {"field_G_median": float(np.median(b)), "field_G_p99": float(np.percentile(b, 99)),
            "peak_current_A": float(np.max(np.abs(res.currents)))}


def water_circles_study(config=None, settings=None, *, quick=False, seed=0, log_dir=None,
                        current_model="current-scaled", fit_bias=False) -> CalibrationStudy:
    """(ii) Water, circles at 10 µm/s with hysteresis, two runs with reversed currents.

    The seed's tour (Fig. 4.6: three 50 µm xy circles and 10 µm yz/xz circles; quick:
    one 20 µm xy circle and the small circles at the centre) is run twice from a
    degaussed state, the second time with every current negated.  ``current_model``
    and the Hall models ("hall", "hall-langevin") are fitted to both runs together.
    Checks: Hall error per point ≥ 2× smaller than current-based (seed 0.087 vs
    0.179 pN); Hall residuals close to Gaussian (|skew| < 0.3 and |excess kurtosis| < 1),
    the current-based ones further from it than the Hall ones.

    ``info["hysteresis_budget"]`` (twin truth, scores only; see
    :func:`~magprobe.experiments.twin_truth.hysteresis_force_budget`) says why the check
    does or does not pass.  The twin's default degauss is incomplete
    (``HysteresisParams.degauss_residual = 1``: 3.6–4.2 % of full scale left in every
    pole, the remanence of the dissertation's Fig. 4.5 and 4.25); measured in the
    calibration stage of ``magprobe run --quick`` (seed 0, two-pass PSD settings): hall
    0.0609 vs current-scaled 0.1201 pN (ratio 1.97); ``quick=True`` on the nominal PSD
    settings, seeds 1–5: ratios 1.98–2.13, mean 2.05 (the test's check; the
    dissertation: 2.06).  (With the ideal degauss, ``degauss_residual=0``, the currents
    ≈ 0.07 A rms stay in the Rayleigh region of the symmetric Preisach state, the
    reversed run is an exact mirror and both models read ≈ 0.0605 pN.)

    The remanent flux exerts ≈ 0.3 pN at the centre with no current (as large as the
    10 µm/s drag force) and its cross terms with the coils' field are linear in the
    currents.  A current model cannot represent it, the controller's currents partly
    cancel it, and least squares shrinks the current model's gains (measured, quick,
    seeds 0 and 1: 0.53–0.67 per axis, delivered force 1.7–2.7× the commanded one on
    the fast twin, which has no remanence; the joint Kalman drag on such a model read
    0.4–0.6 γ).  ``remanence_fits`` holds
    the same current model fitted on I + I_r, I_r per run the remanence as equivalent
    currents read by the Hall sensors (:func:`remanence_current`, sensor offsets from
    two opposite degausses): gains 0.95–1.02, error 0.069–0.078 pN (quick, seeds 0 and
    1); it is the
    controller's model (:meth:`CalibrationStudy.controller_fit`).  The study's check
    compares the plain current model, as the seed did.

    ``fit_bias`` (default False): in water the forces (≈ 0.4 pN) leave the charge bias
    undetermined (measured: stderr ≈ 20 µm per component against a true bias of ~2 µm,
    fitted values up to 43 µm, which made the Hall-loop trap off-centre unstable), so
    the Hall models are fitted without it.
    """
    from ..control import trajectories as tj
    from ..twin import TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    if not config.hysteresis:
        raise ValueError("config: expected hysteresis on for the reversed-current study")
    from ..twin import Twin
    from .hall import symmetric_hall_offsets
    s_psd, s1, s2, s_off = spawn_seeds(seed, 4)
    if settings is None:
        settings, _ = psd_settings(config, seed=s_psd, duration=10.0 if quick else 30.0,
                                   log_dir=log_dir, log_name="psd_water")
    hall_offsets = symmetric_hall_offsets(Twin(config, seed=s_off))
    if quick:
        path = tj.tracking_tour(speed=10e-6, diameter=20e-6, small_centers=[(0, 0, 0)])
    else:
        path = tj.tracking_tour(speed=10e-6, diameter=50e-6)
    from .twin_truth import TruthReplay, hysteresis_force_budget
    recs, runs = [], []
    for k, (p, s) in enumerate(((path, s1), (path.with_reversed_currents(True), s2))):
        res, t0 = steer(config, p, settings, seed=s, name=f"water_circles_{k}",
                        log_dir=log_dir, replay=TruthReplay())
        recs.append(_recording(res, t0))
        runs.append((res, t0))
    hact = hall_actuator(recs)
    fits = _fit_all(recs, (current_model, "hall", "hall-langevin"), settings.drag,
                    settings.delay, fit_bias=fit_bias, hall_actuator=hact)
    rem = [remanence_current(r, hall_offsets, hact) for r in recs]
    shifted = [with_current_offset(r, i_r) for r, i_r in zip(recs, rem, strict=True)]
    st = CalibrationStudy("(ii) water, circles at 10 µm/s, reversed currents", fits=fits,
                          drag=settings.drag, seed_errors={
                              "hall": 0.087, current_model: 0.179},
                          remanence_fits=_fit_all(shifted, (current_model,), settings.drag,
                                                  settings.delay))
    st.info["hall_offsets_V"] = hall_offsets.tolist()
    st.info["remanence_current_A"] = [np.round(i_r, 6).tolist() for i_r in rem]
    e_c, e_h = st.error_pN(current_model), st.error_pN("hall")
    # twin truth (scores only): how large the hysteresis error of a current model is
    budget = hysteresis_force_budget(config, runs, tau=TAU, drag=settings.drag)
    st.info["hysteresis_budget"] = budget
    st.checks["Hall ≥ 2× better than current-based"] = (
        e_h * 2 <= e_c, f"hall {e_h:.4f} pN vs {current_model} {e_c:.4f} pN, ratio "
                        f"{e_c / e_h:.2f} (seed 0.087 vs 0.179 pN, 2.06); twin truth: the "
                        f"hysteresis error of the true-K_I current model after the low-pass "
                        f"{budget['force_error_lowpassed_pN']:.4f} pN per component against "
                        f"a thermal floor of {budget['thermal_floor_pN']:.4f} pN (seed: "
                        f"√(0.179² − 0.087²) = 0.156 pN)")
    nh, nc = fits["hall"].normality, fits[current_model].normality

    def dev(n):
        return max(abs(n["skew"]) / 0.3, abs(n["excess_kurtosis"]) / 1.0)
    st.checks["Hall residuals close to Gaussian, current-based not"] = (
        dev(nh) < 1.0 and dev(nc) > dev(nh),
        f"hall skew {nh['skew']:.3f}, excess kurtosis {nh['excess_kurtosis']:.3f}; "
        f"{current_model} skew {nc['skew']:.3f}, excess kurtosis {nc['excess_kurtosis']:.3f}")
    st.info.update(duration_s=float(path.duration), runs=2)
    st.info["settings"] = settings.to_dict()
    st.recordings = recs
    return st


def large_force_study(config=None, settings=None, *, quick=False, seed=0, log_dir=None,
                      speed=6.5e-6) -> CalibrationStudy:
    """(iii) Glycerol, large forces (fields to ~260 G): Langevin-Hall vs linear-Hall.

    The seed's tour of Fig. 4.31 (50 µm xy circles; quick: one 20 µm circle and the small
    circles at the centre) in the calibration liquid at ``speed`` (6.5 µm/s puts the
    field at the bead at 220–260 G on the twin), fitted with "hall" and "hall-langevin".
    Check: Langevin-Hall ≥ 1.5× better (seed 1.58 vs 2.83 pN).
    """
    from ..control import trajectories as tj
    config = liquid_config() if config is None else config
    s_psd, s_run = spawn_seeds(seed, 2)
    if settings is None:
        settings, _ = psd_settings(config, seed=s_psd, duration=8.0 if quick else 20.0,
                                   log_dir=log_dir, log_name="psd_large_force")
    if quick:
        path = tj.tracking_tour(speed=speed, diameter=20e-6, small_centers=[(0, 0, 0)])
    else:
        path = tj.tracking_tour(speed=speed, diameter=50e-6, small_centers=[(0, 0, 0)])
    res, t0 = steer(config, path, settings, seed=s_run, name="large_force", log_dir=log_dir)
    rec = _recording(res, t0)
    fits = _fit_all([rec], ("hall", "hall-langevin"), settings.drag, settings.delay,
                    hall_actuator=hall_actuator([rec]))
    st = CalibrationStudy("(iii) glycerol, large force", fits=fits, drag=settings.drag,
                          seed_errors=SEED_ERROR_PN["large"])
    e_l, e_g = st.error_pN("hall"), st.error_pN("hall-langevin")
    st.checks["Langevin-Hall ≥ 1.5× better than linear-Hall"] = (
        e_l >= 1.5 * e_g, f"linear {e_l:.3f} pN vs Langevin {e_g:.3f} pN, ratio "
                          f"{e_l / e_g:.2f} (seed 2.83 vs 1.58 pN, 1.79)")
    st.info.update(_field_info(config, res), duration_s=float(path.duration),
                   speed_m_per_s=speed)
    st.settings = settings
    return st


def prediction_path(quick=False, speed=2e-6):
    """The held-out path of seed Fig. 4.38: 25 µm circles in three planes, then lines
    0→1→2→3→4→0 (±10 µm along x and y of the middle plane) with 2 s dwell (quick: one
    circle at 5 µm/s)."""
    from ..control import trajectories as tj
    d = 10e-6
    pts = np.array([(0, 0, 0), (d, 0, 0), (0, d, 0), (-d, 0, 0), (0, -d, 0), (0, 0, 0)])
    if quick:
        speed = 5e-6
        circles = tj.circle((0, 0, 0), 25e-6, speed, "xy")
        pieces = [circles]
    else:
        pieces = [tj.circle((0, 0, z), 25e-6, speed, "xy") for z in (-5e-6, 0.0, 5e-6)]
    seq = tj.concatenate(*pieces)
    lines = tj.point_to_point(pts, speed, dwell=2.0)
    join = tj.point_to_point(np.array([seq.end, pts[0]]), speed)
    return tj.concatenate(seq, join, lines)


def prediction_study(fits, settings, config=None, *, quick=False, seed=0,
                     log_dir=None) -> CalibrationStudy:
    """(iv) Held-out prediction: the calibrated ``fits`` (name -> ForceModelFit, e.g. of
    :func:`large_force_study`) evaluated on a new run along :func:`prediction_path`."""
    config = liquid_config() if config is None else config
    path = prediction_path(quick)
    res, t0 = steer(config, path, settings, seed=spawn_seeds(seed, 1)[0], name="prediction",
                    log_dir=log_dir)
    rec = _recording(res, t0)
    st = CalibrationStudy("(iv) held-out prediction", fits=dict(fits), drag=settings.drag,
                          seed_errors=SEED_ERROR_PN["large"])
    st.predictions = {k: f.predict(rec) for k, f in fits.items()}
    if "hall" in fits and "hall-langevin" in fits:
        e_l, e_g = st.prediction_pN("hall"), st.prediction_pN("hall-langevin")
        st.checks["Langevin-Hall predicts better than linear-Hall"] = (
            e_g < e_l, f"linear {e_l:.3f} pN vs Langevin {e_g:.3f} pN on the held-out run")
    st.info.update(duration_s=float(path.duration))
    return st
