"""Where sweep results go: memory, or an HDF5 (netCDF-4) file xarray opens directly.

The file holds the grid as coordinates (a product grid: one dimension per parameter; a
list grid: a ``point`` dimension with the parameters as variables on it), one variable
per output of ``fn`` with dimensions ``(*grid dims, <output>_0, <output>_1, ...)``, and
``_done`` (1 where the point has been written).  Its ``magprobe_sweep`` attribute
(JSON: grid, seed and the study — ``fn``'s qualified name and, for a dataclass study,
its options; see :func:`fn_identity`) identifies the sweep, so a re-run resumes only the
same sweep: another grid, seed, study or option is refused.
Open it with ``xarray.open_dataset(path, engine="h5netcdf")`` or
:func:`magprobe.sweeps.open_sweep`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import re
import time
import warnings
from pathlib import Path

import numpy as np

from .grid import POINT_DIM, Grid

DONE = "_done"
FINGERPRINT = "magprobe_sweep"
#: Shortest interval between two writes of a store's arrays to its file, s.
FLUSH_SECONDS = 1.0


def output_dims(name: str, shape: tuple) -> tuple:
    return tuple(f"{name}_{k}" for k in range(len(shape)))


def _option(value):
    """JSON form of one study option; a path to an existing file also gives its content's
    SHA-256 (a calibration file changed in place is another study)."""
    from ..results import to_jsonable
    if isinstance(value, (str, os.PathLike)) and os.path.isfile(value):
        digest = hashlib.sha256(Path(value).read_bytes()).hexdigest()
        return {"path": os.fspath(value), "sha256": digest}
    if dataclasses.is_dataclass(value) and not isinstance(value, type) \
            and not hasattr(value, "to_dict"):
        return {f.name: _option(getattr(value, f.name)) for f in dataclasses.fields(value)}
    try:
        return to_jsonable(value)
    except TypeError:           # no JSON form: its repr without the memory address
        return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(value))


def fn_identity(fn) -> dict:
    """What a store records of the swept callable: ``{"fn": qualified name, "options":
    ...}``.

    A dataclass instance (the built-in studies) gives its class and fields (so
    ``StabilityMap(settings="nominal")`` and ``StabilityMap(settings="psd")`` differ, and
    two equal instances agree); a function or another object gives its qualified name.
    An object may declare the computation it stands for with a ``sweep_identity``
    attribute (a dict, or a method returning one), e.g. a wrapper that adds logging.
    """
    ident = getattr(fn, "sweep_identity", None)
    if ident is not None:
        ident = ident() if callable(ident) else ident
        if not isinstance(ident, dict):
            raise TypeError(f"fn.sweep_identity: expected a dict, got {type(ident).__name__}")
        return json.loads(json.dumps(_option(ident), sort_keys=True))
    if isinstance(fn, functools.partial):        # the function and what is bound to it
        return json.loads(json.dumps({"fn": fn_identity(fn.func), "args": _option(
            list(fn.args)), "keywords": _option(dict(fn.keywords))}, sort_keys=True))
    target = fn if hasattr(fn, "__qualname__") else type(fn)
    name = f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', '?')}"
    options = None
    if dataclasses.is_dataclass(fn) and not isinstance(fn, type):
        options = {f.name: _option(getattr(fn, f.name)) for f in dataclasses.fields(fn)}
    return json.loads(json.dumps({"fn": name, "options": options}, sort_keys=True))


def fingerprint(grid: Grid, seed: int, fn=None) -> str:
    """The store's identity: grid, seed and (unless None) :func:`fn_identity` of ``fn``."""
    d = {"grid": grid.describe(), "seed": seed}
    if fn is not None:
        d["study"] = fn_identity(fn)
    return json.dumps(d, sort_keys=True)


