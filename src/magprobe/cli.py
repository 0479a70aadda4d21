"""The ``magprobe`` command (argparse: stdlib, subcommands, no extra dependency).

    magprobe run        the seed's experiments on the digital twin -> magprobe-report/
    magprobe simulate   one closed-loop run on the twin -> an HDF5 run log
    magprobe psd LOG    fit the position PSD of a recorded run (HDF5 or CSV)
    magprobe summary    field and force at the centre per unit coil current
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


def cmd_summary(args):
    from .summary import centre_table, format_centre_table
    act = _load_actuator(args.config)
    print(format_centre_table(centre_table(act, current=args.current), args.current))
    return 0


def cmd_run(args):
    from .experiments.pipeline import STAGES, run_all
    if args.config is not None:
        _load_actuator(args.config)                 # validate before any work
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
    from .control.controllers import PController
    from .control.loop import run_loop
    from .experiments.common import config_attrs, make_allocator, maybe_log
    from .experiments.settings import TrapSettings
    from .twin import Twin, TwinConfig
    cfg = TwinConfig.seed_1606() if args.rate == 1606 else TwinConfig.seed_200()
    if args.twin_config:
        try:
            cfg = TwinConfig.load(args.twin_config)
        except (ValueError, TypeError, OSError) as exc:
            raise CLIError(f"--twin-config: {exc}") from exc
    if args.duration <= 0:
        raise CLIError(f"--duration: expected a positive number of seconds, got {args.duration}")
    plant = Twin(cfg, seed=args.seed)
    if args.calibration:
        from .calibration import Calibration
        try:
            settings = TrapSettings.from_calibration(Calibration.load(args.calibration))
        except (ValueError, TypeError, OSError, KeyError) as exc:
            raise CLIError(f"--calibration: {exc}") from exc
    else:
        settings = TrapSettings.nominal(cfg.camera_rate)
    kp = args.kp_fraction * settings.stability_limit
    inputs = "hall" if args.drive == "hall" else "current"
    model = settings.model(inputs)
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
                         settings=settings.source, calibration=args.calibration or "",
                         trajectory=args.trajectory, allocator=args.allocator)
    with maybe_log(out.parent, out.stem, attrs, args.seed) as log:
        res = run_loop(plant, PController(kp), make_allocator(args.allocator, model), traj,
                       args.duration, log=log, progress=True, desc="simulate",
                       max_input=model.input_limit)
    std = res.error_std(min(0.5, args.duration / 2)) * 1e9
    print(f"wrote {out} ({len(res)} samples at {res.rate:.0f} Hz); error std "
          f"{np.round(std, 2).tolist()} nm" + (f"; stopped: {res.stop_reason}"
                                               if res.stopped else ""))
    return 0


def cmd_psd(args):
    import numpy as np

    from .calibration import fit_position_psd
    from .io import RunLog, load_csv
    path = Path(args.log)
    if not path.is_file():
        raise CLIError(f"LOG: no such file: {path}")
    try:
        data = load_csv(path) if path.suffix.lower() == ".csv" else RunLog.load(path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CLIError(f"LOG: cannot read {path}: {exc}") from exc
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
    s.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    s.add_argument("--kp-fraction", type=float, default=0.48,
                   help="K_p as a fraction of the stability limit πγ̂/(2τ̂_D) of the "
                        "calibration (or of the nominal priors) (default 0.48)")
    s.add_argument("--trajectory", choices=("hold", "circle", "tour"), default="hold")
    s.add_argument("--allocator", choices=("optimal", "constant"), default="optimal")
    s.add_argument("--drive", choices=("current", "hall"), default="current")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", default="run.h5", help="run log to write (default run.h5)")
    s.add_argument("--calibration", default=None, metavar="FILE",
                   help="a calibration file (TOML/JSON, e.g. OUT/calibration.toml of "
                        "`magprobe run`): drag, loop delay and the calibrated controller "
                        "model; default: nominal priors (Stokes drag in water, the "
                        "tracker's pipeline delay, the nominal model)")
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

    m = sub.add_parser("summary", help="field and force at the centre per unit coil current")
    m.add_argument("--config", metavar="ACTUATOR.toml", help="actuator description (TOML)")
    m.add_argument("--current", type=float, default=1.0, help="coil current, A (default 1)")
    m.set_defaults(func=cmd_summary)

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
