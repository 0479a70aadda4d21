"""Recorded steered-motion data for calibration: run logs and plain CSV.

A :class:`Recording` holds what force-model calibration needs from one run: sample
times, the measured bead position in the camera frame {m}, the coil currents, and
optionally the Hall voltages and the temperature.  :func:`read_recording` reads

* a run log written by :class:`magprobe.io.RunLog` (HDF5, or its CSV form): fields
  ``time``, ``position_measured``, ``current_actual`` and, when present,
  ``hall_voltage`` and ``temperature``; samples flagged ``FRAME_DROPPED`` or ``LOST``
  get a NaN position (the camera repeated its last frame);
* a CSV file with exactly these columns (header line; ``#`` lines are comments)::

      time_s, x_m, y_m, z_m, I1_A, ..., In_A [, VH1_V, ..., VHn_V] [, temperature_K]

  time in s, positions in m (camera frame), currents in A, Hall voltages in V,
  temperature in K; n is the actuator's pole count (6 for the hexapole).

Validation: the required columns exist, the pole count matches, units are plausible
(positions below 1 mm, currents below 100 A, Hall voltages below 100 V, temperatures
within 200–400 K — values in µm, mA or °C are refused), time is finite and strictly
increasing with a uniform step (gaps longer than 1.5 steps are reported as gaps), and
NaN runs longer than ``max_nan_run`` samples raise ``ValueError``.  Shorter NaN runs
and the gaps are listed with their index and time ranges.  The file is only read.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass, field

import numpy as np

from .._validation import as_array, as_int

#: Plausibility limits of the recorded quantities (SI); larger values mean wrong units.
UNIT_LIMITS = {"position": (1e-3, "m"), "currents": (100.0, "A"),
               "hall_voltages": (100.0, "V")}
TEMPERATURE_RANGE = (200.0, 400.0)

#: Default longest NaN run (samples) that a recording may hold.
MAX_NAN_RUN = 10


def _runs(mask):
    """(start, stop) index pairs of the True runs of a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


