"""The ``magprobe`` command (argparse: stdlib, subcommands, no extra dependency)."""

from __future__ import annotations

import argparse
import sys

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


def build_parser():
    ap = argparse.ArgumentParser(prog="magprobe", description="Multipole magnetic tweezers: "
                                 "models, allocation, digital twin, control, calibration.")
    ap.add_argument("--version", action="version", version=f"magprobe {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    s = sub.add_parser("summary", help="field and force at the centre per unit coil current")
    s.add_argument("--config", metavar="ACTUATOR.toml", help="actuator description (TOML)")
    s.add_argument("--current", type=float, default=1.0, help="coil current, A (default 1)")
    s.set_defaults(func=cmd_summary)
    r = sub.add_parser("run", help="the main job (for now: the physics summary of the actuator)")
    r.add_argument("--config", metavar="ACTUATOR.toml", help="actuator description (TOML)")
    r.add_argument("--current", type=float, default=1.0, help="coil current, A (default 1)")
    r.set_defaults(func=cmd_summary)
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
