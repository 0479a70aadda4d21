"""Langevin-aware allocation (docs/physics.md §6, Eq. 4.19–4.20).

For a Langevin bead the force along the ray s·u is

    F_L(p, s u) = F_L(p, u) · s L(a s |B_u|) / L(a |B_u|),

because B and ∂B/∂p are linear in the inputs: the direction never changes with s,
the magnitude grows like s² at small fields and like s once the bead saturates.
The allocator takes the direction (the unit solution) from a quadratic-model
allocator (default: the exact :class:`OptimalAllocator` of the small-field model)
and the magnitude from the monotone 1-D inversion of |F_L|(s) (safeguarded Newton),
so the Langevin force equals F_d to ~1e-12 relative.  The result is the quadratic
model's allocation rescaled, not the minimum-norm solution of the Langevin problem.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_positive
from ..field import langevin
from ._base import AllocationResult, apply_limit, check_model, prepare
from .optimal import OptimalAllocator


def _solve_xlx(c, iters=60):
    """x > 0 with x·L(x) = c (c >= 0), vectorized; x L(x) is increasing from 0."""
    c = np.asarray(c, dtype=float)
    # initial guess: small-field x²/3 = c, large-field x − 1 = c
    x = np.maximum(np.sqrt(3.0 * c), c + 1.0)
    x = np.where(c < 1.0, np.sqrt(3.0 * c), x)
    lo = np.zeros_like(c)
    hi = np.maximum(2.0 * x, c + 2.0)
    for _ in range(iters):
        xs = np.maximum(x, 1e-300)
        lx = langevin(xs)
        dl = np.where(xs < 1e-3, 1.0 / 3.0 - xs**2 / 15.0, 1.0 / xs**2 - 1.0 / np.sinh(
            np.minimum(xs, 300.0))**2)
        g = xs * lx - c
        lo = np.where(g < 0, xs, lo)
        hi = np.where(g >= 0, xs, hi)
        dg = lx + xs * dl
        xn = xs - g / np.where(dg > 0, dg, 1.0)
        bad = (xn <= lo) | (xn >= hi) | ~np.isfinite(xn)
        xn = np.where(bad, 0.5 * (lo + hi), xn)
        if np.all(np.abs(xn - x) <= 1e-15 * np.abs(xn)):
            x = xn
            break
        x = xn
    return np.where(c > 0, x, 0.0)


class LangevinAllocator:
    """Inputs that produce F_d on a Langevin bead.

    Parameters
    ----------
    model : ForceModel
        Force model with ``magnetization="langevin"`` (any frame or inputs).
    base : allocator, optional
        Any allocator of the small-field (linear) model that supplies the direction;
        default ``OptimalAllocator(model.with_(magnetization="linear"))``.
    limit : float, optional
        Per-input limit; default ``model.input_limit``.
    """

    def __init__(self, model, base=None, limit=None):
        model = check_model(model)
        if model.linear:
            raise ValueError("model: expected a Langevin ForceModel (magnetization='langevin'), "
                             "got a linear one; use OptimalAllocator")
        self.model = model
        self.linear_model = model.with_(magnetization="linear")
        self.base = OptimalAllocator(self.linear_model) if base is None else base
        self.limit = model.input_limit if limit is None else as_positive(limit, "limit")

    def __repr__(self):
        return f"LangevinAllocator({self.model!r}, base={type(self.base).__name__})"

    def solve(self, p, F_d, *, saturate: bool = False, full_output: bool = False, **kw):
        """Inputs (..., n) for F_d (..., 3) N at p (..., 3) m (model frame).

        Extra keywords (e.g. ``previous``) go to the base allocator.
        """
        pm, _, f, shape = prepare(self.model, p, F_d)
        fn = np.linalg.norm(f, axis=1)
        k = self.model.n_poles
        u1 = np.asarray(self.base.solve(pm, f, **kw)).reshape(-1, k)   # linear model: |F| = fn
        nz = fn > 0
        u = np.zeros_like(u1)
        if np.any(nz):
            pz, uz, fz = pm[nz], u1[nz], fn[nz]
            b1 = np.linalg.norm(self.model.field(pz, uz), axis=1)
            f1 = np.linalg.norm(self.model.force(pz, uz), axis=1)      # Langevin at s = 1
            a = self.model.bead.langevin_a
            x1 = a * b1
            # |F|(s) = f1 · s L(s x1)/L(x1) = |F_d|  ⇔  (s x1) L(s x1) = |F_d| x1 L(x1)/f1
            c = fz * x1 * langevin(x1) / f1
            s = _solve_xlx(c) / x1
            u[nz] = s[:, None] * uz
        u_out, feasible, saturated = apply_limit(u, self.limit, saturate)
        if not full_output:
            return u_out.reshape(shape + (k,))
        return AllocationResult.build(self.model, pm, u_out, f, feasible, saturated,
                                      self.limit, shape, extra={"linear_inputs": u1})

    def solve_detailed(self, p, F_d, **kw):
        return self.solve(p, F_d, full_output=True, **kw)