def _check_fingerprint(path, got, expected):
    """Refuse a store of another sweep, naming what differs."""
    if got is None:
        raise ValueError(f"store: {path} is not a magprobe sweep store (no "
                         f"{FINGERPRINT} attribute); pass a new path")
    try:
        have = json.loads(got)
    except (TypeError, ValueError):
        raise ValueError(f"store: {path} has an unreadable {FINGERPRINT} attribute; "
                         f"pass a new path") from None
    want = json.loads(expected)
    diff = [k for k in ("grid", "seed") if have.get(k) != want.get(k)]
    if "study" in want:
        if "study" not in have:
            if not diff:
                warnings.warn(f"store: {path} was written before stores recorded their "
                              f"study; resuming it without checking the study and its "
                              f"options", UserWarning, stacklevel=4)
        elif have["study"].get("fn") != want["study"].get("fn"):
            diff.append(f"study ({have['study'].get('fn')} there, "
                        f"{want['study'].get('fn')} here)")
        elif have["study"] != want["study"]:
            ho, wo = have["study"].get("options") or {}, want["study"].get("options") or {}
            keys = sorted(k for k in set(ho) | set(wo) if ho.get(k) != wo.get(k))
            diff.append("study options " + ", ".join(
                f"{k} ({json.dumps(ho.get(k))[:80]} there, {json.dumps(wo.get(k))[:80]} "
                f"here)" for k in keys))
    if diff:
        raise ValueError(f"store: {path} holds a different sweep ({'; '.join(diff)}); "
                         f"pass a new path, or the same grid, seed, study and options "
                         f"to resume it")


def _fill(dtype):
    return np.nan if np.dtype(dtype).kind == "f" else 0


