"""Compiled kernels of the exact minimum-norm allocator (docs/physics.md §6, Eq. 3.4).

No validation happens here.  Problem (scaled so that max|M| = 1 and |F| = 1):

    minimize |u|²  subject to  uᵀ M_k u = d_k,  k = 1, 2, 3.

Stationary points satisfy the KKT system u = M(λ) u, uᵀ M_k u = d_k with
M(λ) = Σ λ_k M_k.  The dual problem min_μ λ_max(M_d + μ₁N₁ + μ₂N₂) (M_d = Σ d_k M_k,
N_i = Σ e_ik M_k for an orthonormal basis e_1, e_2 of d⊥) bounds the largest
achievable d·F(v) over |v| = 1 from above, hence |u|² from below.  When its
minimizer is smooth (simple top eigenvalue, zero gradient) the top eigenvector is
the certified global optimum.  Otherwise (a double top eigenvalue: the semidefinite
relaxation has rank 2) the global optimum is found by damped Newton on the KKT
system from starts spread over the top two-dimensional eigenspace, keeping the
feasible stationary point of least norm.

Every kernel takes the number of inputs n from its arrays (``t`` is (n, n), ``m`` is
(3, n, n)), so one compiled code serves the quadrupole, the hexapole and the octupole.
"""

from __future__ import annotations

import numba
import numpy as np

from ..field import distribution_point
from ._linalg import dot as _dot
from ._linalg import eigh_jacobi, solve_dense, solve_inplace
from ._linalg import matvec as _matvec
from ._linalg import quad as _quad

_GAP_FLOOR = 1e-6       # eigen-gap floor in the dual Hessian (scaled units)
_CERT_GRAD = 1e-11      # dual gradient below which the top eigenvector is feasible
_CERT_GAP = 1e-6        # and the top eigenvalue counts as simple
_KKT_TOL = 1e-13        # KKT residual (scaled units) at which Newton stops
_REG = 1e-12            # multiplier-block regularization of the fallback Newton


@numba.njit(cache=True)
def quadratic_form_point(pa, charges, t, alpha, w, out):
    """M_l (3, n, n) at one position p_a (actuation frame, m) into ``out``.

    M_l = Σ_k w_lk α Tᵀ G_k T with G_k = sym(Sᵀ ∂_k S); ``w`` = diag(gain)·R (3, 3)
    maps actuation-frame force components to the model frame; ``t`` (n, n) maps
    inputs to pole fluxes, ``charges`` (n, 3) m.
    """
    n = t.shape[0]
    s = np.empty((3, n))
    ds = np.empty((3, 3, n))
    distribution_point(pa, charges, s, ds)
    # G_k[i, j] = 0.5 Σ_a (S_ai dS_akj + S_aj dS_aki)
    g = np.zeros((3, n, n))
    for k in range(3):
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for a in range(3):
                    acc += s[a, i] * ds[a, k, j] + s[a, j] * ds[a, k, i]
                g[k, i, j] = 0.5 * acc
    # Tᵀ G_k T
    tmp = np.empty((n, n))
    ga = np.empty((3, n, n))
    for k in range(3):
        for i in range(n):
            for b in range(n):
                acc = 0.0
                for j in range(n):
                    acc += g[k, i, j] * t[j, b]
                tmp[i, b] = acc
        for a in range(n):
            for b in range(n):
                acc = 0.0
                for i in range(n):
                    acc += t[i, a] * tmp[i, b]
                ga[k, a, b] = alpha * acc
    for l in range(3):
        for a in range(n):
            for b in range(n):
                out[l, a, b] = w[l, 0] * ga[0, a, b] + w[l, 1] * ga[1, a, b] + w[l, 2] * ga[2, a, b]


@numba.njit(cache=True)
def _perp_basis(d):
    if abs(d[0]) < 0.9:
        a0, a1, a2 = 1.0, 0.0, 0.0
    else:
        a0, a1, a2 = 0.0, 1.0, 0.0
    e1 = np.empty(3)
    e1[0] = d[1] * a2 - d[2] * a1
    e1[1] = d[2] * a0 - d[0] * a2
    e1[2] = d[0] * a1 - d[1] * a0
    e1 /= np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e2 = np.empty(3)
    e2[0] = d[1] * e1[2] - d[2] * e1[1]
    e2[1] = d[2] * e1[0] - d[0] * e1[2]
    e2[2] = d[0] * e1[1] - d[1] * e1[0]
    return e1, e2


@numba.njit(cache=True)
def _combine(m, c):
    out = np.zeros(m.shape[1:])
    for k in range(3):
        out += c[k] * m[k]
    return out


@numba.njit(cache=True)
def dual_newton(m, d, maxit):
    """Minimize λ_max(M_d + μ·N) over μ ∈ R² (convex).  Returns (μ, w, V, |grad|, e1, e2)."""
    e1, e2 = _perp_basis(d)
    md = _combine(m, d)
    n1 = _combine(m, e1)
    n2 = _combine(m, e2)
    n = md.shape[0]
    mu0 = 0.0
    mu1 = 0.0
    w, v = eigh_jacobi(md)
    gnorm = 1.0
    for _ in range(maxit):
        lam = w[n - 1]
        top = v[:, n - 1]
        g0 = _quad(top, n1)
        g1 = _quad(top, n2)
        gnorm = np.sqrt(g0 * g0 + g1 * g1)
        if gnorm < 1e-13:
            break
        h00 = h01 = h11 = 0.0
        n1t = _matvec(n1, top)
        n2t = _matvec(n2, top)
        for j in range(n - 1):
            a0 = _dot(v[:, j], n1t)
            a1 = _dot(v[:, j], n2t)
            den = max(lam - w[j], _GAP_FLOOR)
            h00 += 2.0 * a0 * a0 / den
            h01 += 2.0 * a0 * a1 / den
            h11 += 2.0 * a1 * a1 / den
        reg = 1e-12 + 1e-9 * max(abs(h00), abs(h11))
        h00 += reg
        h11 += reg
        det = h00 * h11 - h01 * h01
        s0 = -(h11 * g0 - h01 * g1) / det
        s1 = -(-h01 * g0 + h00 * g1) / det
        slope = g0 * s0 + g1 * s1
        if slope >= 0.0:            # not a descent direction: use the gradient
            s0, s1 = -g0, -g1
            slope = -(g0 * g0 + g1 * g1)
        t = 1.0
        accepted = False
        for _ls in range(6):
            a = md + (mu0 + t * s0) * n1 + (mu1 + t * s1) * n2
            w2, v2 = eigh_jacobi(a)
            if w2[n - 1] <= lam + 1e-4 * t * slope:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            break
        mu0 += t * s0
        mu1 += t * s1
        w, v = w2, v2
        if t * np.sqrt(s0 * s0 + s1 * s1) < 1e-15:
            break
    lam = w[n - 1]
    top = v[:, n - 1]
    g0 = _quad(top, n1)
    g1 = _quad(top, n2)
    gnorm = np.sqrt(g0 * g0 + g1 * g1)
    mu = np.array([mu0, mu1])
    return mu, w, v, gnorm, e1, e2


