"""The ``magprobe`` command (argparse: stdlib, subcommands, no extra dependency).

    magprobe run        the seed's experiments on the digital twin -> magprobe-report/
    magprobe simulate   one closed-loop run on the twin -> an HDF5 run log
    magprobe psd LOG    fit the position PSD of a recorded run (HDF5 or CSV)
    magprobe estimate LOG  external force and drag of a recorded run (joint Kalman)
    magprobe summary    field and force at the centre per unit coil current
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


def cmd_scan(args):
    from pathlib import Path

    from .scanning.run import scan_twin, write_outputs
    surf = args.surface
    if surf not in ("steps", "sinus", "bumps", "flat"):
        if not surf.endswith(".npy") or not Path(surf).is_file():
            raise CLIError(f"--surface: expected steps, sinus, bumps, flat or an existing "
                           f"FILE.npy, got {surf!r}")
    if not 2 <= args.pixels <= 512:
        raise CLIError(f"--pixels: expected 2..512 pixels per side, got {args.pixels}")
    if not 0.02 <= args.force <= 5.0:
        raise CLIError(f"--force: expected a contact force in [0.02, 5] pN, got {args.force}")
    sc, td, metrics = scan_twin(surf, pixels=args.pixels, force_pN=args.force, quick=args.quick,
                                seed=args.seed, adaptive=args.adaptive)
    out = write_outputs(args.out, sc, metrics)
    print(td.report())
    print(sc.report())
    print(f"wrote {out / 'height.gsf'}, {out / 'scan.h5'}, {out / 'metrics.json'}")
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
    from .control.controllers import PController, stability_limit
    from .control.loop import run_loop
    from .experiments.common import config_attrs, controller_model, make_allocator, maybe_log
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
    kp = args.kp_fraction * stability_limit(cfg.true_drag, plant.effective_loop_delay())
    inputs = "hall" if args.drive == "hall" else "current"
    model = controller_model(inputs=inputs)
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
    return 0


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

    c = sub.add_parser("scan", help="topography scan with the force-clamped bead on the twin")
    c.add_argument("--surface", default="steps", help="steps|sinus|bumps|flat|FILE.npy "
                   "(heights in m over 8 µm; default steps of 20/50/100 nm)")
    c.add_argument("--pixels", type=int, default=12, help="pixels per side (default 12)")
    c.add_argument("--force", type=float, default=0.15, help="contact force, pN (0.15)")
    c.add_argument("--adaptive", action="store_true", help="adaptive (gradient) scan")
    c.add_argument("--quick", action="store_true", help="short dwell per pixel")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", default="scan_out", help="output folder (default scan_out)")
    c.set_defaults(func=cmd_scan)

    m = sub.add_parser("summary", help="field and force at the centre per unit coil current")
    m.add_argument("--config", metavar="ACTUATOR.toml", help="actuator description (TOML)")
    m.add_argument("--current", type=float, default=1.0, help="coil current, A (default 1)")
    m.set_defaults(func=cmd_summary)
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
