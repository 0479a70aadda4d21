"""Run log: every control sample written to HDF5 as it happens (SWMR, chunked, flushed).

Schema (``schema = "magprobe-runlog"``, ``schema_version = 3``)::

    /                       attrs: parameters (JSON), seed, magprobe_version, schema,
                                   schema_version, flag_bits (JSON), flush_every (s),
                                   status ("running" until closed, then "complete",
                                   "interrupted" or "failed"), complete (True only for
                                   "complete"), last_time (s, last flushed sample)
    /time                   (n,)    s
    /position_measured      (n, 3)  m
    /position_true          (n, 3)  m         /position_desired  (n, 3) m
    /force_desired          (n, 3)  N
    /current_commanded      (n, 6)  A         /current_actual    (n, 6) A
    /hall_voltage           (n, 6)  V
    /flags                  (n,)    int32 bitfield (:class:`Flags`)
    /<extra>                any extra field declared at creation
    /_predictor_<field>     (blocks, w) int64: a linear predictor's coefficients per block

Standard fields are stored in fixed point (:mod:`magprobe.io.fixedpoint`): integer
counts of a step far below the channel's noise floor (dataset attributes ``quantum``,
``counts_per_unit``, the reserved ``nan_code``/``posinf_code``/``neginf_code``,
``predictor`` when the counts are stored as the residual from a field's previous row,
``linear_predictor`` (JSON) when they are the residual from a per-block integer linear
map of other fields (its coefficients in the side table ``_predictor_<field>``), and
``zigzag`` when the residuals are zigzag-mapped); readers return float64.  Version-1
logs (float64 datasets) and version-2 logs (fixed point, previous-row predictors only,
no zigzag) read as before.  A reader refuses (:class:`RunLogError`) a file with a newer
``schema_version`` than :data:`SCHEMA_VERSION` and a dataset attribute it does not
know, rather than misread them.

Every dataset is chunked and resizable along its first axis, compressed losslessly (byte
shuffle + gzip, with a Fletcher-32 checksum per chunk so that a damaged block is
detected, not read as numbers) and carries ``unit`` and ``description`` attributes. Rows
are buffered and appended + flushed at least once per ``flush_every`` seconds of
*logged* (simulated) time and on close, in single-writer / multiple-reader mode
(``libver="latest"``, ``swmr_mode=True``): a crash or ``kill -9`` leaves a readable file
lacking at most the rows since the last flush. A log left by an exception (``with``
block) is closed with status ``"interrupted"`` (KeyboardInterrupt, a stop signal) or
``"failed"``, its last row flagged ``INTERRUPTED``.  A write is a transaction: the
stop signals (SIGINT, SIGTERM, SIGALRM, SIGHUP) are held back while a block of rows
goes to the file and the writer's position moves (their Python handlers run right
after), and a write that fails part way is rolled back, so an interruption never
writes a block twice or leaves a residual-coded field off by a block.

Reading never hangs: the superblock is checked against the file size first (a
truncated copy is reported as such), SWMR mode is used only when the file says a SWMR
writer had it open, and readers name what is wrong (truncated, corrupt block, missing
field, non-monotonic time) or warn (:class:`RunLogWarning`: incomplete or interrupted
log, NaN bursts with their sample ranges).

Recorded data can come as CSV with the same names: scalar fields as columns ``name``,
vector fields as ``name_0, name_1, ...``; optional leading comment lines
``# units: {json}`` and ``# attrs: {json}`` (written by :meth:`RunData.to_csv`).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import signal
import struct
import threading
import warnings
from dataclasses import dataclass

import numpy as np

from .._validation import as_finite, as_positive
from ..results import to_jsonable
from ..schema import DEFAULT_FIELDS, FieldSpec, Flags, default_fields  # noqa: F401
from . import fixedpoint as fxp

SCHEMA = "magprobe-runlog"
SCHEMA_VERSION = 3
STATUSES = ("running", "complete", "interrupted", "failed")
TABLE_PREFIX = fxp.coef_name("")       # the linear predictors' side tables
# the attributes a dataset may carry: how it is coded, and what it is (a reader refuses
# any other, since it cannot tell whether it changes how the numbers are coded)
_CODING = frozenset({"quantum", "counts_per_unit", "nan_code", "posinf_code",
                     "neginf_code", "predictor", "linear_predictor", "zigzag"})
_DATASET_ATTRS = _CODING | {"unit", "description"}


class RunLogError(ValueError):
    """A run log that cannot be read as it is (truncated, corrupt, missing field, bad time)."""


class RunLogWarning(UserWarning):
    """A readable run log with a problem worth knowing (incomplete, interrupted, NaN bursts)."""


def nan_runs(values) -> list[tuple[int, int]]:
    """Sample ranges ``[(start, stop), ...]`` (stop exclusive) where a row holds NaN/inf.

    ``values`` has samples on its first axis; integer arrays have none.
    """
    a = np.asarray(values)
    if a.ndim == 0 or a.shape[0] == 0 or not np.issubdtype(a.dtype, np.floating):
        return []
    bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    if not bad.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
    return [(int(a0), int(b0)) for a0, b0 in zip(edges[::2], edges[1::2], strict=True)]


def _ranges_text(ranges, limit=5):
    parts = [f"{a}–{b - 1}" if b - a > 1 else str(a) for a, b in ranges[:limit]]
    return ", ".join(parts) + (f" and {len(ranges) - limit} more" if len(ranges) > limit
                               else "")


def _spec(name, value) -> FieldSpec:
    if isinstance(value, FieldSpec):
        return value
    if value is None:
        if name not in DEFAULT_FIELDS:
            raise ValueError(f"fields[{name!r}]: expected a FieldSpec or (shape, unit) for a "
                             f"non-standard field, got None")
        return DEFAULT_FIELDS[name]
    if isinstance(value, dict):
        value = dict(value)
        value["shape"] = tuple(value.get("shape", ()))
        return FieldSpec(**value)
    try:
        shape, unit, *rest = value
        shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(int(s) for s in shape)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"fields[{name!r}]: expected a FieldSpec, dict or (shape, unit"
                         f"[, dtype]), got {value!r}") from exc
    return FieldSpec(shape, str(unit), *(str(r) for r in rest))


def _version():
    try:
        from .. import __version__
    except ImportError:  # pragma: no cover
        return "unknown"
    return __version__


#: Signals whose Python handlers may raise (Ctrl-C, a stop request, the pipeline's
#: re-raise timer): held back while a block of rows or the closing status is written.
_STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGALRM", "SIGHUP")
                      if hasattr(signal, n))


@contextlib.contextmanager
def _stop_signals_deferred():
    """Hold back the stop signals for the block (their handlers run right after it).

    Python runs signal handlers in the main thread only, between bytecodes, so an
    exception from a handler could otherwise land between two steps of a write.  Off
    the main thread, or without ``pthread_sigmask`` (Windows), this does nothing.
    """
    if not hasattr(signal, "pthread_sigmask") or \
            threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _is_interruption(exc) -> bool:
    """True when ``exc`` or an exception it was raised from is not an ``Exception``
    (KeyboardInterrupt, a stop signal): a raise inside compiled code comes back as a
    SystemError chained to the interruption."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if not isinstance(exc, Exception):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _codecs(specs, layout=None):
    """Fixed-point fields of a new log: name → (counts per unit, storage dtype,
    previous-row predictor field or None, linear predictor (regressors, delta) or None,
    zigzag) for schema version ``layout`` (2 or 3, default the current one)."""
    layout = SCHEMA_VERSION if layout is None else layout
    out = {}
    for k, s in specs.items():
        if s.quantum is None:
            continue
        if np.dtype(s.dtype).kind != "f":
            raise ValueError(f"fields[{k!r}]: a quantum needs a float field, got dtype "
                             f"{s.dtype!r}")
        if s.stored_as not in fxp.STORAGE_TYPES:
            raise ValueError(f"fields[{k!r}].stored_as: expected one of "
                             f"{list(fxp.STORAGE_TYPES)}, got {s.stored_as!r}")
        out[k] = [fxp.codes_per_unit(s.quantum, f"fields[{k!r}].quantum"), s.stored_as, None,
                  None]
    previous = fxp.PREDICTORS if layout >= 3 else fxp.PREDICTORS_V2
    for k, c in out.items():
        lin = fxp.LINEAR.get(k) if layout >= 3 else None
        if lin is not None and all(r in out and r != k for r in lin[0]):
            c[3] = (tuple(lin[0]), bool(lin[1]))
            continue
        ref = previous.get(k)
        if ref in out and out[ref][:2] == c[:2] and specs[ref].shape == specs[k].shape:
            c[2] = ref
    return {k: (*c, layout >= 3 and (c[2] is not None or c[3] is not None))
            for k, c in out.items()}


