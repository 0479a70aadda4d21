"""Force envelopes under the input limit (docs/physics.md §6, §2.6, §3.3).

``force_envelope(allocator, p, directions, limit)`` gives, per direction, the largest
force magnitude whose allocation stays within |u_i| <= limit.  For allocators whose
inputs scale as √|F| (optimal, compact) it is F_max(d) = (limit/‖u_unit(d)‖∞)²; for
others (constant constraints) it is found by bisection on the magnitude.  Directions
the actuator cannot produce at ``p`` at all (:class:`UnreachableForceError`, e.g. a
quadrupole's out-of-plane forces) have F_max = 0.
``infinity_norm_envelope`` is the true largest force of the model per direction
(maximize s subject to F(u) = s·d, |u_i| <= limit), by multi-start SLSQP seeded with
the 2-norm-optimal solution scaled to the limit.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, as_int, as_positive
from ._base import check_model
from .constant import ConstantConstraints
from .langevin import LangevinAllocator
from .optimal import OptimalAllocator, UnreachableForceError


def _minimize(*args, **kwargs):
    """scipy.optimize.minimize, imported on first use (keeps `import magprobe` light)."""
    from scipy.optimize import minimize
    return minimize(*args, **kwargs)


def _directions(directions):
    d = as_array(directions, "directions", last_shape=(3,))
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("directions: expected non-zero vectors, got a zero vector")
    return (d / n).reshape(-1, 3), d.shape[:-1]


def _solve_each(allocator, p, f, n):
    """allocator.solve(p, f) for rows f (m, 3); rows that raise UnreachableForceError
    come back as NaN (a batch that raises is retried row by row)."""
    try:
        return np.asarray(allocator.solve(p, f)).reshape(-1, n)
    except UnreachableForceError:
        out = np.full((len(f), n), np.nan)
        for i, fi in enumerate(f):
            try:
                out[i] = allocator.solve(p, fi)
            except UnreachableForceError:
                pass
        return out


def force_envelope(allocator, p, directions, limit=None, *, f_max=1e-6, rtol=1e-10):
    """Largest force (N) per direction with every |u_i| <= limit for this allocator.

    Parameters
    ----------
    allocator : any allocator with ``solve(p, F)`` and ``model``
    p : array (3,), m
        Position (model frame).
    directions : array (..., 3)
        Force directions (normalized here).
    limit : float, optional
        Input limit (A or V); default the allocator's limit.
    f_max : float
        Upper end of the bisection bracket, N (non-homogeneous allocators).
    rtol : float
        Relative tolerance of the bisection.

    Returns
    -------
    ndarray (...,), N
    """
    d, shape = _directions(directions)
    p = as_array(p, "p", shape=(3,))
    limit = getattr(allocator, "limit", None) if limit is None else as_positive(limit, "limit")
    if limit is None:
        raise ValueError("limit: expected a number (the allocator has no default limit)")
    n = allocator.model.n_poles
    homogeneous = not isinstance(allocator, (ConstantConstraints, LangevinAllocator))
    if homogeneous:
        u = _solve_each(allocator, p, d, n)                              # |F| = 1 N
        out = (limit / np.max(np.abs(u), axis=1)) ** 2
        return np.where(np.isnan(out), 0.0, out).reshape(shape)
    lo = np.zeros(len(d))
    hi = np.full(len(d), float(f_max))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        u = _solve_each(allocator, p, mid[:, None] * d, n)
        ok = np.max(np.abs(u), axis=1) <= limit                         # NaN: not ok
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
        if np.all(hi - lo <= rtol * np.maximum(hi, 1e-30)):
            break
    return lo.reshape(shape)


def infinity_norm_envelope(model, p, directions, limit=None, *, starts: int = 8, seed: int = 0):
    """True largest force (N) per direction under |u_i| <= limit (the ∞-norm-optimal
    allocation), by SLSQP on max d·F(u) s.t. F(u) ∥ d, |u_i| <= limit.

    Starts: the 2-norm-optimal solution scaled to the limit plus ``starts`` random
    points in the box (seeded).  Returns (F_max (...,), inputs (..., n)).
    """
    model = check_model(model)
    d, shape = _directions(directions)
    p = as_array(p, "p", shape=(3,))
    limit = model.input_limit if limit is None else as_positive(limit, "limit")
    starts = as_int(starts, "starts", minimum=0)
    rng = np.random.default_rng(seed)
    n = model.n_poles
    m = model.quadratic_form(p)                                        # (3,n,n)
    sc = np.max(np.abs(m))
    ms = m / sc
    u2 = _solve_each(OptimalAllocator(model), p, d, n)
    out = np.empty(len(d))
    uo = np.empty((len(d), n))
    for i, di in enumerate(d):
        e1 = np.cross(di, [1.0, 0, 0] if abs(di[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(di, e1)
        md = np.einsum("k,kab->ab", di, ms)
        nn = np.stack([np.einsum("k,kab->ab", e, ms) for e in (e1, e2)])
        x0s = [u2[i] / np.max(np.abs(u2[i]))] if np.all(np.isfinite(u2[i])) else []
        x0s += list(rng.uniform(-1, 1, (starts, n)))
        best, bu = -np.inf, None
        for x0 in x0s:
            r = _minimize(lambda x, md=md: (-(x @ md @ x), -2 * md @ x), x0, jac=True,
                          method="SLSQP", bounds=[(-1.0, 1.0)] * n,
                          constraints=[{"type": "eq", "fun": lambda x, nn=nn: nn @ x @ x,
                                        "jac": lambda x, nn=nn: 2 * nn @ x}],
                          options={"ftol": 1e-14, "maxiter": 300})
            x = np.clip(r.x, -1, 1)
            val = x @ md @ x
            perp = np.abs(nn @ x @ x)
            if val > 0 and np.all(perp <= 1e-9 * val) and val > best:
                best, bu = val, x
        if bu is None:                      # no start reached the direction
            out[i], uo[i] = 0.0, np.nan
            continue
        out[i] = best * sc * limit**2
        uo[i] = bu * limit
    return out.reshape(shape), uo.reshape(shape + (n,))
