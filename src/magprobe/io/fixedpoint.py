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
"""

from __future__ import annotations

import numpy as np

#: Fields stored as the residual from a predictor: field → the field whose *previous*
#: row predicts it (itself for slowly varying series; the commanded inputs for the
#: amplifier currents, which follow the command one sample later in current drive).
PREDICTORS = {"time": "time", "position_desired": "position_desired",
              "current_actual": "current_commanded"}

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


__all__ = ["PREDICTORS", "STORAGE_TYPES", "codes_per_unit", "decode", "encode", "reserved",
           "residual", "unresidual"]