@numba.njit(cache=True)
def _kkt_residual_into(m, f, u, lam, r, mu):
    """KKT residual r = (u − Σλ_k M_k u, uᵀM_k u − f_k) into r (n + 3,), M_k u into mu
    (3, n); returns |r|."""
    n = u.shape[0]
    for k in range(3):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += m[k, i, j] * u[j]
            mu[k, i] = acc
    nr = 0.0
    for a in range(n):
        r[a] = u[a] - lam[0] * mu[0, a] - lam[1] * mu[1, a] - lam[2] * mu[2, a]
        nr += r[a] * r[a]
    for k in range(3):
        acc = 0.0
        for i in range(n):
            acc += u[i] * mu[k, i]
        r[n + k] = acc - f[k]
        nr += r[n + k] * r[n + k]
    return np.sqrt(nr)


@numba.njit(cache=True)
def newton_workspace(n):
    """Work arrays of :func:`kkt_newton_into` for n inputs: (u (n,), λ (3,), r, mu, jac,
    r2, mu2, step, un, ln); allocated once and reused over many solves."""
    return (np.empty(n), np.empty(3), np.empty(n + 3), np.empty((3, n)),
            np.empty((n + 3, n + 3)), np.empty(n + 3), np.empty((3, n)), np.empty(n + 3),
            np.empty(n), np.empty(3))


@numba.njit(cache=True)
def kkt_newton_into(m, f, maxit, reg, ws):
    """:func:`kkt_newton` on preallocated work arrays ``ws`` (:func:`newton_workspace`):
    the start is read from, and the solution written to, ``ws[0]`` (u) and ``ws[1]``
    (λ); returns the residual.  The same arithmetic as :func:`kkt_newton`, without its
    ten allocations per call (most of a converged start's cost)."""
    u, lam, r, mu, jac, r2, mu2, step, un, ln = ws
    n = u.shape[0]
    nr = _kkt_residual_into(m, f, u, lam, r, mu)
    for _ in range(maxit):
        if nr < _KKT_TOL:
            break
        for a in range(n):
            for b in range(n):
                acc = 0.0
                acc += lam[0] * m[0, a, b]
                acc += lam[1] * m[1, a, b]
                acc += lam[2] * m[2, a, b]
                jac[a, b] = -acc
            jac[a, a] += 1.0
            for k in range(3):
                jac[a, n + k] = -mu[k, a]
                jac[n + k, a] = 2.0 * mu[k, a]
        for k in range(3):
            for q in range(3):
                jac[n + k, n + q] = 0.0
            if reg != 0.0:
                jac[n + k, n + k] = -reg
        for i in range(n + 3):
            step[i] = -r[i]
        if not solve_inplace(jac, step):
            break
        finite = True
        for i in range(n + 3):
            if not np.isfinite(step[i]):
                finite = False
        if not finite:
            break
        t = 1.0
        ok = False
        nrn = nr
        for _ls in range(8):
            for i in range(n):
                un[i] = u[i] + t * step[i]
            for k in range(3):
                ln[k] = lam[k] + t * step[n + k]
            nrn = _kkt_residual_into(m, f, un, ln, r2, mu2)
            if nrn < (1.0 - 1e-4 * t) * nr:
                ok = True
                break
            t *= 0.5
        if not ok:
            break
        u[:] = un
        lam[:] = ln
        nr = nrn
        mu[:, :] = mu2
        r[:] = r2
    return nr


@numba.njit(cache=True)
def kkt_newton(m, f, u0, lam0, maxit, reg=0.0):
    """Damped Newton on the KKT system; returns (u, λ, residual).

    ``reg`` > 0 puts −reg on the multiplier block of the Newton matrix, so that a
    constraint with M_k = 0 (a quadrupole's M_z in its plane) leaves the step defined;
    the residual and hence the solution are those of the unregularized system.
    Work arrays are allocated once per call (the loop allocates nothing; loops over
    many starts use :func:`kkt_newton_into` and allocate nothing per start).
    """
    ws = newton_workspace(u0.shape[0])
    ws[0][:] = u0
    ws[1][:] = lam0
    nr = kkt_newton_into(m, f, maxit, reg, ws)
    return ws[0], ws[1], nr


@numba.njit(cache=True)
def _start(ws, v, s, lam0):
    """Put the Newton start u = v / s, λ = λ0 into the workspace (as ``v / s``)."""
    u = ws[0]
    lam = ws[1]
    for a in range(u.shape[0]):
        u[a] = v[a] / s
    for k in range(3):
        lam[k] = lam0[k]


@numba.njit(cache=True)
def _keep(cu, cl, cn, cr, u, lam, nn, res):
    """Insert a converged KKT point into the norm-sorted candidate list (cu (K, n),
    cl (K, 3), cn (K,), cr (K,)); a point equal to a listed one up to sign (norm and
    |cos| within 1e-8) is not added twice."""
    kc = cn.shape[0]
    for i in range(kc):
        if cn[i] == np.inf:
            break
        if abs(nn - cn[i]) <= 1e-8 * nn:
            c = abs(_dot(u, cu[i])) / np.sqrt(nn * cn[i])
            if c >= 1.0 - 1e-8:
                return
    pos = kc
    for i in range(kc):
        if nn < cn[i]:
            pos = i
            break
    if pos == kc:
        return
    for i in range(kc - 1, pos, -1):
        cu[i] = cu[i - 1]
        cl[i] = cl[i - 1]
        cn[i] = cn[i - 1]
        cr[i] = cr[i - 1]
    cu[pos] = u
    cl[pos] = lam
    cn[pos] = nn
    cr[pos] = res


@numba.njit(cache=True)
def solve_unit(m, d, n_angles, maxit, dual_maxit=25, sheet_rings=0, sheet_phi=0):
    """Global minimum-norm u for uᵀM_k u = d_k (scaled, |d| = 1).

    Returns (u, λ, kkt residual, certified, dual bound on |u|²).
    """
    cu, cl, cn, cr, cert, bound = solve_unit_candidates(m, d, n_angles, maxit, dual_maxit,
                                                        sheet_rings, sheet_phi, 1)
    return cu[0], cl[0], cr[0], cert, bound


