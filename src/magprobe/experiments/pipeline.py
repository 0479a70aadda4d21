"""``magprobe run``: the seed's story on the digital twin, stage by stage.

Each stage is a function ``stage(ctx) -> (metrics, section)`` where ``metrics`` is a
flat dict of headline numbers (``{"value", "unit", "seed"?, "true"?, "stderr"?,
"note"?}``) and ``section`` a report section (title, text, figures).  Stages run in
worker processes (two cores: two at a time), each writes its HDF5 logs under
``OUT/logs``; the parent gathers the numbers into ``metrics.json`` and the figures
into a self-contained ``index.html``.
"""

from __future__ import annotations

import functools
import json
import os
import time
import types
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class RunContext:
    """Settings shared by the stages."""

    out: str
    seed: int = 0
    quick: bool = False
    actuator_path: str | None = None
    progress: bool = True
    #: Folder holding the calibration stage's files (calibration.toml, …); None: the
    #: experiments use nominal priors.
    calibration_dir: str | None = None
    #: Where a worker sends ``(stage, simulated seconds so far)`` (a Manager queue or any
    #: object with ``put``); None: no stage bars.
    progress_queue: object = None

    @property
    def log_dir(self) -> str:
        return str(Path(self.out) / "logs")

    def settings(self, rate=1606):
        """The controller's TrapSettings at ``rate``: from the calibration stage's files
        when there are any, else nominal priors (never the twin's truth)."""
        from .stage_calibration import load_settings
        return load_settings(self.calibration_dir, rate)

    def twin(self, rate=1606):
        """The twin configuration of the seed's setup at ``rate`` (Hz)."""
        from ..actuator import Actuator
        from ..twin import TwinConfig
        cfg = TwinConfig.seed_1606() if rate == 1606 else TwinConfig.seed_200()
        if self.actuator_path:
            cfg = cfg.replace(actuator=Actuator.load(self.actuator_path))
        return cfg


#: ``seed_note`` for metrics without a seed value (the report shows it in the seed column).
NOT_IN_SEED = "not in the seed"
TWIN_ONLY = "twin-only (needs the twin's truth)"


def _m(value, unit, seed=None, true=None, stderr=None, note=None, seed_note=None) -> dict:
    """A headline metric: ``value`` in ``unit`` ("1": dimensionless), the seed's value
    where the dissertation reports one, otherwise ``seed_note`` saying why not."""
    out = {"value": value, "unit": unit}
    for k, v in (("seed", seed), ("seed_note", seed_note), ("true", true),
                 ("stderr", stderr), ("note", note)):
        if v is not None:
            out[k] = v
    return out


#: The seed's definition of each compared quantity and what the twin does (stated once in
#: the report, under the table).
DEFINITIONS = {
    "Brownian std (trapping, stabilization)":
        "Seed (Ch. 3, Fig. 3.16–3.17): standard deviation of the measured bead position "
        "per camera axis (x, y, z of the camera frame) while the P controller holds it, "
        "one 20 s window per K_p. The twin reports the same: std of its camera "
        "measurement (noise and exposure included) in the camera frame, minimum over the "
        "K_p sweep. The twin models Langevin motion, loop delay, camera noise; it does "
        "not model stage drift, bead-size spread or slow thermal drift.",
    "tracking error":
        "Seed (Ch. 3, Fig. 3.12–3.14): 'standard deviation of the tracking error' per "
        "axis along the 5 µm/s circles. Two twin readings are shown: "
        "<code>error_std</code> (std about the mean error, true position) and "
        "<code>error_rms</code> (RMS about the desired path, steady offsets included). "
        "The seed's values are listed beside both; the twin reproduces the seed's "
        "ordering (constant constraints worse than optimal) only for the RMS about the "
        "path, so the seed's number probably includes the path-following offset. The twin "
        "has the model mismatch (nominal vs measured-like K_I, charge bias) but no "
        "hysteresis drift over the 8 min paths and no camera calibration error.",
    "PSD fit":
        "Seed (Eq. 3.8, Fig. 3.15): the position power spectrum of the trapped bead per "
        "camera axis fitted with the delayed-feedback model; drag and delay as fitted. "
        "The twin's 'true' column is its own γ and τ_D.",
    "Hall rise time":
        "Seed (Ch. 4): 10–90 % rise of the Hall voltage after a set-point step of the "
        "inner loop. The twin steps all poles at once and reports each.",
}


def _nm(a):
    return np.round(np.asarray(a, dtype=float) * 1e9, 2).tolist()


def _fill_units_and_seed_notes(metrics):
    """Every metric gets a unit ("1" for a dimensionless number) and, without a seed
    value, a ``seed_note`` (default: not in the seed) — for stages built elsewhere."""
    for m in metrics.values():
        if not m.get("unit"):
            m["unit"] = "1"
        if "seed" not in m and "seed_note" not in m:
            m["seed_note"] = NOT_IN_SEED
    return metrics


# ----------------------------------------------------------------------------- stages

