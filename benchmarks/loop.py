"""Closed-loop throughput: controller + allocator + camera-rate twin, against real time.

    python benchmarks/loop.py [--seconds 5] [--quick]

Prints JSON: loop steps per second and the ratio to real time at 1606 Hz, for the full
twin (100 kHz magnetic inner loop with hysteresis) and the fast camera-rate twin:

* ``python_*``: today's Python ``run_loop`` with the optimal allocator (its global
  tracker) and the constant-constraint baseline — the named baseline;
* ``compiled_*``: :func:`magprobe.control.fastloop.run_loop_compiled` (the same P
  controller, exact allocator and twin in one numba kernel per block), with the
  allocator's global search every sample (``global``) or certified warm starts with
  the global search as fallback (``certified``), and how many samples needed the
  search;
* ``plant_only_*``: the twin's stepping kernel alone per frame (the ceiling).

Every compiled case reports ``vs_python`` (its steps/s over the Python loop's with the
optimal allocator on the same twin mode, measured in this run) and ``real_time_ratio``
(simulated / wall time), and the same per CPU second of this process (``*_cpu``: the
time the loop had a core, which is what "on one core" means on a shared machine);
the target is ``target_steps_per_second`` (48k steps/s = 30× real time) on one core,
judged on the CPU-time rate.  ``load_average`` says how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _util import emit

from magprobe.control.controllers import PController, stability_limit
from magprobe.control.fastloop import run_loop_compiled
from magprobe.control.loop import run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.twin import Twin, TwinConfig

TARGET = 48_000.0


def one(mode, allocator, seconds, engine="python", allocation="global"):
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    model = controller_model()

    def run(duration):
        plant = Twin(cfg, seed=0)
        kp = 0.47 * stability_limit(cfg.true_drag, plant.effective_loop_delay())
        alloc = make_allocator(allocator, model)
        if engine == "python":
            return run_loop(plant, PController(kp), alloc, np.zeros(3), duration)
        return run_loop_compiled(plant, PController(kp), alloc, np.zeros(3), duration,
                                 allocation=allocation)

    run(0.05)                                                   # compile / warm up
    t0, c0 = time.perf_counter(), time.process_time()
    res = run(seconds)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"steps": len(res), "wall_s": wall, "cpu_s": cpu,
           "steps_per_second": len(res) / wall, "real_time_ratio": seconds / wall,
           "steps_per_cpu_second": len(res) / cpu, "real_time_ratio_cpu": seconds / cpu}
    if engine == "compiled":
        out |= {k: int(v) for k, v in res.extras.items()}
    return out


def plant_only(mode, frames=2000):
    """The twin's stepping kernel alone, one camera frame per call (CPU s per frame):
    the ceiling of any loop on this twin mode (includes ~1 µs of Python call)."""
    hook = Twin(TwinConfig.seed_1606().replace(mode=mode), seed=0).compiled_step()
    args = hook.prepare(frames + 1)
    hook.advance(hook.frame_steps, *args)
    c0 = time.process_time()
    for _ in range(frames):
        hook.advance(hook.frame_steps, *args)
    per = (time.process_time() - c0) / frames
    return {"cpu_s_per_frame": per, "steps_per_cpu_second": 1.0 / per}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    secs = 1.0 if args.quick else args.seconds
    load0 = os.getloadavg()[0]
    cases = {}
    for mode in ("full", "fast"):
        for alloc in ("optimal", "constant"):
            cases[f"python_{mode}_{alloc}"] = one(mode, alloc, secs)
        cases[f"plant_only_{mode}"] = plant_only(mode)
        base = cases[f"python_{mode}_optimal"]["steps_per_second"]
        base_cpu = cases[f"python_{mode}_optimal"]["steps_per_cpu_second"]
        for allocation in ("global", "certified"):
            c = one(mode, "optimal", secs, "compiled", allocation)
            c["vs_python"] = c["steps_per_second"] / base
            c["vs_python_cpu"] = c["steps_per_cpu_second"] / base_cpu
            c["meets_target"] = c["steps_per_cpu_second"] >= TARGET
            cases[f"compiled_{mode}_{allocation}"] = c
    emit("loop", {"camera_rate_Hz": 1606.0,
                  "baseline": "python run_loop with the optimal allocator (same twin mode)",
                  "target_steps_per_second": TARGET, "simulated_seconds": secs,
                  "load_average": [load0, os.getloadavg()[0]], "cpus": os.cpu_count(),
                  "cases": cases})


if __name__ == "__main__":
    main()