@numba.njit(cache=True)
def solve_unit_candidates(m, d, n_angles, maxit, dual_maxit, sheet_rings, sheet_phi, n_keep):
    """The search of :func:`solve_unit`, keeping the ``n_keep`` least-norm distinct KKT
    points (norm-sorted; unused rows have |u|² = inf).

    Returns (u (K, n), λ (K, 3), |u|² (K,), residual (K,), certified, dual bound).
    """
    n = m.shape[1]
    mu, w, v, gnorm, e1, e2 = dual_newton(m, d, dual_maxit)
    lmax = w[n - 1]
    bound = 1.0 / lmax if lmax > 0.0 else 0.0
    lam0 = np.empty(3)
    for k in range(3):
        lam0[k] = (d[k] + mu[0] * e1[k] + mu[1] * e2[k]) / max(lmax, 1e-300)
    cu = np.zeros((n_keep, n))
    cl = np.zeros((n_keep, 3))
    cn = np.full(n_keep, np.inf)
    cr = np.full(n_keep, np.inf)
    gap = w[n - 1] - w[n - 2]
    ws = newton_workspace(n)
    u = ws[0]
    lam = ws[1]
    if gnorm < _CERT_GRAD and gap > _CERT_GAP:
        top = v[:, n - 1].copy()
        tv = 0.0
        for k in range(3):
            tv += d[k] * _quad(top, m[k])
        _start(ws, top, np.sqrt(tv), lam0)
        res = kkt_newton_into(m, d, maxit, 0.0, ws)
        if res < 1e-10:
            nn = _dot(u, u)
            _keep(cu, cl, cn, cr, u, lam, nn, res)
            if nn <= bound * (1.0 + 1e-9):
                return cu, cl, cn, cr, True, bound
    for ia in range(n_angles):
        phi = np.pi * ia / n_angles
        vs = np.cos(phi) * v[:, n - 1] + np.sin(phi) * v[:, n - 2]
        tv = 0.0
        for k in range(3):
            tv += d[k] * _quad(vs, m[k])
        if tv <= 1e-12:
            continue
        _start(ws, vs, np.sqrt(tv), lam0)
        res = kkt_newton_into(m, d, maxit, 0.0, ws)
        if res < 1e-10:
            _keep(cu, cl, cn, cr, u, lam, _dot(u, u), res)
    if cn[0] == np.inf:
        # no start in the top eigenspace converged (seen with four poles: M_z = 0 in
        # their plane, tiny near it): widen the starts to every pair of eigenvectors and
        # regularize the Newton matrix (failure path only: other results are unchanged)
        for i in range(n):
            for j in range(i + 1, n):
                for ia in range(n_angles):
                    phi = np.pi * ia / n_angles
                    vs = np.cos(phi) * v[:, i] + np.sin(phi) * v[:, j]
                    tv = 0.0
                    for k in range(3):
                        tv += d[k] * _quad(vs, m[k])
                    if tv <= 1e-12:
                        continue
                    _start(ws, vs, np.sqrt(tv), lam0)
                    res = kkt_newton_into(m, d, maxit, _REG, ws)
                    if res < 1e-10:
                        _keep(cu, cl, cn, cr, u, lam, _dot(u, u), res)
    if sheet_rings > 0:
        sheet_search(m, d, e1, e2, sheet_rings, sheet_phi, maxit, cu, cl, cn, cr)
    certified = cn[0] < np.inf and cn[0] <= bound * (1.0 + 1e-9)
    return cu, cl, cn, cr, certified, bound


#: Largest polar angle of the multiplier directions the sheet search visits (tan = 2.75).
SHEET_THETA_MAX = 1.22


@numba.njit(cache=True)
def sheet_search(m, d, e1, e2, n_rings, n_phi, maxit, cu, cl, cn, cr):
    """Stationary points on the two outer sheets of det(E − Σλ_k M_k) = 0.

    Multiplier directions ω = cos θ d + sin θ (cos φ e1 + sin φ e2) on a polar grid of
    the hemisphere ω·d > 0 (θ = θ_max i/n_rings, i = 0..n_rings; n_phi angles per ring,
    odd rings offset by half a step).  Along each ray λ = ω/σ_j(M(ω)) meets the sheet
    where σ_j (the top, j = n, or the second, j = n − 1, eigenvalue of M(ω)) equals 1;
    its eigenvector v, scaled to d·F(v) = 1, satisfies the stationarity u = M(λ)u
    exactly, and damped KKT Newton moves it onto the constraints.  Converged points
    go into the candidate list (see :func:`_keep`), updated in place.
    """
    n = m.shape[1]
    md = _combine(m, d)
    n1 = _combine(m, e1)
    n2 = _combine(m, e2)
    lam0 = np.empty(3)
    nws = newton_workspace(n)
    u = nws[0]
    lam = nws[1]
    for ir in range(n_rings + 1):
        th = SHEET_THETA_MAX * ir / n_rings
        nph = 1 if ir == 0 else n_phi
        for ip in range(nph):
            ph = 2.0 * np.pi * (ip + 0.5 * (ir % 2)) / nph
            c0 = np.cos(th)
            c1 = np.sin(th) * np.cos(ph)
            c2 = np.sin(th) * np.sin(ph)
            a = c0 * md + c1 * n1 + c2 * n2
            ws, vs = eigh_jacobi(a)
            for j in range(n - 1, n - 3, -1):
                sj = ws[j]
                if sj <= 0.0:
                    continue
                v = vs[:, j].copy()
                tv = _quad(v, md)
                if tv <= 1e-12:
                    continue
                for k in range(3):
                    lam0[k] = (c0 * d[k] + c1 * e1[k] + c2 * e2[k]) / sj
                _start(nws, v, np.sqrt(tv), lam0)
                res = kkt_newton_into(m, d, maxit, 0.0, nws)
                if res < 1e-10:
                    _keep(cu, cl, cn, cr, u, lam, _dot(u, u), res)


@numba.njit(cache=True)
def _orient(u, ref, use_ref):
    """Fix the ± branch: along ``ref`` when given, else largest |u_i| positive."""
    if use_ref:
        s = _dot(u, ref)
    else:
        imax = 0
        for i in range(u.shape[0]):
            if abs(u[i]) > abs(u[imax]) + 1e-12 * abs(u[imax]):
                imax = i
        s = u[imax]
    if s < 0.0:
        return -u
    return u


@numba.njit(cache=True)
def solve_batch(pa, f, charges, t, alpha, w, refs, use_ref, n_angles, maxit, dual_maxit,
                sheet_rings=3, sheet_phi=8):
    """Batch solve: pa (n, 3) m (actuation frame), f (n, 3) N (model frame).

    Returns u (n, n_in), λ (n, 3) (model units, A²/N or V²/N), residual (n,),
    certified (n,), bound ratio |u|²/bound − 1 (n,), with n_in = t.shape[1] inputs.
    """
    n = pa.shape[0]
    nu = t.shape[1]
    uo = np.zeros((n, nu))
    lo = np.zeros((n, 3))
    ro = np.zeros(n)
    co = np.zeros(n, dtype=np.bool_)
    go = np.zeros(n)
    mq = np.empty((3, nu, nu))
    d = np.empty(3)
    for i in range(n):
        fn = np.sqrt(f[i, 0] ** 2 + f[i, 1] ** 2 + f[i, 2] ** 2)
        if fn == 0.0:
            co[i] = True
            continue
        quadratic_form_point(pa[i], charges, t, alpha, w, mq)
        sc = np.max(np.abs(mq))
        ms = mq / sc
        for k in range(3):
            d[k] = f[i, k] / fn
        u, lam, res, cert, bound = solve_unit(ms, d, n_angles, maxit, dual_maxit, sheet_rings,
                                              sheet_phi)
        nn = _dot(u, u)
        go[i] = nn / bound - 1.0 if bound > 0 else np.inf
        u = _orient(u, refs[i], use_ref)
        fac = np.sqrt(fn / sc)
        for a in range(nu):
            uo[i, a] = u[a] * fac
        for k in range(3):
            lo[i, k] = lam[k] / sc
        ro[i] = res
        co[i] = cert
    return uo, lo, ro, co, go


