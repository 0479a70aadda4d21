"""The ``magprobe`` command (argparse: stdlib, subcommands, no extra dependency).

    magprobe run        the seed's experiments on the digital twin -> magprobe-report/
    magprobe simulate   one closed-loop run on the twin -> an HDF5 run log
    magprobe psd LOG    fit the position PSD of a recorded run (HDF5 or CSV)
    magprobe estimate LOG  external force and drag of a recorded run (joint Kalman)
    magprobe summary    field and force at the centre per unit coil current
    magprobe sweep SPEC a built-in study over a grid (serial or Dask) -> a store
    magprobe calibrate  fit a force model to recorded steered runs -> cal.toml
    magprobe replay LOG replay a run log through its controller (open loop)
    magprobe serve      serve the twin over TCP (the plant in another process)

Every error is one line on stderr (``magprobe: error: ...``) and a non-zero exit code
(2: bad option or file, 1: the work failed, 130/143: interrupted by SIGINT/SIGTERM);
``--debug`` shows the traceback instead.  Warnings are one line each
(``magprobe: warning: ...``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

from . import __version__


class CLIError(Exception):
    """An error shown to the user as one line, with exit code 2 (or ``code``)."""

    def __init__(self, message, code=2):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block): ``magprobe: error: ...``."""

    def error(self, message):
        prog = self.prog.replace("magprobe", "", 1).strip()
        where = f"{prog}: " if prog else ""
        self.exit(2, f"magprobe: error: {where}{_one_line(message)}\n")


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _warn(message):
    print(f"magprobe: warning: {_one_line(message)}", file=sys.stderr)


# ----------------------------------------------------------------------------- option types