@dataclass(frozen=True)
class Recording:
    """One recorded run (SI units, camera frame {m}).

    Attributes
    ----------
    time : ndarray (n,), s
    position : ndarray (n, 3), m — measured bead position, camera frame
    currents : ndarray (n, N), A — coil currents
    hall_voltages : ndarray (n, N) or None, V
    temperature : ndarray (n,) or None, K
    rate : float, Hz — sampling rate (1 / median time step)
    n_poles : int
    attrs : dict — metadata (source file, seed, parameters of a run log)
    nan_ranges : tuple of (start, stop) — index ranges [start, stop) holding NaN
    gaps : tuple of (i, dt) — time jumps longer than 1.5 steps after sample i, s
    """

    time: np.ndarray
    position: np.ndarray
    currents: np.ndarray
    hall_voltages: np.ndarray | None
    temperature: np.ndarray | None
    rate: float
    n_poles: int
    attrs: dict = field(default_factory=dict)
    nan_ranges: tuple = ()
    gaps: tuple = ()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, time, position, currents, hall_voltages=None, temperature=None, *,
                    n_poles=None, attrs=None, max_nan_run=MAX_NAN_RUN, where="recording"):
        """Validate arrays and build a recording (see the module docstring for the checks).

        Parameters
        ----------
        time : array (n,), s
        position : array (n, 3), m, camera frame
        currents : array (n, N), A
        hall_voltages : array (n, N), V, optional
            Entirely NaN (a plant without Hall sensors) counts as absent.
        temperature : array (n,), K, optional
        n_poles : int, optional
            Expected pole count N (checked against the arrays).
        attrs : dict, optional
        max_nan_run : int
            Longest run of samples with NaN allowed (a longer burst raises ValueError).
        where : str
            Prefix of error messages (e.g. the file name).
        """
        t = as_array(time, f"{where}: time", finite=False)
        if t.ndim != 1 or t.size < 3:
            raise ValueError(f"{where}: time: expected shape (n,) with n >= 3, got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"{where}: time: expected finite values, got "
                             f"{int(np.sum(~np.isfinite(t)))} NaN/inf")
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            raise ValueError(f"{where}: time: expected strictly increasing times, got "
                             f"t[{i}] = {t[i]:.9g} s followed by t[{i + 1}] = {t[i + 1]:.9g} s")
        step = float(np.median(dt))
        irregular = ((dt > 1.01 * step) & (dt < 1.5 * step)) | (dt < 0.99 * step)
        if np.any(irregular):
            i = int(np.flatnonzero(irregular)[0])
            raise ValueError(f"{where}: time: expected a uniform sampling step "
                             f"({step:.6g} s), got {dt[i]:.6g} s after sample {i}")
        gaps = tuple((int(i), float(dt[i])) for i in np.flatnonzero(dt >= 1.5 * step))
        n = t.size
        p = as_array(position, f"{where}: position", finite=False)
        if p.shape != (n, 3):
            raise ValueError(f"{where}: position: expected shape ({n}, 3), got {p.shape}")
        cur = as_array(currents, f"{where}: currents", finite=False)
        if cur.ndim != 2 or cur.shape[0] != n:
            raise ValueError(f"{where}: currents: expected shape ({n}, N), got {cur.shape}")
        npole = cur.shape[1]
        if n_poles is not None and npole != as_int(n_poles, "n_poles", minimum=1):
            raise ValueError(f"{where}: currents: expected {n_poles} poles (columns), "
                             f"got {npole}")
        hv = None
        if hall_voltages is not None:
            hv = as_array(hall_voltages, f"{where}: hall_voltages", finite=False)
            if not np.isfinite(hv).any():      # a plant without Hall sensors logs NaN
                hv = None
        if hv is not None:
            if hv.shape != (n, npole):
                raise ValueError(f"{where}: hall_voltages: expected shape ({n}, {npole}) "
                                 f"(one sensor per pole), got {hv.shape}")
        temp = None
        if temperature is not None:
            temp = as_array(temperature, f"{where}: temperature", finite=False)
            if temp.shape != (n,):
                raise ValueError(f"{where}: temperature: expected shape ({n},), "
                                 f"got {temp.shape}")
            fin = temp[np.isfinite(temp)]
            lo, hi = TEMPERATURE_RANGE
            if fin.size and (fin.min() < lo or fin.max() > hi):
                raise ValueError(f"{where}: temperature: expected K within [{lo:.0f}, "
                                 f"{hi:.0f}], got [{fin.min():.4g}, {fin.max():.4g}] "
                                 f"(°C instead of K?)")
        for name, arr in (("position", p), ("currents", cur), ("hall_voltages", hv)):
            if arr is None:
                continue
            lim, unit = UNIT_LIMITS[name]
            fin = np.abs(arr[np.isfinite(arr)])
            if fin.size and fin.max() > lim:
                raise ValueError(f"{where}: {name}: expected values in {unit} (below {lim:g}), "
                                 f"got up to {fin.max():.4g} — wrong unit?")
        bad = ~np.isfinite(p).all(axis=1) | ~np.isfinite(cur).all(axis=1)
        if hv is not None:
            bad |= ~np.isfinite(hv).all(axis=1)
        runs = _runs(bad)
        long = [(a, b) for a, b in runs if b - a > max_nan_run]
        if long:
            a, b = long[0]
            raise ValueError(f"{where}: a NaN burst of {b - a} samples at indices [{a}, {b}) "
                             f"(t = {t[a]:.6g} to {t[b - 1]:.6g} s); expected runs of at most "
                             f"{max_nan_run} samples ({len(long)} such burst"
                             f"{'s' if len(long) > 1 else ''})")
        return cls(t, p, cur, hv, temp, 1.0 / step, npole, dict(attrs or {}), tuple(runs), gaps)

    @classmethod
    def from_loop(cls, result, *, max_nan_run=MAX_NAN_RUN):
        """A recording of a :class:`magprobe.control.loop.LoopResult` (measured data only).

        Samples flagged ``FRAME_DROPPED`` or ``LOST`` get a NaN position.
        """
        for name in ("t", "position", "currents", "hall_voltages", "flags"):
            if not hasattr(result, name):
                raise TypeError(f"result: expected a LoopResult (no attribute {name!r}), "
                                f"got {type(result).__name__}")
        pos = _drop_flagged(result.position, result.flags)
        return cls.from_arrays(result.t, pos, result.currents, result.hall_voltages,
                               attrs={"source": "loop"}, max_nan_run=max_nan_run,
                               where="loop result")

    # ------------------------------------------------------------------ views
    def __len__(self):
        return self.time.size

    @property
    def duration(self) -> float:
        """Recorded time span, s."""
        return float(self.time[-1] - self.time[0])

    @property
    def nan_samples(self) -> int:
        """Number of samples holding NaN."""
        return int(sum(b - a for a, b in self.nan_ranges))

    def nan_time_ranges(self) -> list[tuple[float, float]]:
        """The NaN runs as (first, last) sample times, s."""
        return [(float(self.time[a]), float(self.time[b - 1])) for a, b in self.nan_ranges]

    def window(self, start=0.0, stop=None) -> Recording:
        """The samples with start <= t - t[0] < stop (s from the first sample)."""
        rel = self.time - self.time[0]
        m = (rel >= start) & (rel < (np.inf if stop is None else stop))
        if np.count_nonzero(m) < 3:
            raise ValueError(f"start, stop: expected a window with at least 3 samples, got "
                             f"{np.count_nonzero(m)}")
        return Recording.from_arrays(
            self.time[m], self.position[m], self.currents[m],
            None if self.hall_voltages is None else self.hall_voltages[m],
            None if self.temperature is None else self.temperature[m], attrs=self.attrs,
            max_nan_run=len(self))

    def summary(self) -> str:
        """One paragraph: samples, rate, duration, channels, NaN runs and gaps."""
        src = self.attrs.get("source", "arrays")
        txt = (f"{src}: {len(self)} samples at {self.rate:.6g} Hz ({self.duration:.4g} s), "
               f"{self.n_poles} poles, Hall {'yes' if self.hall_voltages is not None else 'no'}"
               f", temperature {'yes' if self.temperature is not None else 'no'}")
        if self.nan_ranges:
            rng = ", ".join(f"[{a}, {b})" for a, b in self.nan_ranges[:5])
            txt += f"; {self.nan_samples} NaN samples in {len(self.nan_ranges)} runs ({rng}"
            txt += ", ...)" if len(self.nan_ranges) > 5 else ")"
        if self.gaps:
            txt += f"; {len(self.gaps)} time gaps (first after sample {self.gaps[0][0]}, " \
                   f"{self.gaps[0][1]:.4g} s)"
        return txt

    def __repr__(self):
        return f"Recording({self.summary()})"