@numba.njit(cache=True)
def scaled_point_form(pa, f, charges, t, alpha, w):
    """The quadratic forms at ``pa`` scaled to unit max and the force to a unit
    direction: returns (M / s, s, F/|F|, √(|F|/s)) — u = fac · u_unit (|F| > 0)."""
    mq = np.empty((3, t.shape[1], t.shape[1]))
    quadratic_form_point(pa, charges, t, alpha, w, mq)
    sc = np.max(np.abs(mq))
    fn = np.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    return mq / sc, sc, f / fn, np.sqrt(fn / sc)


@numba.njit(cache=True)
def solve_warm(pa, f, charges, t, alpha, w, u_prev, lam_prev, maxit):
    """One point, Newton on the KKT system from the previous solution (local, fast).

    Returns (u, λ, residual); the caller falls back to the global solve when the
    residual is not small.
    """
    ms, sc, d, fac = scaled_point_form(pa, f, charges, t, alpha, w)
    u0 = u_prev / fac
    lam0 = lam_prev * sc
    u, lam, res = kkt_newton(ms, d, u0, lam0, maxit)
    return u * fac, lam / sc, res


@numba.njit(cache=True)
def track_step(pa, f, charges, t, alpha, w, cu, cl, count, maxit):
    """One tracker step: KKT Newton from each of ``count`` candidates (cu (K, n) inputs,
    cl (K, 3) multipliers, model units; updated in place, norm-sorted, duplicates and
    failures dropped).

    Returns (new count, best-candidate Newton ok, λ_max(Σλ_k M_k) of the best in scaled
    units (≤ 1: certified global), the smallest relative norm gap to a runner-up (inf
    when there is none)).  ``best ok`` is False when the previous best candidate
    (row 0) did not converge.
    """
    nu = t.shape[1]
    ms, sc, d, fac = scaled_point_form(pa, f, charges, t, alpha, w)
    kc = cu.shape[0]
    nu_ = np.zeros((kc, nu))
    nl = np.zeros((kc, 3))
    nn = np.full(kc, np.inf)
    nr = np.full(kc, np.inf)
    first_ok = False
    for i in range(count):
        u, lam, res = kkt_newton(ms, d, cu[i] / fac, cl[i] * sc, maxit)
        if res < 1e-10:
            if i == 0:
                first_ok = True
            if _dot(u, cu[i]) < 0.0:
                u = -u
            _keep(nu_, nl, nn, nr, u, lam, _dot(u, u), res)
    m = 0
    for i in range(kc):
        if nn[i] < np.inf:
            cu[m] = nu_[i] * fac
            cl[m] = nl[i] / sc
            m += 1
    lmax = np.inf
    gap = np.inf
    if m > 0:
        ws, _ = eigh_jacobi(_combine(ms, nl[0]))
        lmax = ws[nu - 1]
        if m > 1:
            gap = nn[1] / nn[0] - 1.0
    return m, first_ok, lmax, gap


@numba.njit(cache=True)
def solve_candidates_point(pa, f, charges, t, alpha, w, n_angles, maxit, dual_maxit,
                           sheet_rings, sheet_phi, n_keep):
    """Full search at one point keeping ``n_keep`` candidates, in model units.

    Returns (u (K, n), λ (K, 3), count, certified).
    """
    nu = t.shape[1]
    mq = np.empty((3, nu, nu))
    quadratic_form_point(pa, charges, t, alpha, w, mq)
    sc = np.max(np.abs(mq))
    fn = np.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    cu, cl, cn, cr, cert, bound = solve_unit_candidates(mq / sc, f / fn, n_angles, maxit,
                                                        dual_maxit, sheet_rings, sheet_phi,
                                                        n_keep)
    fac = np.sqrt(fn / sc)
    count = 0
    for i in range(n_keep):
        if cn[i] < np.inf:
            count += 1
    return cu * fac, cl / sc, count, cert


@numba.njit(cache=True)
def global_unit(pa, d, charges, t, alpha, w, n_angles, maxit, dual_maxit, sheet_rings=3,
                sheet_phi=8):
    """Global unit solution (|F| = 1 N along d) at pa (actuation frame)."""
    mq = np.empty((3, t.shape[1], t.shape[1]))
    quadratic_form_point(pa, charges, t, alpha, w, mq)
    sc = np.max(np.abs(mq))
    u, lam, res, cert, bound = solve_unit(mq / sc, d, n_angles, maxit, dual_maxit, sheet_rings,
                                          sheet_phi)
    return u / np.sqrt(sc)


@numba.njit(cache=True)
def _march(p0, d0, p1, d1, u, lam, charges, t, alpha, w, nsteps, maxit):
    """Continue a unit solution (|F| = 1 N) from (p0, d0) to (p1, d1) in nsteps Newton
    continuation steps.  Returns (u, λ, ok)."""
    ps = np.empty(3)
    ds = np.empty(3)
    for s in range(1, nsteps + 1):
        a = s / nsteps
        nd = 0.0
        for k in range(3):
            ps[k] = p0[k] + a * (p1[k] - p0[k])
            ds[k] = d0[k] + a * (d1[k] - d0[k])
            nd += ds[k] * ds[k]
        nd = np.sqrt(nd)
        if nd < 1e-6:
            return u, lam, False
        for k in range(3):
            ds[k] /= nd
        un, ln, res = solve_warm(ps, ds, charges, t, alpha, w, u, lam, maxit)
        if not res < 1e-10 or _dot(un, u) <= 0.0:
            return u, lam, False
        u = un
        lam = ln
    return u, lam, True