def model_metrics(ctx: RunContext):
    """The models stage's headline numbers (no figures), and the force model they use."""
    from ..actuator import Actuator
    from ..allocation import OptimalAllocator
    from ..bead import Bead
    from ..force import ForceModel
    act = Actuator.load(ctx.actuator_path) if ctx.actuator_path else Actuator.hexapole()
    model = ForceModel(act, Bead.m450())
    u1 = np.array([1.0, 0, 0, 0, 0, 0])
    b = model.field(np.zeros(3), u1)
    f = model.force(np.zeros(3), u1)
    alloc = OptimalAllocator(model)
    i_x = alloc.solve(np.zeros(3), np.array([10e-12, 0, 0]))
    i_d = alloc.solve(np.zeros(3), 10e-12 * np.ones(3) / np.sqrt(3))
    metrics = {
        "model.absB_G_coil1_1A": _m(float(np.linalg.norm(b) * 1e4), "G", seed=109.0,
                                    note="nominal K_I, b = 0, centre"),
        "model.Fx_pN_coil1_1A": _m(float(f[0] * 1e12), "pN", seed=30.0,
                                   note="linear M-450 bead (docs/physics.md)"),
        "allocation.norm_A_10pN_x": _m(float(np.linalg.norm(i_x)), "A", seed=0.520,
                                       note="optimal at the centre (docs/physics.md)"),
        "allocation.norm_A_10pN_111": _m(float(np.linalg.norm(i_d)), "A", seed=0.685,
                                         note="optimal at the centre, (1, 1, 1)/√3"),
    }
    return metrics, model


def stage_models(ctx: RunContext):
    """Field/force magnitudes at the centre and the allocation figures."""
    metrics, model = model_metrics(ctx)
    from ..report.allocation_figures import fig_currents_vs_orientation, fig_envelopes
    figures = [
        (fig_currents_vs_orientation(model), "Currents per force orientation at the centre "
                                             "(10 pN): optimal vs constant constraints "
                                             "(Fig. 2.8/2.9)"),
        (fig_envelopes(model, n_directions=24 if ctx.quick else 72,
                       infinity=not ctx.quick),
         "Force envelopes under the current limit at 0, 20, 40 µm, 3 A and 1.5 A: "
         "constant constraints, 2-norm optimal, ∞-norm optimal (Fig. 2.21/3.6)"),
    ]
    return metrics, {"title": "Models and allocation", "figures": figures,
                     "text": "Point-charge field model of the hexapole (ρ = 900 µm), "
                             "current-based force model and the exact minimum-norm "
                             "allocation."}


def _trapping(ctx: RunContext, rate):
    from .trapping import SEED_STD_NM, trapping_sweep
    dur = 6.0 if ctx.quick else 20.0
    fr = (0.3, 0.48, 0.65, 1.3) if ctx.quick else None
    kw = {} if fr is None else {"fractions": fr}
    sw = trapping_sweep(ctx.twin(rate), duration=dur, seed=ctx.seed + rate,
                        log_dir=ctx.log_dir, progress=ctx.progress,
                        settings=ctx.settings(rate), **kw)
    above = np.any(sw.true_fractions > 1.0, axis=1)      # scored against the twin's truth
    metrics = {
        f"trapping.std_nm_{rate}": _m(_nm(sw.min_std), "nm", seed=list(SEED_STD_NM[rate]),
                                      note="per axis (x, y, z of the camera), minimum over "
                                           "the K_p sweep, measured position"),
        f"trapping.theory_std_nm_{rate}": _m(_nm(sw.theory_min_std), "nm",
                                             seed_note="theory on the twin's γ and τ_D",
                                             note="Eq. 3.8 optimum for the twin's γ and τ_D"),
        f"trapping.delay_ms_{rate}": _m(sw.settings["delay_s"] * 1e3, "ms",
                                        seed=2.9 if rate == 1606 else 12.0,
                                        true=round(sw.delay * 1e3, 4),
                                        note=f"τ̂_D the controller used "
                                             f"({sw.settings['source']}); true: the twin's"),
        f"trapping.unstable_above_limit_{rate}": _m(
            bool(not np.any(sw.stable[above])) if np.any(above) else None, "bool",
            seed_note="seed: unstable above the limit (Fig. 3.17), no number",
            note="every K_p above the twin's true πγ/(2τ_D) on some axis went "
                 "unstable (None: none was tried)"),
        f"trapping.oscillating_fractions_{rate}": _m(
            sw.fractions[sw.oscillating].tolist(), "1",
            seed_note="seed: unstable above the limit (Fig. 3.17), no number",
            note="K_p fractions of πγ̂/(2τ̂_D) where the safety monitor's oscillation "
                 "detector fired (replayed on the recorded error)"),
    }
    return sw, metrics


def stage_trapping(ctx: RunContext):
    from ..report.figures import trapping_sweep_figure
    from .trapping import SEED_STD_NM
    sw16, m16 = _trapping(ctx, 1606)
    sw2, m2 = _trapping(ctx, 200)
    metrics = {**m16, **m2}
    ratio = (sw2.min_std / sw16.min_std)
    theory_ratio = sw2.theory_min_std / sw16.theory_min_std
    metrics["trapping.ratio_200_to_1606"] = _m(np.round(ratio, 3).tolist(), "1",
                                               true=np.round(theory_ratio, 3).tolist(),
                                               seed=np.round(np.array(SEED_STD_NM[200])
                                                             / np.array(SEED_STD_NM[1606]),
                                                             3).tolist(),
                                               note="'true': the theory's ratio")
    fig = trapping_sweep_figure([sw16, sw2], SEED_STD_NM)
    return metrics, {"title": "Trapping: Brownian std vs K_p (Fig. 3.16–3.17)",
                     "figures": [(fig, "Brownian standard deviation against K_p at 1606 Hz "
                                       "and 200 Hz; crosses: runs beyond the stability "
                                       "limit")],
                     "text": "P control with feedback linearization (the calibrated "
                             "model, optimal allocator) on the twin; K_p as fractions of "
                             "πγ̂/(2τ̂_D) from the calibration stage; the Eq. 3.8 theory "
                             "(the score) uses the twin's true drag and loop delay."}


