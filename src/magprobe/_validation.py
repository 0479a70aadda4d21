"""Input validation shared by every public wrapper (one place, like magpylib's).

Every checker names the argument, says what was expected and what came, and
raises ``ValueError`` (wrong value, shape or non-finite entries) or ``TypeError``
(wrong kind of object).  Kernels never validate; the public layer calls these.
"""

from __future__ import annotations

from numbers import Real

import numpy as np


def as_array(value, name: str, *, last_shape: tuple[int, ...] | None = None,
             shape: tuple[int, ...] | None = None, finite: bool = True,
             dtype=float) -> np.ndarray:
    """Convert ``value`` to a float array and check its shape and finiteness.

    Parameters
    ----------
    value : array_like
        The input.
    name : str
        Argument name used in error messages.
    last_shape : tuple of int, optional
        Required trailing dimensions (leading axes are free), e.g. ``(3,)``.
    shape : tuple of int, optional
        Required exact shape.
    finite : bool
        Reject NaN and inf when true.
    """
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name}: expected a numeric array, got {type(value).__name__}")
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected a numeric array, got {type(value).__name__}") from exc
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {arr.shape}")
    if last_shape is not None:
        k = len(last_shape)
        if arr.ndim < k or arr.shape[arr.ndim - k:] != tuple(last_shape):
            raise ValueError(
                f"{name}: expected shape (..., {', '.join(map(str, last_shape))}), got {arr.shape}"
            )
    if finite and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name}: expected finite values, got {bad} NaN/inf entr"
                         f"{'y' if bad == 1 else 'ies'}")
    return arr


def as_positive(value, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float, requiring it to be finite and > 0 (or >= 0)."""
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        try:
            value = float(np.asarray(value, dtype=float).item())
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name}: expected a real number, got {type(value).__name__}") from exc
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value}")
    if value < 0 or (value == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: expected a number {rel}, got {value}")
    return value


def as_finite(value, name: str) -> float:
    """Return ``value`` as a finite float."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected a real number, got {type(value).__name__}") from exc
    if not np.isfinite(out):
        raise ValueError(f"{name}: expected a finite number, got {out}")
    return out


def as_choice(value, name: str, choices) -> str:
    """Check that ``value`` is one of ``choices`` (strings)."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name}: expected one of {sorted(choices)}, got {value!r}")
    return value


def as_int(value, name: str, *, minimum: int | None = None) -> int:
    """Return ``value`` as an int (integral floats are accepted), optionally >= minimum."""
    if isinstance(value, bool):
        raise TypeError(f"{name}: expected an integer, got bool")
    try:
        fv = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected an integer, got {type(value).__name__}") from exc
    if not np.isfinite(fv) or fv != int(fv):
        raise ValueError(f"{name}: expected an integer, got {value}")
    iv = int(fv)
    if minimum is not None and iv < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {iv}")
    return iv


def integer_ratio(fast: float, slow: float, fast_name: str, slow_name: str) -> int:
    """Return ``fast/slow`` as an int, raising if it is not an integer within 1e-9."""
    ratio = fast / slow
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"{fast_name}: expected an integer multiple of {slow_name} ({slow} Hz), "
            f"got {fast} Hz (ratio {ratio:.6g})"
        )
    return n


def check_finite_result(arr: np.ndarray, what: str) -> np.ndarray:
    """Raise if a computed result holds NaN/inf (never let NaN propagate silently)."""
    if not np.all(np.isfinite(arr)):
        raise FloatingPointError(f"{what}: the computation produced non-finite values")
    return arr
