"""Samples to detection per fault kind: the twin (1606 Hz, K_p = 0.48 of the stability
limit, optimal allocator, default SafetyMonitor) with one injected fault, over seeds.

    PYTHONPATH=src python benchmarks/faults.py [--seeds 5]

Counts are camera samples from the first sample at or after the fault's start to the
first sample carrying its flag (the escape count includes the camera delay).  Baseline:
the same runs without a fault (false flags, expected none).  Prints JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import run_loop
from magprobe.control.safety import SafetyMonitor
from magprobe.experiments.common import controller_model, make_allocator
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
    "saturation (20 mA)": (lambda: AmplifierSaturation(start=0.3, limit=0.02),
                           Flags.COIL_FAULT, 0.6),
    "drag_jump (x3: recovers)": (lambda: DragJump(start=0.7, factor=3.0), Flags.DRAG_JUMP,
                                 1.2),
    "escape (2 nN)": (lambda: BeadEscape(start=0.3, force=[2e-9, 0, 0]), Flags.ESCAPED, 0.6),
    "oscillation (K_p = 1.3 limit)": (None, Flags.OSCILLATING, 1.0),
}


def one(fault, flag, duration, seed):
    twin = Twin(CFG, seed=seed)
    frac = 1.3 if fault is None else 0.48
    kp = frac * stability_limit(CFG.true_drag, twin.effective_loop_delay())
    plant = FaultSchedule([] if fault is None else [fault]).wrap(twin)
    model = controller_model()
    res = run_loop(plant, PController(kp), make_allocator("optimal", model), np.zeros(3),
                   duration, safety=SafetyMonitor(), max_input=model.input_limit)
    k0 = 0 if fault is None else int(np.searchsorted(res.t, fault.start))
    hit = np.flatnonzero(res.flags & int(flag))
    return (int(hit[0]) - k0 if hit.size else None), res.stopped, res.stop_reason


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    table = {}
    for name, (make, flag, dur) in CASES.items():
        rows = [one(None if make is None else make(), flag, dur, s) for s in range(args.seeds)]
        ks = [r[0] for r in rows]
        table[name] = {"flag": flag.name, "samples_to_detection": ks,
                       "max": max((k for k in ks if k is not None), default=None),
                       "stopped": [r[1] for r in rows], "reason": rows[0][2]}
    false = []
    for s in range(args.seeds):
        twin = Twin(CFG, seed=s)
        kp = 0.48 * stability_limit(CFG.true_drag, twin.effective_loop_delay())
        model = controller_model()
        res = run_loop(twin, PController(kp), make_allocator("optimal", model), np.zeros(3),
                       2.0, safety=SafetyMonitor(), max_input=model.input_limit)
        false.append(int(np.count_nonzero(res.flags)))
    print(json.dumps({"benchmark": "faults", "rate_Hz": 1606, "seeds": args.seeds,
                      "baseline": "no fault, 2 s: flagged samples per seed",
                      "baseline_flagged_samples": false, "table": table}, indent=2))


if __name__ == "__main__":
    main()
