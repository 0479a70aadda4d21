"""Closed-loop throughput: controller + allocator + camera-rate twin, against real time.

    python benchmarks/loop.py [--seconds 5] [--quick]

Prints JSON: loop steps per second and the ratio to real time at 1606 Hz, for the full
twin (100 kHz magnetic inner loop with hysteresis) and the fast camera-rate twin, both
the default 1606 Hz preset (its command latency included: processing + magnetization
lag), with a PI controller on feedback linearization (the exact allocator inverts the
force model):

* ``python_*``: the Python ``run_loop`` with the optimal allocator's global tracker (a
  full search every sample: the loop of the issue, the named baseline), with its fast
  tracker, and with the constant-constraint baseline;
* ``compiled_*``: :func:`magprobe.control.fastloop.run_loop_compiled` (the same PI
  controller, exact allocator and twin in one numba kernel per block): ``fast`` (the
  fast tracker's compiled decision, the same as the Python fast tracker's), ``certified``
  (certified warm starts, the global search as fallback) and ``global`` (the global
  search every sample), with the allocation counts;
* ``plant_only_*``: the twin's stepping kernel alone per frame (the ceiling);
* ``segments_*``: the compiled loop with the fast tracker run on for ``--segments``
  successive 5 s segments with one twin and one tracker: steps/s and full searches per
  segment (the tracker's memory of full searches fills in the first segment: a held
  bead's feedback force turns at random, one full search per new direction);
* ``startup_new_process``: two fresh Python processes in turn each run a short compiled
  loop: CPU and wall time of that first run and numba's cache hits and misses of the
  block kernel (the first process may compile; the second loads it from the cache).

Every compiled case reports ``vs_python`` (its steps/s over the Python loop's with the
global tracker on the same twin mode, measured in this run), ``vs_python_fast`` (over
the Python loop with the same fast tracker) and ``real_time_ratio`` (simulated / wall
time), and the same per CPU second of this process (``*_cpu``: the time the loop had a
core, which is what "on one core" means on a shared machine); the target is
``target_steps_per_second`` (48k steps/s = 30× real time) on one core, judged on the
CPU-time rate.  ``load_average`` says how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _util import emit

from magprobe.allocation import OptimalAllocator
from magprobe.control.controllers import PIController
from magprobe.control.fastloop import run_loop_compiled
from magprobe.control.loop import run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import Twin, TwinConfig

TARGET = 48_000.0


def one(mode, allocator, seconds, engine="python", allocation=None):
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    model = controller_model()

    def run(duration):
        plant = Twin(cfg, seed=0)
        kp = TrapSettings.nominal(cfg.camera_rate).kp(0.47)   # priors, not the twin's truth
        ctrl = PIController(kp, 0.2 * kp / 0.05)
        if allocator == "fast":
            alloc = OptimalAllocator(model).tracker("fast")
        else:
            alloc = make_allocator(allocator, model)
        if engine == "python":
            return run_loop(plant, ctrl, alloc, np.zeros(3), duration), alloc
        return run_loop_compiled(plant, ctrl, alloc, np.zeros(3), duration,
                                 allocation=allocation), alloc

    run(0.05)                                                   # compile / warm up
    t0, c0 = time.perf_counter(), time.process_time()
    res, alloc = run(seconds)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"steps": len(res), "wall_s": wall, "cpu_s": cpu, "stopped": bool(res.stopped),
           "steps_per_second": len(res) / wall, "real_time_ratio": seconds / wall,
           "steps_per_cpu_second": len(res) / cpu, "real_time_ratio_cpu": seconds / cpu}
    if engine == "compiled":
        out |= {k: int(v) for k, v in res.extras.items()}
    if allocator == "fast":
        out["tracker_counts"] = alloc.counts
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


def segments(mode, n_segments, seconds=5.0):
    """Successive compiled runs on one twin and one fast tracker (memory kept)."""
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    kp = TrapSettings.nominal(cfg.camera_rate).kp(0.47)
    plant, ctrl = Twin(cfg, seed=0), PIController(kp, 0.2 * kp / 0.05)
    trk = OptimalAllocator(controller_model()).tracker("fast")
    out, full = [], 0
    for _ in range(n_segments):
        c0, t0 = time.process_time(), time.perf_counter()
        res = run_loop_compiled(plant, ctrl, trk, np.zeros(3), seconds)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        out.append({"steps": len(res), "steps_per_cpu_second": len(res) / cpu,
                    "steps_per_second": len(res) / wall,
                    "full_searches": trk.counts["full"] - full})
        full = trk.counts["full"]
    return out


_CHILD = """
import json, time
c0, t0 = time.process_time(), time.perf_counter()
import numpy as np
from magprobe.allocation import OptimalAllocator
from magprobe.control.controllers import PController
from magprobe.control.fastloop import block_kernel, run_loop_compiled
from magprobe.experiments.common import controller_model
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import Twin, TwinConfig
c1, t1 = time.process_time(), time.perf_counter()
run_loop_compiled(Twin(TwinConfig.seed_1606(), seed=0),
                  PController(TrapSettings.nominal(1606.0).kp(0.47)),
                  OptimalAllocator(controller_model()).tracker("fast"), np.zeros(3), 0.01)