@numba.njit(cache=True)
def fit_cells(dirs, u_nodes, lam_nodes, xs, half, rot, fitmap, charges, t, alpha, w, nsteps,
              maxit, n_angles, dual_maxit):
    """Branch-consistent per-cell fits of the compact model.

    dirs (nt, np, 3) orientation vectors; u_nodes, lam_nodes (nt, np, n/3) the global
    unit solutions at the centre (|F| = 1 N); xs (npos, 3) scaled positions; fitmap
    (nb, npos) linear map from values to coefficients; ``rot`` (3, 3) maps model-frame
    positions to the actuation frame (p_a = p_m @ rot).  Where continuation fails the
    global solution (sign-aligned) is used instead (counted in the second output).
    Returns coef (nt-1, np, 4, n, nb) and the number of fallbacks.
    """
    nt = dirs.shape[0]
    nph = dirs.shape[1]
    npos = xs.shape[0]
    nb = fitmap.shape[0]
    nu = u_nodes.shape[2]
    coef = np.zeros((nt - 1, nph, 4, nu, nb))
    zero = np.zeros(3)
    vals = np.empty((npos, nu))
    fails = 0
    pos = np.empty(3)
    ucs = np.empty((4, nu))
    lcs = np.empty((4, 3))
    oks = np.zeros(4, dtype=np.bool_)
    for i in range(nt - 1):
        for j in range(nph):
            j1 = (j + 1) % nph
            # pick a reference corner from which all four corners continue at the centre
            for ref in range(4):
                ir = i + (ref & 1)
                jr = j if ref < 2 else j1
                alls = True
                for c in range(4):
                    ik = i + (c & 1)
                    jk = j if c < 2 else j1
                    uc, lc, ok = _march(zero, dirs[ir, jr], zero, dirs[ik, jk],
                                        u_nodes[ir, jr].copy(), lam_nodes[ir, jr].copy(),
                                        charges, t, alpha, w, nsteps, maxit)
                    if not ok:
                        uc = u_nodes[ik, jk].copy()
                        lc = lam_nodes[ik, jk].copy()
                        if _dot(uc, u_nodes[ir, jr]) < 0.0:
                            uc = -uc
                        alls = False
                    ucs[c] = uc
                    lcs[c] = lc
                    oks[c] = ok
                if alls:
                    break
            # keep the table's sign: the cell follows node (i, j)'s sign
            if _dot(ucs[0], u_nodes[i, j]) < 0.0:
                for c in range(4):
                    for a in range(nu):
                        ucs[c, a] = -ucs[c, a]
            for c in range(4):
                ik = i + (c & 1)
                jk = j if c < 2 else j1
                uc = ucs[c].copy()
                for q in range(npos):
                    for k in range(3):
                        pos[k] = half * (xs[q, 0] * rot[0, k] + xs[q, 1] * rot[1, k]
                                         + xs[q, 2] * rot[2, k])
                    up, lp, okp = _march(zero, dirs[ik, jk], pos, dirs[ik, jk], uc.copy(),
                                         lcs[c].copy(), charges, t, alpha, w, nsteps, maxit)
                    if not (oks[c] and okp):
                        fails += 1
                        if not okp:
                            up = global_unit(pos, dirs[ik, jk], charges, t, alpha, w, n_angles,
                                             maxit, dual_maxit)
                            if _dot(up, uc) < 0.0:
                                up = -up
                    for a in range(nu):
                        vals[q, a] = up[a]
                for a in range(nu):
                    for b in range(nb):
                        acc = 0.0
                        for q in range(npos):
                            acc += fitmap[b, q] * vals[q, a]
                        coef[i, j, c, a, b] = acc
    return coef, fails


@numba.njit(cache=True)
def _lsq_multipliers(m, u):
    """λ (3,) minimizing |u − Σ λ_k M_k u|² (3×3 normal equations)."""
    n = u.shape[0]
    a = np.empty((n, 3))
    for k in range(3):
        a[:, k] = _matvec(m[k], u)
    g = np.empty((3, 3))
    b = np.empty(3)
    for i in range(3):
        b[i] = _dot(a[:, i], u)
        for j in range(3):
            g[i, j] = _dot(a[:, i], a[:, j])
        g[i, i] += 1e-14
    lam, ok = solve_dense(g, b)
    if not ok:
        return np.zeros(3)
    return lam


@numba.njit(cache=True)
def multistart_batch(pa, f, charges, t, alpha, w, n_starts, maxit, seed):
    """Reference search: KKT Newton from ``n_starts`` random inputs per case.

    Each start u0 ~ N(0, E) is scaled so that d·F(u0) = |d| (flipped in the direction
    space if d·F(u0) < 0 is not possible: such a start is redrawn once), with
    least-squares multipliers.  Returns (least |u|² found (n,), inputs (n, n_in),
    residual (n,)); |u|² = inf where no start converged.  Seeded: same seed, same output.
    """
    np.random.seed(seed)    # noqa: NPY002 (numba's own generator: seeded, reproducible)
    n = pa.shape[0]
    nu = t.shape[1]
    best = np.full(n, np.inf)
    uo = np.zeros((n, nu))
    ro = np.full(n, np.inf)
    mq = np.empty((3, nu, nu))
    d = np.empty(3)
    for i in range(n):
        fn = np.sqrt(f[i, 0] ** 2 + f[i, 1] ** 2 + f[i, 2] ** 2)
        if fn == 0.0:
            best[i] = 0.0
            ro[i] = 0.0
            continue
        quadratic_form_point(pa[i], charges, t, alpha, w, mq)
        sc = np.max(np.abs(mq))
        ms = mq / sc
        for k in range(3):
            d[k] = f[i, k] / fn
        md = _combine(ms, d)
        for _s in range(n_starts):
            u0 = np.random.standard_normal(nu)  # noqa: NPY002
            tv = _quad(u0, md)
            if tv <= 1e-12:
                u0 = np.random.standard_normal(nu)  # noqa: NPY002
                tv = _quad(u0, md)
                if tv <= 1e-12:
                    continue
            u0 /= np.sqrt(tv)
            u, lam, res = kkt_newton(ms, d, u0, _lsq_multipliers(ms, u0), maxit)
            if res < 1e-10:
                nn = _dot(u, u) * fn / sc
                if nn < best[i]:
                    best[i] = nn
                    ro[i] = res
                    fac = np.sqrt(fn / sc)
                    for a in range(nu):
                        uo[i, a] = u[a] * fac
    return best, uo, ro


# ---------------------------------------------------------------------- the fast tracker
# One compiled decision per sample for AllocationTracker("fast") and the compiled loop
# (magprobe.control.fastloop): the state lives in arrays owned by the tracker.

#: ``ts`` (int64) slots: candidates kept, uncertified calls since the last full search,
#: whether (last_p, last_f) is set, memory entries written, whether u_prev is set, the
#: rolling search's next ray, uncertified continued calls since its last slice
TS_COUNT, TS_SINCE, TS_HAVE_LAST, TS_MEM_NEXT, TS_HAVE_U, TS_ROLL, TS_ROLL_WAIT = range(7)
TS_SIZE = 7
#: ``counts`` (int64) slots, in AllocationTracker.COUNT_NAMES order
(C_CALLS, C_CERTIFIED, C_CONTINUED, C_REMEMBERED, C_HANDOVERS, C_FULL, C_FALLBACKS,
 C_RECHECKS, C_SWITCHES, C_MISSES, C_RISES, C_SLICES, C_BIRTHS) = range(13)
#: ``tp`` (float) slots: step radius (m), cos step angle, memory radius (m), cos memory
#: angle, memory rise, recheck, n_starts, maxit, dual iterations, sheet rings, sheet phi,
#: frame rotation flag (1: p is in the camera frame, rotate with ``arot``), valid radius
#: (m), the lazy factor of :func:`_continue`, the rolling search's rays per slice (0: off,
#: scheduled full searches instead) and uncertified continued calls per slice
(TP_STEP_R, TP_STEP_COS, TP_MEM_R, TP_MEM_COS, TP_RISE, TP_RECHECK, TP_STARTS, TP_MAXIT,
 TP_DUAL, TP_RINGS, TP_PHI, TP_ROTATE, TP_VALID, TP_LAZY, TP_ROLL_RAYS,
 TP_ROLL_EVERY) = range(16)
TP_SIZE = 16
#: tracker_solve: a widening start this aligned with a point already found is skipped
WIDEN_COS = 0.995
#: tracker_solve return codes
TRACK_OK, TRACK_FAILED, TRACK_OUTSIDE, TRACK_NONFINITE = 0, 1, 2, 3