def _width(specs, names):
    return sum(int(np.prod(specs[r].shape, dtype=int)) for r in names)


class RunLog:
    """Incremental HDF5 writer of control samples; use :meth:`create` as a context manager.

    Examples
    --------
    >>> with RunLog.create("run.h5", attrs={"rate": 1606.0}, seed=1) as log:  # doctest: +SKIP
    ...     log.append(time=0.0, position_measured=p, ...)
    >>> data = RunLog.load("run.h5")                                          # doctest: +SKIP
    """

    def __init__(self, file, specs, flush_every, buffer_rows, codecs=None):
        self._file = file
        self._specs = specs
        # fixed-point fields: name -> (counts per unit, storage dtype, predictor or None)
        self._codecs = codecs or {}
        self._last_codes = {k: np.zeros(specs[k].shape, dtype=c[1])
                            for k, c in self._codecs.items()}
        self.flush_every = flush_every
        self._cap = buffer_rows
        self._buf = {k: np.empty((buffer_rows, *s.shape), dtype=s.dtype) for k, s in
                     specs.items()}
        self._nbuf = 0
        self._rows = 0  # rows written to the file
        self._blocks = 0  # rows of the linear predictors' side tables
        self._last_time = -np.inf
        self._written_time = np.nan  # time of the last row in the file
        self._flush_time = None
        self._closed = False
        self.path = file.filename

    # ------------------------------------------------------------------ creation
    @classmethod
    def create(cls, path, fields=None, attrs=None, seed=None, flush_every=1.0, *,
               extra_fields=None, buffer_rows=4096, chunk_rows=512, overwrite=True,
               compression="gzip", quantize=True, layout=SCHEMA_VERSION):
        """Open a new log for writing.

        Parameters
        ----------
        path : str or PathLike
            HDF5 file to create.
        fields : dict or sequence of str, optional
            Fields to log: names of standard fields (:data:`DEFAULT_FIELDS`), or a dict
            name → FieldSpec / (shape, unit[, dtype]) / None (standard spec).  Default:
            all standard fields.  ``time`` is always included.
        attrs : dict, optional
            Every run parameter; stored as JSON in the root attribute ``parameters``.
        seed : int, optional
            Random seed of the run (root attribute ``seed``; -1 when None).
        flush_every : float, s
            Append and flush at least this often in logged time (default 1 s).
        extra_fields : dict, optional
            Additional fields (e.g. per-experiment scalars) on top of ``fields``.
        buffer_rows : int
            Rows buffered in memory between writes (also written when full).
        chunk_rows : int
            HDF5 chunk length along the time axis.  512 rows: a compiled loop's blocks
            (2048 rows) fill whole chunks, and a 1-s flush at 1606 Hz, which rewrites
            its last, partial chunk in new space, wastes about as much as 128-row chunks
            did (1024-row chunks: a file 35 % above its data), while longer chunks
            compress better and need fewer index entries (a stabilization log: 23.3 B
            per sample against 26.3 at 128 rows in 2048-row blocks, 26.8 against 27.4
            in 1606-row blocks).
        overwrite : bool
            Replace an existing file (otherwise raise FileExistsError).
        compression : {"gzip", "lzf", None}
            Lossless chunk filter (always with byte shuffle and a Fletcher-32 checksum);
            None stores the chunks raw (still checksummed).
        quantize : bool
            Store fields whose spec has a ``quantum`` (the standard fields) as integer
            counts of it (fixed point, some as residuals from a predictor; see
            :mod:`magprobe.io.fixedpoint`); readers return float64 rounded to the
            step.  False: every field as given (float64, bit-exact).
        layout : {3, 2}
            Schema version of the fixed-point layout: 3 (default: linear predictors and
            zigzag residuals, :mod:`magprobe.io.fixedpoint`) or 2 (the previous layout,
            kept to compare sizes and to test that its files still read).
        """
        if compression not in ("gzip", "lzf", None):
            raise ValueError(f"compression: expected 'gzip', 'lzf' or None, got {compression!r}")
        flush_every = as_positive(flush_every, "flush_every")
        if fields is None:
            specs = dict(DEFAULT_FIELDS)
        elif isinstance(fields, dict):
            specs = {str(k): _spec(k, v) for k, v in fields.items()}
        else:
            specs = {str(k): _spec(k, None) for k in fields}
        for k, v in (extra_fields or {}).items():
            if k in specs:
                raise ValueError(f"extra_fields: {k!r} is already a field")
            specs[str(k)] = _spec(k, v)
        specs = {"time": DEFAULT_FIELDS["time"], **{k: v for k, v in specs.items()
                                                     if k != "time"}}
        for k, s in specs.items():
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", k):
                raise ValueError(f"fields: expected names of letters, digits and _, got {k!r}")
            np.dtype(s.dtype)
        if isinstance(layout, bool) or layout not in (2, SCHEMA_VERSION):
            raise ValueError(f"layout: expected 2 or {SCHEMA_VERSION}, got {layout!r}")
        codecs = _codecs(specs, layout) if quantize else {}
        params = json.dumps(to_jsonable(attrs or {}, "attrs"), sort_keys=True)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"seed: expected an int or None, got {type(seed).__name__}")
        if not overwrite and os.path.exists(path):
            raise FileExistsError(f"path: {os.fspath(path)!r} exists (overwrite=False)")
        import h5py

        f = h5py.File(path, "w", libver="latest")
        try:
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = int(layout)
            f.attrs["parameters"] = params
            f.attrs["seed"] = -1 if seed is None else int(seed)
            f.attrs["magprobe_version"] = _version()
            f.attrs["flag_bits"] = json.dumps({m.name: int(m.value) for m in Flags})
            f.attrs["flush_every"] = flush_every
            f.attrs["complete"] = False
            f.attrs["status"] = "running"
            f.attrs["last_time"] = np.nan
            filt = {"compression": compression, "shuffle": compression is not None,
                    "fletcher32": True}
            if compression == "gzip":
                filt["compression_opts"] = 4
            for k, s in specs.items():
                codec = codecs.get(k)
                ds = f.create_dataset(k, shape=(0, *s.shape), maxshape=(None, *s.shape),
                                      chunks=(chunk_rows, *s.shape),
                                      dtype=s.dtype if codec is None else codec[1],
                                      track_times=False, **filt)
                ds.attrs["unit"] = s.unit
                ds.attrs["description"] = s.description
                if codec is not None:
                    per, dtype, ref, lin, zz = codec
                    ds.attrs["quantum"] = float(s.quantum)
                    ds.attrs["counts_per_unit"] = np.int64(per)
                    for name, code in fxp.reserved(dtype).items():
                        ds.attrs[f"{name}_code"] = np.dtype(dtype).type(code)
                    if ref is not None:
                        ds.attrs["predictor"] = ref
                    if zz:
                        ds.attrs["zigzag"] = True
                    if lin is not None:
                        width = 2 + (_width(specs, lin[0]) + 1) * _width(specs, [k])
                        ds.attrs["linear_predictor"] = json.dumps(
                            {"regressors": list(lin[0]), "delta": lin[1],
                             "shift": fxp.SHIFT, "table": fxp.coef_name(k)})
                        tab = f.create_dataset(fxp.coef_name(k), shape=(0, width),
                                               maxshape=(None, width), chunks=(1, width),
                                               dtype=np.int64, track_times=False, **filt)
                        tab.attrs["unit"] = ""
                        tab.attrs["description"] = (
                            f"linear predictor of {k!r} per written block: first row, "
                            f"rows, then the int64 coefficients ((regressor columns + 1) x "
                            f"{_width(specs, [k])}, the intercept last) of "
                            f"(X @ C + c0) >> {fxp.SHIFT}")
            f.swmr_mode = True
        except BaseException:
            f.close()
            raise
        return cls(f, specs, flush_every, int(buffer_rows), codecs)

    # ------------------------------------------------------------------ writing
    @property
    def fields(self):
        """Names of the logged fields."""
        return tuple(self._specs)

    @property
    def rows_written(self):
        """Rows already flushed to the file."""
        return self._rows

    def __len__(self):
        return self._rows + self._nbuf

    def append(self, **row):
        """Buffer one sample; every field must be given except ``flags`` (default 0).

        ``time`` must be finite and non-decreasing; other float fields may hold NaN
        (e.g. a dropped frame, flagged in ``flags``).
        """
        self.append_row(row)

    def _check_fields(self, names, what):
        """Raise unless the log is open and ``names`` are its fields (flags optional)."""
        if self._closed:
            raise ValueError("RunLog: the log is closed")
        unknown = set(names) - set(self._specs)
        if unknown:
            raise ValueError(f"{what}: unknown fields {sorted(unknown)}; expected "
                             f"{list(self._specs)}")
        missing = [k for k in self._specs if k not in names and k != "flags"]
        if missing:
            raise ValueError(f"{what}: missing fields {missing}")

    def append_row(self, row):
        """Buffer one sample given as a dict (see :meth:`append`)."""
        self._check_fields(row, "row")
        t = as_finite(row["time"], "time")
        if t < self._last_time:
            raise ValueError(f"time: expected non-decreasing times, got {t} after "
                             f"{self._last_time}")
        i = self._nbuf
        for k, s in self._specs.items():
            if k == "time":
                continue
            v = row.get(k, 0)
            if type(v) is not np.ndarray:
                try:
                    v = np.asarray(v, dtype=s.dtype)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{k}: expected numbers of shape {s.shape}, "
                                     f"got {v!r}") from exc
            if v.shape != s.shape:
                raise ValueError(f"{k}: expected shape {s.shape}, got {v.shape}")
            try:
                self._buf[k][i] = v
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{k}: expected numbers of shape {s.shape}, got {v!r}") from exc
        self._buf["time"][i] = t
        self._nbuf += 1
        self._last_time = t
        if self._flush_time is None:
            self._flush_time = t
        if self._nbuf >= self._cap or t - self._flush_time >= self.flush_every:
            self.flush()

    def extend(self, **columns):
        """Append many samples at once: arrays with a leading axis of n rows per field."""
        self._check_fields(columns, "columns")
        t = np.asarray(columns["time"], dtype=float)
        if t.ndim != 1:
            raise ValueError(f"time: expected shape (n,), got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("time: expected finite values, got NaN/inf")
        if t.size and (np.any(np.diff(t) < 0) or t[0] < self._last_time):
            raise ValueError("time: expected non-decreasing times")
        n = t.size
        cols = {"time": t}
        for k, s in self._specs.items():
            if k == "time":
                continue
            a = np.asarray(columns.get(k, np.zeros((n, *s.shape))), dtype=s.dtype)
            if a.shape != (n, *s.shape):
                raise ValueError(f"{k}: expected shape {(n, *s.shape)}, got {a.shape}")
            cols[k] = a
        self.flush()
        self._write(cols, n)
        if n:
            self._last_time = float(t[-1])
            self._flush_time = float(t[-1])

    def _write(self, cols, n, from_buffer=False):
        """Append rows ``[0, n)`` of ``cols`` as one transaction: the stop signals are
        deferred while it runs, and on failure the datasets are cut back to the rows
        already committed (the buffer is kept), so a retry writes the block once."""
        if n == 0:
            return
        codes, stored, tables = self._encode(cols, n)
        with _stop_signals_deferred():
            try:
                # the side tables first: a kill in between leaves a table's last row
                # resized but unwritten (zeros; the reader drops it with a warning) or
                # the tables a block longer than the fields (it reads n = min(...) rows)
                for k, row in tables.items():
                    ds = self._file[fxp.coef_name(k)]
                    ds.resize(self._blocks + 1, axis=0)
                    ds[self._blocks] = row
                for k in self._specs:
                    ds = self._file[k]
                    ds.resize(self._rows + n, axis=0)
                    ds[self._rows:self._rows + n] = stored[k] if k in stored else cols[k][:n]
                self._file.flush()
            except BaseException:
                self._roll_back()
                raise
            for k, c in codes.items():         # commit
                self._last_codes[k] = c[-1]
            self._rows += n
            self._blocks += bool(tables)
            self._written_time = float(cols["time"][n - 1])
            if from_buffer:
                self._nbuf = 0

    def _encode(self, cols, n):
        """Codes of rows ``[0, n)`` of the fixed-point fields, what is stored of them
        (residuals, zigzag-mapped) and the linear predictors' side-table rows."""
        codes = {k: fxp.encode(cols[k][:n], c[0], c[1]) for k, c in self._codecs.items()}
        stored, tables = {}, {}
        for k, (_per, dtype, ref, lin, zz) in self._codecs.items():
            if lin is not None:
                regs, delta = lin
                x = np.concatenate([codes[r].reshape(n, -1) for r in regs], axis=1)
                y = codes[k].reshape(n, -1)
                bad = fxp.is_reserved(x).any(axis=1) | fxp.is_reserved(y).any(axis=1)
                x, y = x.astype(np.int64), y.astype(np.int64)
                if delta:
                    x = fxp.steps(x, np.concatenate([self._last_codes[r].ravel()
                                                     for r in regs]))
                    y = fxp.steps(y, self._last_codes[k].ravel())
                    bad = bad | np.concatenate([[True], bad[:-1]])
                coef = fxp.linear_fit(y, x, ~bad)
                with np.errstate(over="ignore"):
                    r = (y - fxp.linear_predict(x, coef)).astype(dtype)
                r = r.reshape(codes[k].shape)
                tables[k] = np.concatenate([[self._rows, n], coef.ravel()])
            elif ref is not None:
                r = fxp.residual(codes[k], codes[ref], self._last_codes[ref])
            else:
                r = codes[k]
            stored[k] = fxp.zigzag(r) if zz else r
        return codes, stored, tables

    def _roll_back(self):
        """Cut every dataset back to the committed rows (after a failed write)."""
        tables = [fxp.coef_name(k) for k, c in self._codecs.items() if c[3] is not None]
        for k, rows in [(k, self._rows) for k in self._specs] + [(t, self._blocks)
                                                                 for t in tables]:
            try:
                ds = self._file[k]
                if ds.shape[0] != rows:
                    ds.resize(rows, axis=0)
            except Exception:      # noqa: BLE001 - the original error is the one to report
                pass

    def flush(self):
        """Append the buffered rows to the file and flush it (readers see them now)."""
        if self._closed:
            return
        if self._nbuf:
            self._write(self._buf, self._nbuf, from_buffer=True)
        else:
            self._file.flush()
        self._flush_time = self._last_time if np.isfinite(self._last_time) else None

    def close(self, status="complete"):
        """Flush, close, and mark the file with ``status``.

        ``"complete"``: the run finished; ``"interrupted"``: stopped by the user or a
        signal (the last row gets the ``INTERRUPTED`` flag); ``"failed"``: stopped by an
        error.  Only ``"complete"`` sets ``complete = True``.
        """
        if status not in STATUSES[1:]:
            raise ValueError(f"status: expected one of {list(STATUSES[1:])}, got {status!r}")
        if self._closed:
            return
        with _stop_signals_deferred():      # a second Ctrl-C must not cut the status write
            self._close(status)

    def _close(self, status):
        try:
            self.flush()
        finally:
            self._file.close()
            self._closed = True
        import h5py

        last = self._written_time if self._rows else np.nan
        if "time" in self._codecs and self._rows:      # as the readers will see it
            per, dtype = self._codecs["time"][:2]
            last = float(fxp.decode(fxp.encode(last, per, dtype), per))
        with h5py.File(self.path, "r+", libver="latest") as f:
            f.attrs["complete"] = status == "complete"
            f.attrs["status"] = status
            f.attrs["last_time"] = last
            if status != "complete" and self._rows and "flags" in f:
                ds = f["flags"]
                ds[self._rows - 1] = ds[self._rows - 1] | int(Flags.INTERRUPTED)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            status = "complete"
        else:
            status = "interrupted" if _is_interruption(exc) else "failed"
        with _stop_signals_deferred():     # a repeated stop request lands after the close
            self.close(status)
        return False


    # ------------------------------------------------------------------ reading
    @staticmethod
    def load(path, *, warn=True):
        """Read a log (HDF5 written by RunLog, possibly cut short, or CSV) → :class:`RunData`.

        See :func:`load_hdf5` and :func:`load_csv` for the errors and warnings.
        """
        p = os.fspath(path)
        if p.lower().endswith(".csv"):
            return load_csv(p, warn=warn)
        return load_hdf5(p, warn=warn)


@dataclass
class RunData:
    """A loaded run log: arrays per field (``data.time``, ``data["hall_voltage"]``).

    Attributes
    ----------
    data : dict of ndarray
        Field arrays, first axis = samples.
    units : dict of str
        SI unit of each field.
    attrs : dict
        Root attributes; ``attrs["parameters"]`` is the parsed parameter dict.
    """

    data: dict
    units: dict
    attrs: dict

    def __getattr__(self, name):
        data = self.__dict__.get("data", {})
        if name in data:
            return data[name]
        raise AttributeError(name)

    def __getitem__(self, name):
        return self.data[name]

    def __contains__(self, name):
        return name in self.data

    def __len__(self):
        return len(self.data["time"])

    @property
    def fields(self):
        return tuple(self.data)

    @property
    def parameters(self):
        return self.attrs.get("parameters", {})

    @property
    def seed(self):
        s = self.attrs.get("seed", -1)
        return None if s is None or int(s) < 0 else int(s)

    @property
    def version(self):
        return self.attrs.get("magprobe_version")

    @property
    def complete(self):
        return bool(self.attrs.get("complete", False))

    @property
    def flags(self):
        """The ``flags`` bitfield per sample (zeros if the log has none)."""
        if "flags" in self.data:
            return self.data["flags"]
        return np.zeros(len(self), dtype=np.int32)

    def flagged(self, flag):
        """Boolean array: samples with ``flag`` (a :class:`Flags` member or int) set."""
        return (self.flags & int(flag)) != 0

    def to_csv(self, path):
        """Write the CSV form that :func:`load_csv` reads (units and attrs as comments)."""
        cols, names = [], []
        for k, v in self.data.items():
            v = np.asarray(v)
            if v.ndim == 1:
                names.append(k)
                cols.append(v)
            else:
                flat = v.reshape(v.shape[0], -1)
                for j in range(flat.shape[1]):
                    names.append(f"{k}_{j}")
                    cols.append(flat[:, j])
        with open(path, "w", newline="", encoding="utf-8") as fh:
            fh.write("# units: " + json.dumps(self.units) + "\n")
            fh.write("# attrs: " + json.dumps(to_jsonable(self.attrs, "attrs")) + "\n")
            w = csv.writer(fh)
            w.writerow(names)
            for row in zip(*cols, strict=True):
                w.writerow([repr(int(x)) if isinstance(x, np.integer) else repr(float(x))
                            for x in row])


def _parse_attrs(raw):
    out = {}
    for k, v in raw.items():
        if isinstance(v, bytes):
            v = v.decode()
        if isinstance(v, np.generic):
            v = v.item()
        if k in ("parameters", "flag_bits") and isinstance(v, str):
            v = json.loads(v)
        out[k] = v
    return out


def _superblock(path):
    """(version, consistency flags, stored end-of-file address) of an HDF5 file.

    Raises RunLogError for a file that is not HDF5 or whose header is cut off.
    """
    with open(path, "rb") as fh:
        head = fh.read(64)
    if not head.startswith(b"\x89HDF\r\n\x1a\n"):
        raise RunLogError(f"{path}: not an HDF5 file (no HDF5 signature)")
    if len(head) < 12:
        raise RunLogError(f"{path}: truncated: {len(head)} bytes, no HDF5 superblock")
    version = head[8]
    if version in (2, 3):
        size_off = head[9]
        if size_off not in (4, 8) or len(head) < 12 + 4 * size_off:
            raise RunLogError(f"{path}: corrupt HDF5 superblock")
        fmt = "<I" if size_off == 4 else "<Q"
        eof = struct.unpack_from(fmt, head, 12 + 2 * size_off)[0]
        return version, head[11], eof
    return version, 0, None            # older superblocks: leave the checks to HDF5


def _open_hdf5(path):
    import h5py

    version, flags, eof = _superblock(path)
    size = os.path.getsize(path)
    if eof is not None and size < eof:
        raise RunLogError(f"{path}: truncated: the file has {size} bytes, its header says "
                          f"{eof} (an incomplete copy or a full disk?)")
    swmr_writer = bool(flags & 0x05)   # bit 0: open for writing, bit 2: SWMR writer
    try:
        if swmr_writer:
            return h5py.File(path, "r", libver="latest", swmr=True)
        return h5py.File(path, "r")
    except OSError as exc:
        msg = str(exc)
        if "truncated" in msg:
            raise RunLogError(f"{path}: truncated ({msg})") from exc
        if not swmr_writer and "already open" in msg:
            return h5py.File(path, "r", libver="latest", swmr=True)
        raise RunLogError(f"{path}: cannot open as HDF5 ({msg})") from exc


def _check_time(t, where):
    if t.ndim != 1:
        raise RunLogError(f"{where}: time: expected shape (n,), got {t.shape}")
    bad = nan_runs(t)
    if bad:
        raise RunLogError(f"{where}: time: NaN/inf in samples {_ranges_text(bad)}")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise RunLogError(f"{where}: non-monotonic time: sample {i} (t = {t[i]!r} s) comes "
                          f"after t = {t[i - 1]!r} s ({back.size} backward step"
                          f"{'s' if back.size > 1 else ''})")


def _warn_problems(data, attrs, where):
    status = attrs.get("status")
    try:
        last = float(attrs.get("last_time", np.nan))
    except (TypeError, ValueError):
        last = float("nan")
    t_end = float(data["time"][-1]) if len(data["time"]) else float("nan")
    if status == "interrupted" or status == "failed":
        warnings.warn(f"{where}: the run was {status} at t = {last:.6g} s (last flushed "
                      f"sample); its numbers describe a partial run", RunLogWarning,
                      stacklevel=3)
    elif status == "running" or ("complete" in attrs and not attrs["complete"]):
        warnings.warn(f"{where}: incomplete log (the writer was killed or is still "
                      f"running); last flushed sample at t = {t_end:.6g} s", RunLogWarning,
                      stacklevel=3)
    for k, v in data.items():
        if k == "time":
            continue
        runs = nan_runs(v)
        if runs:
            n = sum(b - a for a, b in runs)
            warnings.warn(f"{where}: {k}: NaN/inf in {n} sample{'s' if n > 1 else ''} "
                          f"(samples {_ranges_text(runs)})", RunLogWarning, stacklevel=3)


def load_hdf5(path, *, warn=True):
    """Read a RunLog HDF5 file (also one whose writer was killed) → :class:`RunData`.

    Raises :class:`RunLogError` (a ValueError) naming what is wrong: not HDF5,
    truncated, corrupt block (checksum or decompression failure), not a run log, a
    missing or newer ``schema_version``, an unknown dataset attribute or ``_`` dataset,
    side-table blocks that do not follow each other, missing ``time``, NaN or
    non-monotonic time.  Warns (:class:`RunLogWarning`, when ``warn``) on an incomplete
    or interrupted log, on a side table's unfinished last row (dropped: an interrupted
    write) and on NaN bursts, with sample ranges.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"path: no such file {path!r}")
    import h5py

    f = _open_hdf5(path)
    with f:
        try:
            schema = f.attrs.get("schema")
        except (OSError, RuntimeError, KeyError) as exc:
            raise RunLogError(f"{path}: corrupt block in the root attributes ({exc})") from exc
        if schema not in (SCHEMA, SCHEMA.encode()):
            raise RunLogError(f"{path}: not a magprobe run log (no schema attribute)")
        _check_schema_version(f.attrs, path)
        data, units, codecs, tables = {}, {}, {}, {}
        n = None
        try:
            names = list(f)
        except (OSError, RuntimeError, KeyError) as exc:
            raise RunLogError(f"{path}: corrupt block in the root group ({exc})") from exc
        for k in names:
            try:
                ds = f[k]
                if not isinstance(ds, h5py.Dataset):
                    continue
                _check_dataset_attrs(ds, path, k)
                if k.startswith(TABLE_PREFIX):  # a linear predictor's side table
                    tables[k] = ds[()]
                    continue
                if k.startswith("_"):          # no field name starts with "_"
                    raise RunLogError(f"{path}: unknown dataset {k!r} (not a field: field "
                                      f"names start with a letter; the only other "
                                      f"datasets are the side tables {TABLE_PREFIX}*)")
                arr = ds[()]
                unit = str(ds.attrs.get("unit", ""))
                if "counts_per_unit" in ds.attrs:
                    codecs[k] = _stored_codec(ds, path, k)
                elif _CODING.intersection(ds.attrs):
                    raise RunLogError(f"{path}: field {k!r}: fixed-point coding attributes "
                                      f"{sorted(_CODING.intersection(ds.attrs))} without "
                                      f"counts_per_unit")
            except (OSError, RuntimeError, KeyError, ValueError) as exc:
                if isinstance(exc, RunLogError):
                    raise
                raise RunLogError(f"{path}: corrupt block in field {k!r} ({exc})") from exc
            data[k] = arr
            units[k] = unit
            n = arr.shape[0] if n is None else min(n, arr.shape[0])
        try:
            attrs = _parse_attrs(f.attrs)
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            raise RunLogError(f"{path}: corrupt block in the root attributes ({exc})") from exc
    if "time" not in data:
        raise RunLogError(f"{path}: missing field 'time' (fields: {sorted(data)})")
    # a kill between resizing two datasets can leave them one write apart: trim (also
    # to the rows that the linear predictors' side tables cover)
    for k, (_per, _ref, lin, _zz) in codecs.items():
        if lin is not None:
            rows, blocks = _covered(tables, lin, path, k, n, warn)
            tables[lin["table"]] = tables[lin["table"]][:blocks]
            n = min(n, rows)
    data = {k: v[:n] for k, v in data.items()}
    data.update(_decode(data, codecs, tables, path))
    _check_time(data["time"], path)
    if warn:
        _warn_problems(data, attrs, path)
    order = ["time"] + [k for k in DEFAULT_FIELDS if k in data and k != "time"]
    order += sorted(k for k in data if k not in order)
    return RunData({k: data[k] for k in order if k in data}, {k: units[k] for k in order
                                                              if k in units}, attrs)


def _check_schema_version(attrs, path):
    """Refuse a run log whose ``schema_version`` is missing, not an integer, or newer
    than this reader's :data:`SCHEMA_VERSION` (a newer layout it would misread)."""
    try:
        v = attrs.get("schema_version")
    except (OSError, RuntimeError, KeyError) as exc:
        raise RunLogError(f"{path}: corrupt block in the root attributes ({exc})") from exc
    if isinstance(v, np.ndarray) and v.shape == ():
        v = v[()]
    if v is None or isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise RunLogError(f"{path}: schema_version: expected an integer attribute, got "
                          f"{v!r}")
    if v > SCHEMA_VERSION:
        raise RunLogError(f"{path}: schema_version {int(v)} is newer than this reader "
                          f"knows (up to {SCHEMA_VERSION}): read it with the magprobe "
                          f"that wrote it (magprobe_version) or a newer one")
    if v < 1:
        raise RunLogError(f"{path}: schema_version {int(v)}: expected 1 to {SCHEMA_VERSION}")


def _check_dataset_attrs(ds, path, name):
    """Refuse a dataset carrying an attribute this reader does not know (a coding it
    would ignore, returning wrong numbers)."""
    unknown = sorted(set(ds.attrs) - _DATASET_ATTRS)
    if unknown:
        raise RunLogError(f"{path}: dataset {name!r}: unknown attribute"
                          f"{'s' if len(unknown) > 1 else ''} {unknown} (this reader, "
                          f"schema_version {SCHEMA_VERSION}, knows {sorted(_DATASET_ATTRS)})")


def _stored_codec(ds, path, name):
    """(counts per unit, previous-row predictor or None, linear predictor dict or None,
    zigzag) of a fixed-point dataset, checked."""
    per = int(ds.attrs["counts_per_unit"])
    if ds.dtype.kind != "i" or per < 1:
        raise RunLogError(f"{path}: field {name!r}: fixed-point attributes on a "
                          f"{ds.dtype} dataset (counts_per_unit = {per})")
    ref = ds.attrs.get("predictor")
    if isinstance(ref, bytes):
        ref = ref.decode()
    lin = ds.attrs.get("linear_predictor")
    if lin is not None:
        try:
            lin = json.loads(lin.decode() if isinstance(lin, bytes) else lin)
            lin = {"regressors": [str(r) for r in lin["regressors"]],
                   "delta": bool(lin["delta"]), "shift": int(lin["shift"]),
                   "table": str(lin["table"])}
        except (TypeError, ValueError, KeyError) as exc:
            raise RunLogError(f"{path}: field {name!r}: bad linear_predictor attribute "
                              f"({exc})") from exc
    return per, (str(ref) if ref is not None else None), lin, bool(ds.attrs.get("zigzag",
                                                                               False))


def _covered(tables, lin, path, name, n, warn=True):
    """(rows covered, table rows kept) of field ``name``'s side table, whose blocks must
    follow each other from row 0.

    The writer resizes a table, then writes its row, then the block's fields: a kill in
    between can leave the table's last row resized but unwritten (zeros) or describing
    a block the fields do not hold yet.  The longest run of rows from the start that
    follow each other and whose block the ``n`` rows of the fields hold is kept; when
    only the table's last row breaks the run, it is dropped with a warning (an
    interrupted write), and a break before the last row raises (corruption).
    """
    tab = tables.get(lin["table"])
    if tab is None or tab.ndim != 2 or tab.shape[1] < 3:
        raise RunLogError(f"{path}: field {name!r}: its linear predictor's table "
                          f"{lin['table']!r} is missing or malformed")
    start, count = tab[:, 0], tab[:, 1]
    end = np.concatenate([[0], start + count])
    ok = (start == end[:-1]) & (count > 0) & (count <= n - start)   # no int64 wrap
    keep = len(tab) if ok.all() else int(np.argmin(ok))
    if keep < len(tab) - 1:
        raise RunLogError(f"{path}: field {name!r}: its linear predictor's table "
                          f"{lin['table']!r} has blocks that do not follow each other "
                          f"(row {keep} of {len(tab)}: first row {int(start[keep])}, "
                          f"{int(count[keep])} rows, after the rows [0, {int(end[keep])}); "
                          f"the fields hold {n} rows)")
    if keep < len(tab) and warn:
        warnings.warn(f"{path}: field {name!r}: the last row of its linear predictor's "
                      f"table {lin['table']!r} is unfinished (an interrupted write: first "
                      f"row {int(start[keep])}, {int(count[keep])} rows, the fields hold "
                      f"{n}); the log is read up to row {int(end[keep])}", RunLogWarning,
                      stacklevel=3)
    return int(end[keep]), keep


def _decode(data, codecs, tables, path):
    """Float64 values of the fixed-point fields (residuals resolved first)."""
    counts, busy = {}, set()

    def codes(k):
        if k in counts:
            return counts[k]
        if k in busy or k not in codecs:
            raise RunLogError(f"{path}: field {k!r}: its predictor chain is broken "
                              f"(missing or circular fixed-point field)")
        busy.add(k)
        _per, ref, lin, zz = codecs[k]
        stored = fxp.unzigzag(data[k]) if zz else data[k]
        if lin is not None:
            c = _linear(stored, [codes(r) for r in lin["regressors"]], lin,
                        tables[lin["table"]], path, k)
        elif ref is None:
            c = stored
        elif ref == k:
            c = fxp.unresidual(stored)
        else:
            r = codes(ref)
            if r.shape != stored.shape or r.dtype != stored.dtype:
                raise RunLogError(f"{path}: field {k!r}: predictor {ref!r} has shape "
                                  f"{r.shape} {r.dtype}, expected {stored.shape} "
                                  f"{stored.dtype}")
            c = fxp.unresidual(stored, r)
        counts[k] = c
        return c

    return {k: fxp.decode(codes(k), codecs[k][0]) for k in codecs}


def _columns(a):
    """``a`` as (rows, columns) (also with no rows)."""
    return a.reshape(a.shape[0], int(np.prod(a.shape[1:], dtype=int)))


def _linear(stored, regressors, lin, table, path, name):
    """Codes of a field stored as the residual from its linear predictor."""
    n = stored.shape[0]
    if lin["shift"] != fxp.SHIFT:
        raise RunLogError(f"{path}: field {name!r}: linear predictor shift {lin['shift']} "
                          f"(this reader knows {fxp.SHIFT})")
    x = np.concatenate([_columns(r) for r in regressors], axis=1).astype(np.int64)
    r = _columns(stored).astype(np.int64)
    p, m = x.shape[1], r.shape[1]
    if table.shape[1] != 2 + (p + 1) * m:
        raise RunLogError(f"{path}: field {name!r}: its linear predictor's table has "
                          f"{table.shape[1]} columns, expected {2 + (p + 1) * m}")
    if lin["delta"]:
        x = fxp.steps(x, np.zeros(p, np.int64))
    y = np.empty_like(r)
    for row in table:
        a, b = int(row[0]), min(int(row[0] + row[1]), n)
        if b > a:
            with np.errstate(over="ignore"):
                y[a:b] = r[a:b] + fxp.linear_predict(x[a:b], row[2:].reshape(p + 1, m))
    y = y.astype(stored.dtype)
    if lin["delta"]:
        y = np.cumsum(y, axis=0, dtype=stored.dtype)
    return y.reshape(stored.shape)


_VEC = re.compile(r"^(.*)_(\d+)$")


def load_csv(path, *, warn=True):
    """Read a CSV log (columns ``name`` or ``name_0..name_k``) → :class:`RunData`.

    Units come from a ``# units: {json}`` comment line, else from the standard fields
    (unknown fields get ""); ``# attrs: {json}`` fills ``attrs``.  ``time`` is required
    and must be finite and non-decreasing; problems raise :class:`RunLogError` naming
    the row, or warn as in :func:`load_hdf5`.
    """
    if not os.path.exists(path):
        raise FileNotFoundError(f"path: no such file {path!r}")
    units, attrs = {}, {}
    try:
        return _load_csv(path, units, attrs, warn)
    except UnicodeDecodeError as exc:
        raise RunLogError(f"{path}: not a text CSV file ({exc.reason} at byte "
                          f"{exc.start})") from None


def _load_csv(path, units, attrs, warn):
    with open(path, encoding="utf-8") as fh:
        header = None
        for line in fh:
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                body = s[1:].strip()
                for key, target in (("units:", units), ("attrs:", attrs)):
                    if body.startswith(key):
                        try:
                            target.update(json.loads(body[len(key):]))
                        except json.JSONDecodeError as exc:
                            raise RunLogError(f"{path}: bad JSON in the {key} line") from exc
                continue
            header = next(csv.reader([s]))
            break
        if header is None:
            raise RunLogError(f"{path}: no header line with column names (empty file?)")
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    header = [h.strip() for h in header]
    width = len(header)
    for i, r in enumerate(rows):
        if len(r) != width:
            last = i == len(rows) - 1
            raise RunLogError(f"{path}: {'truncated: the last' if last else 'bad'} row "
                              f"(data row {i + 1}) has {len(r)} columns, expected {width}")
    try:
        table = np.array(rows, dtype=float).reshape(len(rows), width)
    except ValueError:
        for i, r in enumerate(rows):
            try:
                [float(v) for v in r]
            except ValueError:
                raise RunLogError(f"{path}: data row {i + 1} is not numeric: "
                                  f"{','.join(r)[:80]!r}") from None
        raise
    groups: dict[str, list] = {}
    for j, name in enumerate(header):
        m = _VEC.match(name)
        key, idx = (m.group(1), int(m.group(2))) if m else (name, None)
        groups.setdefault(key, []).append((idx, j))
    if "time" not in groups:
        raise RunLogError(f"{path}: missing field 'time' (columns: {header})")
    data = {}
    for key, cols in groups.items():
        if cols[0][0] is None:
            arr = table[:, cols[0][1]]
        else:
            cols = sorted(cols)
            if [c[0] for c in cols] != list(range(len(cols))):
                raise RunLogError(f"{path}: columns of {key!r} must be "
                                  f"{key}_0..{key}_{len(cols)-1}")
            arr = table[:, [c[1] for c in cols]]
        if key == "flags":
            if not np.all(np.isfinite(arr)):
                raise RunLogError(f"{path}: flags: NaN/inf in samples "
                                  f"{_ranges_text(nan_runs(arr))}")
            arr = arr.astype(np.int32)
        data[key] = arr
    _check_time(data["time"], path)
    for k in data:
        if k not in units:
            units[k] = DEFAULT_FIELDS[k].unit if k in DEFAULT_FIELDS else ""
    if "parameters" in attrs and isinstance(attrs["parameters"], str):
        attrs["parameters"] = json.loads(attrs["parameters"])
    attrs.setdefault("source", os.fspath(path))
    if warn:
        _warn_problems(data, attrs, path)
    return RunData(data, {k: units[k] for k in data}, attrs)