def stage_psd(ctx: RunContext):
    from .psd_run import psd_calibration_run
    run = psd_calibration_run(ctx.twin(1606), duration=20.0 if ctx.quick else 60.0,
                              seed=ctx.seed + 7, log_dir=ctx.log_dir, progress=ctx.progress,
                              settings=ctx.settings(1606))
    fit = run.fit
    rel = run.relative_errors()

    def vals(q):
        return np.atleast_1d(q.value).tolist()

    def errs(q):
        return np.atleast_1d(q.stderr).tolist()

    metrics = {
        "psd.stiffness": _m(vals(fit.stiffness), "N/m", true=run.commanded_stiffness.tolist(),
                            stderr=errs(fit.stiffness),
                            seed_note="seed fits γ and τ_D; K_p is the set gain",
                            note="true: the commanded K_p (delivered = commanded only for "
                                 "an exact model)"),
        "psd.drag": _m(vals(fit.drag), "N*s/m", true=run.twin_drag.tolist(),
                       stderr=errs(fit.drag), seed=[3.71e-8, 3.71e-8, 6.43e-8]),
        "psd.delay": _m(vals(fit.delay), "s", true=run.twin_delay, stderr=errs(fit.delay),
                        seed=2.9e-3),
        "psd.max_relative_error": _m(float(max(np.max(np.abs(v)) for v in rel.values())),
                                     "1", seed_note=TWIN_ONLY,
                                     note="largest |fit/reference − 1| over K_p (vs "
                                          "commanded), γ, τ_D (vs the twin's truth), axes"),
    }
    figs = [(fit.plot(), "Position PSD of the trapped bead (1606 Hz) and the fitted model")]
    return metrics, {"title": "PSD calibration (Eq. 3.8, Fig. 3.15)", "figures": figs,
                     "text": "<pre>" + fit.report() + "</pre>"}


def stage_tracking(ctx: RunContext):
    from ..report.figures import tracking_figure
    from .tracking import SEED_TRACKING_STD_NM, tracking_experiment
    comp = tracking_experiment(ctx.twin(1606), seed=ctx.seed + 11, quick=ctx.quick,
                               log_dir=ctx.log_dir, progress=ctx.progress,
                               settings=ctx.settings(1606))
    metrics = {}
    for k in ("optimal", "constant"):
        std, mean = np.asarray(comp.error_std[k]), np.asarray(comp.error_mean[k])
        metrics[f"tracking.error_std_nm_{k}"] = _m(_nm(std), "nm",
                                                   seed=list(SEED_TRACKING_STD_NM[k]),
                                                   note="per axis, true position, about "
                                                        "the mean error (see definitions)")
        metrics[f"tracking.error_rms_nm_{k}"] = _m(_nm(np.sqrt(std**2 + mean**2)), "nm",
                                                   seed=list(SEED_TRACKING_STD_NM[k]),
                                                   note="per axis, about the desired path "
                                                        "(steady offsets included)")
        metrics[f"tracking.error_mean_nm_{k}"] = _m(_nm(mean), "nm",
                                                    seed_note=NOT_IN_SEED,
                                                    note="steady offset per axis")
        metrics[f"tracking.current_norm_A_{k}"] = _m(round(comp.current_norm[k], 4), "A",
                                                     seed_note="seed: figure only "
                                                               "(Fig. 3.14), no number",
                                                     note="mean |I| over the path")
    return metrics, {"title": "3-D tracking: optimal vs constant constraints (Fig. 3.12–3.14)",
                     "figures": [(tracking_figure(comp), "Path, tracking error and coil "
                                                         "currents per allocator")],
                     "text": "Circles at 5 µm/s (40 µm in three xy planes, 10 µm in yz and "
                             "xz), the same seeded twin for both allocators."}


def stage_stabilization(ctx: RunContext):
    from ..report.figures import stabilization_figure
    from .tracking import stabilization_experiment
    # the seed dwelt 10 s and analysed 7 s per point (the default run); quick: 1.5 s / 1 s
    dwell, analysed = (1.5, 1.0) if ctx.quick else (10.0, 7.0)
    side, layers = (3, 1) if ctx.quick else (5, 3)
    comp = stabilization_experiment(ctx.twin(1606), dwell=dwell, analysed=analysed,
                                    side=side, layers=layers, seed=ctx.seed + 13,
                                    log_dir=ctx.log_dir, progress=ctx.progress,
                                    settings=ctx.settings(1606))
    metrics = {}
    for k in ("optimal", "constant"):
        metrics[f"stabilization.brownian_std_nm_{k}"] = _m(
            _nm(comp.error_std[k]), "nm",
            seed_note="seed: per-point map only (Fig. 3.8–3.9), no mean",
            note=f"mean over {side}×{side}×{layers} points, "
                                               f"last {analysed:g} s of {dwell:g} s dwells")
        metrics[f"stabilization.current_norm_A_{k}"] = _m(
            round(comp.current_norm[k], 4), "A", seed_note="seed: figure only, no number",
            note="mean |I| over the dwells")
    return metrics, {"title": "Stabilization grid (Fig. 3.8–3.9)",
                     "figures": [(stabilization_figure(comp), "Brownian std per grid point "
                                                              "and current norms")],
                     "text": f"{side}×{side} points in {layers} layer(s), 10 µm apart, 5 µm/s "
                             f"moves, {dwell:g} s dwells of which the last {analysed:g} s "
                             f"are analysed (the seed: 5×5×3, 10 s and 7 s)."}