def _drop_flagged(position, flags):
    from ..schema import Flags
    pos = np.array(position, dtype=float, copy=True)
    fl = np.asarray(flags).astype(np.int64)
    bad = (fl & int(Flags.FRAME_DROPPED | Flags.LOST)) != 0
    pos[bad] = np.nan
    return pos


# ---------------------------------------------------------------------------- CSV

_CSV_COL = re.compile(r"^(I|VH)(\d+)_(A|V)$")


def csv_columns(n_poles: int = 6, hall: bool = True, temperature: bool = False) -> list[str]:
    """The CSV column names :func:`read_recording` expects, in order."""
    n = as_int(n_poles, "n_poles", minimum=1)
    cols = ["time_s", "x_m", "y_m", "z_m"] + [f"I{i}_A" for i in range(1, n + 1)]
    if hall:
        cols += [f"VH{i}_V" for i in range(1, n + 1)]
    if temperature:
        cols.append("temperature_K")
    return cols


def _read_plain_csv(path, header, rows, n_poles, max_nan_run):
    where = os.fspath(path)
    cols = [h.strip() for h in header]
    if len(set(cols)) != len(cols):
        raise ValueError(f"{where}: duplicate column names in {cols}")
    missing = [c for c in ("time_s", "x_m", "y_m", "z_m") if c not in cols]
    if missing:
        raise ValueError(f"{where}: missing columns {missing}; expected "
                         f"time_s, x_m, y_m, z_m, I1_A..In_A[, VH1_V..VHn_V][, temperature_K]")
    cur, hall, unknown = {}, {}, []
    for c in cols:
        if c in ("time_s", "x_m", "y_m", "z_m", "temperature_K"):
            continue
        m = _CSV_COL.match(c)
        if m is None or (m.group(1) == "I") != (m.group(3) == "A"):
            unknown.append(c)
            continue
        (cur if m.group(1) == "I" else hall)[int(m.group(2))] = c
    if unknown:
        raise ValueError(f"{where}: unexpected columns {unknown}; expected exactly time_s, x_m, "
                         f"y_m, z_m, I1_A..In_A, optional VH1_V..VHn_V and temperature_K "
                         f"(units in the names: s, m, A, V, K)")
    n = len(cur)
    if n == 0:
        raise ValueError(f"{where}: missing current columns I1_A..In_A")
    if sorted(cur) != list(range(1, n + 1)):
        raise ValueError(f"{where}: current columns must be I1_A..I{n}_A, got "
                         f"{[cur[k] for k in sorted(cur)]}")
    if n_poles is not None and n != n_poles:
        raise ValueError(f"{where}: expected {n_poles} current columns I1_A..I{n_poles}_A "
                         f"(one per pole), got {n}")
    if hall and sorted(hall) != list(range(1, n + 1)):
        raise ValueError(f"{where}: expected Hall columns VH1_V..VH{n}_V (one per pole), got "
                         f"{[hall[k] for k in sorted(hall)]}")
    try:
        table = np.array(rows, dtype=float).reshape(len(rows), len(cols))
    except ValueError as exc:
        raise ValueError(f"{where}: expected {len(cols)} numeric values in every row") from exc
    idx = {c: j for j, c in enumerate(cols)}

    def take(names):
        return table[:, [idx[c] for c in names]]

    return Recording.from_arrays(
        table[:, idx["time_s"]], take(["x_m", "y_m", "z_m"]),
        take([cur[k] for k in range(1, n + 1)]),
        take([hall[k] for k in range(1, n + 1)]) if hall else None,
        table[:, idx["temperature_K"]] if "temperature_K" in idx else None,
        n_poles=n_poles, attrs={"source": where, "format": "csv"},
        max_nan_run=max_nan_run, where=where)