@numba.njit(cache=True)
def certified_psd(ms, lam, slack):
    """Whether (1 + slack) I − Σ λ_k ms_k is positive definite (Cholesky; scaled units).

    Equivalent to λ_max(Σ λ_k ms_k) < 1 + slack: the Lagrangian certificate that a KKT
    point with multipliers λ is the global minimum-norm solution (weak duality).
    """
    n = ms.shape[1]
    a = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            a[i, j] = -(lam[0] * ms[0, i, j] + lam[1] * ms[1, i, j] + lam[2] * ms[2, i, j])
        a[i, i] += 1.0 + slack
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if not s > 0.0:
            return False
        dj = np.sqrt(s)
        a[j, j] = dj
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / dj
    return True


@numba.njit(cache=True)
def _negate(u):
    """u ← −u in place (as ``-u``: exact)."""
    for a in range(u.shape[0]):
        u[a] = -u[a]


@numba.njit(cache=True)
def _continue(ms, d, fac, sc, su, sl, count, maxit, lazy, cu, cl, cn):
    """KKT Newton from ``count`` starts (su (·, n) inputs, sl (·, 3) multipliers, model
    units, norm-sorted); the points go norm-sorted and deduplicated into cu, cl (model
    units) and cn (scaled |u|²; inf = unused).  Returns (kept, whether start 0
    converged).

    Start 0 is solved to convergence.  When it carries the certificate (global, proved)
    the runners-up are not needed this sample; otherwise every start whose |u|² is
    within a factor 1 + ``lazy`` of start 0's is converged too.  The others (a runner-up
    further above cannot overtake the optimum within one sample) get one Newton step and
    are kept, behind the converged points, as the next sample's starts: they stay
    tracked at the price of one step and are converged again once they come near.
    """
    kc = cu.shape[0]
    nu = cu.shape[1]
    wu = np.zeros((kc, nu))
    wl = np.zeros((kc, 3))
    wr = np.full(kc, np.inf)
    for i in range(kc):
        cn[i] = np.inf
    ws = newton_workspace(nu)
    u = ws[0]
    lam = ws[1]
    n0 = _dot(su[0], su[0]) / (fac * fac)
    for a in range(nu):
        u[a] = su[0, a] / fac
    for k in range(3):
        lam[k] = sl[0, k] * sc
    res = kkt_newton_into(ms, d, maxit, 0.0, ws)
    first_ok = res < 1e-10
    cert = False
    ref = n0
    if first_ok:
        if _dot(u, su[0]) < 0.0:
            _negate(u)
        ref = _dot(u, u)
        _keep(wu, wl, cn, wr, u, lam, ref, res)
        cert = certified_psd(ms, lam, 1e-9)
    for i in range(1, count):
        far = cert or _dot(su[i], su[i]) / (fac * fac) > (1.0 + lazy) * n0
        for a in range(nu):
            u[a] = su[i, a] / fac
        for k in range(3):
            lam[k] = sl[i, k] * sc
        res = kkt_newton_into(ms, d, 1 if far else maxit, 0.0, ws)
        if res < 1e-10 or (far and np.isfinite(res)):
            if _dot(u, su[i]) < 0.0:
                _negate(u)
            nn = _dot(u, u)
            if far:
                nn = max(nn, (1.0 + lazy) * ref)      # stays behind the converged ones
            _keep(wu, wl, cn, wr, u, lam, nn, res)
    m = 0
    for i in range(kc):
        if cn[i] < np.inf:
            cu[m] = wu[i] * fac
            cl[m] = wl[i] / sc
            cn[m] = cn[i]
            m += 1
    for i in range(m, kc):
        cn[i] = np.inf
    return m, first_ok


@numba.njit(cache=True)
def sheet_ray(d, e1, e2, n_rings, n_phi, index):
    """Multiplier direction ω (3,) of ray ``index`` (cyclic) of :func:`sheet_search`'s
    polar grid (0: the pole ω = d; then ring by ring, ``n_phi`` per ring, odd rings
    offset by half a step), and the grid's ray count."""
    total = 1 + n_rings * n_phi
    index = index % total
    if index == 0 or n_rings == 0:
        ir, ip, nph = 0, 0, 1
    else:
        ir = 1 + (index - 1) // n_phi
        ip = (index - 1) % n_phi
        nph = n_phi
    th = SHEET_THETA_MAX * ir / max(n_rings, 1)
    ph = 2.0 * np.pi * (ip + 0.5 * (ir % 2)) / nph
    om = np.empty(3)
    c0 = np.cos(th)
    c1 = np.sin(th) * np.cos(ph)
    c2 = np.sin(th) * np.sin(ph)
    for k in range(3):
        om[k] = c0 * d[k] + c1 * e1[k] + c2 * e2[k]
    return om, total


@numba.njit(cache=True)
def _roll(ms, d, fac, sc, start, rays, n_rings, n_phi, maxit, cu, cl, cn, count):
    """One slice of the rolling search: the sheet search's rays ``start`` ..
    ``start + rays − 1`` (cyclic; :func:`sheet_ray`) at this sample's problem, each
    giving KKT Newton starts on the two outer sheets as in :func:`sheet_search`; the
    converged points are merged into the norm-sorted candidate list (cu, cl model
    units, cn scaled |u|², ``count`` rows used; :func:`_keep`, in place).

    Returns (rows used, whether row 0 changed to a point of smaller |u|² — a branch
    below the tracked optimum: a birth, next ray index).
    """
    kc = cu.shape[0]
    nu = cu.shape[1]
    su = np.zeros((kc, nu))
    sl = np.zeros((kc, 3))
    sr = np.zeros(kc)
    for i in range(kc):
        if i < count:
            for a in range(nu):
                su[i, a] = cu[i, a] / fac
            for k in range(3):
                sl[i, k] = cl[i, k] * sc
        else:
            cn[i] = np.inf
    n0 = cn[0]
    e1, e2 = _perp_basis(d)
    lam0 = np.empty(3)
    nws = newton_workspace(nu)
    u = nws[0]
    lam = nws[1]
    nxt = start
    for r in range(rays):
        om, total = sheet_ray(d, e1, e2, n_rings, n_phi, start + r)
        nxt = (start + r + 1) % total
        ws, vs = eigh_jacobi(_combine(ms, om))
        for j in range(nu - 1, nu - 3, -1):
            sj = ws[j]
            if sj <= 0.0:
                continue
            v = vs[:, j].copy()
            tv = 0.0
            for k in range(3):
                tv += d[k] * _quad(v, ms[k])
            if tv <= 1e-12:
                continue
            for k in range(3):
                lam0[k] = om[k] / sj
            _start(nws, v, np.sqrt(tv), lam0)
            res = kkt_newton_into(ms, d, maxit, 0.0, nws)
            if res < 1e-10:
                _keep(su, sl, cn, sr, u, lam, _dot(u, u), res)
    m = 0
    for i in range(kc):
        if cn[i] < np.inf:
            for a in range(nu):
                cu[m, a] = su[i, a] * fac
            for k in range(3):
                cl[m, k] = sl[i, k] / sc
            cn[m] = cn[i]
            m += 1
    for i in range(m, kc):
        cn[i] = np.inf
    return m, cn[0] < n0 * (1.0 - 1e-9), nxt


