"""Closed-loop throughput: controller + allocator + camera-rate twin, against real time.

    python benchmarks/loop.py [--seconds 5] [--quick]

Prints JSON: loop steps per second and the ratio to real time at 1606 Hz, for the full
twin (100 kHz magnetic inner loop with hysteresis) and the fast camera-rate twin, with
the optimal allocator (warm-started tracker) and the constant-constraint baseline.
Baseline: real time (1606 steps per second).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _util import emit

from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.twin import Twin, TwinConfig


def one(mode, allocator, seconds):
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    plant = Twin(cfg, seed=0)
    kp = 0.47 * stability_limit(cfg.true_drag, plant.effective_loop_delay())
    model = controller_model()
    alloc = make_allocator(allocator, model)
    run_loop(plant, PController(kp), alloc, np.zeros(3), 0.05)          # compile / warm up
    t0 = time.perf_counter()
    res = run_loop(plant, PController(kp), alloc, np.zeros(3), seconds)
    wall = time.perf_counter() - t0
    return {"steps": len(res), "wall_s": wall, "steps_per_second": len(res) / wall,
            "real_time_ratio": seconds / wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    secs = 1.0 if args.quick else args.seconds
    cases = {f"{mode}_{alloc}": one(mode, alloc, secs)
             for mode in ("full", "fast") for alloc in ("optimal", "constant")}
    emit("loop", {"camera_rate_Hz": 1606.0, "baseline": "real time (1606 steps/s)",
                  "simulated_seconds": secs, "cases": cases})


if __name__ == "__main__":
    main()
