"""Samples to detection per fault kind: the twin (1606 Hz, K_p = 0.48 of the stability
limit, optimal allocator, default SafetyMonitor) with one injected fault, over seeds.

    PYTHONPATH=src python benchmarks/faults.py [--seeds 5] [--cases hall]

``--cases`` keeps the cases whose name contains the text.  The "Hall drive" case runs the
Hall inner loop (nominal Hall model, offsets measured at zero current, set-points =
model voltages + offsets); its baseline is a Hall-driven run without a fault.

Counts are camera samples from the first sample at or after the fault's start to the
first sample carrying its flag (the escape count includes the camera delay).  Baseline:
the same runs without a fault (false flags, expected none).  Prints JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from magprobe.allocation.wrappers import OffsetAllocator
from magprobe.control.controllers import PController
from magprobe.control.loop import run_loop
from magprobe.control.safety import SafetyMonitor
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.experiments.hall import estimate_hall_offsets
from magprobe.experiments.settings import TrapSettings
from magprobe.schema import Flags
from magprobe.twin import Twin, TwinConfig
from magprobe.twin.faults import (
    AmplifierSaturation,
    BeadEscape,
    DragJump,
    FaultSchedule,
    FrameLoss,
    HallDropout,
    HallStuck,
    OpenCoil,
)

CFG = TwinConfig.seed_1606()
CASES = {
    "hall_dropout": (lambda: HallDropout(pole=2, start=0.3), Flags.HALL_FAULT, 0.6),
    "hall_stuck": (lambda: HallStuck(pole=1, start=0.3), Flags.HALL_FAULT, 0.6),
    "frame_loss (5 frames: recovers)": (lambda: FrameLoss(start=0.3, duration=5 / 1606),
                                        Flags.FRAME_DROPPED, 0.6),
    "frame_loss (30 frames: lost)": (lambda: FrameLoss(start=0.3, duration=30 / 1606),
                                     Flags.LOST, 0.6),
    "open_coil": (lambda: OpenCoil(pole=0, start=0.3), Flags.COIL_FAULT, 0.6),
    "open_coil (Hall drive, pole 1)": (lambda: OpenCoil(pole=1, start=0.3), Flags.COIL_FAULT,
                                       0.6),
    "saturation (20 mA)": (lambda: AmplifierSaturation(start=0.3, limit=0.02),
                           Flags.COIL_FAULT, 0.6),
    "drag_jump (x3: recovers)": (lambda: DragJump(start=0.7, factor=3.0), Flags.DRAG_JUMP,
                                 1.2),
    "escape (2 nN)": (lambda: BeadEscape(start=0.3, force=[2e-9, 0, 0]), Flags.ESCAPED, 0.6),
    "oscillation (K_p = 1.3 limit)": (None, Flags.OSCILLATING, 1.0),
}


def loop(faults, duration, seed, fraction=0.48, hall=False):
    """One trap at the centre with ``faults`` → LoopResult (current or Hall drive)."""
    twin = Twin(CFG, seed=seed)
    if hall:
        twin.degauss()
        offsets = estimate_hall_offsets(twin)
        twin.set_drive("hall")
        settings = TrapSettings.nominal(CFG.camera_rate)
        kp = settings.kp(fraction)
        model = settings.hall_model
        alloc = OffsetAllocator(make_allocator("optimal", model), offsets)
        max_input = model.input_limit + np.max(np.abs(offsets))
    else:
        kp = TrapSettings.nominal(CFG.camera_rate).kp(fraction)   # priors, not the twin's truth
        model = controller_model()
        alloc, max_input = make_allocator("optimal", model), model.input_limit
    return run_loop(FaultSchedule(faults).wrap(twin), PController(kp), alloc, np.zeros(3),
                    duration, safety=SafetyMonitor(), max_input=max_input)


def one(fault, flag, duration, seed, hall=False):
    res = loop([] if fault is None else [fault], duration, seed,
               1.3 if fault is None else 0.48, hall)
    k0 = 0 if fault is None else int(np.searchsorted(res.t, fault.start))
    hit = np.flatnonzero(res.flags & int(flag))
    return (int(hit[0]) - k0 if hit.size else None), res.stopped, res.stop_reason


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--cases", default="", help="keep the cases whose name contains this")
    args = ap.parse_args()
    table = {}
    for name, (make, flag, dur) in CASES.items():
        if args.cases not in name:
            continue
        hall = "Hall drive" in name
        rows = [one(None if make is None else make(), flag, dur, s, hall)
                for s in range(args.seeds)]
        ks = [r[0] for r in rows]
        table[name] = {"flag": flag.name, "samples_to_detection": ks,
                       "max": max((k for k in ks if k is not None), default=None),
                       "stopped": [r[1] for r in rows], "reason": rows[0][2]}
    false = {drive: [int(np.count_nonzero(loop([], 2.0, s, hall=drive == "hall").flags))
                     for s in range(args.seeds)]
             for drive in ("current", "hall") if drive != "hall" or "Hall" in args.cases
             or not args.cases}
    print(json.dumps({"benchmark": "faults", "rate_Hz": 1606, "seeds": args.seeds,
                      "baseline": "no fault, 2 s: flagged samples per seed and drive",
                      "baseline_flagged_samples": false, "table": table}, indent=2))


if __name__ == "__main__":
    main()