@numba.njit(cache=True)
def _store(pa, d, fn, fu, fl, fcount, ts, mem_p, mem_d, mem_u, mem_l, mem_c, mem_n):
    """Write a full search's candidates (fu (K, n), fl (K, 3), model units, for force
    |F| = fn along d at pa) into the next slot of the memory ring, as unit solutions."""
    nu = fu.shape[1]
    i = ts[TS_MEM_NEXT] % mem_p.shape[0]
    sf = np.sqrt(fn)
    for a in range(3):
        mem_p[i, a] = pa[a]
        mem_d[i, a] = d[a]
    for r in range(fu.shape[0]):
        for a in range(nu):
            mem_u[i, r, a] = fu[r, a] / sf
        for a in range(3):
            mem_l[i, r, a] = fl[r, a]
    mem_c[i] = fcount
    mem_n[i] = _dot(fu[0], fu[0]) / fn
    ts[TS_MEM_NEXT] += 1


@numba.njit(cache=True)
def tracker_prime(p, dirs, charges, t, alpha, w, arot, tp, ts, mem_p, mem_d, mem_u, mem_l,
                  mem_c, mem_n, kc):
    """Fill the fast tracker's memory with full searches at position p (3,) m (the
    tracker's frame) for unit forces along each of ``dirs`` (N, 3) (unit vectors).
    Returns the number of directions where the search found no KKT point (not stored)."""
    pa = np.empty(3)
    for j in range(3):
        if tp[TP_ROTATE] != 0.0:
            pa[j] = p[0] * arot[0, j] + p[1] * arot[1, j] + p[2] * arot[2, j]
        else:
            pa[j] = p[j]
    failed = 0
    for i in range(dirs.shape[0]):
        f = dirs[i].copy()
        fu, fl, fcount, _ = solve_candidates_point(
            pa, f, charges, t, alpha, w, int(tp[TP_STARTS]), int(tp[TP_MAXIT]),
            int(tp[TP_DUAL]), int(tp[TP_RINGS]), int(tp[TP_PHI]), kc)
        if fcount == 0:
            failed += 1
            continue
        _store(pa, f, 1.0, fu, fl, fcount, ts, mem_p, mem_d, mem_u, mem_l, mem_c, mem_n)
    return failed