def stage_hall(ctx: RunContext):
    from ..report.figures import hall_figure, hall_step_figure
    from .hall import hall_step_response, hall_vs_current_trapping
    step = hall_step_response(ctx.twin(1606), seed=ctx.seed + 19)
    comp = hall_vs_current_trapping(ctx.twin(1606), dwell=2.0 if ctx.quick else 3.0,
                                    seed=ctx.seed + 17, log_dir=ctx.log_dir,
                                    progress=ctx.progress, settings=ctx.settings(1606))
    off = comp.mean_offset_nm
    rem = float(np.max(np.abs(comp.remanent_flux)) / comp.full_scale_flux)
    metrics = {
        "hall.steady_error_nm_current_drive": _m(round(off["current"], 2), "nm",
                                                 seed_note="seed: qualitative (Fig. 4.25)",
                                                 note="mean |offset| over the set-points "
                                                      "after magnetizing the iron"),
        "hall.steady_error_nm_hall_loop": _m(round(off["hall"], 2), "nm",
                                             seed_note="seed: qualitative (Fig. 4.26)",
                                             note="the same, Hall voltages driven"),
        "hall.remanence_fraction_of_full_scale": _m(round(rem, 4), "1", seed_note=TWIN_ONLY,
                                                    note="largest |remanent flux| over "
                                                         "the full-scale flux"),
        "hall.rise_time_ms": _m(np.round(step.rise_time * 1e3, 3).tolist(), "ms", seed=0.32,
                                note="10–90 %, per pole, all set-points stepped at once"),
    }
    return metrics, {"title": "Hall inner loop under hysteresis (Fig. 4.23–4.26)",
                     "figures": [(hall_step_figure(step), "Step responses of the Hall inner "
                                                          "loop"),
                                 (hall_figure(comp), "Trapping error with current drive and "
                                                     "with the Hall inner loop")],
                     "text": "Remanence biases the current-driven trap; driving the Hall "
                             "voltages removes the offset. The current drive's smoothed "
                             "error sits on a plateau between set-point changes: that "
                             "plateau is the remanence-induced steady offset "
                             "(<code>hall.steady_error_nm_current_drive</code>); the Hall "
                             "loop's stays at the Brownian residue of the 1 s average."}


def stage_estimation(ctx: RunContext):
    from .stage_estimation import stage_estimation as run
    return run(ctx)


def stage_scanning(ctx: RunContext):
    from .stage_scanning import stage_scanning as run
    return run(ctx)


def stage_stability_map(ctx: RunContext):
    from .stage_sweep import stage_stability_map as run
    return run(ctx)


def stage_calibration(ctx: RunContext):
    from .stage_calibration import stage_calibration as run
    return run(ctx)


def stage_delivered(ctx: RunContext):
    from .stage_calibration import stage_delivered as run
    return run(ctx)


def stage_calibration_studies(ctx: RunContext):
    from .stage_calibration import stage_calibration_studies as run
    return run(ctx)


STAGES = {"calibration": stage_calibration, "delivered": stage_delivered,
          "models": stage_models,
          "trapping": stage_trapping, "psd": stage_psd, "tracking": stage_tracking,
          "stabilization": stage_stabilization, "hall": stage_hall,
          "calibration_studies": stage_calibration_studies, "estimation": stage_estimation,
          "stability_map": stage_stability_map, "scanning": stage_scanning}
#: What a stage needs finished first (when it is part of the run): the stages that load
#: the calibration stage's files (``ctx.settings``).  models, calibration_studies and
#: stability_map need nothing and run beside the calibration.
NEEDS = {n: ("calibration",) for n in ("delivered", "trapping", "psd", "tracking",
                                       "stabilization", "hall", "estimation", "scanning")}


def stage_order(names, quick=False) -> list:
    """The order in which free workers take ``names``: a stage others wait on first,
    then the longest first by the stage's CPU cost model
    (:data:`~magprobe.experiments.stage_costs.STAGE_COSTS`; no entry: last), so that the
    workers finish at about the same time (the report keeps the order of STAGES)."""
    from .stage_costs import STAGE_COSTS
    names = list(names)

    def key(n):
        blocks = any(n in NEEDS.get(m, ()) for m in names)
        cost = STAGE_COSTS.get((n, bool(quick)))
        return (not blocks, -(cost.total_cpu if cost else 0.0), names.index(n))
    return sorted(names, key=key)


def ready_stages(order, finished, started) -> list:
    """The stages of ``order`` not ``started`` whose needs (those in ``order``) are all
    ``finished``, in ``order``."""
    return [n for n in order if n not in started
            and all(d in finished or d not in order for d in NEEDS.get(n, ()))]


#: Files a run writes into its output folder (``--force`` removes them, and ``logs/*.h5``).
OWNED_FILES = ("metrics.json", "index.html", "run.json", "calibration.toml",
               "calibration_hall.toml", "calibration_200Hz.toml")


class StageInterrupted(BaseException):
    """Raised inside a stage (parent or worker) when the run gets SIGINT/SIGTERM.

    A BaseException, like KeyboardInterrupt, so that stage code does not swallow it; the
    ``with RunLog.create(...)`` blocks it unwinds mark their logs ``interrupted``.
    ``args = (signum, started)``: ``started`` is False when the stage never began.
    """


class RunInterrupted(KeyboardInterrupt):
    """``run_all`` was stopped by a signal; partial ``metrics.json`` and report written.

    Attributes: ``signum``, ``metrics`` (the partial metrics), ``finished``,
    ``interrupted`` and ``not_run`` (stage names), ``out``.
    """

    def __init__(self, signum, metrics, finished, interrupted, not_run, out):
        import signal as _signal
        self.signum, self.metrics, self.out = int(signum), metrics, str(out)
        self.finished, self.interrupted, self.not_run = finished, interrupted, not_run
        name = _signal.Signals(self.signum).name
        super().__init__(f"interrupted by {name}: wrote a partial report to {self.out} "
                         f"(finished: {', '.join(finished) or 'none'}; interrupted: "
                         f"{', '.join(interrupted) or 'none'}; not run: "
                         f"{', '.join(not_run) or 'none'})")

    def __reduce__(self):
        return (type(self), (self.signum, self.metrics, self.finished, self.interrupted,
                             self.not_run, self.out))


