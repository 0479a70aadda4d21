"""``magprobe run``: the seed's story on the digital twin, stage by stage.

Each stage is a function ``stage(ctx) -> (metrics, section)`` where ``metrics`` is a
flat dict of headline numbers (``{"value", "unit", "seed"?, "true"?, "stderr"?,
"note"?}``) and ``section`` a report section (title, text, figures).  Stages run in
worker processes (two cores: two at a time), each writes its HDF5 logs under
``OUT/logs``; the parent gathers the numbers into ``metrics.json`` and the figures
into a self-contained ``index.html``.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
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

    @property
    def log_dir(self) -> str:
        return str(Path(self.out) / "logs")

    def twin(self, rate=1606):
        """The twin configuration of the seed's setup at ``rate`` (Hz)."""
        from ..actuator import Actuator
        from ..twin import TwinConfig
        cfg = TwinConfig.seed_1606() if rate == 1606 else TwinConfig.seed_200()
        if self.actuator_path:
            cfg = cfg.replace(actuator=Actuator.load(self.actuator_path))
        return cfg


def _m(value, unit, seed=None, true=None, stderr=None, note=None) -> dict:
    out = {"value": value, "unit": unit}
    for k, v in (("seed", seed), ("true", true), ("stderr", stderr), ("note", note)):
        if v is not None:
            out[k] = v
    return out


def _nm(a):
    return np.round(np.asarray(a, dtype=float) * 1e9, 2).tolist()


# ----------------------------------------------------------------------------- stages

