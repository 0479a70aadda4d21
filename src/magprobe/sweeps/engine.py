"""Run ``fn(point, rng)`` over a grid, serially or on Dask, with identical results.

The first two pending points run as one task and are timed (the second, warm, sets
the pace: the first may include imports and compilation); the others go in batches
sized so that a task takes at least :data:`MIN_TASK_SECONDS` (Dask's own cost is a
few ms per task), at most about a second, and there are a few tasks per worker.
Results stream into the store as tasks finish; a re-run with the same store skips the
points already there.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .._validation import as_int
from ..results import FitResult
from .grid import Grid, check_seed, make_grid, normalize_outputs, point_rng
from .store import DONE, open_store, output_dims

#: Lower bound of the work per Dask task, s (amortizes the ~1–4 ms task overhead).
MIN_TASK_SECONDS = 0.1
#: Upper bound aimed at per task, s (keeps progress and streaming fine-grained).
MAX_TASK_SECONDS = 1.0
BACKENDS = ("dask", "serial")


def run_points(fn, seed: int, items) -> list:
    """Evaluate ``fn`` on ``items`` [(index, point), ...]; returns [(index, outputs, s)].

    Runs on the workers; each point draws from its own :func:`point_rng` stream.
    """
    out = []
    for index, point in items:
        rng = point_rng(seed, index)
        t0 = time.perf_counter()
        res = normalize_outputs(fn(dict(point), rng), index)
        out.append((index, res, time.perf_counter() - t0))
    return out


def batch_size(first_seconds: float, remaining: int, workers: int) -> int:
    """Points per task: ≥ MIN_TASK_SECONDS of work, ≤ ~MAX_TASK_SECONDS, ~4 tasks/worker."""
    per = max(first_seconds, 1e-7)
    low = math.ceil(MIN_TASK_SECONDS / per)
    high = max(low, math.floor(MAX_TASK_SECONDS / per))
    balanced = math.ceil(remaining / max(1, 4 * workers))
    return int(max(1, low, min(balanced, high)))


@dataclass
class SweepResult(FitResult):
    """Outcome of :func:`sweep`.

    Attributes
    ----------
    grid : Grid
    seed : int
    outputs : dict name -> ndarray (n_points, ...)
        ``fn``'s outputs in grid order (NaN / 0 where ``done`` is False).
    done : (n_points,) bool
        Points computed (False only after an interrupted or ``max_points`` run).
    store : str or None
    timing : dict
        ``first_point_s``, ``batch``, ``tasks``, ``computed``, ``skipped``, ``wall_s``,
        ``backend``, ``workers``, ``dashboard``.
    """

    grid: Grid
    seed: int
    outputs: dict
    done: np.ndarray
    store: str | None = None
    timing: dict = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return bool(np.all(self.done))

    @property
    def records(self) -> list:
        """One dict per point, in grid order: the parameters, then ``fn``'s outputs
        (numpy scalars or arrays); points not computed are left out."""
        recs = []
        for i, p in enumerate(self.grid.points):
            if not self.done[i]:
                continue
            rec = dict(p)
            for k, v in self.outputs.items():
                rec[k] = v[i][()] if v.ndim == 1 else v[i].copy()
            recs.append(rec)
        return recs

    def to_xarray(self):
        """An ``xarray.Dataset``: the grid as coordinates, one variable per output,
        ``_done`` marking the computed points."""
        import xarray as xr
        g = self.grid
        coords = {}
        if g.product:
            coords = {n: list(a) for n, a in zip(g.names, g.axes, strict=True)}
        else:
            coords = {"point": np.arange(g.size)}
            for n in g.names:
                coords[n] = ("point", [p[n] for p in g.points])
        data = {DONE: (g.dims, self.done.reshape(g.shape))}
        for k, v in self.outputs.items():
            data[k] = (g.dims + output_dims(k, v.shape[1:]), v.reshape(g.shape + v.shape[1:]))
        return xr.Dataset(data, coords=coords, attrs={"seed": self.seed})

    def to_dict(self) -> dict:
        return {"grid": self.grid.describe(), "seed": self.seed, "store": self.store,
                "done": self.done.tolist(), "timing": dict(self.timing),
                "outputs": {k: v.tolist() for k, v in self.outputs.items()}}

    def report(self) -> str:
        t = self.timing
        lines = [f"sweep: {int(self.done.sum())}/{self.grid.size} points over "
                 f"{', '.join(self.grid.names)} (seed {self.seed}, backend "
                 f"{t.get('backend')}, {t.get('workers')} worker(s))",
                 f"  computed {t.get('computed', 0)}, resumed {t.get('skipped', 0)}, "
                 f"{t.get('tasks', 0)} task(s) of {t.get('batch')} point(s), "
                 f"first point {t.get('first_point_s', float('nan')):.3g} s, "
                 f"wall {t.get('wall_s', float('nan')):.3g} s"]
        if self.store:
            lines.append(f"  store: {self.store}")
        return "\n".join(lines)


def _progress(total, initial, enabled):
    from tqdm.auto import tqdm
    return tqdm(total=total, initial=initial, desc="sweep", unit="pt", disable=not enabled,
                file=sys.stderr)


class _Serial:
    workers = 1
    dashboard = None

    def run(self, fn, seed, batches):
        for b in batches:
            yield run_points(fn, seed, b)

    def close(self):
        pass


class _Dask:
    def __init__(self, address, workers):
        from dask.distributed import Client, LocalCluster
        self._cluster = None
        if address is not None:
            self.client = Client(address)
        else:
            n = (os.cpu_count() or 1) if workers is None else workers
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True)
            self.client = Client(self._cluster)
        info = self.client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))
        self.dashboard = self.client.dashboard_link
        print(f"dask dashboard: {self.dashboard}", file=sys.stderr, flush=True)

    def run(self, fn, seed, batches):
        """Submit every batch in one message (``client.map``), gather finished results in
        groups (``as_completed(..., with_results=True).batches()``) and cancel what is
        left in one call: per task, one scheduler round trip instead of three."""
        from dask.distributed import as_completed
        if not batches:
            return
        futures = self.client.map(run_points, [fn] * len(batches), [seed] * len(batches),
                                  batches, pure=False)
        try:
            for group in as_completed(futures, with_results=True).batches():
                for _, res in group:
                    yield res
        finally:
            left = [f for f in futures if not f.done()]
            if left:
                self.client.cancel(left)

    def close(self):
        self.client.close()
        if self._cluster is not None:
            self._cluster.close(timeout=20)


def sweep(fn, grid, *, backend="dask", address=None, workers=None, store=None, seed=0,
          batch=None, progress=True, max_points=None) -> SweepResult:
    """Evaluate ``fn(point, rng)`` at every point of ``grid``; identical on every backend.

    Parameters
    ----------
    fn : callable
        ``fn(point: dict, rng: numpy.random.Generator) -> dict`` of scalars or arrays
        (numbers or bools; the same names, shapes and dtypes at every point).  Must be
        picklable for the Dask backend (a module-level function or a dataclass instance
        with ``__call__``); it should draw its randomness only from ``rng``.
    grid : dict of lists or list of dicts
        A dict gives the Cartesian product of its value lists (first key slowest); a
        list gives one point per dict.  Values: numbers, bools or strings.
    backend : {"dask", "serial"}
        ``"dask"``: a ``dask.distributed`` cluster — the scheduler at ``address``, or a
        ``LocalCluster`` of ``workers`` single-threaded processes (default: one per
        CPU); the dashboard address is printed.  ``"serial"``: this process.
    address : str, optional
        Scheduler address of an existing cluster (e.g. ``"tcp://10.0.0.5:8786"``).
    workers : int, optional
        Worker processes of the LocalCluster.
    store : path, optional
        A netCDF-4/HDF5 file the results stream into (xarray-readable, the grid as
        coordinates).  If it exists and holds the same grid and seed, its finished
        points are kept and only the rest computed (resume); a different sweep there
        (grid, seed, ``fn``'s qualified name, or a dataclass study's options: see
        :func:`magprobe.sweeps.store.fn_identity`) is a ValueError naming what differs.
    seed : int
        Root seed: point ``i`` gets ``default_rng(SeedSequence(seed, spawn_key=(i,)))``.
    batch : int, optional
        Points per task (default: sized from the time of a warm point of the first
        task so a task runs ≥ 0.1 s, ≤ ~1 s, about four tasks per worker).
    progress : bool
        Show a tqdm progress bar (on stderr).
    max_points : int, optional
        Compute at most this many new points, then stop (the store resumes later).

    Returns
    -------
    SweepResult
        ``.records`` (grid order), ``.to_xarray()``, ``.outputs``, ``.done``, ``.timing``.
    """
    if not callable(fn):
        raise TypeError(f"fn: expected a callable fn(point, rng) -> dict, "
                        f"got {type(fn).__name__}")
    g: Grid = make_grid(grid)
    seed = check_seed(seed)
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if address is not None and not isinstance(address, str):
        raise TypeError(f"address: expected a scheduler address (str), "
                        f"got {type(address).__name__}")
    if backend == "serial" and (address is not None or workers is not None):
        raise ValueError("address/workers: only for backend='dask', got backend='serial'")
    if workers is not None:
        if address is not None:
            raise ValueError("workers: size of the LocalCluster; not used with address=")
        workers = as_int(workers, "workers", minimum=1)
    if batch is not None:
        batch = as_int(batch, "batch", minimum=1)
    if max_points is not None:
        max_points = as_int(max_points, "max_points", minimum=0)
    t_start = time.perf_counter()
    st = open_store(store, g, seed, fn)
    runner = None
    timing = {"backend": backend, "skipped": int(st.done.sum()), "computed": 0, "tasks": 0,
              "batch": batch, "first_point_s": float("nan")}
    try:
        pending = [i for i in range(g.size) if not st.done[i]]
        if max_points is not None:
            pending = pending[:max_points]
        runner = _Serial() if backend == "serial" or not pending else _Dask(address, workers)
        timing.update(workers=runner.workers, dashboard=runner.dashboard)
        bar = _progress(g.size, timing["skipped"], progress)
        try:
            def consume(results):
                for index, outputs, _ in results:
                    st.write(index, outputs)
                st.flush()
                timing["computed"] += len(results)
                timing["tasks"] += 1
                bar.update(len(results))

            if pending:
                # the first task: the first two points; the second one's time (imports and
                # compilation done by then) sizes the batches
                first = [(i, g.points[i]) for i in pending[:2]]
                for res in runner.run(fn, seed, [first]):
                    timing["first_point_s"] = min(r[2] for r in res)
                    consume(res)
                rest = pending[2:]
                b = batch or batch_size(timing["first_point_s"], len(rest), runner.workers)
                b = min(b, max(1, len(rest)))
                timing["batch"] = b
                batches = [[(i, g.points[i]) for i in rest[k:k + b]]
                           for k in range(0, len(rest), b)]
                for res in runner.run(fn, seed, batches):
                    consume(res)
        finally:
            bar.close()
    finally:
        st.close()
        if runner is not None:
            runner.close()
    timing["wall_s"] = time.perf_counter() - t_start
    if not st.outputs:
        raise ValueError("sweep: no point computed (max_points=0 on a new store?)")
    return SweepResult(g, seed, dict(st.outputs), st.done.copy(),
                       None if store is None else str(store), timing)


def open_sweep(path):
    """The xarray Dataset of a sweep store (``_done`` marks the computed points)."""
    import xarray as xr
    return xr.open_dataset(path, engine="h5netcdf")