def _from_rundata(data, where, n_poles, max_nan_run):
    need = ("time", "position_measured", "current_actual")
    missing = [k for k in need if k not in data]
    if missing:
        raise ValueError(f"{where}: missing run-log fields {missing}; expected "
                         f"{list(need)} (+ hall_voltage, temperature)")
    expected = {"time": "s", "position_measured": "m", "current_actual": "A",
                "hall_voltage": "V", "temperature": "K"}
    for k, unit in expected.items():
        got = data.units.get(k, unit) if k in data else unit
        if got not in ("", unit):
            raise ValueError(f"{where}: {k}: expected unit {unit!r}, got {got!r}")
    pos = _drop_flagged(data["position_measured"], data.flags)
    attrs = dict(data.attrs)
    attrs.setdefault("source", where)
    attrs["format"] = "runlog"
    return Recording.from_arrays(
        data["time"], pos, data["current_actual"],
        data["hall_voltage"] if "hall_voltage" in data else None,
        data["temperature"] if "temperature" in data else None, n_poles=n_poles,
        attrs=attrs, max_nan_run=max_nan_run, where=where)


def read_recording(source, *, n_poles=None, max_nan_run=MAX_NAN_RUN) -> Recording:
    """Read one run for calibration: a run log (HDF5/CSV form), a plain CSV, or data.

    Parameters
    ----------
    source : str, path, Recording, LoopResult or RunData
        A file path (``.h5``/``.hdf5`` run log; ``.csv``: the plain columns of the
        module docstring, or a run log's CSV form), or in-memory data.
    n_poles : int, optional
        Expected pole count (current and Hall columns); a mismatch raises ValueError.
    max_nan_run : int
        Longest NaN run allowed, samples (default 10).

    Returns
    -------
    Recording
    """
    from .runlog import RunData, load_csv, load_hdf5
    if isinstance(source, Recording):
        if n_poles is not None and source.n_poles != n_poles:
            raise ValueError(f"source: expected {n_poles} poles, got {source.n_poles}")
        return source
    if isinstance(source, RunData):
        return _from_rundata(source, "run data", n_poles, max_nan_run)
    if hasattr(source, "position") and hasattr(source, "currents") and hasattr(source, "t"):
        rec = Recording.from_loop(source, max_nan_run=max_nan_run)
        return read_recording(rec, n_poles=n_poles)
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"source: expected a path, Recording, RunData or LoopResult, got "
                        f"{type(source).__name__}")
    path = os.fspath(source)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"source: no such file {path!r}")
    if not path.lower().endswith(".csv"):
        return _from_rundata(load_hdf5(path), path, n_poles, max_nan_run)
    with open(path, encoding="utf-8", newline="") as fh:
        header = None
        for line in fh:
            s = line.strip()
            if s and not s.startswith("#"):
                header = next(csv.reader([s]))
                break
        if header is None:
            raise ValueError(f"{path}: no header line with column names")
        if "time_s" not in [h.strip() for h in header]:
            if "time" in [h.strip() for h in header]:
                return _from_rundata(load_csv(path), path, n_poles, max_nan_run)
            raise ValueError(f"{path}: missing column 'time_s'; expected time_s, x_m, y_m, "
                             f"z_m, I1_A..In_A[, VH1_V..VHn_V][, temperature_K]")
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    return _read_plain_csv(path, header, rows, n_poles, max_nan_run)


def write_recording_csv(recording: Recording, path) -> str:
    """Write a recording in the plain CSV form that :func:`read_recording` reads."""
    rec = read_recording(recording)
    cols = csv_columns(rec.n_poles, rec.hall_voltages is not None,
                       rec.temperature is not None)
    parts = [rec.time[:, None], rec.position, rec.currents]
    if rec.hall_voltages is not None:
        parts.append(rec.hall_voltages)
    if rec.temperature is not None:
        parts.append(rec.temperature[:, None])
    table = np.hstack(parts)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in table:
            w.writerow([repr(float(x)) for x in row])
    return os.fspath(path)


__all__ = ["MAX_NAN_RUN", "Recording", "csv_columns", "read_recording", "write_recording_csv"]