# one per process: the signal seen (0: none) and whether a stage is running here
_STOP = {"signum": 0, "in_stage": False}


#: Seconds between re-raises while a stage has not unwound yet (a raise inside a C
#: callback, e.g. numba's compiler, is swallowed: the stage would otherwise run on).
_RERAISE = 0.25


def _on_signal(signum, frame):
    """SIGINT/SIGTERM: remember it; inside a stage, unwind it.  SIGALRM (armed here)
    repeats the raise until the stage is gone."""
    import signal
    if signum == signal.SIGALRM:
        if _STOP["signum"] and _STOP["in_stage"]:
            raise StageInterrupted(_STOP["signum"], True)
        return
    first = not _STOP["signum"]
    _STOP["signum"] = signum
    if first and _STOP["in_stage"]:
        signal.setitimer(signal.ITIMER_REAL, _RERAISE, _RERAISE)
        raise StageInterrupted(signum, True)


def _ignore_sigint():
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_init():
    """Pool initializer: the parent forwards SIGTERM; a terminal's SIGINT is ignored here
    (it reaches the whole process group, and the parent decides)."""
    import signal
    _STOP.update(signum=0, in_stage=False)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGALRM, _on_signal)


#: Simulated seconds each stage covers (its loops' planned durations; counted by
#: ``run.json``'s ``stage_sim_seconds`` on a seed-0 run), ``(stage, quick) -> s``: the
#: totals of the per-stage bars (no entry: a bar without a total or ETA).
STAGE_SIM_SECONDS = {
    ("trapping", True): 52.0, ("psd", True): 20.5, ("tracking", True): 116.258,
    ("stabilization", True): 70.314, ("hall", True): 18.0, ("estimation", True): 28.0,
    ("stability_map", True): 20.5, ("calibration", True): 120.529,
    ("calibration_studies", True): 139.932,
    ("trapping", False): 328.0, ("psd", False): 60.5, ("tracking", False): 331.554,
    ("stabilization", False): 1863.882, ("hall", False): 27.0, ("estimation", False): 128.5,
    ("stability_map", False): 95.507, ("calibration", False): 368.98,
    ("delivered", False): 255.0,
    ("calibration_studies", False): 447.681, ("scanning", False): 249.761,
}

#: Per-stage bar layout.  ``{total_fmt}`` (a string), not ``{total:.1f}``: tqdm passes
#: ``total=None`` for a stage without a total and once ``n`` passes ``total + 0.5``.
BAR_FORMAT = "{l_bar}{bar}| {n:.1f}/{total_fmt} sim s [{elapsed}{postfix}]"

#: Wall seconds between progress messages from a worker.
_PROGRESS_EVERY = 0.5


def _progress_sink(name, put):
    """A :mod:`magprobe.progress` sink sending ``(name, simulated s so far, CPU s so far,
    numba compile CPU s so far)`` through ``put`` at most every :data:`_PROGRESS_EVERY`
    s; ``sink.flush()`` sends the rest."""
    from ..progress import compile_cpu
    state = {"sim": 0.0, "sent": time.perf_counter(), "put": put, "cpu0": time.process_time(),
             "jit0": compile_cpu()}

    def send():
        try:
            state["put"]((name, state["sim"], time.process_time() - state["cpu0"],
                          compile_cpu() - state["jit0"]))
        except (OSError, EOFError):     # the parent's queue is gone: progress is optional
            state["put"] = lambda msg: None

    def sink(seconds):
        state["sim"] += seconds
        now = time.perf_counter()
        if now - state["sent"] >= _PROGRESS_EVERY:
            state["sent"] = now
            send()

    sink.flush = send
    sink.state = state
    return sink


def _run_stage(name, ctx):
    if _STOP["signum"]:
        raise StageInterrupted(_STOP["signum"], False)
    _STOP["in_stage"] = True
    from .. import progress as sim_progress
    sink = _progress_sink(name, ctx.progress_queue.put) if ctx.progress_queue else \
        _progress_sink(name, lambda msg: None)
    old_sink = sim_progress.set_sink(sink)
    sink.flush()                        # the parent opens this stage's bar
    try:
        import matplotlib
        matplotlib.use("Agg", force=True)
        t0 = time.perf_counter()
        metrics, section = STAGES[name](ctx)
        # figures cross the process boundary as PNG data URIs
        from ..report.html import figure_to_data_uri
        section = dict(section)
        section["images"] = [(figure_to_data_uri(f), c) for f, c in section.pop("figures", [])]
        sink.flush()
        return name, metrics, section, time.perf_counter() - t0, sink.state["sim"]
    except Exception as exc:
        if _STOP["signum"]:        # e.g. a SystemError: the raise landed in compiled code
            raise StageInterrupted(_STOP["signum"], True) from exc
        raise
    finally:
        sim_progress.set_sink(old_sink)
        _STOP["in_stage"] = False
        if _STOP["signum"]:
            import signal
            signal.setitimer(signal.ITIMER_REAL, 0)