print(json.dumps({"import_cpu_s": c1 - c0, "first_run_cpu_s": time.process_time() - c1,
                  "first_run_wall_s": time.perf_counter() - t1,
                  "cache_hits": sum(block_kernel.stats.cache_hits.values()),
                  "cache_misses": sum(block_kernel.stats.cache_misses.values())}))
"""


def startup_new_process():
    import json
    import subprocess
    import sys
    from pathlib import Path
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = dict(os.environ, PYTHONPATH=src)
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                             env=env, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {"first_process": runs[0], "second_process": runs[1]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--segments", type=int, default=4,
                    help="successive 5 s compiled segments per twin mode (segments_*)")
    args = ap.parse_args(argv)
    secs = 1.0 if args.quick else args.seconds
    load0 = os.getloadavg()[0]
    cases = {"startup_new_process": startup_new_process()}
    for mode in ("full", "fast"):
        for alloc in ("optimal", "fast", "constant"):
            cases[f"python_{mode}_{alloc}"] = one(mode, alloc, secs)
        cases[f"plant_only_{mode}"] = plant_only(mode)
        base = cases[f"python_{mode}_optimal"]
        base_fast = cases[f"python_{mode}_fast"]
        for allocation in ("fast", "certified", "global"):
            c = one(mode, "fast" if allocation == "fast" else "optimal", secs, "compiled",
                    allocation)
            c["vs_python"] = c["steps_per_second"] / base["steps_per_second"]
            c["vs_python_cpu"] = c["steps_per_cpu_second"] / base["steps_per_cpu_second"]
            c["vs_python_fast_cpu"] = (c["steps_per_cpu_second"]
                                       / base_fast["steps_per_cpu_second"])
            c["meets_target"] = c["steps_per_cpu_second"] >= TARGET
            cases[f"compiled_{mode}_{allocation}"] = c
        seg = segments(mode, 1 if args.quick else args.segments)
        for r in seg:
            r["meets_target"] = r["steps_per_cpu_second"] >= TARGET
        cases[f"segments_{mode}"] = seg
    emit("loop", {"camera_rate_Hz": 1606.0,
                  "twin": "TwinConfig.seed_1606() (command latency included), seed 0",
                  "controller": "PIController on the exact allocator (feedback linearization)",
                  "baseline": "python run_loop with the optimal allocator's global tracker "
                              "(same twin mode)",
                  "target_steps_per_second": TARGET, "simulated_seconds": secs,
                  "load_average": [load0, os.getloadavg()[0]], "cpus": os.cpu_count(),
                  "cases": cases})


if __name__ == "__main__":
    main()
