"""mp.sweep on Dask: per-task overhead and the speed-up of two workers.

    python benchmarks/sweep.py [--tasks 400] [--points 16] [--quick]

Prints JSON with
- ``overhead``: an empty ``fn`` over ``--tasks`` points, one point per task, on a warm
  two-worker LocalCluster (reached by ``address=``, so start-up is excluded) against the
  serial backend in the same run: Dask's cost per task, ms;
- ``speedup``: the stability-map study (400 Hz, 1 s per point) over ``--points`` points,
  serial against two workers (warm, automatic batching): the ratio serial/Dask wall.
Baselines: the serial backend, measured in the same run.  Worker start-up (process
spawn, imports, numba cache loads) is reported apart as ``cluster_start_s``.
"""

from __future__ import annotations

import argparse
import time

from _util import emit

import magprobe as mp
from magprobe.sweeps.studies import StabilityMap


def empty(point, rng):
    return {"i": point["i"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=400)
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="100 tasks, 8 points")
    args = ap.parse_args(argv)
    n_tasks, n_points = (100, 8) if args.quick else (args.tasks, args.points)
    from dask.distributed import LocalCluster
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=":0")
    start = time.perf_counter() - t0
    addr = cluster.scheduler_address
    try:
        grid = {"i": list(range(n_tasks))}
        mp.sweep(empty, {"i": [0, 1]}, address=addr, batch=1, progress=False)   # warm
        ser = mp.sweep(empty, grid, backend="serial", batch=1, progress=False)
        par = mp.sweep(empty, grid, address=addr, batch=1, progress=False)
        auto = mp.sweep(empty, grid, address=addr, progress=False)
        overhead = {"tasks": n_tasks, "serial_wall_s": ser.timing["wall_s"],
                    "dask_wall_s": par.timing["wall_s"],
                    "per_task_ms": 1e3 * (par.timing["wall_s"] - ser.timing["wall_s"])
                    / n_tasks,
                    "auto_batch": auto.timing["batch"], "auto_tasks": auto.timing["tasks"],
                    "auto_wall_s": auto.timing["wall_s"]}
        study = StabilityMap(duration=1.0, settle=0.25)
        fr = [0.5 + 0.4 * k / max(1, n_points - 1) for k in range(n_points)]
        grid = {"kp_fraction": fr, "delay_samples": [2], "camera_rate": [400.0]}
        warm = {"kp_fraction": [0.5, 0.6], "delay_samples": [2], "camera_rate": [400.0]}
        mp.sweep(study, warm, address=addr, batch=1, progress=False)   # imports, numba caches
        mp.sweep(study, warm, backend="serial", progress=False)
        s = mp.sweep(study, grid, backend="serial", progress=False)
        d = mp.sweep(study, grid, address=addr, progress=False)
        same = all(s.outputs[k].tobytes() == d.outputs[k].tobytes() for k in s.outputs)
        speedup = {"points": n_points, "serial_wall_s": s.timing["wall_s"],
                   "dask_wall_s": d.timing["wall_s"], "batch": d.timing["batch"],
                   "first_point_s": s.timing["first_point_s"],
                   "ratio_serial_over_dask": s.timing["wall_s"] / d.timing["wall_s"],
                   "identical_bytes": same}
    finally:
        cluster.close()
    emit("sweep", {"cluster_start_s": start, "workers": 2, "overhead": overhead,
                   "speedup": speedup,
                   "note": "2 cores shared with other jobs: timings under contention"})


if __name__ == "__main__":
    main()