def prepare_out(out, force=False) -> Path:
    """Make ``out`` ready for a run: create it (its parent must exist), or, when it exists
    and is not empty, refuse unless ``force`` — then remove what a run owns there
    (:data:`OWNED_FILES` and ``logs/*.h5``), nothing else."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(f"{str(out)!r} exists and is not a folder")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"the folder {str(p.parent)!r} does not exist (create it first)")
    if p.is_dir() and any(p.iterdir()):
        if not force:
            raise FileExistsError(f"{str(out)!r} exists and is not empty (pass --force to "
                                  f"replace its report, metrics and logs)")
        for name in OWNED_FILES:
            (p / name).unlink(missing_ok=True)
        logs = p / "logs"
        if logs.is_dir():
            for f in logs.glob("*.h5"):
                f.unlink()
            if not any(logs.iterdir()):
                logs.rmdir()
    p.mkdir(exist_ok=True)
    return p


class StageBars:
    """One tqdm bar per running stage, in simulated seconds (totals from
    :data:`STAGE_SIM_SECONDS`), below the run's bar, with an ETA from the stage's CPU cost
    model (:data:`~magprobe.experiments.stage_costs.STAGE_COSTS`, through
    :class:`magprobe.progress.EtaClock`; the plain rate estimate for a stage without
    one); ``eta_check`` keeps, per stage, the ETA shown once the stage had run
    :data:`ETA_CHECK_AFTER` s (and the rate estimate) and the time it then really took
    (``run.json``: the ETA's error on that run); ``trace`` the (wall, sim, CPU) samples.

    The run's ETA (:meth:`run_eta`, on ``main``, the run's bar, when set): the stages
    of ``names`` left, each running one at its clock's CPU left and each not started at
    its cost model's CPU × the run's speed so far (:meth:`prior_speed`), scheduled on
    ``workers`` workers as :func:`_run_parallel` does (:func:`magprobe.progress.makespan`),
    times the running stages' wall/CPU ratio; ``run_check`` keeps it at
    :data:`ETA_CHECK_AFTER` s into the run and, after :meth:`finish`, its error."""

    def __init__(self, quick, enabled=True, names=(), workers=1):
        self.quick, self.enabled = bool(quick), bool(enabled)
        self.bars, self.start, self.slots, self.eta_check = {}, {}, {}, {}
        self.trace, self.clocks = {}, {}
        self.names, self.workers = list(names), int(workers)
        self.finished, self.main, self.run_check = set(), None, {}
        self.eta_trace = {}         # name (or "run") -> [[elapsed s, ETA s], ...] every 5 s
        self.stage_start = {}       # name -> wall s into the run at its first message
        self.load_trace = []        # [[wall s into the run, 1-minute load average], ...]
        self.t0 = time.perf_counter()

    def update(self, name, sim, cpu=None, jit=None):
        from tqdm.auto import tqdm

        from ..progress import EtaClock
        from .stage_costs import STAGE_COSTS
        now = time.perf_counter()
        key = (name, self.quick)
        if name not in self.bars:
            slot = min(set(range(1, len(self.slots) + 2)) - set(self.slots.values()))
            self.slots[name] = slot
            self.start[name] = now
            self.stage_start[name] = round(now - self.t0, 2)
            self.clocks[name] = EtaClock(STAGE_COSTS.get(key), STAGE_SIM_SECONDS.get(key))
            self.bars[name] = tqdm(total=STAGE_SIM_SECONDS.get(key),
                                   desc=f"  {name}", unit="sim s", position=slot,
                                   leave=False, smoothing=0, mininterval=0.5,
                                   bar_format=BAR_FORMAT,
                                   disable=None if self.enabled else True)
        bar = self.bars[name]
        bar.update(sim - bar.n)
        elapsed, total = now - self.start[name], bar.total
        clock = self.clocks[name]
        clock.prior = self.prior_speed(name)
        clock.fallback_ratio = self.load_ratio(name)
        eta = clock.update(elapsed, sim, cpu, jit)
        if eta is not None:
            bar.set_postfix_str(f"ETA {eta:.0f} s", refresh=False)
        trace = self.trace.setdefault(name, [])
        if not trace or sim != trace[-1][1] or elapsed - trace[-1][0] >= 5.0:
            trace.append([round(elapsed, 2), round(sim, 4),
                          None if cpu is None else round(cpu, 2),
                          None if jit is None else round(jit, 2)])
        etas = self.eta_trace.setdefault(name, [])
        if eta is not None and (not etas or elapsed - etas[-1][0] >= 5.0):
            etas.append([round(elapsed, 1), round(eta, 1)])
        self._update_run(now)
        if (sim > 0 or eta is not None) and elapsed >= ETA_CHECK_AFTER \
                and name not in self.eta_check:
            check = {"at_s": round(elapsed, 1), "sim_s": round(sim, 3)}
            if eta is not None:
                check["eta_s"] = round(eta, 1)
            if clock.speed is not None:
                check["speed"] = round(clock.speed, 3)
            if total and sim > 0:
                check["rate_eta_s"] = round((total - sim) * elapsed / sim, 1)
            self.eta_check[name] = check

    def run_eta(self):
        """Wall seconds left of the whole run (None: no stage of ``names`` left with a
        cost model or a running clock)."""
        from ..progress import makespan
        from .stage_costs import STAGE_COSTS
        left = [n for n in self.names if n not in self.finished]
        running = [n for n in left if n in self.bars]
        rem, wpc = {}, []
        for n in left:
            if n in running:
                c = self.clocks[n]
                if c.remaining_cpu is None:
                    continue
                rem[n] = c.remaining_cpu
                if c.load_ratio() is not None:
                    wpc.append(c.load_ratio())
            elif (n, self.quick) in STAGE_COSTS:
                rem[n] = STAGE_COSTS[(n, self.quick)].total_cpu * self.prior_speed(n)
        if not rem:
            return None
        order = stage_order(left, self.quick)
        span = makespan(rem, order, self.workers, NEEDS, [n for n in running if n in rem])
        return span * (float(np.mean(wpc)) if wpc else 1.0)

    def _update_run(self, now):
        if not self.names:
            return
        eta = self.run_eta()
        if eta is None:
            return
        if self.main is not None:
            self.main.set_postfix_str(f"ETA {eta:.0f} s", refresh=False)
        at = now - self.t0
        if hasattr(os, "getloadavg") and (not self.load_trace
                                          or at - self.load_trace[-1][0] >= 5.0):
            self.load_trace.append([round(at, 1), round(os.getloadavg()[0], 2)])
        etas = self.eta_trace.setdefault("run", [])
        if not etas or at - etas[-1][0] >= 5.0:
            etas.append([round(at, 1), round(eta, 1)])
        if at >= ETA_CHECK_AFTER and not self.run_check:
            self.run_check = {"at_s": round(at, 1), "eta_s": round(eta, 1)}

    def finish(self):
        """Record the run ETA's error (call when the run ends)."""
        c = self.run_check
        if c and "actual_s" not in c:
            c["actual_s"] = round(time.perf_counter() - self.t0 - c["at_s"], 1)
            if c["actual_s"] > 0:
                c["error"] = round(c["eta_s"] / c["actual_s"] - 1, 3)

    def load_ratio(self, name) -> float:
        """The machine's wall/CPU ratio as the running stages other than ``name`` see it:
        the mean of their measurable ratios (1 when none is)."""
        rs = [c.load_ratio() for n, c in self.clocks.items()
              if n != name and n in self.bars and c.load_ratio() is not None]
        return float(sum(rs) / len(rs)) if rs else 1.0

    def prior_speed(self, name) -> float:
        """The run's speed against the cost models so far: the median k of the other
        stages that have simulated time (1 when none has)."""
        import statistics
        ks = [c.speed for n, c in self.clocks.items()
              if n != name and c.measured]
        return float(statistics.median(ks)) if ks else 1.0

    def done(self, name):
        self.finished.add(name)
        if name in self.bars:
            self.bars.pop(name).close()
            self.slots.pop(name, None)
            check = self.eta_check.get(name)
            if check is not None and "actual_s" not in check:
                actual = time.perf_counter() - self.start[name] - check["at_s"]
                check["actual_s"] = round(actual, 1)
                if "eta_s" in check and actual > 0:
                    check["error"] = round(check["eta_s"] / actual - 1, 3)
                if "rate_eta_s" in check and actual > 0:
                    check["rate_error"] = round(check["rate_eta_s"] / actual - 1, 3)

    def close(self):
        for name in list(self.bars):
            self.bars.pop(name).close()

    def drain(self, queue):
        """Apply every message waiting in ``queue`` (a Manager queue)."""
        import queue as _queue
        while True:
            try:
                self.update(*queue.get_nowait())
            except _queue.Empty:
                return


