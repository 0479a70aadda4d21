"""The ``magprobe`` command (argparse: stdlib, subcommands, no extra dependency).

    magprobe run        the seed's experiments on the digital twin -> magprobe-report/
    magprobe simulate   one closed-loop run on the twin -> an HDF5 run log
    magprobe psd LOG    fit the position PSD of a recorded run (HDF5 or CSV)
    magprobe estimate LOG  external force and drag of a recorded run (joint Kalman)
    magprobe summary    field and force at the centre per unit coil current
    magprobe sweep SPEC a built-in study over a grid (serial or Dask) -> a store
    magprobe calibrate  fit a force model to recorded steered runs -> cal.toml
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import __version__


class CLIError(Exception):
    """An error shown to the user as one line, with exit code 2."""


def _load_actuator(path):
    from .actuator import Actuator
    if path is None:
        return Actuator.hexapole()
    try:
        return Actuator.load(path)
    except (ValueError, TypeError) as exc:
        raise CLIError(f"--config: {exc}") from exc


def _read_log(path):
    """A run log (HDF5 or CSV) → RunData, or a one-line CLIError."""
    from .io import RunLog, load_csv
    if not path.is_file():
        raise CLIError(f"LOG: no such file: {path}")
    try:
        return load_csv(path) if path.suffix.lower() == ".csv" else RunLog.load(path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CLIError(f"LOG: cannot read {path}: {exc}") from exc


def cmd_summary(args):
    from .summary import centre_table, format_centre_table
    act = _load_actuator(args.config)
    print(format_centre_table(centre_table(act, current=args.current), args.current))
    return 0


def cmd_run(args):
    from .experiments.pipeline import STAGES, run_all
    if args.config is not None:
        n = _load_actuator(args.config).n_poles     # validate before any work
        if n != 6:
            raise CLIError(f"--config: the seed's experiments need a six-pole actuator, got "
                           f"{n} poles; use `magprobe simulate --config` for other actuators")
    stages = None
    if args.stages:
        stages = [s.strip() for s in args.stages.split(",") if s.strip()]
        bad = [s for s in stages if s not in STAGES]
        if bad:
            raise CLIError(f"--stages: unknown stage(s) {bad}; choose from {list(STAGES)}")
    metrics = run_all(out=args.out, seed=args.seed, quick=args.quick,
                      actuator_path=args.config, stages=stages, workers=args.workers)
    out = Path(args.out)
    print(f"wrote {out / 'index.html'} and {out / 'metrics.json'} "
          f"({metrics['run.seconds']['value']:.0f} s)")
    for key in ("trapping.std_nm_1606", "trapping.theory_std_nm_1606", "trapping.std_nm_200",
                "tracking.error_std_nm_optimal", "tracking.error_std_nm_constant",
                "tracking.error_rms_nm_optimal", "tracking.error_rms_nm_constant",
                "psd.max_relative_error", "hall.steady_error_nm_current_drive",
                "hall.steady_error_nm_hall_loop"):
        if key in metrics:
            m = metrics[key]
            seed = f"   (seed: {m['seed']})" if "seed" in m else ""
            print(f"  {key:38s} {m['value']} {m['unit']}{seed}")
    return 0


def cmd_simulate(args):
    import numpy as np

    from .control import trajectories as tj
    from .control.controllers import PController, stability_limit
    from .control.loop import loop_fields, run_loop
    from .experiments.common import config_attrs, controller_model, make_allocator, maybe_log
    from .twin import Twin, TwinConfig
    cfg = TwinConfig.seed_1606() if args.rate == 1606 else TwinConfig.seed_200()
    if args.twin_config:
        try:
            cfg = TwinConfig.load(args.twin_config)
        except (ValueError, TypeError, OSError) as exc:
            raise CLIError(f"--twin-config: {exc}") from exc
    act = None
    if args.config:                     # any number of poles: the twin's and the model's
        act = _load_actuator(args.config)
        try:
            cfg = cfg.replace(actuator=act)
        except (ValueError, TypeError) as exc:
            raise CLIError(f"--config: {exc}") from exc
    if args.duration <= 0:
        raise CLIError(f"--duration: expected a positive number of seconds, got {args.duration}")
    plant = Twin(cfg, seed=args.seed)
    kp = args.kp_fraction * stability_limit(cfg.true_drag, plant.effective_loop_delay())
    inputs = "hall" if args.drive == "hall" else "current"
    model = controller_model(act, inputs=inputs)
    try:
        allocator = make_allocator(args.allocator, model)
    except ValueError as exc:
        raise CLIError(f"--allocator: {exc}") from exc
    if args.drive == "hall":
        plant.set_drive("hall")
    if args.trajectory == "hold":
        traj = np.zeros(3)
    elif args.trajectory == "circle":
        traj = tj.circle((0, 0, 0), 20e-6, 5e-6, "xy", approach_from=(0, 0, 0))
    else:
        traj = tj.tracking_tour(speed=5e-6)
    out = Path(args.out)
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise CLIError(f"--out: expected an HDF5 file name ending in .h5, got {args.out!r}")
    out = out.with_suffix(".h5")
    attrs = config_attrs(cfg, experiment="simulate", kp=kp, drive=args.drive,
                         trajectory=args.trajectory, allocator=args.allocator)
    with maybe_log(out.parent, out.stem, attrs, args.seed,
                   fields=loop_fields(model.n_poles, ())) as log:
        res = run_loop(plant, PController(kp), allocator, traj,
                       args.duration, log=log, progress=True, desc="simulate",
                       max_input=model.input_limit)
    skip = min(0.5, args.duration / 2)
    std = (f"{np.round(res.error_std(skip) * 1e9, 2).tolist()} nm"
           if np.count_nonzero(res.window(skip, None)) > 1 else "n/a (too few samples)")
    print(f"wrote {out} ({len(res)} samples at {res.rate:.0f} Hz); error std {std}"
          + (f"; stopped: {res.stop_reason}" if res.stopped else ""))
    return 0


def cmd_psd(args):
    import numpy as np

    from .calibration import fit_position_psd
    path = Path(args.log)
    data = _read_log(path)
    if "position_measured" not in data:
        raise CLIError(f"LOG: {path} has no 'position_measured' field")
    t = np.asarray(data["time"], dtype=float)
    x = np.asarray(data["position_measured"], dtype=float)
    keep = t >= args.skip
    t, x = t[keep], x[keep]
    if t.size < 256:
        raise CLIError(f"LOG: expected at least 256 samples after --skip, got {t.size}")
    rate = args.rate or 1.0 / float(np.median(np.diff(t)))
    exclude = []
    for item in args.exclude or []:
        try:
            lo, hi = (float(v) for v in item.split(":"))
        except ValueError as exc:
            raise CLIError(f"--exclude: expected F1:F2 in Hz, got {item!r}") from exc
        exclude.append((lo, hi))
    try:
        fit = fit_position_psd(x, rate, temperature=args.temperature, exclude=exclude or None,
                               model=args.model)
    except ValueError as exc:
        raise CLIError(f"psd: {exc}") from exc
    print(fit.report())
    if args.json:
        Path(args.json).write_text(fit.to_json())
    if args.plot:
        fit.plot().savefig(args.plot, dpi=120, bbox_inches="tight")
        print(f"wrote {args.plot}")
    return 0


# ---------------------------------------------------------------------------- calibrate
CALIBRATE_EPILOG = """\
input files (one or more; all SI units):
  run logs written by magprobe (.h5, or their CSV form): fields time,
    position_measured, current_actual, hall_voltage (Hall models), flags
  plain CSV with exactly these columns (header line; '#' lines are comments):
    time_s, x_m, y_m, z_m, I1_A, ..., In_A [, VH1_V, ..., VHn_V] [, temperature_K]
    time in s (uniform step), bead position in m in the camera frame, coil
    currents in A, Hall voltages in V (needed by the hall models), temperature in
    K; n = the actuator's pole count (6).  NaN runs longer than 10 samples,
    non-monotonic time, missing columns or a wrong pole count are refused.

