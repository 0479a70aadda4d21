"""Constant-constraint allocation, the seed's baseline (docs/physics.md §6, Eq. 2.11–2.17, 3.1–3.3).

The six inputs are written through the pair sums c = (u1+u2, u3+u4, u5+u6) (held
constant) and the pair differences δ = (u1−u2, u3−u4, u5−u6):

    [u1, u3, u5] = (c + δ)/2,   [u2, u4, u6] = (c − δ)/2,   |u|² = (|c|² + |δ|²)/2.

Any actuator whose poles come in k opposite pairs (P1/P2, P3/P4, …: u_{2i} = −u_{2i+1}
as directions) has the same parametrization with c, δ ∈ R^k.  Inversion p → −p swaps
each pair, so at the centre uᵀM_k u is exactly bilinear in (c, δ): F = J_δ(c) δ.  With
k = 4 (the octupole) J_δ is 3×4 and δ = J_δ⁺ F is the least-norm choice (least |u|
for the given c); with k = 2 (the quadrupole) J_δ has rank 2 and the allocator refuses.

At the centre of the nominal hexapole the force is exactly linear in δ,
F = J_δ(c) δ with J_δ(c) = 2κ A(c) (Eq. 2.14).  Off-centre the force is linearized
jointly in (p, δ) about (0, 0) (Eq. 3.1–3.3):

    F ≈ F_0 + J_δ δ + J_p p,    δ = J_δ⁻¹ (F_d − F_0 − J_p p),

with J_δ = ∂F/∂δ and J_p = ∂F/∂p, the exact first-order terms at p = 0, δ = 0
(J_p is the stiffness of the trap formed by the constant currents; F_0 = F(0, u(c, 0))
vanishes for the nominal K_I).  Everything is computed from the given model (any
frame, currents or Hall inputs), so the linearization is consistent in the model
frame.  ``exact=True`` instead solves F(p, u(c, δ)) = F_d for δ by Newton.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_array, as_positive
from ._base import AllocationResult, apply_limit, check_model, prepare, relative_force_error


def _minimize(*args, **kwargs):
    """scipy.optimize.minimize, imported on first use (keeps `import magprobe` light)."""
    from scipy.optimize import minimize
    return minimize(*args, **kwargs)

#: Default constraint direction (pair sums) ∝ (1, 1, −2), normalized.
C0_DIRECTION = np.array([1.0, 1.0, -2.0]) / np.sqrt(6.0)
#: Force magnitude for which the default c0 scale is chosen, N.
C0_REFERENCE_FORCE = 10e-12

def pair_matrix(n: int) -> np.ndarray:
    """D (n, n/2) with u = … + D δ: ∂u/∂δ for the pair layout (P1/P2, P3/P4, …)."""
    d = np.zeros((n, n // 2))
    for k in range(n // 2):
        d[2 * k, k] = 0.5
        d[2 * k + 1, k] = -0.5
    return d


_D = pair_matrix(6)


def check_pairs(model) -> int:
    """Number of opposite pole pairs k of the model's actuator (P1/P2, P3/P4, … must be
    antiparallel); raises ``ValueError`` otherwise."""
    d = model.actuator.directions
    n = model.n_poles
    if n % 2 or not np.allclose(d[0::2], -d[1::2], atol=1e-9):
        raise ValueError(f"model: constant-constraint allocation needs the poles in opposite "
                         f"pairs (P1/P2, P3/P4, …), got {n} poles not paired that way — use "
                         "OptimalAllocator")
    return n // 2


def check_hexapole_pairs(model):
    """Raise ``ValueError`` unless the model has six poles in three opposite pairs
    (P1/P2, P3/P4, P5/P6 antiparallel): the constant constraints are defined on them."""
    d = model.actuator.directions
    if model.n_poles != 6 or not np.allclose(d[0::2], -d[1::2], atol=1e-9):
        raise ValueError(f"model: constant-constraint allocation is defined for six poles in "
                         f"three opposite pairs (P1/P2, P3/P4, P5/P6, the seed's hexapole); "
                         f"got {model.n_poles} poles — use OptimalAllocator")


def inputs_from_constraints(c, delta):
    """u (..., 2k) from pair sums c (..., k) and pair differences δ (..., k) (k = 3 for
    the hexapole)."""
    c = np.asarray(c, dtype=float)
    delta = np.asarray(delta, dtype=float)
    shape = np.broadcast_shapes(c.shape, delta.shape)
    u = np.empty(shape[:-1] + (2 * shape[-1],))
    u[..., 0::2] = (c + delta) / 2.0
    u[..., 1::2] = (c - delta) / 2.0
    return u


def _delta_jacobians(model):
    """J_δ for unit pair sums: (k, 3, k) with J_δ(c) = Σ_j c_j out[j]."""
    zero = np.zeros(3)
    k = model.n_poles // 2
    dm = _D if k == 3 else pair_matrix(2 * k)
    out = np.empty((k, 3, k))
    for j in range(k):
        u0 = inputs_from_constraints(np.eye(k)[j], np.zeros(k))
        # ∂F/∂u is linear in u, so J_δ is linear in c.
        out[j] = model.input_jacobian(zero, u0) @ dm
    return out


def _rms_delta(c_dir, jdu):
    """rms over the three axes of |J_δ(ĉ)⁺ F| for unit forces (inf when rank < 3)."""
    jd = np.einsum("j,jab->ab", c_dir, jdu)
    sv = np.linalg.svd(jd, compute_uv=False)
    if sv[-1] <= 1e-12 * sv[0]:
        return np.inf
    return float(np.sqrt(np.mean(np.sum(np.linalg.pinv(jd) ** 2, axis=0))))


def default_c0(model) -> np.ndarray:
    """The default pair sums c0 = s (1, 1, −2)/√6 in the model's input unit.

    The scale s minimizes the mean |u|² of a 10 pN force along the three axes at the
    centre: |u|² = (s² + |δ₁|²/s²)/2 with δ₁ = J_δ(ĉ)⁻¹ F, so s² = rms |δ₁|.  For the
    nominal hexapole (currents, M-450, linear bead) this gives s ≈ 0.685 A, i.e.
    c0 ≈ (0.280, 0.280, −0.559) A.  For k ≠ 3 pole pairs (the octupole: k = 4) the
    direction ĉ is the one that minimizes that mean |u|² too (δ₁ = J_δ(ĉ)⁺ F).
    """
    k = check_pairs(model)
    if k == 3:
        jd = np.einsum("j,jab->ab", C0_DIRECTION, _delta_jacobians(model))
        d1 = np.linalg.solve(jd, C0_REFERENCE_FORCE * np.eye(3))      # columns: δ₁ per axis
        s = np.sqrt(np.sqrt(np.mean(np.sum(d1**2, axis=0))))
        return s * C0_DIRECTION
    # other pair counts: the direction ĉ minimizing the same mean |u|² (Nelder–Mead from
    # fixed starts, deterministic), then the scale as above
    jdu = _delta_jacobians(model)
    if k < 3:
        raise ValueError(f"model: {k} pole pairs give constant constraints of rank < 3 "
                         "(forces along one axis are not reachable) — use OptimalAllocator")

    starts = [np.roll(np.r_[1.0, 1.0, -2.0, np.zeros(k - 3)], i) for i in range(k)]
    starts += [np.r_[1.0, -1.0, 1.0, -1.0, np.zeros(k - 4)]] if k >= 4 else []
    starts = [x / np.linalg.norm(x) for x in starts]
    ref = min(_rms_delta(x, jdu) for x in starts)
    if not np.isfinite(ref):
        raise ValueError("model: no pair sums make J_δ(c) of rank 3 — use OptimalAllocator")

    def cost(x):        # scale-free cost, plus a term that keeps |x| near 1
        return _rms_delta(x / np.linalg.norm(x), jdu) / ref + (x @ x - 1.0) ** 2
    best = min((_minimize(cost, x0, method="Nelder-Mead",
                          options={"xatol": 1e-9, "fatol": 1e-13, "maxiter": 4000})
                for x0 in starts), key=lambda r: r.fun)
    c_dir = best.x / np.linalg.norm(best.x)
    c_dir = c_dir if c_dir[np.argmax(np.abs(c_dir))] > 0 else -c_dir
    return np.sqrt(C0_REFERENCE_FORCE * _rms_delta(c_dir, jdu)) * c_dir


class ConstantConstraints:
    """The seed's constant-constraint allocator.

    Parameters
    ----------
    model : ForceModel
        Any force model (the linearization uses its Jacobians at the centre).
    c0 : array (k,), optional
        Pair sums (u1+u2, u3+u4, …), A (or V for a Hall model); k = n/2 pole pairs.
        Default: :func:`default_c0` (∝ (1, 1, −2) for the hexapole).
    exact : bool
        Solve the constant-constraint force equation exactly by Newton instead of
        the linearized Eq. 3.1–3.3 (default False, the seed's method).
    limit : float, optional
        Per-input limit; default ``model.input_limit``.
    """

    def __init__(self, model, c0=None, exact: bool = False, limit=None):
        self.model = check_model(model)
        k = check_pairs(self.model)
        self.c0 = default_c0(model) if c0 is None else as_array(c0, "c0", shape=(k,))
        self._dm = _D if k == 3 else pair_matrix(2 * k)
        self.exact = bool(exact)
        self.limit = model.input_limit if limit is None else as_positive(limit, "limit")
        zero = np.zeros(3)
        self.u0 = inputs_from_constraints(self.c0, np.zeros(k))
        self.f0 = model.force(zero, self.u0)
        self.j_delta = model.input_jacobian(zero, self.u0) @ self._dm
        self.j_p = model.position_jacobian(zero, self.u0)
        if np.linalg.cond(self.j_delta) > 1e12:
            raise ValueError(f"c0: J_δ(c0) is singular for c0 = {self.c0.tolist()} (A(c) must "
                             "be invertible: no two equal pair sums cancelling)")
        # k = 3: the inverse (the seed's method); k > 3: the least-norm δ
        self._jd_inv = np.linalg.inv(self.j_delta) if k == 3 else np.linalg.pinv(self.j_delta)

    def __repr__(self):
        return f"ConstantConstraints(c0={self.c0.tolist()}, exact={self.exact})"

    def affine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The linearized allocation as an affine map, for compiled loops.

        Returns ``(u0, g_f, g_p)``, shapes (n,), (n, 3), (n, 3): for a nonzero force
        ``solve(p, F) = u0 + g_f @ F + g_p @ p`` (p in m in the model's frame, F in N;
        zero force gives zero inputs).  Only for ``exact=False`` (the exact variant is
        Newton's method, not affine).
        """
        if self.exact:
            raise ValueError("exact: the exact constant-constraint allocation is not affine "
                             "(got exact=True)")
        # u = inputs_from_constraints(c0, δ), δ = J_δ⁻¹ (F − f0 − J_p p): linear in δ
        half = np.zeros((self.model.n_poles, self.c0.size))
        half[0::2], half[1::2] = 0.5 * np.eye(self.c0.size), -0.5 * np.eye(self.c0.size)
        u0 = inputs_from_constraints(self.c0, -self._jd_inv @ self.f0)
        g_f = half @ self._jd_inv
        return u0, g_f, -g_f @ self.j_p

    def kappa(self) -> float:
        """κ = F_x(u = e_1)/4 at the centre, N/A² (Eq. 2.14; model frame x)."""
        return float(self.model.force(np.zeros(3), np.eye(self.model.n_poles)[0])[0] / 4.0)

    def _delta(self, pm, f):
        delta = (f - self.f0 - pm @ self.j_p.T) @ self._jd_inv.T
        if not self.exact:
            return delta, np.zeros(len(f), dtype=bool)
        for _ in range(30):
            u = inputs_from_constraints(self.c0, delta)
            r = self.model.force(pm, u) - f
            if np.all(np.linalg.norm(r, axis=1) <= 1e-13 * np.maximum(
                    np.linalg.norm(f, axis=1), 1e-15)):
                break
            jac = self.model.input_jacobian(pm, u) @ self._dm
            step = (np.linalg.solve(jac, r[..., None]) if jac.shape[-1] == 3
                    else np.linalg.pinv(jac) @ r[..., None])             # least-norm step
            delta = delta - step[..., 0]
        u = inputs_from_constraints(self.c0, delta)
        err = relative_force_error(self.model.force(pm, u), f)
        return delta, ~(err < 1e-9)

    def solve(self, p, F_d, *, saturate: bool = False, full_output: bool = False):
        """Inputs (..., n) for the desired force (zero force → zero inputs).

        Parameters
        ----------
        p : array (..., 3), m
        F_d : array (..., 3), N
        saturate : bool
            Scale solutions beyond the limit down to it (flagged in the result).
        full_output : bool
            Return an :class:`AllocationResult`.
        """
        pm, _, f, shape = prepare(self.model, p, F_d)
        delta, failed = self._delta(pm, f)
        u = inputs_from_constraints(self.c0, delta)
        u[~np.any(f != 0, axis=1)] = 0.0
        u_out, feasible, saturated = apply_limit(u, self.limit, saturate)
        if not full_output:
            return u_out.reshape(shape + (self.model.n_poles,))
        return AllocationResult.build(self.model, pm, u_out, f, feasible, saturated,
                                      self.limit, shape,
                                      extra={"delta": delta, "newton_failed": failed})

    def solve_detailed(self, p, F_d, *, saturate: bool = False):
        return self.solve(p, F_d, saturate=saturate, full_output=True)


# --------------------------------------------------------------------------- optimal at centre

@dataclass
class CentreOptimum:
    """Optimal pair sums at the centre per direction (Eq. 2.16–2.17).

    Attributes
    ----------
    c : ndarray (..., 3)
        Optimal pair sums, A (or V).
    delta : ndarray (..., 3)
        Pair differences, A (or V).
    inputs : ndarray (..., 6)
        The six inputs.
    norm : ndarray (...,)
        |u|, A (or V).
    """

    c: np.ndarray
    delta: np.ndarray
    inputs: np.ndarray
    norm: np.ndarray


def centre_cost(c, force, j_delta_unit):
    """|u|² = |c|²/2 + |J_δ(c)⁻¹F|²/2 (= |c|²/2 + |A(c)⁻¹F|²/(8κ²) for the nominal K_I)."""
    jd = np.einsum("j,jab->ab", c, j_delta_unit)
    try:
        delta = np.linalg.solve(jd, force)
    except np.linalg.LinAlgError:
        return np.inf
    return 0.5 * (c @ c + delta @ delta)


def optimal_at_centre(model, F_d, *, starts: int = 8) -> CentreOptimum:
    """Optimal constraints c(θ, φ) at the centre (Eq. 2.16–2.17).

    Minimizes |c|²/2 + |J_δ(c)⁻¹ F_d|²/2 over c ∈ R³ (the pair parametrization covers
    all six inputs, so this is the exact minimum-norm allocation at the centre when
    the force is linear in δ there, as for the nominal K_I).

    Parameters
    ----------
    model : ForceModel
    F_d : array (..., 3), N
        Desired forces at the centre (non-zero).
    starts : int
        Multi-start count (octants of c, scaled to the force).
    """
    model = check_model(model)
    check_hexapole_pairs(model)
    f = as_array(F_d, "F_d", last_shape=(3,))
    shape = f.shape[:-1]
    fl = f.reshape(-1, 3)
    if np.any(np.linalg.norm(fl, axis=1) == 0):
        raise ValueError("F_d: expected non-zero forces, got a zero force")
    jdu = _delta_jacobians(model)
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
    cs, ds = np.empty_like(fl), np.empty_like(fl)
    for i, fi in enumerate(fl):
        fn = np.linalg.norm(fi)
        s0 = np.sqrt(np.linalg.norm(np.linalg.solve(np.einsum("j,jab->ab", C0_DIRECTION, jdu),
                                                    fi)))
        best = None
        for sg in signs[:starts]:
            x0 = s0 * sg * np.array([1.0, 1.1, 1.2])
            r = _minimize(lambda c, fi=fi, fn=fn: centre_cost(c, fi, jdu) / fn, x0,
                          method="BFGS", options={"gtol": 1e-12})
            r = _minimize(lambda c, fi=fi, fn=fn: centre_cost(c, fi, jdu) / fn, r.x,
                          method="Nelder-Mead",
                          options={"xatol": 1e-12, "fatol": 1e-16, "maxiter": 4000})
            if best is None or r.fun < best.fun:
                best = r
        cs[i] = best.x
        ds[i] = np.linalg.solve(np.einsum("j,jab->ab", best.x, jdu), fi)
    u = inputs_from_constraints(cs, ds)
    return CentreOptimum(c=cs.reshape(shape + (3,)), delta=ds.reshape(shape + (3,)),
                         inputs=u.reshape(shape + (6,)),
                         norm=np.linalg.norm(u, axis=1).reshape(shape))