#: Seconds into a stage at which :class:`StageBars` records the ETA it shows.
ETA_CHECK_AFTER = 60.0


def _run_parallel(names, ctx, workers, collect, bars=None):
    """Run stages in a process pool, at most ``workers`` at a time, each free worker
    taking the first ready stage of :func:`stage_order` (see :data:`NEEDS`); on a
    signal stop submitting and stop the workers."""
    import signal
    from concurrent.futures import FIRST_COMPLETED, wait
    order = stage_order(names, ctx.quick)
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
        futs, finished = {}, set()
        pending, forwarded = set(), False
        try:
            while True:
                if not _STOP["signum"]:
                    for n in ready_stages(order, finished, set(futs.values()))[
                            :max(workers - len(pending), 0)]:
                        fut = pool.submit(_run_stage, n, ctx)
                        futs[fut] = n
                        pending.add(fut)
                if not pending:
                    break
                done, pending = wait(pending, timeout=0.05, return_when=FIRST_COMPLETED)
                if bars is not None and ctx.progress_queue is not None:
                    bars.drain(ctx.progress_queue)
                for fut in done:
                    collect(futs[fut], fut)
                    finished.add(futs[fut])
                if _STOP["signum"] and not forwarded:
                    forwarded = True
                    for fut in pending:
                        fut.cancel()
                    for proc in list(getattr(pool, "_processes", {}).values()):
                        try:
                            os.kill(proc.pid, signal.SIGTERM)
                        except (ProcessLookupError, OSError):
                            pass
                    pending = {f for f in pending if not f.cancelled()}
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def run_all(out="magprobe-report", seed=0, quick=False, actuator_path=None, stages=None,
            workers=None, progress=True, force=False) -> dict:
    """Run the stages and write ``OUT/metrics.json``, ``OUT/index.html``, ``OUT/run.json``.

    ``metrics.json`` depends only on the seed, the options and the code (no timings, the
    same bytes for any ``workers``); timings go to ``run.json``.  SIGINT/SIGTERM stop the
    run (queued stages are cancelled, running ones unwound in the workers, their logs
    flushed and marked ``interrupted``), a partial metrics file and report are written
    and :class:`RunInterrupted` is raised.  An existing non-empty ``out`` needs
    ``force`` (see :func:`prepare_out`).

    Returns the metrics dict.
    """
    import signal
    import threading

    from tqdm.auto import tqdm

    from .. import __version__
    from .._validation import as_int
    from ..report.html import write_metrics, write_report
    from ..results import write_text_atomic
    names = list(STAGES) if stages is None else list(stages)
    if not names:
        raise ValueError(f"stages: expected at least one name from {list(STAGES)}, got []")
    for n in names:
        if n not in STAGES:
            raise ValueError(f"stages: expected names from {list(STAGES)}, got {n!r}")
    names = list(dict.fromkeys(names))
    workers = min(2, os.cpu_count() or 1) if workers is None else as_int(workers, "workers",
                                                                          minimum=1)
    prepare_out(out, force=force)
    ctx = RunContext(out=str(out), seed=int(seed), quick=bool(quick),
                     actuator_path=actuator_path, progress=False,
                     calibration_dir=str(out))
    results, interrupted, sims = {}, [], {}
    bars = StageBars(quick, enabled=progress, names=names,
                     workers=workers if len(names) > 1 else 1)
    manager = None
    if progress and workers > 1 and len(names) > 1:
        from multiprocessing.managers import SyncManager
        manager = SyncManager()
        manager.start(_ignore_sigint)       # the parent decides on a terminal's SIGINT
        ctx.progress_queue = manager.Queue()
    elif progress:
        ctx.progress_queue = types.SimpleNamespace(put=lambda msg: bars.update(*msg))
    t0 = time.perf_counter()
    main_thread = threading.current_thread() is threading.main_thread()
    old = {}
    _STOP.update(signum=0, in_stage=False)
    if main_thread:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
            old[sig] = signal.signal(sig, _on_signal)
    try:
        with tqdm(total=len(names), desc="magprobe run", unit="stage",
                  disable=None if progress else True) as bar:
            bars.main = bar
            def collect(name, fut):
                try:
                    _, metrics, section, dt, sims[name] = fut.result()
                except StageInterrupted as exc:
                    if len(exc.args) < 2 or exc.args[1]:
                        interrupted.append(name)
                    return
                finally:
                    if ctx.progress_queue is not None and manager is not None:
                        bars.drain(ctx.progress_queue)
                    bars.done(name)
                results[name] = (metrics, section, dt)
                bar.set_postfix_str(f"{name} {dt:.0f} s")
                bar.update()

            from concurrent.futures import Future

            def run_here(n):
                fut = Future()
                queue = ctx.progress_queue
                if manager is not None:     # this process: straight to the bars, live
                    ctx.progress_queue = types.SimpleNamespace(
                        put=lambda msg: bars.update(*msg))
                try:
                    fut.set_result(_run_stage(n, ctx))
                except StageInterrupted as exc:
                    fut.set_exception(exc)
                finally:
                    ctx.progress_queue = queue
                collect(n, fut)

            if workers > 1 and len(names) > 1:
                _run_parallel(names, ctx, workers, collect, bars)
            else:
                for n in stage_order(names, quick):     # the calibration first
                    if _STOP["signum"]:
                        break
                    run_here(n)
    finally:
        bars.finish()
        bars.close()
        if manager is not None:
            manager.shutdown()
        ctx.progress_queue = None
        for sig, handler in old.items():
            signal.signal(sig, handler)
    signum = _STOP["signum"]
    _STOP["signum"] = 0
    finished = [n for n in names if n in results]
    interrupted = [n for n in names if n in interrupted]          # in STAGES order
    not_run = [n for n in names if n not in results and n not in interrupted]
    metrics = {}
    sections = []
    for n in finished:
        m, s, dt = results[n]
        metrics.update(m)
        s["text"] = (s.get("text", "") + f" <span class=note>({dt:.0f} s)</span>")
        sections.append(s)
    status = "interrupted" if signum else "complete"
    run_m = functools.partial(_m, seed_note="run setting")
    metrics["run.seed"] = run_m(int(seed), "1", note="random seed of every stream")
    metrics["run.quick"] = run_m(bool(quick), "bool")
    metrics["run.version"] = run_m(__version__, "text")
    metrics["run.status"] = run_m(status, "text", note="complete, or interrupted by a signal")
    metrics["run.stages_finished"] = run_m(finished, "text")
    if signum:
        metrics["run.stages_interrupted"] = run_m(interrupted, "text")
        metrics["run.stages_not_run"] = run_m(not_run, "text")
    _fill_units_and_seed_notes(metrics)
    write_metrics(out, metrics)
    intro = ("The seed's experiments run on magprobe's digital twin of the hexapole "
             "(measured-like K_I, charge bias, Langevin bead, hysteretic poles, delayed "
             "noisy camera). The calibration stage runs first on the twin's data (PSD "
             "at a low K_p for drag and delay, force models from steered motion) and "
             "writes calibration.toml; every later stage takes its K_p grid and its "
             "controller model from those files (nominal priors when the calibration "
             "stage was not run). The twin's truth appears only as scores. "
             f"seed = {seed}, quick = {quick}. Logs: <code>logs/*.h5</code>.")
    if signum:
        intro = (f"<b>INTERRUPTED</b> ({signal.Signals(signum).name}): finished stages: "
                 f"{', '.join(finished) or 'none'}; interrupted: "
                 f"{', '.join(interrupted) or 'none'}; not run: {', '.join(not_run) or 'none'}."
                 f" " + intro)
    write_report(out, "magprobe — the seed's story on the digital twin", metrics,
                 sections, intro, definitions=DEFINITIONS)
    write_text_atomic(Path(out) / "run.json", json.dumps(
        {"seed": seed, "quick": quick, "stages": names, "workers": workers,
         "status": status, "seconds": round(time.perf_counter() - t0, 1),
         "stage_seconds": {n: round(results[n][2], 1) for n in finished},
         "stage_sim_seconds": {n: round(sims[n], 3) for n in finished},
         "eta_check": bars.eta_check, "run_eta_check": bars.run_check,
         "eta_trace": bars.eta_trace, "stage_start_s": bars.stage_start,
         "load_trace": bars.load_trace, "stage_trace": bars.trace}, indent=2))
    if signum:
        raise RunInterrupted(signum, metrics, finished, interrupted, not_run, out)
    return metrics
