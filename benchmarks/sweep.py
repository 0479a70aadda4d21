"""mp.sweep on Dask: per-task overhead and the speed-up of two workers.

    python benchmarks/sweep.py [--tasks 400] [--points 16] [--repeat 3] [--quick]

Prints JSON with
- ``overhead``: an empty ``fn`` over ``--tasks`` points, one point per task, on a warm
  two-worker LocalCluster (reached by ``address=``, so start-up is excluded) against the
  serial backend in the same run: Dask's cost per task, ms (median of ``--repeat``
  interleaved trials), for the engine (one ``client.map``, results gathered in groups)
  and for the named baseline ``submit_each`` (the previous engine: one ``submit`` per
  task, ``result()`` per future, one ``cancel`` per future), run in the same trials;
- ``store``: the serial backend with and without an HDF5 store, ms per point;
- ``speedup``: the stability-map study (400 Hz, 1 s per point, nominal priors so no
  calibration runs) over ``--points`` points, serial against two workers (warm,
  automatic batching): the ratio serial/Dask wall;
- ``load_average``: the machine's 1-min load at the start and end (2 cores shared).
Baselines: the serial backend and ``submit_each``, measured in the same run.  Worker
start-up (process spawn, imports, numba cache loads) is reported apart as
``cluster_start_s``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from _util import emit

import magprobe as mp
from magprobe.sweeps import engine
from magprobe.sweeps.studies import StabilityMap


def empty(point, rng):
    return {"v": point["i"]}


def _submit_each(self, fn, seed, batches):
    """The previous engine's Dask path (the baseline)."""
    from dask.distributed import as_completed
    futures = [self.client.submit(engine.run_points, fn, seed, b, pure=False)
               for b in batches]
    try:
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        for fut in futures:
            fut.cancel()


def _wall(fn, grid, **kw):
    return mp.sweep(fn, grid, progress=False, **kw).timing["wall_s"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=400)
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="100 tasks, 8 points")
    args = ap.parse_args(argv)
    n_tasks, n_points = (100, 8) if args.quick else (args.tasks, args.points)
    load0 = os.getloadavg()[0]
    from dask.distributed import LocalCluster
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=":0")
    start = time.perf_counter() - t0
    addr = cluster.scheduler_address
    new_run = engine._Dask.run
    try:
        grid = {"i": list(range(n_tasks))}
        _wall(empty, {"i": [0, 1]}, address=addr, batch=1)                 # warm
        trials = {"serial": [], "dask": [], "submit_each": []}
        for _ in range(args.repeat):
            trials["serial"].append(_wall(empty, grid, backend="serial", batch=1))
            trials["dask"].append(_wall(empty, grid, address=addr, batch=1))
            engine._Dask.run = _submit_each
            try:
                trials["submit_each"].append(_wall(empty, grid, address=addr, batch=1))
            finally:
                engine._Dask.run = new_run
        med = {k: statistics.median(v) for k, v in trials.items()}
        per = {k: 1e3 * (med[k] - med["serial"]) / n_tasks for k in ("dask", "submit_each")}
        auto = mp.sweep(empty, grid, address=addr, progress=False)
        overhead = {"tasks": n_tasks, "repeat": args.repeat, "wall_s": trials,
                    "per_task_ms": per["dask"], "baseline_submit_each_per_task_ms":
                    per["submit_each"],
                    "ratio_baseline_over_engine": per["submit_each"] / per["dask"]
                    if per["dask"] > 0 else None,
                    "auto_batch": auto.timing["batch"], "auto_tasks": auto.timing["tasks"],
                    "auto_wall_s": auto.timing["wall_s"]}
        with tempfile.TemporaryDirectory() as d:
            mem = _wall(empty, grid, backend="serial", batch=1)
            h5 = _wall(empty, grid, backend="serial", batch=1, store=Path(d) / "s.h5")
        store = {"points": n_tasks, "memory_ms_per_point": 1e3 * mem / n_tasks,
                 "h5_store_ms_per_point": 1e3 * h5 / n_tasks}
        study = StabilityMap(duration=1.0, settle=0.25, settings="nominal")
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
                   "store": store, "speedup": speedup,
                   "load_average": {"start": load0, "end": os.getloadavg()[0],
                                    "cores": os.cpu_count()},
                   "note": "2 cores shared with other jobs: timings under contention"})


if __name__ == "__main__":
    main()
