"""Shared pieces of the allocators: input checks and the result object."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import as_array
from ..force import ForceModel
from ..results import FitResult


def check_model(model) -> ForceModel:
    if not isinstance(model, ForceModel):
        raise TypeError(f"model: expected a ForceModel, got {type(model).__name__}")
    return model


def prepare(model: ForceModel, p, force):
    """Validate p (..., 3) m and F_d (..., 3) N; broadcast them.

    Returns (p_model (n,3), p_actuation (n,3), F (n,3), leading shape).
    """
    p = as_array(p, "p", last_shape=(3,))
    f = as_array(force, "F_d", last_shape=(3,))
    try:
        shape = np.broadcast_shapes(p.shape[:-1], f.shape[:-1])
    except ValueError as exc:
        raise ValueError(f"p, F_d: leading shapes {p.shape[:-1]} and {f.shape[:-1]} do not "
                         "broadcast") from exc
    p = np.broadcast_to(p, shape + (3,)).reshape(-1, 3)
    f = np.broadcast_to(f, shape + (3,)).reshape(-1, 3)
    pa = model.check_position(p)
    return np.ascontiguousarray(p), np.ascontiguousarray(pa), np.ascontiguousarray(f), shape


def frame_map(model: ForceModel) -> np.ndarray:
    """W = diag(gain)·R (or diag(gain)): actuation-frame force -> model-frame force."""
    r = model.actuator.rotation if model.frame == "measurement" else np.eye(3)
    return np.ascontiguousarray(model.gain[:, None] * r)


def relative_force_error(f_ach, f_des):
    """|F − F_d|/|F_d| (0 where F_d = 0 and F = 0)."""
    num = np.linalg.norm(f_ach - f_des, axis=-1)
    den = np.linalg.norm(f_des, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), num)


@dataclass
class AllocationResult(FitResult):
    """What an allocator returns besides the inputs (arrays have the leading shape).

    Attributes
    ----------
    inputs : ndarray (..., n)
        Currents (A) or Hall set-points (V); after saturation when ``saturate=True``.
    force : ndarray (..., 3)
        Force the model produces with ``inputs``, N (model frame).
    desired : ndarray (..., 3)
        The requested force, N.
    force_error : ndarray (...,)
        |F(inputs) − F_d| / |F_d| (for saturated entries, the error of the unsaturated
        solution is in ``unsaturated_error`` and this is the error after scaling).
    feasible : ndarray of bool (...,)
        The solution satisfies |u_i| <= limit.
    saturated : ndarray of bool (...,)
        The solution was scaled down to the limit (direction kept).
    kkt_residual : ndarray (...,)
        |u − M(λ)u|/|u| of the unsaturated solution (NaN for allocators without KKT).
    certified : ndarray of bool (...,)
        The dual bound proves global optimality (OptimalAllocator only).
    limit : float
        The input limit used.
    extra : dict
        Allocator-specific arrays (e.g. multipliers ``lambda`` (..., 3)).
    """

    inputs: np.ndarray
    force: np.ndarray
    desired: np.ndarray
    force_error: np.ndarray
    feasible: np.ndarray
    saturated: np.ndarray
    kkt_residual: np.ndarray
    certified: np.ndarray
    limit: float
    extra: dict = field(default_factory=dict)

    @classmethod
    def build(cls, model, pm, inputs, desired, feasible, saturated, limit, shape, *,
              kkt_residual=None, certified=None, extra=None):
        """Assemble a result from flat (n, ·) arrays: evaluates the achieved force with
        ``model`` at positions ``pm`` and reshapes everything to ``shape``."""
        n = len(desired)
        fa = model.force(pm, inputs)

        def rs(a, tail=()):
            return np.asarray(a).reshape(shape + tail)
        kkt = np.full(n, np.nan) if kkt_residual is None else kkt_residual
        cert = np.zeros(n, dtype=bool) if certified is None else certified
        out_extra = {}
        for k, v in (extra or {}).items():
            v = np.asarray(v)
            out_extra[k] = rs(v, v.shape[1:])
        return cls(inputs=rs(inputs, np.shape(inputs)[1:]), force=rs(fa, (3,)),
                   desired=rs(desired, (3,)),
                   force_error=rs(relative_force_error(fa, desired)), feasible=rs(feasible),
                   saturated=rs(saturated), kkt_residual=rs(kkt), certified=rs(cert),
                   limit=limit, extra=out_extra)

    def summary(self) -> dict:
        """Scalar summary (JSON-friendly)."""
        ferr = np.asarray(self.force_error)
        kkt = np.asarray(self.kkt_residual)
        return {
            "n": int(np.size(ferr)),
            "max_force_error": float(np.max(ferr)) if ferr.size else 0.0,
            "max_kkt_residual": float(np.nanmax(kkt)) if np.any(np.isfinite(kkt)) else None,
            "feasible_fraction": float(np.mean(self.feasible)) if ferr.size else 1.0,
            "saturated_count": int(np.sum(self.saturated)),
            "certified_fraction": float(np.mean(self.certified)) if ferr.size else 1.0,
            "max_abs_input": float(np.max(np.abs(self.inputs))) if ferr.size else 0.0,
            "limit": float(self.limit),
        }

    def report(self) -> str:
        s = self.summary()
        return (f"{s['n']} allocations: max force error {s['max_force_error']:.2e}, "
                f"max KKT residual {s['max_kkt_residual']}, feasible "
                f"{100 * s['feasible_fraction']:.1f} %, saturated {s['saturated_count']}, "
                f"certified {100 * s['certified_fraction']:.1f} %, max |u| "
                f"{s['max_abs_input']:.4g} (limit {s['limit']:.4g})")

    def to_dict(self) -> dict:
        """Plain-JSON form: the scalar :meth:`summary` (what ``to_json`` writes)."""
        return self.summary()


def apply_limit(u, limit, saturate):
    """Check |u_i| <= limit; optionally scale u down to the limit (F scales by s²).

    Returns (u_out, feasible, saturated).
    """
    peak = np.max(np.abs(u), axis=-1)
    feasible = peak <= limit * (1.0 + 1e-12)
    if not saturate:
        return u, feasible, np.zeros_like(feasible)
    scale = np.where(feasible, 1.0, limit / np.where(peak > 0, peak, 1.0))
    return u * scale[..., None], feasible, ~feasible