def _number(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def finite_float(text):
    """argparse type: a finite float."""
    return _number(text)


def positive_float(text):
    """argparse type: a finite float > 0."""
    v = _number(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def nonnegative_float(text):
    """argparse type: a finite float >= 0."""
    v = _number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def int_at_least(minimum):
    """argparse type factory: an integer >= ``minimum``."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return v
    parse.__name__ = f"integer >= {minimum}"
    return parse


def output_file(path, option, *, force=True, suffixes=None) -> Path:
    """Check an output file: its folder exists, it is not a folder, suffix, overwrite rule.

    Raises :class:`CLIError` naming ``option``.
    """
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise CLIError(f"{option}: expected a file name ending in {' or '.join(suffixes)}, "
                       f"got {str(path)!r}")
    parent = p.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise CLIError(f"{option}: the folder {str(parent)!r} {what} (create it first)")
    if p.is_dir():
        raise CLIError(f"{option}: {str(path)!r} is a folder, expected a file name")
    if p.exists() and not force:
        raise CLIError(f"{option}: {str(path)!r} exists (pass --force to overwrite it)")
    return p


def _read_log(path):
    """A run log (HDF5 or CSV) → RunData, or a one-line CLIError naming the problem."""
    from .io import RunLog, RunLogError
    if not path.is_file():
        raise CLIError(f"LOG: no such file: {path}")
    try:
        return RunLog.load(path)
    except (OSError, ValueError, KeyError, TypeError, RunLogError) as exc:
        msg = str(exc)
        msg = msg[len(str(path)) + 2:] if msg.startswith(f"{path}: ") else msg
        raise CLIError(f"LOG: cannot read {path}: {msg}") from exc


def _load_actuator(path):
    from .actuator import Actuator
    if path is None:
        return Actuator.hexapole()
    try:
        return Actuator.load(path)
    except (ValueError, TypeError, OSError, KeyError) as exc:
        raise CLIError(f"--config: {exc}") from exc


# ----------------------------------------------------------------------------- commands

def cmd_summary(args):
    from .summary import centre_table, format_centre_table
    act = _load_actuator(args.config)
    if args.current == 0 or abs(args.current) > act.current_limit:
        raise CLIError(f"--current: expected 0 < |I| <= {act.current_limit:g} A (the "
                       f"amplifier limit), got {args.current:g} A")
    print(format_centre_table(centre_table(act, current=args.current), args.current))
    return 0


def cmd_scan(args):
    from pathlib import Path

    from .scanning.run import probe_settings, scan_twin, write_outputs
    surf = args.surface
    if surf not in ("steps", "sinus", "bumps", "flat"):
        if not surf.endswith(".npy") or not Path(surf).is_file():
            raise CLIError(f"--surface: expected steps, sinus, bumps, flat or an existing "
                           f"FILE.npy, got {surf!r}")
    if not 2 <= args.pixels <= 512:
        raise CLIError(f"--pixels: expected 2..512 pixels per side, got {args.pixels}")
    if args.old_force is not None:
        raise CLIError("--force: scan's contact force is now --contact-force PN (--force "
                       "means overwrite elsewhere)")
    f = args.contact_force
    if not 0.02 <= f <= 5.0:
        raise CLIError(f"--contact-force: expected a contact force in [0.02, 5] pN, got {f}")
    cal = args.calibration
    if cal not in ("quick", "psd", "nominal") and not Path(cal).is_file():
        raise CLIError(f"--calibration: expected quick, psd, nominal or an existing "
                       f"calibration file, got {cal!r}")
    if cal not in ("quick", "psd", "nominal"):
        try:
            cal = probe_settings(cal)
        except (ValueError, TypeError, KeyError, OSError) as exc:
            raise CLIError(f"--calibration: {exc}") from exc
    sc, td, metrics = scan_twin(surf, pixels=args.pixels, force_pN=f, quick=args.quick,
                                seed=args.seed, adaptive=args.adaptive, calibration=cal,
                                wall=args.wall_drag)
    print(f"probe settings: {metrics['scan.settings']}")
    out = write_outputs(args.out, sc, metrics)
    print(td.report())
    print(sc.report())
    print(f"wrote {out / 'height.gsf'}, {out / 'scan.h5'}, {out / 'metrics.json'}")
    return 0


def cmd_run(args):
    from .experiments.pipeline import STAGES, RunInterrupted, prepare_out, run_all
    if args.config is not None:
        n = _load_actuator(args.config).n_poles     # validate before any work
        if n != 6:
            raise CLIError(f"--config: the seed's experiments need a six-pole actuator, got "
                           f"{n} poles; use `magprobe simulate --config` for other actuators")
    stages = None
    if args.stages is not None:
        stages = [s.strip() for s in args.stages.split(",") if s.strip()]
        if not stages:
            raise CLIError(f"--stages: expected comma-separated stage names from "
                           f"{list(STAGES)}, got {args.stages!r}")
        bad = [s for s in stages if s not in STAGES]
        if bad:
            raise CLIError(f"--stages: unknown stage(s) {bad}; choose from {list(STAGES)}")
    try:
        prepare_out(args.out, force=args.force)
    except (FileExistsError, NotADirectoryError, FileNotFoundError) as exc:
        raise CLIError(f"--out: {exc}") from exc
    t0 = time.perf_counter()
    try:
        metrics = run_all(out=args.out, seed=args.seed, quick=args.quick,
                          actuator_path=args.config, stages=stages, workers=args.workers,
                          force=True)
    except RunInterrupted as exc:
        raise CLIError(str(exc), code=128 + exc.signum) from exc
    from .report.html import format_quantity
    out = Path(args.out)
    print(f"wrote {out / 'index.html'} and {out / 'metrics.json'} "
          f"({time.perf_counter() - t0:.0f} s)")
    for key in ("trapping.std_nm_1606", "trapping.theory_std_nm_1606", "trapping.std_nm_200",
                "tracking.error_std_nm_optimal", "tracking.error_std_nm_constant",
                "tracking.error_rms_nm_optimal", "tracking.error_rms_nm_constant",
                "stabilization.brownian_std_nm_optimal",
                "stabilization.brownian_std_nm_constant",
                "psd.max_relative_error", "hall.steady_error_nm_current_drive",
                "hall.steady_error_nm_hall_loop"):
        if key in metrics:
            m = metrics[key]
            unit = m["unit"] if m["unit"] != "1" else ""
            seed = (f"   (seed: {format_quantity(m['seed'], unit)})" if "seed" in m
                    else f"   ({m['seed_note']})" if "seed_note" in m else "")
            print(f"  {key:38s} {format_quantity(m['value'], unit)}{seed}")
    return 0


def cmd_simulate(args):
    import numpy as np

    from .control.controllers import PController
    from .control.loop import loop_fields, run_loop
    from .experiments.common import config_attrs
    from .io import RunLog
    from .twin import Twin, TwinConfig
    out = output_file(args.out, "--out", force=args.force, suffixes=(".h5", ".hdf5"))
    cfg = TwinConfig.seed_1606() if args.rate == 1606 else TwinConfig.seed_200()
    if args.twin_config:
        try:
            cfg = TwinConfig.load(args.twin_config)
        except (ValueError, TypeError, OSError, KeyError) as exc:
            raise CLIError(f"--twin-config: {exc}") from exc
    act = None
    if args.config:                     # any number of poles: the twin's and the model's
        act = _load_actuator(args.config)
        try:
            cfg = cfg.replace(actuator=act)
        except (ValueError, TypeError) as exc:
            raise CLIError(f"--config: {exc}") from exc
    faults = None
    if args.faults:
        from .twin.faults import FaultSchedule
        try:
            faults = FaultSchedule.load(args.faults)
        except (ValueError, TypeError, OSError, KeyError) as exc:
            raise CLIError(f"--faults: {exc}") from exc
    if args.kp_fraction > 1.0:
        _warn(f"--kp-fraction {args.kp_fraction:g} is beyond the stability limit "
              f"πγ/(2τ_D): the trap will oscillate or escape")
    settings = _simulate_settings(args, cfg)
    kp = args.kp_fraction * settings.stability_limit
    model, allocator, traj = _loop_parts(act, args.drive, args.allocator, args.trajectory,
                                         settings=settings)
    # as the pipeline: the bead starts on the path
    start = np.zeros(3) if args.trajectory == "hold" else np.asarray(traj(0.0), dtype=float)
    twin = Twin(cfg, seed=args.seed, initial_position=start)
    plant = twin if faults is None else faults.wrap(twin)
    if args.drive == "hall":
        twin.set_drive("hall")
    attrs = config_attrs(cfg, experiment="simulate", kp=kp, drive=args.drive,
                         trajectory=args.trajectory, allocator=args.allocator,
                         controller="P", max_input=model.input_limit,
                         controller_actuator=None if act is None else act.to_dict(),
                         settings=settings.source, calibration=args.calibration or "",
                         faults=None if faults is None else faults.to_dict())
    with RunLog.create(out, attrs=attrs, seed=args.seed, quantize=not args.float64,
                       fields=loop_fields(model.n_poles, ())) as log:
        res = run_loop(plant, PController(kp), allocator, traj,
                       args.duration, log=log, progress=sys.stderr.isatty(), desc="simulate",
                       max_input=model.input_limit)
    settle = min(0.5, args.duration / 2)
    if np.any(res.t >= settle):
        std = res.error_std(settle) * 1e9
        print(f"wrote {out} ({len(res)} samples at {res.rate:.0f} Hz); error std "
              f"{np.round(std, 2).tolist()} nm")
    else:
        std = np.zeros(3)
        print(f"wrote {out} ({len(res)} samples at {res.rate:.0f} Hz)")
    if res.stopped:
        raise CLIError(f"simulate: the run stopped at t = {res.t[-1]:.4f} s: {res.stop_reason} "
                       f"(log kept: {out})", code=1)
    if not np.all(np.isfinite(std)):
        raise CLIError(f"simulate: the tracking error is not finite (NaN std); see {out}",
                       code=1)
    return 0


def _nan_ranges_text(ranges, limit=4):
    parts = [f"{a}–{b - 1}" if b - a > 1 else f"{a}" for a, b in ranges[:limit]]
    more = f" and {len(ranges) - limit} more" if len(ranges) > limit else ""
    return ", ".join(parts) + more


def _simulate_settings(args, cfg):
    """The controller's drag, delay and models: a calibration file, or nominal priors."""
    from .experiments.settings import TrapSettings
    if getattr(args, "calibration", None):
        from .calibration import Calibration
        try:
            return TrapSettings.from_calibration(Calibration.load(args.calibration))
        except (ValueError, TypeError, OSError, KeyError) as exc:
            raise CLIError(f"--calibration: {exc}") from exc
    return TrapSettings.nominal(cfg.camera_rate)


def _loop_parts(actuator, drive, allocator, trajectory, settings=None):
    """The controller's model, allocator and trajectory of `simulate` (and `replay`).

    ``settings`` (TrapSettings): the model comes from it when given and no actuator of
    another pole count is asked for; else the nominal controller model of ``actuator``.
    """
    import numpy as np

    from .control import trajectories as tj
    from .experiments.common import controller_model, make_allocator
    inputs = "hall" if drive == "hall" else "current"
    offset = None
    if settings is not None and actuator is None:
        model, offset = settings.model(inputs), settings.input_offset(inputs)
    else:
        model = controller_model(actuator, inputs=inputs)
    try:
        alloc = make_allocator(allocator, model, offset=offset)
    except ValueError as exc:
        raise CLIError(f"--allocator: {exc}") from exc
    if trajectory == "hold":
        traj = np.zeros(3)
    elif trajectory == "circle":
        traj = tj.circle((0, 0, 0), 20e-6, 5e-6, "xy", approach_from=(0, 0, 0))
    elif trajectory == "tour":
        traj = tj.tracking_tour(speed=5e-6)
    else:
        raise CLIError(f"trajectory: expected hold, circle or tour, got {trajectory!r}")
    return model, alloc, traj


REPLAY_KEYS = ("kp", "drive", "trajectory", "allocator")


def cmd_replay(args):
    import numpy as np

    from .actuator import Actuator
    from .control.controllers import PController
    from .control.loop import run_loop
    from .plants import ReplayPlant
    path = Path(args.log)
    data = _read_log(path)
    par = data.parameters
    missing = [k for k in REPLAY_KEYS if k not in par]
    if missing:
        raise CLIError(f"LOG: cannot rebuild the controller of {path}: the log's parameters "
                       f"lack {missing} (logs of `magprobe simulate` carry them)")
    if par.get("controller", "P") != "P":
        raise CLIError(f"LOG: cannot rebuild controller {par['controller']!r} (only 'P')")
    act = par.get("controller_actuator")
    try:
        act = None if act is None else Actuator.from_dict(act)
        plant = ReplayPlant(data)
    except (ValueError, TypeError, KeyError) as exc:
        raise CLIError(f"LOG: {exc}") from exc
    import types
    settings = _simulate_settings(types.SimpleNamespace(calibration=par.get("calibration")),
                                  None) if par.get("calibration") else None
    model, alloc, traj = _loop_parts(act, par["drive"], args.allocator or par["allocator"],
                                     par["trajectory"], settings=settings)
    kp = np.asarray(par["kp"], dtype=float) if args.kp is None else args.kp
    res = run_loop(plant, PController(kp), alloc, traj, plant.duration,
                   max_input=par.get("max_input", model.input_limit), progress=True,
                   desc="replay")
    unit = "V" if par["drive"] == "hall" else "A"
    faithful = args.kp is None and args.allocator is None
    print(f"replayed {len(res)} of {len(plant)} samples of {path} (open loop"
          + ("" if faithful else ", a different controller") + ")")
    if res.stopped:
        print(f"  stopped: {res.stop_reason}")
    print(f"  largest |replayed - logged| command: {plant.command_difference():.6g} {unit}")
    return 0


def cmd_serve(args):
    import signal

    from .plants import serve
    from .twin import Twin, TwinConfig
    cfg = TwinConfig.seed_1606() if args.rate == 1606 else TwinConfig.seed_200()
    if args.twin_config:
        try:
            cfg = TwinConfig.load(args.twin_config)
        except (ValueError, TypeError, OSError) as exc:
            raise CLIError(f"--twin-config: {exc}") from exc
    if args.mode:
        cfg = cfg.replace(mode=args.mode)
    if not 0 <= args.port <= 65535:
        raise CLIError(f"--port: expected 0..65535, got {args.port}")
    if args.watchdog is not None and args.watchdog <= 0:
        raise CLIError(f"--watchdog: expected a positive number of seconds, got "
                       f"{args.watchdog}")
    warm = Twin(cfg, seed=0)            # compile (or load) the kernel before serving
    warm.advance(warm.camera_period)
    plant = Twin(cfg, seed=args.seed)

    def ready(host, port):
        print(f"serving twin ({cfg.mode} mode, {1 / cfg.camera_period:.0f} Hz) on "
              f"{host}:{port}", flush=True)

    def stop(signum, frame):            # SIGTERM: unwind so the session zeroes the currents
        raise SystemExit(0)
    signal.signal(signal.SIGTERM, stop)
    try:
        serve(plant, args.host, args.port, watchdog=args.watchdog, once=args.once,
              ready=ready)
    except OSError as exc:
        raise CLIError(f"--port: cannot listen on {args.host}:{args.port}: {exc}") from exc
    return 0


def _add_camera_preset(p):
    """--rate (the twin's camera preset) and --twin-config."""
    p.add_argument("--rate", type=int, choices=(1606, 200), default=1606,
                   help="camera preset, Hz (default 1606)")
    p.add_argument("--twin-config", metavar="TWIN.toml", help="twin configuration (TOML)")


def _add_log_input(p):
    """The LOG argument, --rate (sampling rate of the log) and --temperature."""
    p.add_argument("log", metavar="LOG", help="run log (.h5 from magprobe, or .csv)")
    p.add_argument("--rate", type=positive_float,
                   help="sampling rate, Hz (default: from the times)")
    p.add_argument("--temperature", type=positive_float, default=295.0, help="K (default 295)")


def _add_outputs(p, json_help, plot_help):
    """--json FILE and --plot FILE.png."""
    p.add_argument("--json", metavar="FILE", help=json_help)
    p.add_argument("--plot", metavar="FILE.png", help=plot_help)


def add_hardware_parsers(sub, parents=()):
    r = sub.add_parser("replay", parents=list(parents),
                       help="replay a run log through its controller (open loop) "
                       "and compare the commands",
                       description="Rebuild the logged controller, allocator and trajectory "
                       "from the log's parameters, feed it the recorded measurements and "
                       "print the largest difference between the logged and the replayed "
                       "commands (0 for a faithful replay).  --kp/--allocator replay "
                       "through a different controller: its commands against the recorded "
                       "positions (open loop).")
    r.add_argument("log", metavar="LOG", help="run log of `magprobe simulate` (.h5 or .csv)")
    r.add_argument("--kp", type=float, help="replay with this gain (all axes), N/m "
                   "(default: the logged gains)")
    r.add_argument("--allocator", choices=("optimal", "constant"),
                   help="replay with this allocator (default: logged)")
    r.set_defaults(func=cmd_replay)
    v = sub.add_parser("serve", parents=list(parents),
                       help="serve the twin over TCP (the wire protocol of "
                                     "docs/hardware.md)")
    v.add_argument("--plant", choices=("twin",), default="twin", help="what to serve")
    v.add_argument("--host", default="127.0.0.1", help="interface (default 127.0.0.1)")
    v.add_argument("--port", type=int, default=5555, help="TCP port (0: a free one)")
    _add_camera_preset(v)
    v.add_argument("--mode", choices=("full", "fast"), help="twin mode (default: config's)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--watchdog", type=float, metavar="S",
                   help="zero the currents when the client is silent this long")
    v.add_argument("--once", action="store_true", help="exit after the first client")
    v.set_defaults(func=cmd_serve)


def cmd_psd(args):
    import numpy as np

    from .calibration import fit_position_psd
    from .io import nan_runs
    path = Path(args.log)
    if not path.is_file():
        raise CLIError(f"LOG: no such file: {path}")
    js = output_file(args.json, "--json") if args.json else None
    png = None
    if args.plot:
        png = output_file(args.plot, "--plot", suffixes=(".png", ".pdf", ".svg"))
    exclude = []
    for item in args.exclude or []:
        try:
            lo, hi = (float(v) for v in item.split(":"))
        except ValueError:
            raise CLIError(f"--exclude: expected F1:F2 in Hz, got {item!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise CLIError(f"--exclude: expected 0 <= F1 < F2 (finite, Hz), got {item!r}")
        exclude.append((lo, hi))
    data = _read_log(path)
    if "position_measured" not in data:
        raise CLIError(f"LOG: {path} has no 'position_measured' field (missing field)")
    t = np.asarray(data["time"], dtype=float)
    x = np.asarray(data["position_measured"], dtype=float)
    keep = t >= args.skip
    t, x = t[keep], x[keep]
    if t.size < 256:
        raise CLIError(f"LOG: expected at least 256 samples after --skip, got {t.size}")
    bad = nan_runs(x)
    if bad:
        idx = np.flatnonzero(keep)                   # sample numbers of the whole log
        bad = [(int(idx[a]), int(idx[b - 1]) + 1) for a, b in bad]
        raise CLIError(f"LOG: {path}: position_measured is NaN/inf in samples "
                       f"{_nan_ranges_text(bad)}; cut them out first")
    rate = args.rate or 1.0 / float(np.median(np.diff(t)))
    try:
        fit = fit_position_psd(x, rate, temperature=args.temperature, exclude=exclude,
                               model=args.model)
    except ValueError as exc:
        raise CLIError(f"psd: {exc}") from exc
    return _report_and_save(fit, js, png)


def _report_and_save(result, js, png):
    """Print a result's report, write it as JSON to ``js`` and its figure to ``png``
    (either may be None) → exit code 0."""
    print(result.report())
    if js is not None:
        result.to_json(js)
        print(f"wrote {js}")
    if png is not None:
        result.plot().savefig(png, dpi=120, bbox_inches="tight")
        print(f"wrote {png}")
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
    if not path.is_file():
        raise CLIError(f"LOG: no such file: {path}")
    js = output_file(args.json, "--json") if args.json else None
    png = output_file(args.plot, "--plot", suffixes=(".png", ".pdf", ".svg")) \
        if args.plot else None
    if args.exposure > 1:
        raise CLIError(f"--exposure: expected a fraction in [0, 1], got {args.exposure:g}")
    if args.adaptive >= 1:
        raise CLIError(f"--adaptive: expected a factor in [0, 1), got {args.adaptive:g}")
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
    return _report_and_save(est, js, png)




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


def add_calibrate_parser(sub, parents=()):
    from .calibration.forcefit import VARIANTS
    c = sub.add_parser("calibrate", parents=list(parents),
                       help="fit a force model to recorded steered runs "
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
    _add_outputs(c, "also write the full fit as JSON", "save the fit figure")
    c.set_defaults(func=cmd_calibrate)
    return c


# ----------------------------------------------------------------------------- parser

def build_parser():
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of an error")
    ap = _Parser(prog="magprobe", description="Multipole magnetic tweezers: "
                 "models, allocation, digital twin, control, calibration.")
    ap.add_argument("--version", action="version", version=f"magprobe {__version__}")
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", parents=[common], help="run the seed's experiments on the "
                       "digital twin and write the report (the main job)")
    r.add_argument("--out", default="magprobe-report", help="output folder "
                                                            "(default magprobe-report)")
    r.add_argument("--force", action="store_true", help="reuse an existing --out folder "
                   "(its metrics, report and logs are removed first)")
    r.add_argument("--seed", type=int_at_least(0), default=0, help="random seed (default 0)")
    r.add_argument("--quick", action="store_true", help="short runs (CI smoke test)")
    r.add_argument("--config", metavar="ACTUATOR.toml",
                   help="actuator description (TOML) for the twin and the models")
    r.add_argument("--stages", help="comma-separated subset of stages to run")
    r.add_argument("--workers", type=int_at_least(1), default=None,
                   help="worker processes (default: min(2, cores))")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("simulate", parents=[common],
                       help="one closed-loop run on the twin -> HDF5 run log")
    _add_camera_preset(s)
    s.add_argument("--config", metavar="ACTUATOR.toml",
                   help="actuator (TOML, any number of poles) for the twin and the controller's "
                        "model; replaces the twin configuration's actuator")
    s.add_argument("--faults", metavar="FAULTS.toml",
                   help="faults to inject (TOML, see magprobe.twin.faults)")
    s.add_argument("--duration", type=positive_float, default=10.0, help="simulated seconds")
    s.add_argument("--kp-fraction", type=positive_float, default=0.48,
                   help="K_p as a fraction of the stability limit πγ̂/(2τ̂_D) of the "
                        "calibration (or of the nominal priors) (default 0.48)")
    s.add_argument("--trajectory", choices=("hold", "circle", "tour"), default="hold")
    s.add_argument("--allocator", choices=("optimal", "constant"), default="optimal")
    s.add_argument("--drive", choices=("current", "hall"), default="current")
    s.add_argument("--seed", type=int_at_least(0), default=0)
    s.add_argument("--out", default="run.h5", help="run log to write (default run.h5)")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out")
    s.add_argument("--float64", action="store_true",
                   help="log every field as float64 (bit-exact, ~4x larger; default: "
                        "fixed point at steps far below each channel's noise)")
    s.add_argument("--calibration", default=None, metavar="FILE",
                   help="a calibration file (TOML/JSON, e.g. OUT/calibration.toml of "
                        "`magprobe run`): drag, loop delay and the calibrated controller "
                        "model; default: nominal priors (Stokes drag in water, the "
                        "tracker's pipeline delay, the nominal model)")
    s.set_defaults(func=cmd_simulate)

    p = sub.add_parser("psd", parents=[common],
                       help="fit the position PSD of a run log (HDF5 or CSV)")
    _add_log_input(p)
    p.add_argument("--skip", type=nonnegative_float, default=0.5,
                   help="skip the first seconds (0.5)")
    p.add_argument("--exclude", action="append", metavar="F1:F2",
                   help="exclude a frequency band, Hz (repeatable), e.g. 70:73")
    p.add_argument("--model", choices=("discrete", "continuous"), default="discrete")
    _add_outputs(p, "write the fit as JSON", "save the spectrum and fit")
    p.set_defaults(func=cmd_psd)

    e = sub.add_parser("estimate", parents=[common], help="external force and drag of a run "
                       "log (joint Kalman estimator, offline)")
    _add_log_input(e)
    e.add_argument("--delay", type=nonnegative_float,
                   help="loop delay, samples (default: PSD fit)")
    e.add_argument("--drag", type=positive_float, help="initial drag, N*s/m (default: PSD fit)")
    e.add_argument("--noise", type=nonnegative_float, default=0.0,
                   help="camera noise rms, m (0)")
    e.add_argument("--exposure", type=nonnegative_float, default=1.0,
                   help="camera exposure fraction (1)")
    e.add_argument("--adaptive", type=nonnegative_float, default=0.0,
                   help="innovation-adaptive q_E factor in [0, 1); 0: fixed Q")
    _add_outputs(e, "write the estimate summary as JSON", "save force and drag against time")
    e.set_defaults(func=cmd_estimate)

    c = sub.add_parser("scan", parents=[common],
                       help="topography scan with the force-clamped bead on the twin")
    c.add_argument("--surface", default="steps", help="steps|sinus|bumps|flat|FILE.npy "
                   "(heights in m over 8 µm; default steps of 20/50/100 nm)")
    c.add_argument("--pixels", type=int, default=12, help="pixels per side (default 12)")
    c.add_argument("--contact-force", type=float, default=0.15, metavar="PN",
                   help="contact force, pN (0.15)")
    c.add_argument("--force", dest="old_force", default=None, help=argparse.SUPPRESS)
    c.add_argument("--calibration", default="quick", metavar="FILE|quick|psd|nominal",
                   help="probe drag, delay and force model: a calibration file, quick "
                   "(default: PSD + a short steered tour on the twin's data), psd (PSD "
                   "only, nominal model) or nominal priors")
    c.add_argument("--adaptive", action="store_true", help="adaptive (gradient) scan")
    c.add_argument("--wall-drag", action=argparse.BooleanOptionalAction, default=True,
                   help="near-wall (Faxén/Brenner) drag in the twin, the realistic "
                   "condition (default); --no-wall-drag: the idealised wall")
    c.add_argument("--quick", action="store_true", help="short dwell per pixel "
                   "(settle + dwell 0.75 instead of 2 relaxation times r·γ0/F)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", default="scan_out", help="output folder (default scan_out)")
    c.set_defaults(func=cmd_scan)

    m = sub.add_parser("summary", parents=[common],
                       help="field and force at the centre per unit coil current")
    m.add_argument("--config", metavar="ACTUATOR.toml", help="actuator description (TOML)")
    m.add_argument("--current", type=finite_float, default=1.0,
                   help="coil current, A (default 1; at most the amplifier limit)")
    m.set_defaults(func=cmd_summary)

    w = sub.add_parser("sweep", parents=[common],
                       help="a built-in study (stability_map, monte_carlo, "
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
    add_calibrate_parser(sub, parents=[common])
    add_hardware_parsers(sub, parents=[common])
    return ap


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    _warn(message)


def main(argv=None):
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:        # --help/--version (0) or a one-line usage error (2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if not getattr(args, "func", None):
        ap.print_help()
        return 0
    debug = bool(getattr(args, "debug", False))
    with warnings.catch_warnings():
        if not debug:
            warnings.showwarning = _one_line_warning
        try:
            return args.func(args)
        except CLIError as exc:
            if debug:
                raise
            print(f"magprobe: error: {_one_line(exc)}", file=sys.stderr)
            return exc.code
        except BrokenPipeError:          # e.g. `magprobe summary | head`
            sys.stderr.close()
            return 0
        except KeyboardInterrupt:
            if debug:
                raise
            print("magprobe: interrupted", file=sys.stderr)
            return 130
        except Exception as exc:         # noqa: BLE001 - the one-line contract of the CLI
            if debug:
                raise
            print(f"magprobe: error: {args.command}: {type(exc).__name__}: {_one_line(exc)} "
                  f"(--debug shows the traceback)", file=sys.stderr)
            return 1


if __name__ == "__main__":
    sys.exit(main())