models: current-nominal, current-measured, current-scaled (per-axis gains [+ c]),
  current-parametric (K_I levels + bias), hall (gain, d_H, bias),
  hall-langevin (gain, a, d_H, bias).  The force is drag x velocity, both sides
  low-passed with the same first-order filter (tau, default 0.05 s).
"""


def cmd_calibrate(args):
    from .calibration import Calibration, fit_force_model
    from .io import read_recording
    recs = []
    for f in args.files:
        try:
            recs.append(read_recording(f))
        except (OSError, ValueError, TypeError) as exc:
            raise CLIError(f"FILE: {exc}") from exc
    if len(args.drag) not in (1, 3):
        raise CLIError(f"--drag: expected 1 or 3 values (N·s/m), got {len(args.drag)}")
    if args.hall_offsets is not None and len(args.hall_offsets) != 6:
        raise CLIError(f"--hall-offsets: expected 6 values (V), got {len(args.hall_offsets)}")
    out = Path(args.out)
    if out.suffix.lower() not in (".toml", ".json"):
        raise CLIError(f"--out: expected a .toml or .json file name, got {out}")
    if not out.parent.is_dir():
        raise CLIError(f"--out: folder {out.parent} does not exist")
    act = _load_actuator(args.config)
    drag = args.drag[0] if len(args.drag) == 1 else args.drag
    try:
        fit = fit_force_model(recs, args.model, drag=drag, actuator=act, tau=args.tau,
                              delay=args.measurement_delay, hall_offsets=args.hall_offsets)
        cal = Calibration.from_fit(fit, loop_delay=args.loop_delay, seed=args.seed,
                                   sources=[str(f) for f in args.files])
    except (ValueError, TypeError) as exc:
        raise CLIError(f"calibrate: {exc}") from exc
    print(fit.report())
    cal.save(out)
    print(f"wrote {out}")
    if args.json:
        fit.to_json(args.json)
        print(f"wrote {args.json}")
    if args.plot:
        fit.plot().savefig(args.plot, dpi=120, bbox_inches="tight")
        print(f"wrote {args.plot}")
    return 0


def cmd_estimate(args):
    import numpy as np

    from .estimation import delay_samples, estimate_force_and_drag
    path = Path(args.log)
    data = _read_log(path)
    if "position_measured" not in data or len(data) < 256:
        raise CLIError(f"LOG: {path} needs a 'position_measured' field and >= 256 samples")
    t = np.asarray(data["time"], dtype=float)
    rate = args.rate or 1.0 / float(np.median(np.diff(t)))
    delay, drag = args.delay, args.drag
    if delay is None or drag is None:          # from a PSD fit of the same positions
        from .calibration import fit_position_psd
        x = np.asarray(data["position_measured"], dtype=float)
        try:
            fit = fit_position_psd(x[t >= t[0] + 0.5], rate, temperature=args.temperature)
        except ValueError as exc:
            raise CLIError(f"estimate: PSD fit for the delay/drag failed ({exc}); give "
                           f"--delay and --drag") from exc
        if delay is None:
            delay = delay_samples(float(np.mean(fit.delay.value)), rate)
        if drag is None:
            drag = np.atleast_1d(fit.drag.value)
        print(f"from the PSD fit: delay {delay:.3g} samples, drag "
              f"{np.round(np.atleast_1d(drag), 12).tolist()} N*s/m")
    try:
        est = estimate_force_and_drag(data, rate=rate, delay=delay, drag=drag,
                                      temperature=args.temperature, noise=args.noise,
                                      exposure=args.exposure, adaptive=args.adaptive)
    except (ValueError, TypeError) as exc:
        raise CLIError(f"estimate: {exc}") from exc
    print(est.report())
    if args.json:
        est.to_json(args.json)
    if args.plot:
        est.plot().savefig(args.plot, dpi=120, bbox_inches="tight")
        print(f"wrote {args.plot}")


def cmd_sweep(args):
    from .sweeps.spec import load_spec
    try:
        spec = load_spec(args.spec)
        for key in ("backend", "address", "workers", "store"):
            if getattr(args, key) is not None:
                setattr(spec, key, getattr(args, key))
        if args.backend == "serial":                # the spec's cluster settings lapse
            spec.address = spec.workers = None
        res = spec.run(progress=not args.no_progress, max_points=args.max_points)
    except (ValueError, TypeError) as exc:
        raise CLIError(f"{args.spec}: {exc}") from exc
    print(res.report())
    if spec.study_name == "stability_map" and res.complete:
        from .sweeps.stability import stability_summary
        summary = stability_summary(res)
        print(summary.report())
        if args.figure:
            summary.plot().savefig(args.figure, dpi=120)
            print(f"wrote {args.figure}")
    if spec.study_name == "monte_carlo" and int(res.done.sum()) > 1 and res.complete:
        from .sweeps.studies import spread
        for name, (mean, std) in spread(res).items():
            print(f"  {name:18s} mean {mean.tolist()}  std {std.tolist()}")
    return 0


def add_calibrate_parser(sub):
    from .calibration.forcefit import VARIANTS
    c = sub.add_parser("calibrate", help="fit a force model to recorded steered runs "
                       "(run logs or CSV) -> calibration TOML",
                       description="Calibrate a force model from steered motion "
                       "(drag x velocity = magnetic force) and write a Calibration.",
                       epilog=CALIBRATE_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("files", nargs="+", metavar="FILE", help="run logs (.h5/.csv) or CSV")
    c.add_argument("--model", choices=VARIANTS, default="current-measured",
                   help="force-model variant (default current-measured)")
    c.add_argument("--drag", type=float, nargs="+", required=True, metavar="GAMMA",
                   help="drag, N·s/m: one value or three (camera x, y, z)")
    c.add_argument("--tau", type=float, default=0.05,
                   help="low-pass time constant, s (default 0.05)")
    c.add_argument("--measurement-delay", type=float, default=0.0, metavar="S",
                   help="camera delay, s: position k is paired with the inputs of "
                        "sample k - delay*rate (default 0)")
    c.add_argument("--loop-delay", type=float, default=0.0, metavar="S",
                   help="loop delay stored in the calibration, s (e.g. from a PSD fit)")
    c.add_argument("--hall-offsets", type=float, nargs="+", metavar="V",
                   help="six Hall offsets subtracted before a hall fit, V")
    c.add_argument("--config", metavar="ACTUATOR.toml",
                   help="base actuator (TOML; default the nominal hexapole)")
    c.add_argument("--seed", type=int, default=None, help="seed recorded in the calibration")
    c.add_argument("--out", default="cal.toml", help="calibration to write (.toml or .json)")
    c.add_argument("--json", metavar="FILE", help="also write the full fit as JSON")
    c.add_argument("--plot", metavar="FILE.png", help="save the fit figure")
    c.set_defaults(func=cmd_calibrate)
    return c


def build_parser():
    ap = argparse.ArgumentParser(prog="magprobe", description="Multipole magnetic tweezers: "
                                 "models, allocation, digital twin, control, calibration.")
    ap.add_argument("--version", action="version", version=f"magprobe {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="run the seed's experiments on the digital twin "
                                   "and write the report (the main job)")
    r.add_argument("--out", default="magprobe-report", help="output folder "
                                                            "(default magprobe-report)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    r.add_argument("--quick", action="store_true", help="short runs (CI smoke test)")
    r.add_argument("--config", metavar="ACTUATOR.toml",
                   help="actuator description (TOML) for the twin and the models")
    r.add_argument("--stages", help="comma-separated subset of stages to run")
    r.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: min(2, cores))")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("simulate", help="one closed-loop run on the twin -> HDF5 run log")
    s.add_argument("--rate", type=int, choices=(1606, 200), default=1606,
                   help="camera preset, Hz (default 1606)")
    s.add_argument("--twin-config", metavar="TWIN.toml", help="twin configuration (TOML)")
    s.add_argument("--config", metavar="ACTUATOR.toml",
                   help="actuator (TOML, any number of poles) for the twin and the controller's "
                        "model; replaces the twin configuration's actuator")
    s.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    s.add_argument("--kp-fraction", type=float, default=0.48,
                   help="K_p as a fraction of the stability limit πγ/(2τ_D) (default 0.48)")
    s.add_argument("--trajectory", choices=("hold", "circle", "tour"), default="hold")
    s.add_argument("--allocator", choices=("optimal", "constant"), default="optimal")
    s.add_argument("--drive", choices=("current", "hall"), default="current")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", default="run.h5", help="run log to write (default run.h5)")
    s.set_defaults(func=cmd_simulate)

    p = sub.add_parser("psd", help="fit the position PSD of a run log (HDF5 or CSV)")
    p.add_argument("log", metavar="LOG", help="run log (.h5 from magprobe, or .csv)")
    p.add_argument("--rate", type=float, help="sampling rate, Hz (default: from the times)")
    p.add_argument("--skip", type=float, default=0.5, help="skip the first seconds (0.5)")
    p.add_argument("--temperature", type=float, default=295.0, help="K (default 295)")
    p.add_argument("--exclude", action="append", metavar="F1:F2",
                   help="exclude a frequency band, Hz (repeatable), e.g. 70:73")
    p.add_argument("--model", choices=("discrete", "continuous"), default="discrete")
    p.add_argument("--json", metavar="FILE", help="write the fit as JSON")
    p.add_argument("--plot", metavar="FILE.png", help="save the spectrum and fit")
    p.set_defaults(func=cmd_psd)

    e = sub.add_parser("estimate", help="external force and drag of a run log (joint Kalman "
                                        "estimator, offline)")
    e.add_argument("log", metavar="LOG", help="run log (.h5 from magprobe, or .csv)")
    e.add_argument("--delay", type=float, help="loop delay, samples (default: PSD fit)")
    e.add_argument("--drag", type=float, help="initial drag, N*s/m (default: PSD fit)")
    e.add_argument("--noise", type=float, default=0.0, help="camera noise rms, m (0)")
    e.add_argument("--exposure", type=float, default=1.0,
                   help="camera exposure fraction (1)")
    e.add_argument("--adaptive", type=float, default=0.0,
                   help="innovation-adaptive q_E factor in (0, 1); 0: fixed Q")
    e.add_argument("--rate", type=float, help="sampling rate, Hz (default: from the times)")
    e.add_argument("--temperature", type=float, default=295.0, help="K (default 295)")
    e.add_argument("--json", metavar="FILE", help="write the estimate summary as JSON")
    e.add_argument("--plot", metavar="FILE.png", help="save force and drag against time")
    e.set_defaults(func=cmd_estimate)

    m = sub.add_parser("summary", help="field and force at the centre per unit coil current")
    m.add_argument("--config", metavar="ACTUATOR.toml", help="actuator description (TOML)")
    m.add_argument("--current", type=float, default=1.0, help="coil current, A (default 1)")
    m.set_defaults(func=cmd_summary)

    w = sub.add_parser("sweep", help="a built-in study (stability_map, monte_carlo, "
                                     "force_envelope) over the grid of SPEC.toml")
    w.add_argument("spec", metavar="SPEC.toml", help="study, grid, seed, backend, store")
    w.add_argument("--backend", choices=("dask", "serial"), help="override the spec's backend")
    w.add_argument("--address", help="Dask scheduler address (an existing cluster)")
    w.add_argument("--workers", type=int, help="LocalCluster worker processes")
    w.add_argument("--store", help="results file (netCDF-4/HDF5; resumes if it exists)")
    w.add_argument("--max-points", type=int, help="compute at most this many new points")
    w.add_argument("--figure", metavar="PNG", help="stability_map: write the map figure")
    w.add_argument("--no-progress", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_sweep)
    add_calibrate_parser(sub)
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 0
    try:
        return args.func(args)
    except CLIError as exc:
        print(f"magprobe: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:          # e.g. `magprobe summary | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("magprobe: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
