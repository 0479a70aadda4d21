"""The ``calibration`` stages of ``magprobe run``: calibrate first, on the twin's DATA.

``calibration`` (runs before every other stage):

1. trap at a low K_p with nominal priors and fit the position PSD → γ̂ per axis and τ̂_D
   (1606 Hz and 200 Hz setups);
2. steer water circles at 10 µm/s twice (currents reversed, hysteresis on) and fit the
   force models to the motion (study (ii)): a current-based model for current drive
   and a Hall model for the Hall inner loop;
3. write ``OUT/calibration.toml`` (current model, 1606 Hz drag and delay),
   ``OUT/calibration_hall.toml`` and ``OUT/calibration_200Hz.toml``, which every later
   stage loads through :func:`load_settings` (K_p as fractions of πγ̂/(2τ̂_D), the
   calibrated controller models);
4. delivered vs commanded force and PSD vs commanded stiffness, nominal and calibrated.

``calibration_studies`` (in parallel with the experiments): the seed's studies (i),
(iii), (iv) and the flux-matrix identification.  The twin's truth appears only in
``true`` fields and scores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .settings import TrapSettings

#: File names inside the calibration folder.
CAL_FILE = "calibration.toml"
HALL_FILE = "calibration_hall.toml"
RATE_FILE = "calibration_{rate}Hz.toml"

#: The current-based model the controllers use after calibration.
CONTROLLER_CURRENT_MODEL = "current-scaled"

#: The PSD calibration's K_p as a fraction of the stability limit, and its passes (the
#: second traps every axis at that fraction of its own limit, from the first pass's fit).
PSD_KP_FRACTION = 0.3
PSD_PASSES = 2

#: The magnetic states the Hall-drive delivered force is measured in (the first is the
#: lab's: right after the incomplete degauss).
HALL_STATES = ("degaussed", "degaussed-trapping", "trapping")


def _m(value, unit, seed=None, true=None, stderr=None, note=None) -> dict:
    from .pipeline import _m as metric
    return metric(value, unit, seed=seed, true=true, stderr=stderr, note=note)


def calibration_files(folder, rate=1606) -> tuple[Path, Path]:
    """(current-model file, Hall-model file) for ``rate`` inside ``folder``."""
    folder = Path(folder)
    main = folder / (CAL_FILE if int(round(rate)) == 1606 else
                     RATE_FILE.format(rate=int(round(rate))))
    return main, folder / HALL_FILE


def load_settings(folder, rate=1606) -> TrapSettings:
    """TrapSettings from the calibration files in ``folder`` (None or no files: nominal
    priors at ``rate``)."""
    if folder is None:
        return TrapSettings.nominal(rate)
    from ..calibration import Calibration
    main, hall = calibration_files(folder, rate)
    if not main.exists():
        return TrapSettings.nominal(rate)
    return TrapSettings.from_calibration(Calibration.load(main),
                                         Calibration.load(hall) if hall.exists() else None)


def _calibration(fit, settings, psd_run, seed, sources, remanence=None):
    from ..calibration import Calibration
    d = np.atleast_1d(psd_run.fit.drag.stderr)
    notes = ("magprobe run: PSD at a low K_p (drag, delay), force model from steered water "
             "circles")
    i_r = None
    if remanence is not None:
        i_r = np.mean(np.asarray(remanence, dtype=float), axis=0)
        notes += ("; fitted on I + I_r, I_r the runs' remanence as equivalent currents "
                  f"(Hall sensors): {remanence} A; remanence_current: their mean")
    return Calibration.from_fit(fit, drag=settings.drag, loop_delay=settings.delay,
                                seed=seed, sources=sources, drag_stderr=d, notes=notes,
                                remanence_current=i_r)


def stage_calibration(ctx):
    """PSD → drag and delay; steered motion → force models; write the calibration files."""
    from .calibration_studies import psd_settings, water_circles_study
    from .common import spawn_seeds
    s16, s2, s_ii, _s_del = spawn_seeds(ctx.seed + 23, 4)   # the 4th: stage_delivered
    out = Path(ctx.calibration_dir or ctx.out)
    out.mkdir(parents=True, exist_ok=True)
    # two passes: the second traps every axis at the same fraction of its own limit
    set16, run16 = psd_settings(ctx.twin(1606), seed=s16, duration=10.0 if ctx.quick else 30.0,
                                log_dir=ctx.log_dir, log_name="calibration_psd_1606Hz",
                                kp_fraction=PSD_KP_FRACTION, passes=PSD_PASSES)
    set2, run2 = psd_settings(ctx.twin(200), seed=s2, duration=30.0 if ctx.quick else 60.0,
                              log_dir=ctx.log_dir, log_name="calibration_psd_200Hz",
                              kp_fraction=PSD_KP_FRACTION, passes=PSD_PASSES)
    study = water_circles_study(ctx.twin(1606), settings=set16, quick=ctx.quick, seed=s_ii,
                                log_dir=ctx.log_dir, current_model=CONTROLLER_CURRENT_MODEL)
    sources = ["logs/water_circles_0.h5", "logs/water_circles_1.h5"]
    cur = study.controller_fit(CONTROLLER_CURRENT_MODEL)      # remanence-aware gains
    rem = study.info["remanence_current_A"]
    _calibration(cur, set16, run16, ctx.seed, sources, rem).save(
        calibration_files(out, 1606)[0])
    _calibration(study.fits["hall"], set16, run16, ctx.seed, sources).save(out / HALL_FILE)
    _calibration(cur, set2, run2, ctx.seed, sources, rem).save(
        calibration_files(out, 200)[0])
    calibrated = load_settings(out, 1606)
    metrics = {}
    for rate, st, run in ((1606, set16, run16), (200, set2, run2)):
        metrics[f"calibration.drag_{rate}"] = _m(st.drag.tolist(), "N*s/m",
                                                 true=run.twin_drag.tolist(),
                                                 stderr=np.atleast_1d(
                                                     run.fit.drag.stderr).tolist(),
                                                 note="PSD at a low K_p; true: the twin's")
        metrics[f"calibration.delay_{rate}"] = _m(st.delay, "s", true=run.twin_delay,
                                                  seed=2.9e-3 if rate == 1606 else 12e-3)
    for name, key in ((CONTROLLER_CURRENT_MODEL, "current_water"), ("hall", "hall"),
                      ("hall-langevin", "hall_langevin")):
        metrics[f"calibration.error_pN.{key}"] = _m(
            round(study.error_pN(name), 4), "pN",
            seed={"hall": 0.087}.get(key, 0.179 if key == "current_water" else None),
            note=f"{name}, water circles at 10 µm/s, two runs with reversed currents")
    metrics["calibration.error_pN.current_water_remanence"] = _m(
        round(float(cur.error_per_point * 1e12), 4), "pN",
        note=f"{CONTROLLER_CURRENT_MODEL} on I + I_r (the runs' remanence as equivalent "
             "currents from the Hall sensors): the controllers' current model")
    metrics["calibration.remanence_current_A"] = _m(
        study.info["remanence_current_A"], "A",
        note="mean remanent flux per run as equivalent coil currents (Hall sensors, "
             "offsets from two opposite degausses)")
    figs = study.figures()
    text = ("<pre>" + study.report() + "\n\n" + calibrated.source + ": drag "
            f"{np.round(calibrated.drag, 12).tolist()} N·s/m, delay {calibrated.delay:.4g} s"
            f" (1606 Hz); files {CAL_FILE}, {HALL_FILE}, "
            f"{RATE_FILE.format(rate=200)}</pre>")
    return metrics, {"title": "Calibration from the twin's data (PSD, steered motion; "
                              "seed Ch. 4.4.2)", "figures": figs, "text": text}


def stage_delivered(ctx):
    """Delivered / commanded force and PSD stiffness per direction with the nominal and
    the calibration stage's models, in each magnetic state and drive (the
    ``calibration.delivered_ratio_*`` and ``calibration.stiffness_ratio_*`` metrics).
    Needs the calibration stage's files; nothing else waits for it, so it runs beside
    the other experiments."""
    from .common import spawn_seeds
    from .delivered import delivered_vs_commanded
    s_del = spawn_seeds(ctx.seed + 23, 4)[3]            # the calibration stage's 4th
    calibrated = load_settings(Path(ctx.calibration_dir or ctx.out), 1606)
    comp = delivered_vs_commanded(ctx.twin(1606), {"nominal": TrapSettings.nominal(1606),
                                                   "calibrated": calibrated},
                                  psd_duration=10.0 if ctx.quick else 30.0, seed=s_del,
                                  log_dir=ctx.log_dir,
                                  other_states=("degaussed", "degaussed-trapping"),
                                  hall_states=HALL_STATES,
                                  psd_states=("degaussed", "hall-degaussed"))
    metrics = {}
    state_notes = {
        "trapping": "the state the PSD and trapping stages run in — never-magnetised "
                    "poles (a fresh twin, no degauss; on hardware: a complete degauss) — "
                    "then a 1.5 s trap at the centre with the same controller (K_p 0.45 "
                    "of its limit) before each command; after the lab's incomplete "
                    "degauss see delivered_ratio_calibrated_degaussed_trapping (current "
                    "drive) and delivered_ratio_calibrated_hall_degaussed (Hall drive)",
        "degaussed": "right after the default incomplete degauss (bead pinned)",
        "degaussed-trapping": "after the default degauss and a 1.5 s trap at the centre "
                              "(the steering runs also start after a degauss; the "
                              "trap does not undo its remanence)"}

    def _delivered(d, label, state, drive="current"):
        rem = float(np.max(np.abs(d.remanence)))
        how = ("current drive (no controller feeds the remanence forward: "
               "TrapSettings.feed_forward measured worse)" if drive == "current" else
               "Hall drive: the Hall model's set-points on the Hall inner loop, which "
               "reads the pole flux and so the remanence (the pre-trap, if any, in "
               "current drive)")
        return _m(dict(zip(d.directions, np.round(d.ratio, 4).tolist(), strict=True)), "",
                  note=f"delivered/commanded force at the centre, {d.force * 1e12:g} pN, "
                       f"{label} {drive}-input controller model (twin truth scores it), "
                       f"{how}, {state_notes[state]}; Hall-read remanence max {rem:.3f} A; "
                       f"max |ratio − 1| {d.max_deviation:.4f} (goal ≤ 0.05)")
    for label, key in (("nominal", "nominal"), ("calibrated", "calibrated")):
        metrics[f"calibration.delivered_ratio_{key}"] = _delivered(comp.forces[label], label,
                                                                   "trapping")
        metrics[f"calibration.stiffness_ratio_{key}"] = _m(
            np.round(comp.stiffness_ratio[label], 4).tolist(), "",
            stderr=np.round(comp.stiffness_stderr[label], 4).tolist(),
            note="PSD-fitted / commanded K_p per axis, current drive, never-magnetised "
                 "poles (the PSD stage's state)")
    psd_notes = {"degaussed": "current drive, after the default incomplete degauss",
                 "hall-degaussed": "Hall drive (the Hall model on the Hall inner loop), "
                                   "after the default incomplete degauss"}
    for state, forces in comp.stiffness_states.items():
        for label, (r, e) in forces.items():
            metrics[f"calibration.stiffness_ratio_{label}_{state.replace('-', '_')}"] = _m(
                np.round(r, 4).tolist(), "", stderr=np.round(e, 4).tolist(),
                note=f"PSD-fitted / commanded K_p per axis, {label} models, "
                     f"{psd_notes[state]} (the PSD stage itself: never-magnetised poles, "
                     "current drive)")
    for state in comp.other_states:
        metrics[f"calibration.delivered_ratio_calibrated_{state.replace('-', '_')}"] = \
            _delivered(comp.other_states[state]["calibrated"], "calibrated", state)
    for state, forces in comp.hall.items():
        tail = "" if state == "trapping" else "_" + state.replace("-", "_")
        for label in forces:
            metrics[f"calibration.delivered_ratio_{label}_hall{tail}"] = _delivered(
                forces[label], label, state, drive="Hall")
    figs = [(comp.plot(), "Delivered / commanded force per direction (bars: current "
                          "drive in the trapping state; open markers: after the degauss, "
                          "and after the degauss and a trap; crosses: the Hall model on "
                          "the Hall loop, per state) and PSD-fitted / commanded stiffness "
                          "per axis (bars: the PSD stage's state; open markers: after the "
                          "degauss, current and Hall drive): nominal and calibrated "
                          "models (grey: ±5 %)")]
    text = (f"Models: nominal priors and {calibrated.source} (the calibration stage's "
            f"files {CAL_FILE}, {HALL_FILE}); the twin's truth only scores the force and "
            "stiffness delivered.")
    return metrics, {"title": "Delivered vs commanded force and stiffness (calibrated "
                              "models, per magnetic state and drive)", "figures": figs,
                     "text": text}


def stage_calibration_studies(ctx):
    """The seed's studies (i), (iii), (iv) and the flux-matrix identification."""
    from .calibration_studies import glycerol_lines_study, large_force_study, prediction_study
    from .common import spawn_seeds
    s1, s3, s4, s5 = spawn_seeds(ctx.seed + 29, 4)
    lines = glycerol_lines_study(quick=ctx.quick, seed=s1, log_dir=ctx.log_dir)
    large = large_force_study(quick=ctx.quick, seed=s3, log_dir=ctx.log_dir)
    pred = prediction_study(large.fits, large.settings, quick=ctx.quick, seed=s4,
                            log_dir=ctx.log_dir)
    from .calibration_studies import SEED_ERROR_PN
    metrics = {}
    for name in lines.fits:
        key = name.replace("-", "_")
        metrics[f"calibration.error_pN.{key}"] = _m(
            round(lines.error_pN(name), 4), "pN", seed=SEED_ERROR_PN["lines"].get(name),
            note="glycerol, lines at 6.5 µm/s, field "
                 f"{lines.info['field_G_median']:.0f} G median")
    metrics["calibration.error_pN.hall_linear_large"] = _m(
        round(large.error_pN("hall"), 4), "pN", seed=2.83,
        note=f"glycerol, fields to {large.info['field_G_p99']:.0f} G (99th percentile)")
    metrics["calibration.error_pN.hall_langevin_large"] = _m(
        round(large.error_pN("hall-langevin"), 4), "pN", seed=1.58)
    metrics["calibration.error_pN.prediction_hall"] = _m(
        round(pred.prediction_pN("hall-langevin"), 4), "pN",
        note="Langevin-Hall model of the large-force study on the held-out path")
    metrics["calibration.error_pN.prediction_hall_linear"] = _m(
        round(pred.prediction_pN("hall"), 4), "pN")
    for st in (lines, large, pred):
        for check, (ok, _text) in st.checks.items():
            metrics[f"calibration.check.{_slug(check)}"] = _m(bool(ok), "")
    metrics["calibration.flux_matrix_max_error"] = _flux_matrix(ctx, s5)
    figs = []
    for st in (lines, large, pred):
        figs += st.figures()
    text = "<pre>" + "\n\n".join(st.report() for st in (lines, large, pred)) + "</pre>"
    return metrics, {"title": "The seed's calibration studies on the twin (Ch. 2.5, "
                              "4.6.3–4.6.4)", "figures": figs, "text": text}


def _slug(text) -> str:
    keep = "".join(c if c.isalnum() else "_" for c in text.lower())
    return "_".join(p for p in keep.split("_") if p)


def _flux_matrix(ctx, seed):
    """Flux-matrix identification on the twin (hysteresis on): max |K̂_I − K_I|."""
    from ..calibration.fluxmatrix import identify_flux_matrix
    from ..twin import Twin
    from .twin_truth import twin_truth_model
    plant = Twin(ctx.twin(1606), seed=seed)
    plant.degauss()
    fit = identify_flux_matrix(plant, amplitude=0.3, frequency=20.0,
                               cycles=2 if ctx.quick else 3)
    k_true = twin_truth_model(plant).actuator.flux_matrix
    return _m(round(fit.max_error(k_true), 5), "",
              note="max |K̂_I − K_I| over the 36 entries (measurement-coil EMFs, 20 Hz, "
                   "0.3 A, twin with hysteresis; the twin's K_I scores it)")
