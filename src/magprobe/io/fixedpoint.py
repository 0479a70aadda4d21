"""Fixed-point storage of run-log fields: float64 values as integer counts of a step.

A measured channel carries no information below its noise floor, yet float64 noise does
not compress (52 random mantissa bits).  The run log therefore stores each standard
field as integer counts of a step (:data:`magprobe.schema.QUANTA`) far below the
channel's noise, and some as the residual from a predictor (their own previous row, or
another field's previous row); byte shuffle + gzip then squeeze out the constant high
bytes.  Everything here is exact integer arithmetic once the values are rounded:
decoding gives back exactly ``round(value / step) * step`` (as the float nearest to it).

Codes: NaN, +inf and -inf (and finite values beyond the range of the integer type) get
reserved codes at the ends of the type; readers turn them back into NaN / ±inf.

Schema version 3 adds two exact, integer-only steps in front of the filter:

* *linear* predictors (:data:`LINEAR`): a field predicted, block by block, by an integer
  linear map of other fields' codes in the same row (``force_desired`` from the
  positions, which a P controller maps it from; ``hall_voltage``'s step from the
  currents' step).  The encoder fits the map on the block it writes and stores its
  integer coefficients (a side table per field, :func:`coef_name`), the decoder
  applies them: ``prediction = (X @ C + c0) >> SHIFT`` in int64, identical on every
  machine (no floating point in the decoder);
* *zigzag* mapping of every residual (0, -1, 1, -2, ... → 0, 1, 2, 3, ...), so that a
  small negative residual has zero high bytes for the byte shuffle + gzip.
"""

from __future__ import annotations

import numpy as np

#: Fields stored as the residual from a predictor: field → the field whose *previous*
#: row predicts it (itself for slowly varying series; the commanded inputs for the
#: amplifier currents, which follow the command one sample later in current drive).
PREDICTORS = {"time": "time", "position_measured": "position_measured",
              "position_true": "position_true",
              "position_desired": "position_desired", "force_desired": "force_desired",
              "current_commanded": "current_commanded", "current_actual": "current_commanded",
              "hall_voltage": "hall_voltage"}

#: The previous-row predictors of schema version 2 (the others stored their codes as
#: they are); ``RunLog.create(..., layout=2)`` writes that layout.
PREDICTORS_V2 = {"time": "time", "position_desired": "position_desired",
                 "current_actual": "current_commanded"}

#: Fields predicted by a per-block integer linear map (schema version 3): field →
#: (regressor fields, delta).  ``delta``: the map predicts the field's step from the
#: previous row out of the regressors' steps.  Used when every regressor is a
#: fixed-point field of the log (else the field falls back to :data:`PREDICTORS`).
LINEAR = {"force_desired": (("position_measured", "position_desired"), False),
          "hall_voltage": (("current_actual",), True)}

#: Fraction bits of the linear predictors' integer coefficients.
SHIFT = 16
#: Largest magnitude of a stored coefficient (keeps ``X @ C`` far from int64 overflow for
#: codes of realistic size; an overflow would still wrap identically in both directions).
MAX_COEF = 2 ** 40

STORAGE_TYPES = ("int32", "int64")


def codes_per_unit(quantum, name="quantum") -> int:
    """The integer ``1 / quantum``; raises ValueError unless it is one (to 1e-9)."""
    if isinstance(quantum, bool) or not isinstance(quantum, (int, float, np.integer,
                                                             np.floating)):
        raise TypeError(f"{name}: expected a positive number (the step), got "
                        f"{type(quantum).__name__}")
    q = float(quantum)
    if not (np.isfinite(q) and q > 0):
        raise ValueError(f"{name}: expected a positive finite step, got {quantum!r}")
    inv = 1.0 / q
    per = round(inv)
    if per < 1 or per >= 2 ** 53 or abs(per - inv) > 1e-9 * inv:
        raise ValueError(f"{name}: expected a step whose inverse is an integer below 2^53 "
                         f"(e.g. 1e-11 or 2e-16), got {quantum!r}")
    return int(per)


def reserved(dtype) -> dict[str, int]:
    """The reserved codes of an integer type: ``{"nan", "posinf", "neginf"}``."""
    info = np.iinfo(np.dtype(dtype))
    return {"nan": int(info.min), "neginf": int(info.min) + 1, "posinf": int(info.max)}


def is_reserved(codes) -> np.ndarray:
    """Boolean array: where ``codes`` hold a reserved code (NaN, ±inf)."""
    c = np.asarray(codes)
    r = reserved(c.dtype)
    return (c == r["nan"]) | (c == r["posinf"]) | (c == r["neginf"])


def encode(values, per_unit, dtype="int32") -> np.ndarray:
    """Round float values to counts of ``1/per_unit`` → integer array of ``dtype``.

    NaN and ±inf get the reserved codes; finite values beyond the type's range are
    stored as ±inf (and so read back as ±inf, which readers report).
    """
    dtype = np.dtype(dtype)
    codes = reserved(dtype)
    a = np.array(values, dtype=float)           # a copy (also of a 0-d value)
    with np.errstate(over="ignore"):
        a *= float(per_unit)
    out = np.full(a.shape, codes["nan"], dtype=dtype)
    hi, lo = codes["posinf"] - 1, codes["neginf"] + 1
    with np.errstate(invalid="ignore"):
        over, under = a > hi, a < lo
        ok = np.isfinite(a) & ~over & ~under
    out[ok] = np.rint(a[ok])
    out[over] = codes["posinf"]
    out[under] = codes["neginf"]
    return out