@numba.njit(cache=True)
def tracker_solve(p, f, charges, t, alpha, w, arot, tp, ts, cu, cl, last, u_prev,
                  mem_p, mem_d, mem_u, mem_l, mem_c, mem_n, counts, out):
    """One call of the fast tracker (``AllocationTracker`` mode "fast", which documents
    the decision): inputs for force f (3,) N at position p (3,) m (model frame) into
    ``out`` (n,); the state arrays are updated in place.

    State: ``ts`` (TS_*), ``cu`` (K, n) / ``cl`` (K, 3) the tracked candidates (model
    units), ``last`` (6,) the previous (p_a, f), ``u_prev`` (n,), the memory ring
    ``mem_p``, ``mem_d`` (MM, 3) positions and force directions, ``mem_u`` (MM, K, n)
    unit solutions (|F| = 1 N), ``mem_l`` (MM, K, 3), ``mem_c`` (MM,) counts, ``mem_n``
    (MM,) the optimum's |u|²/|F|; ``counts`` (C_*); ``tp`` parameters (TP_*).

    Returns TRACK_OK, TRACK_FAILED (the full search found no KKT point),
    TRACK_OUTSIDE (p outside the valid radius) or TRACK_NONFINITE (p or f has a NaN or
    inf; nothing is counted or changed).
    """
    nu = t.shape[1]
    kc = cu.shape[0]
    for a in range(3):
        if not (np.isfinite(p[a]) and np.isfinite(f[a])):
            return TRACK_NONFINITE
    counts[C_CALLS] += 1
    pa = np.empty(3)
    r2 = 0.0
    for j in range(3):
        if tp[TP_ROTATE] != 0.0:
            s = p[0] * arot[0, j] + p[1] * arot[1, j] + p[2] * arot[2, j]
        else:
            s = p[j]
        pa[j] = s
        r2 += s * s
    if not np.sqrt(r2) <= tp[TP_VALID]:
        return TRACK_OUTSIDE
    fn = np.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    if fn == 0.0:
        for a in range(nu):
            out[a] = 0.0
            u_prev[a] = 0.0
        ts[TS_HAVE_U] = 1
        ts[TS_COUNT] = 0
        return TRACK_OK
    ms, sc, d, fac = scaled_point_form(pa, f, charges, t, alpha, w)
    count = ts[TS_COUNT]
    smooth = False
    if count > 0 and ts[TS_HAVE_LAST] == 1:
        dp = 0.0
        fl = 0.0
        nl = 0.0
        for a in range(3):
            dp += (pa[a] - last[a]) ** 2
            fl += f[a] * last[3 + a]
            nl += last[3 + a] ** 2
        smooth = dp <= tp[TP_STEP_R] ** 2 and fl >= tp[TP_STEP_COS] * fn * np.sqrt(nl)
    cos_prev = -2.0
    if count > 0 and ts[TS_HAVE_LAST] == 1 and not smooth:
        nl = np.sqrt(last[3] ** 2 + last[4] ** 2 + last[5] ** 2)
        dp = (pa[0] - last[0]) ** 2 + (pa[1] - last[1]) ** 2 + (pa[2] - last[2]) ** 2
        if dp <= tp[TP_MEM_R] ** 2 and nl > 0.0:
            cos_prev = (d[0] * last[3] + d[1] * last[4] + d[2] * last[5]) / nl
    for a in range(3):
        last[a] = pa[a]
        last[3 + a] = f[a]
    ts[TS_HAVE_LAST] = 1
    have_u = ts[TS_HAVE_U] == 1
    nz = False
    if have_u:
        for a in range(nu):
            if u_prev[a] != 0.0:
                nz = True
    cn = np.empty(kc)
    nc_u = np.empty((kc, nu))
    nc_l = np.empty((kc, 3))
    warm = np.zeros(nu)
    warm_set = False
    done = False
    redo = False
    if smooth and nz:
        m, ok = _continue(ms, d, fac, sc, cu, cl, count, int(tp[TP_MAXIT]), tp[TP_LAZY],
                          nc_u, nc_l, cn)
        if m > 0 and ok:
            b0 = _dot(nc_u[0], cu[0])
            handover = abs(b0) < 0.999 * np.sqrt(_dot(nc_u[0], nc_u[0]) * _dot(cu[0], cu[0]))
            if handover:
                counts[C_HANDOVERS] += 1
            cu[:m] = nc_u[:m]
            cl[:m] = nc_l[:m]
            ts[TS_COUNT] = m
            if certified_psd(ms, nc_l[0] * sc, 1e-9):
                counts[C_CERTIFIED] += 1
                done = True
            else:
                # an uncertified handover: the branches are crossing here, and one not
                # tracked may be below them (seen in the trapping loop) -> recheck now
                ts[TS_SINCE] += 1
                rays = int(tp[TP_ROLL_RAYS])
                if rays > 0 and handover and ts[TS_MEM_NEXT] > 0:
                    # rolling mode: an uncertified handover is treated as a jump (the
                    # stored searches near, the rise test) instead of a full search
                    redo = True
                    count = m
                    cos_prev = 1.0
                    warm[:] = cu[0]
                    warm_set = True
                elif rays > 0 and not handover:
                    # the rolling search instead of the scheduled full search: a slice
                    # of the sheet search's rays every TP_ROLL_EVERY such calls
                    ts[TS_ROLL_WAIT] += 1
                    if ts[TS_ROLL_WAIT] >= tp[TP_ROLL_EVERY]:
                        ts[TS_ROLL_WAIT] = 0
                        counts[C_SLICES] += 1
                        m, born, nxt = _roll(ms, d, fac, sc, ts[TS_ROLL], rays,
                                             int(tp[TP_RINGS]), int(tp[TP_PHI]),
                                             int(tp[TP_MAXIT]), cu, cl, cn, m)
                        ts[TS_ROLL] = nxt
                        ts[TS_COUNT] = m
                        if born:
                            counts[C_BIRTHS] += 1
                    counts[C_CONTINUED] += 1
                    done = True
                elif ts[TS_SINCE] < tp[TP_RECHECK] and not handover:
                    counts[C_CONTINUED] += 1
                    done = True
                else:
                    warm[:] = cu[0]
                    warm_set = True
                    counts[C_RECHECKS] += 1
    if not smooth or redo:
        # a jump: start from the nearest stored search (or the previous candidates when
        # they are nearer in direction); no stored search near -> full search.  An
        # uncertified result is widened: the three nearest stored searches and the
        # previous candidates together, before the rise test
        mm = min(ts[TS_MEM_NEXT], mem_p.shape[0])
        near = np.full(3, -1)
        near_c = np.full(3, -2.0)
        rr = tp[TP_MEM_R] ** 2
        for i in range(mm):
            q = (mem_p[i, 0] - pa[0]) ** 2 + (mem_p[i, 1] - pa[1]) ** 2 \
                + (mem_p[i, 2] - pa[2]) ** 2
            if q <= rr:
                c = mem_d[i, 0] * d[0] + mem_d[i, 1] * d[1] + mem_d[i, 2] * d[2]
                if c >= tp[TP_MEM_COS] and c > near_c[2]:
                    j = 2
                    while j > 0 and c > near_c[j - 1]:
                        near[j] = near[j - 1]
                        near_c[j] = near_c[j - 1]
                        j -= 1
                    near[j] = i
                    near_c[j] = c
        best = near[0]
        if best < 0:
            if not redo:
                counts[C_MISSES] += 1
        else:
            sf = np.sqrt(fn)
            maxit = int(tp[TP_MAXIT])
            if cos_prev > near_c[0]:
                m, _ = _continue(ms, d, fac, sc, cu, cl, count, maxit, tp[TP_LAZY], nc_u,
                                 nc_l, cn)
            else:
                m, _ = _continue(ms, d, fac, sc, mem_u[best] * sf, mem_l[best],
                                 mem_c[best], maxit, tp[TP_LAZY], nc_u, nc_l, cn)
            cert = m > 0 and certified_psd(ms, nc_l[0] * sc, 1e-9)
            if not cert:
                wu = np.zeros((5 * kc, nu))
                wl = np.zeros((5 * kc, 3))
                nw = 0
                for r in range(m):
                    wu[nw] = nc_u[r]
                    wl[nw] = nc_l[r]
                    nw += 1
                nbest = _dot(nc_u[0], nc_u[0]) if m > 0 else np.inf
                for j in range(4):
                    if j < 3:
                        e = near[j]
                        if e < 0 or (j == 0 and cos_prev <= near_c[0]):
                            continue
                        kn = mem_c[e]
                    else:
                        if not (cos_prev > -2.0 and cos_prev <= near_c[0]):
                            continue
                        kn = count
                    for r in range(kn):
                        if j < 3:
                            su = mem_u[e, r] * sf
                            sl = mem_l[e, r]
                        else:
                            su = cu[r].copy()
                            sl = cl[r].copy()
                        # a start well above the optimum found, or on a branch already
                        # converged (|cos| > WIDEN_COS), adds nothing
                        ns = _dot(su, su)
                        if ns > (1.0 + tp[TP_LAZY]) * nbest:
                            continue
                        same = False
                        for q in range(nw):
                            cq = _dot(su, wu[q])
                            if cq * cq > WIDEN_COS ** 2 * ns * _dot(wu[q], wu[q]):
                                same = True
                                break
                        if same:
                            continue
                        wu[nw] = su
                        wl[nw] = sl
                        nw += 1
                if nw > m:
                    m, _ = _continue(ms, d, fac, sc, wu, wl, nw, maxit, tp[TP_LAZY], nc_u,
                                     nc_l, cn)
                    cert = m > 0 and certified_psd(ms, nc_l[0] * sc, 1e-9)
            if m > 0:
                # the least norm is continuous in (p, F̂): far above the stored optimum
                # next to it means the optimum's branch was not reached -> full search
                if not (cert or cn[0] * fac * fac / fn <= tp[TP_RISE] * mem_n[best]):
                    counts[C_RISES] += 1
                if cert or cn[0] * fac * fac / fn <= tp[TP_RISE] * mem_n[best]:
                    cu[:m] = nc_u[:m]
                    cl[:m] = nc_l[:m]
                    ts[TS_COUNT] = m
                    if cert:
                        counts[C_CERTIFIED] += 1
                    else:
                        counts[C_REMEMBERED] += 1
                    done = True
    if not done:
        if redo:
            counts[C_RECHECKS] += 1
        counts[C_FULL] += 1
        if not warm_set:
            counts[C_FALLBACKS] += 1
        fu, fl_, fcount, _ = solve_candidates_point(
            pa, f, charges, t, alpha, w, int(tp[TP_STARTS]), int(tp[TP_MAXIT]),
            int(tp[TP_DUAL]), int(tp[TP_RINGS]), int(tp[TP_PHI]), kc)
        if fcount == 0:
            return TRACK_FAILED
        if warm_set and _dot(fu[0], fu[0]) < _dot(warm, warm) * (1.0 - 1e-9):
            counts[C_SWITCHES] += 1
        _store(pa, d, fn, fu, fl_, fcount, ts, mem_p, mem_d, mem_u, mem_l, mem_c, mem_n)
        cu[:] = fu
        cl[:] = fl_
        ts[TS_COUNT] = fcount
        ts[TS_SINCE] = 0
    # the ± branch: along the previous inputs; on the first sample the global search's
    # convention (largest |u_i| positive), so that the run starts on the branch the
    # global tracker takes (with remanent iron the two branches differ physically)
    uo = _orient(cu[0], u_prev, have_u)
    for a in range(nu):
        out[a] = uo[a]
        u_prev[a] = out[a]
    ts[TS_HAVE_U] = 1
    return TRACK_OK