class MemoryStore:
    """Results kept in numpy arrays (``store=None``)."""

    def __init__(self, grid: Grid, seed: int, fn=None):
        self.grid = grid
        self.done = np.zeros(grid.size, dtype=bool)
        self.outputs: dict[str, np.ndarray] = {}

    def ensure_outputs(self, sample: dict) -> None:
        """Allocate (or check against) the outputs of the first point seen."""
        if not self.outputs:
            clash = set(sample) & (set(self.grid.names) | set(self.grid.dims) | {DONE})
            if clash:
                raise ValueError(f"fn: expected outputs named apart from the grid keys "
                                 f"{list(self.grid.names)}, got {sorted(clash)}")
            for k, v in sample.items():
                self.outputs[k] = np.full((self.grid.size, *v.shape), _fill(v.dtype),
                                          dtype=v.dtype)
            self._after_alloc()
            return
        if set(sample) != set(self.outputs):
            raise ValueError(f"fn: expected the outputs {sorted(self.outputs)} at every "
                             f"point, got {sorted(sample)}")
        for k, v in sample.items():
            ref = self.outputs[k]
            if v.shape != ref.shape[1:] or v.dtype != ref.dtype:
                raise ValueError(f"fn output {k!r}: expected shape {ref.shape[1:]} and dtype "
                                 f"{ref.dtype} at every point, got {v.shape} {v.dtype}")

    def _after_alloc(self):
        pass

    def write(self, index: int, outputs: dict) -> None:
        self.ensure_outputs(outputs)
        for k, v in outputs.items():
            self.outputs[k][index] = v
        self.done[index] = True

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class H5Store(MemoryStore):
    """Results streamed into a netCDF-4/HDF5 file (resumable).

    The arrays live in memory; :meth:`flush` (called after every task, acting at most
    every :data:`FLUSH_SECONDS`) and :meth:`close` write them to the file and make it
    durable, so an interrupted sweep keeps its finished points but the last second's.
    (Writing each point's slice through h5netcdf cost ~4 ms per variable per point.)
    """

    _dirty = False
    _flushed = 0.0

    def __init__(self, path, grid: Grid, seed: int, fn=None):
        import h5netcdf
        super().__init__(grid, seed)
        self._flushed = time.perf_counter()
        self.path = Path(path)
        fp = fingerprint(grid, seed, fn)
        if self.path.exists():
            self._f = h5netcdf.File(self.path, "a")
            try:
                _check_fingerprint(self.path, self._f.attrs.get(FINGERPRINT), fp)
            except BaseException:
                self._f.close()
                raise
            self.done[:] = np.asarray(self._f.variables[DONE][...]).reshape(-1) != 0
            for name, var in self._f.variables.items():
                if name in self.grid.dims or name in self.grid.names or name == DONE:
                    continue
                data = np.asarray(var[...])
                if var.attrs.get("dtype") == "bool":
                    data = data.astype(bool)
                self.outputs[name] = data.reshape(self.grid.size, *data.shape[len(grid.dims):])
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = f = h5netcdf.File(self.path, "w")
        f.attrs[FINGERPRINT] = fp
        for d, n in zip(grid.dims, grid.shape, strict=True):
            f.dimensions[d] = n
        if grid.product:
            for name, axis in zip(grid.names, grid.axes, strict=True):
                f.create_variable(name, (name,), **_coord_array(axis))
        else:
            f.create_variable(POINT_DIM, (POINT_DIM,), data=np.arange(grid.size))
            for name in grid.names:
                f.create_variable(name, (POINT_DIM,),
                                  **_coord_array([p[name] for p in grid.points]))
        v = f.create_variable(DONE, grid.dims, dtype="u1", data=np.zeros(grid.shape, "u1"))
        v.attrs["long_name"] = "1 where the point has been computed"
        v.attrs["dtype"] = "bool"
        f.flush()

    def _after_alloc(self):
        f = self._f
        for k, arr in self.outputs.items():
            dims = output_dims(k, arr.shape[1:])
            for d, n in zip(dims, arr.shape[1:], strict=True):
                f.dimensions[d] = n
            store_dtype = "u1" if arr.dtype == bool else arr.dtype
            var = f.create_variable(k, self.grid.dims + dims, dtype=store_dtype,
                                    fillvalue=_fill(arr.dtype) if arr.dtype.kind == "f" else None)
            if arr.dtype == bool:
                var.attrs["dtype"] = "bool"  # xarray decodes this back to bool

    def write(self, index: int, outputs: dict) -> None:
        super().write(index, outputs)
        self._dirty = True

    def flush(self, force=False) -> None:
        """Write the in-memory arrays to the file (one HDF5 write per variable) and make
        them durable — at most every :data:`FLUSH_SECONDS` unless ``force``."""
        now = time.perf_counter()
        if not self._dirty or (not force and now - self._flushed < FLUSH_SECONDS):
            return
        f, shape = self._f, self.grid.shape
        for k, arr in self.outputs.items():
            data = arr.astype("u1") if arr.dtype == bool else arr
            f.variables[k][...] = data.reshape(shape + arr.shape[1:])
        f.variables[DONE][...] = self.done.reshape(shape).astype("u1")
        f.flush()
        self._dirty, self._flushed = False, time.perf_counter()

    def close(self) -> None:
        if self._f is not None:
            try:
                self.flush(force=True)
            finally:
                self._f.close()
                self._f = None


def _coord_array(values):
    import h5py
    if any(isinstance(v, str) for v in values):
        return {"data": np.array([str(v) for v in values], dtype=object),
                "dtype": h5py.string_dtype()}
    return {"data": np.asarray(values)}


def open_store(store, grid: Grid, seed: int, fn=None) -> MemoryStore:
    """A :class:`MemoryStore` (``store=None``) or an :class:`H5Store` at ``store``
    (identified by the grid, the seed and :func:`fn_identity` of ``fn``)."""
    if store is None:
        return MemoryStore(grid, seed)
    if not isinstance(store, (str, Path)):
        raise TypeError(f"store: expected a path (str or Path) or None, "
                        f"got {type(store).__name__}")
    return H5Store(store, grid, seed, fn)