def stage_models(ctx: RunContext):
    """Field/force magnitudes at the centre and the allocation figures."""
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
                                   note="linear M-450 bead (PHYSICS.md §5)"),
        "allocation.norm_A_10pN_x": _m(float(np.linalg.norm(i_x)), "A", seed=0.520,
                                       note="optimal at the centre (PHYSICS.md §6)"),
        "allocation.norm_A_10pN_111": _m(float(np.linalg.norm(i_d)), "A", seed=0.685),
    }
    from ..allocation import fig_currents_vs_orientation, fig_envelopes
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
                        log_dir=ctx.log_dir, progress=ctx.progress, **kw)
    above = sw.fractions > 1.0
    metrics = {
        f"trapping.std_nm_{rate}": _m(_nm(sw.min_std), "nm", seed=list(SEED_STD_NM[rate]),
                                      note="per axis (x, y, z of the camera), minimum over "
                                           "the K_p sweep, measured position"),
        f"trapping.theory_std_nm_{rate}": _m(_nm(sw.theory_min_std), "nm",
                                             note="Eq. 3.8 optimum for the twin's γ and τ_D"),
        f"trapping.delay_ms_{rate}": _m(sw.delay * 1e3, "ms",
                                        seed=2.9 if rate == 1606 else 12.0,
                                        note="twin's effective loop delay τ_D"),
        f"trapping.unstable_above_limit_{rate}": _m(
            bool(not np.any(sw.stable[above])) if np.any(above) else None, "",
            note="every K_p above πγ/(2τ_D) went unstable (None: none was tried)"),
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
    metrics["trapping.ratio_200_to_1606"] = _m(np.round(ratio, 3).tolist(), "",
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
                     "text": "P control with feedback linearization (nominal model, "
                             "optimal allocator) on the twin; the Eq. 3.8 theory uses "
                             "the twin's drag and loop delay."}


def stage_psd(ctx: RunContext):
    from .psd_run import psd_calibration_run
    run = psd_calibration_run(ctx.twin(1606), duration=20.0 if ctx.quick else 60.0,
                              seed=ctx.seed + 7, log_dir=ctx.log_dir, progress=ctx.progress)
    fit = run.fit
    rel = run.relative_errors()

    def vals(q):
        return np.atleast_1d(q.value).tolist()

    def errs(q):
        return np.atleast_1d(q.stderr).tolist()

    metrics = {
        "psd.stiffness": _m(vals(fit.stiffness), "N/m", true=run.true_stiffness.tolist(),
                            stderr=errs(fit.stiffness)),
        "psd.drag": _m(vals(fit.drag), "N*s/m", true=run.true_drag.tolist(),
                       stderr=errs(fit.drag), seed=[3.71e-8, 3.71e-8, 6.43e-8]),
        "psd.delay": _m(vals(fit.delay), "s", true=run.true_delay, stderr=errs(fit.delay),
                        seed=2.9e-3),
        "psd.max_relative_error": _m(float(max(np.max(np.abs(v)) for v in rel.values())), "",
                                     note="largest |fit/true − 1| over K_p, γ, τ_D and axes"),
    }
    figs = [(fit.plot(), "Position PSD of the trapped bead (1606 Hz) and the fitted model")]
    return metrics, {"title": "PSD calibration (Eq. 3.8, Fig. 3.15)", "figures": figs,
                     "text": "<pre>" + fit.report() + "</pre>"}


def stage_tracking(ctx: RunContext):
    from ..report.figures import tracking_figure
    from .tracking import SEED_TRACKING_STD_NM, tracking_experiment
    comp = tracking_experiment(ctx.twin(1606), seed=ctx.seed + 11, quick=ctx.quick,
                               log_dir=ctx.log_dir, progress=ctx.progress)
    metrics = {}
    for k in ("optimal", "constant"):
        std, mean = np.asarray(comp.error_std[k]), np.asarray(comp.error_mean[k])
        metrics[f"tracking.error_std_nm_{k}"] = _m(_nm(std), "nm",
                                                   seed=list(SEED_TRACKING_STD_NM[k]),
                                                   note="per axis, true position, about "
                                                        "the mean error")
        metrics[f"tracking.error_rms_nm_{k}"] = _m(_nm(np.sqrt(std**2 + mean**2)), "nm",
                                                   seed=list(SEED_TRACKING_STD_NM[k]),
                                                   note="per axis, about the desired path "
                                                        "(steady offsets included)")
        metrics[f"tracking.error_mean_nm_{k}"] = _m(_nm(mean), "nm",
                                                    note="steady offset per axis")
        metrics[f"tracking.current_norm_A_{k}"] = _m(round(comp.current_norm[k], 4), "A",
                                                     note="mean |I| over the path")
    return metrics, {"title": "3-D tracking: optimal vs constant constraints (Fig. 3.12–3.14)",
                     "figures": [(tracking_figure(comp), "Path, tracking error and coil "
                                                         "currents per allocator")],
                     "text": "Circles at 5 µm/s (40 µm in three xy planes, 10 µm in yz and "
                             "xz), the same seeded twin for both allocators."}


def stage_stabilization(ctx: RunContext):
    from ..report.figures import stabilization_figure
    from .tracking import stabilization_experiment
    # the seed dwelt 10 s and analysed 7 s per point; 2 s / 1.5 s keeps the default run
    # to a few minutes (std per point to ~4 %, the 75-point mean to < 1 %)
    dwell, analysed = (1.5, 1.0) if ctx.quick else (2.0, 1.5)
    side, layers = (3, 1) if ctx.quick else (5, 3)
    comp = stabilization_experiment(ctx.twin(1606), dwell=dwell, analysed=analysed,
                                    side=side, layers=layers, seed=ctx.seed + 13,
                                    log_dir=ctx.log_dir, progress=ctx.progress)
    metrics = {}
    for k in ("optimal", "constant"):
        metrics[f"stabilization.brownian_std_nm_{k}"] = _m(
            _nm(comp.error_std[k]), "nm", note=f"mean over {side}×{side}×{layers} points, "
                                               f"last {analysed:g} s of {dwell:g} s dwells")
        metrics[f"stabilization.current_norm_A_{k}"] = _m(round(comp.current_norm[k], 4), "A")
    return metrics, {"title": "Stabilization grid (Fig. 3.8–3.9)",
                     "figures": [(stabilization_figure(comp), "Brownian std per grid point "
                                                              "and current norms")],
                     "text": f"{side}×{side} points in {layers} layer(s), 10 µm apart, 5 µm/s "
                             f"moves (the seed dwelt 10 s and analysed 7 s)."}


def stage_hall(ctx: RunContext):
    from ..report.figures import hall_figure, hall_step_figure
    from .hall import hall_step_response, hall_vs_current_trapping
    step = hall_step_response(ctx.twin(1606), seed=ctx.seed + 19)
    comp = hall_vs_current_trapping(ctx.twin(1606), dwell=2.0 if ctx.quick else 3.0,
                                    seed=ctx.seed + 17, log_dir=ctx.log_dir,
                                    progress=ctx.progress)
    off = comp.mean_offset_nm
    rem = float(np.max(np.abs(comp.remanent_flux)) / comp.full_scale_flux)
    metrics = {
        "hall.steady_error_nm_current_drive": _m(round(off["current"], 2), "nm",
                                                 note="mean |offset| over the set-points "
                                                      "after magnetizing the iron"),
        "hall.steady_error_nm_hall_loop": _m(round(off["hall"], 2), "nm"),
        "hall.remanence_fraction_of_full_scale": _m(round(rem, 4), ""),
        "hall.rise_time_ms": _m(np.round(step.rise_time * 1e3, 3).tolist(), "ms", seed=0.32,
                                note="10–90 %, per pole, all set-points stepped at once"),
    }
    return metrics, {"title": "Hall inner loop under hysteresis (Fig. 4.23–4.26)",
                     "figures": [(hall_step_figure(step), "Step responses of the Hall inner "
                                                          "loop"),
                                 (hall_figure(comp), "Trapping error with current drive and "
                                                     "with the Hall inner loop")],
                     "text": "Remanence biases the current-driven trap; driving the Hall "
                             "voltages removes the offset."}


def stage_estimation(ctx: RunContext):
    from .stage_estimation import stage_estimation as run
    return run(ctx)


def stage_scanning(ctx: RunContext):
    from .stage_scanning import stage_scanning as run
    return run(ctx)


STAGES = {"models": stage_models, "trapping": stage_trapping, "psd": stage_psd,
          "tracking": stage_tracking, "stabilization": stage_stabilization, "hall": stage_hall,
          "estimation": stage_estimation, "scanning": stage_scanning}
#: Submission order for the process pool: longest stages first, so that two workers
#: finish at about the same time (the report keeps the order of STAGES).
_LONGEST_FIRST = ("stabilization", "tracking", "trapping", "scanning", "estimation", "psd",
                  "hall",
                  "models")


def _run_stage(name, ctx):
    import matplotlib
    matplotlib.use("Agg", force=True)
    t0 = time.perf_counter()
    metrics, section = STAGES[name](ctx)
    # figures cross the process boundary as PNG data URIs
    from ..report.html import figure_to_data_uri
    section = dict(section)
    section["images"] = [(figure_to_data_uri(f), c) for f, c in section.pop("figures", [])]
    return name, metrics, section, time.perf_counter() - t0


def run_all(out="magprobe-report", seed=0, quick=False, actuator_path=None, stages=None,
            workers=None, progress=True) -> dict:
    """Run the stages and write ``OUT/metrics.json`` and ``OUT/index.html``.

    Returns the metrics dict.
    """
    from tqdm.auto import tqdm

    from .. import __version__
    from ..report.html import write_metrics, write_report
    names = list(STAGES) if stages is None else list(stages)
    for n in names:
        if n not in STAGES:
            raise ValueError(f"stages: expected names from {list(STAGES)}, got {n!r}")
    ctx = RunContext(out=str(out), seed=int(seed), quick=bool(quick),
                     actuator_path=actuator_path, progress=False)
    Path(out).mkdir(parents=True, exist_ok=True)
    workers = workers or min(2, os.cpu_count() or 1)
    results = {}
    t0 = time.perf_counter()
    with tqdm(total=len(names), desc="magprobe run", unit="stage") as bar:
        if workers > 1 and len(names) > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                order = sorted(names, key=lambda n: _LONGEST_FIRST.index(n))
                futs = {pool.submit(_run_stage, n, ctx): n for n in order}
                for fut in as_completed(futs):
                    name, metrics, section, dt = fut.result()
                    results[name] = (metrics, section, dt)
                    bar.set_postfix_str(f"{name} {dt:.0f} s")
                    bar.update()
        else:
            for n in names:
                name, metrics, section, dt = _run_stage(n, ctx)
                results[name] = (metrics, section, dt)
                bar.set_postfix_str(f"{name} {dt:.0f} s")
                bar.update()
    metrics = {}
    sections = []
    for n in names:
        m, s, dt = results[n]
        metrics.update(m)
        s["text"] = (s.get("text", "") + f" <span class=note>({dt:.0f} s)</span>")
        sections.append(s)
    metrics["run.seconds"] = _m(round(time.perf_counter() - t0, 1), "s")
    metrics["run.seed"] = _m(int(seed), "")
    metrics["run.quick"] = _m(bool(quick), "")
    metrics["run.version"] = _m(__version__, "")
    write_metrics(out, metrics)
    intro = ("The seed's experiments run on magprobe's digital twin of the hexapole "
             "(measured-like K_I, charge bias, Langevin bead, hysteretic poles, delayed "
             "noisy camera); the controllers use the nominal model. "
             f"seed = {seed}, quick = {quick}. Logs: <code>logs/*.h5</code>.")
    write_report(out, "magprobe — the seed's story on the digital twin", metrics,
                        sections, intro)
    (Path(out) / "run.json").write_text(json.dumps({"seed": seed, "quick": quick,
                                                    "stages": names}, indent=2))
    return metrics
