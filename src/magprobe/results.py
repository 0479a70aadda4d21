"""Result types shared by every fit and estimate, and the one JSON codec.

* :class:`Quantity` — a value with its standard error and SI unit (scalar or per axis).
* :class:`FitResult` — the base of fit results (PSD fit, field-map fit, force-model
  calibration, estimation): ``report()``, ``to_dict()``/``to_json()``/``from_dict()``,
  ``plot()`` (figures are drawn by :mod:`magprobe.report`, imported lazily).
* :func:`to_jsonable`, :func:`dumps`, :func:`write_text_atomic` — plain-JSON conversion
  of NumPy values and containers, and whole-file writes that never leave a half file.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def to_jsonable(obj, where: str = "value", *, nan_as_none: bool = False):
    """Convert NumPy values and containers to plain JSON types.

    Objects with a ``to_dict()`` method are converted through it.  Raises ``TypeError``
    naming ``where`` for anything else.  ``nan_as_none=True`` writes non-finite floats
    as ``None`` (JSON ``null``, which strict parsers accept) instead of NaN/Infinity.
    """
    kw = {"nan_as_none": nan_as_none}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, f"{where}[{k!r}]", **kw) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]", **kw) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), where, **kw)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item(), where, **kw)
    if nan_as_none and isinstance(obj, float) and not np.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if hasattr(obj, "to_dict"):
        return to_jsonable(obj.to_dict(), where, **kw)
    raise TypeError(f"{where}: expected JSON-serializable values, got {type(obj).__name__}")


def dumps(obj, **kwargs) -> str:
    """JSON text of ``obj`` through :func:`to_jsonable` (indent 2 by default)."""
    return json.dumps(to_jsonable(obj), **({"indent": 2} | kwargs))


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (a temporary file in the same folder, renamed).

    A reader sees the old file or the new one, never a half-written one.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"path: folder {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def format_value(v, digits: int = 6) -> str:
    """Compact text of a scalar or a 1-D array (``digits`` significant digits)."""
    v = np.asarray(v)
    if v.ndim == 0:
        return f"{float(v):.{digits}g}"
    return "[" + ", ".join(f"{x:.{digits}g}" for x in v.ravel()) + "]"


def _json_number(v):
    v = np.asarray(v, dtype=float)
    return float(v) if v.ndim == 0 else v.tolist()


@dataclass(frozen=True)
class Quantity:
    """A value with its standard error and SI unit (scalar or per axis).

    Attributes
    ----------
    value : float or ndarray
    stderr : float or ndarray
        One standard error, same shape and unit as ``value`` (NaN when unknown).
    unit : str
        SI unit of ``value`` and ``stderr`` (e.g. ``"N/m"``).
    """

    value: float | np.ndarray
    stderr: float | np.ndarray
    unit: str

    def __float__(self):
        return float(np.asarray(self.value).item())

    def __repr__(self):
        return (f"Quantity(value={format_value(self.value)}, "
                f"stderr={format_value(self.stderr)}, unit={self.unit!r})")

    def to_dict(self) -> dict:
        return {"value": _json_number(self.value), "stderr": _json_number(self.stderr),
                "unit": self.unit}

    @classmethod
    def from_dict(cls, d: dict) -> Quantity:
        """Inverse of :meth:`to_dict` (lists become arrays)."""
        def conv(x):
            return np.asarray(x, dtype=float) if isinstance(x, list) else float(x)
        try:
            return cls(conv(d["value"]), conv(d.get("stderr", np.nan)), str(d["unit"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"Quantity.from_dict: expected keys value, stderr, unit; got "
                             f"{d!r}") from exc


class FitResult:
    """Base of fit and estimation results.

    Subclasses implement :meth:`to_dict` (plain JSON, SI) and :meth:`report` and may
    override :meth:`plot`; they inherit :meth:`to_json` and :meth:`save_json`.
    """

    def to_dict(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def report(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_json(self, path=None, **kwargs) -> str:
        """JSON text of :meth:`to_dict`; also written (atomically) to ``path`` when given."""
        text = dumps(self.to_dict(), **kwargs)
        if path is not None:
            write_text_atomic(path, text)
        return text

    def plot(self, *args, **kwargs):
        """A matplotlib Figure of the result (see the subclass)."""
        raise NotImplementedError(f"{type(self).__name__} has no plot")

    def __str__(self):
        return self.report()


__all__ = ["FitResult", "Quantity", "dumps", "format_value", "to_jsonable",
           "write_text_atomic"]