def decode(counts, per_unit) -> np.ndarray:
    """Integer counts → float64 values ``counts / per_unit`` (reserved codes → NaN, ±inf)."""
    c = np.asarray(counts)
    codes = reserved(c.dtype)
    out = np.array(c, dtype=np.float64)
    out /= float(per_unit)
    out[c == codes["nan"]] = np.nan
    out[c == codes["posinf"]] = np.inf
    out[c == codes["neginf"]] = -np.inf
    return out


def residual(codes, reference, previous) -> np.ndarray:
    """Residual of ``codes`` from the previous row of ``reference`` (wrapping integer
    arithmetic, so every code maps one to one); ``previous`` is the reference's row
    before the first (zeros at the start of a log)."""
    ref = np.concatenate([np.asarray(previous, dtype=codes.dtype)[None], reference[:-1]])
    with np.errstate(over="ignore"):
        return (codes - ref).astype(codes.dtype)


def unresidual(stored, reference=None) -> np.ndarray:
    """Invert :func:`residual` for a whole log (the row before the first is zero):
    ``reference`` = the reference field's codes, or None for a field predicted by
    itself (a wrapping cumulative sum)."""
    stored = np.asarray(stored)
    if reference is None:
        return np.cumsum(stored, axis=0, dtype=stored.dtype)
    ref = np.concatenate([np.zeros_like(reference[:1]), reference[:-1]])
    with np.errstate(over="ignore"):
        return (stored + ref).astype(stored.dtype)


def zigzag(values) -> np.ndarray:
    """Map signed integers one to one onto unsigned magnitudes (0, -1, 1, -2 → 0, 1, 2,
    3), returned in the same signed type (wrapping)."""
    a = np.asarray(values)
    bits = a.dtype.itemsize * 8
    u = a.view(a.dtype.str.replace("i", "u"))
    neg = (a >> (bits - 1)).view(u.dtype)           # all ones where negative
    return ((u << np.array(1, u.dtype)) ^ neg).view(a.dtype)


def unzigzag(values) -> np.ndarray:
    """Invert :func:`zigzag`."""
    a = np.asarray(values)
    u = a.view(a.dtype.str.replace("i", "u"))
    one = np.array(1, u.dtype)
    return ((u >> one) ^ (-(u & one))).view(a.dtype)


def coef_name(field) -> str:
    """Name of the side table holding ``field``'s linear-predictor coefficients (a
    leading ``_``, which no field name has)."""
    return f"_predictor_{field}"


def steps(codes, previous) -> np.ndarray:
    """Row-to-row steps of integer ``codes`` in int64 (``previous``: the row before)."""
    c = np.asarray(codes, dtype=np.int64)
    ref = np.concatenate([np.asarray(previous, dtype=np.int64)[None], c[:-1]])
    with np.errstate(over="ignore"):
        return c - ref


def linear_fit(target, regressors, usable=None) -> np.ndarray:
    """Integer coefficients ``C`` ((p + 1, m) int64, the intercept last) of the map
    ``(regressors @ C[:-1] + C[-1]) >> SHIFT`` that best predicts ``target`` (n, m)
    from ``regressors`` (n, p), both int64.  Least squares on the ``usable`` rows
    (default all); zero slopes when there are too few of them.  Encoder only: any
    coefficients decode exactly (:func:`linear_predict`)."""
    y = np.asarray(target, dtype=np.int64).reshape(len(target), -1)
    x = np.asarray(regressors, dtype=np.int64).reshape(len(regressors), -1)
    n, p = x.shape
    rows = np.ones(n, bool) if usable is None else np.asarray(usable, bool)
    coef = np.zeros((p + 1, y.shape[1]), dtype=np.int64)
    if rows.sum() >= 4 * (p + 1):
        xf, yf = x[rows].astype(float), y[rows].astype(float)
        x0 = xf.mean(axis=0)
        xc = xf - x0
        try:                 # normal equations (p x p): fast; lstsq for a singular one
            g = np.linalg.lstsq(xc.T @ xc, xc.T @ (yf - yf.mean(axis=0)), rcond=None)[0]
        except np.linalg.LinAlgError:
            g = np.zeros((p, y.shape[1]))
        if np.all(np.isfinite(g)):
            coef[:p] = np.clip(np.rint(g * 2.0 ** SHIFT), -MAX_COEF, MAX_COEF)
    if rows.any():    # the intercept given the integer slopes: no bias left by rounding
        with np.errstate(over="ignore"):
            fit = (x[rows] @ coef[:p]).astype(float)
        c0 = np.mean(y[rows].astype(float) * 2.0 ** SHIFT - fit, axis=0)
        coef[p] = np.clip(np.rint(c0), -2.0 ** 62, 2.0 ** 62) + 2 ** (SHIFT - 1)
    return coef


def linear_predict(regressors, coef) -> np.ndarray:
    """``(regressors @ C[:-1] + C[-1]) >> SHIFT`` in wrapping int64 arithmetic."""
    x = np.asarray(regressors, dtype=np.int64).reshape(len(regressors), -1)
    c = np.asarray(coef, dtype=np.int64)
    with np.errstate(over="ignore"):
        return (x @ c[:-1] + c[-1]) >> SHIFT


__all__ = ["LINEAR", "MAX_COEF", "PREDICTORS", "PREDICTORS_V2", "SHIFT", "STORAGE_TYPES",
           "codes_per_unit", "coef_name", "decode", "encode", "is_reserved", "linear_fit",
           "linear_predict", "reserved", "residual", "steps", "unresidual", "unzigzag",
           "zigzag"]
