"""Compiled kernels of the joint state–parameter Kalman filter (no validation here).

One axis, one sample (the seed's Eq. 5.7–5.10, 5.11)::

    X = [Δx_E[k], Δx_E[k−1], θ],  θ = 1/γ
    Φ = [[1+β, −β, 0], [1, 0, 0], [0, 0, 1]],   Q = diag(q_E, 0, q_θ)
    O[k] = x_m[k] − x_m[k−1] = H[k] X + Δx_T[k] + v[k] − v[k−1]
    H[k] = [1, 0, τ_s F̂_MT[k−1−d]]   (fractional delay d + w: τ_s((1−w)F̂[k−1−d] + wF̂[k−2−d]))
    R[k] = 2 k_B T τ_s c_e θ̂[k|k−1] + 2 σ_v²        (thermal step + noise increments)

with c_e = 1 − e/3 the exposure factor of the thermal increment (e the camera
exposure as a fraction of the frame; 1 for point samples).  The covariance update is
the Joseph form.  A sample without a position (NaN) or without its delayed model
force gets the time update only; the increment after a missing position only
re-anchors.  Beside the filter the kernel keeps the seed's recursive thermal variance
of the innovations (Eq. 5.11, forgetting factor λ) and, when ``alpha > 0``, adapts
q_E from the innovations (Akhlaghi et al. 2017: q_E ← α q_E + (1−α)(K_0 y)², kept within
[q_E0, q_max]; the rule is neutral at q_E0, so without the ceiling it can drift up).

Per-axis parameters ``par`` (see the ``P_*`` offsets) and state ``aux`` (``A_*``)
are plain float arrays so that the online object and the batch path run exactly the
same arithmetic (the tests check 1e-12; in practice they agree bit for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# parameters per axis
P_TAU, P_KT2, P_RN, P_BETA, P_QE0, P_QTH, P_THFLOOR, P_LAM, P_ALPHA, P_W, P_QMAX = range(11)
N_PAR = 11
# state per axis besides X, P
A_QE, A_SIGT2, A_PREV = range(3)
N_AUX = 3
# outputs per axis and sample
O_FORCE, O_DRAG, O_VFORCE, O_VDRAG, O_INNOV, O_S, O_NIS, O_TDRAG = range(8)
N_OUT = 8


@njit(cache=True)
def _predict(X, P, beta, qe, qth):
    """Time update in place: X ← ΦX, P ← ΦPΦᵀ + Q."""
    a = 1.0 + beta
    x0 = a * X[0] - beta * X[1]
    X[1] = X[0]
    X[0] = x0
    # rows of ΦP
    r00 = a * P[0, 0] - beta * P[1, 0]
    r01 = a * P[0, 1] - beta * P[1, 1]
    r02 = a * P[0, 2] - beta * P[1, 2]
    r10 = P[0, 0]
    r11 = P[0, 1]
    r12 = P[0, 2]
    # (ΦP)Φᵀ
    P[0, 0] = a * r00 - beta * r01 + qe
    P[0, 1] = r00
    P[0, 2] = r02
    P[1, 0] = a * r10 - beta * r11
    P[1, 1] = r10
    P[1, 2] = r12
    P[2, 0] = P[0, 2]
    P[2, 1] = P[1, 2]
    P[2, 2] = P[2, 2] + qth


@njit(cache=True)
def _update(X, P, o, h2, r, K, W):
    """Measurement update (Joseph form) with H = [1, 0, h2]; returns (y, S), fills K.

    W (2, 3, 3) is scratch space (I − KH and its product with P).
    """
    # PHᵀ
    ph0 = P[0, 0] + P[0, 2] * h2
    ph1 = P[1, 0] + P[1, 2] * h2
    ph2 = P[2, 0] + P[2, 2] * h2
    s = ph0 + h2 * ph2 + r
    y = o - (X[0] + h2 * X[2])
    K[0] = ph0 / s
    K[1] = ph1 / s
    K[2] = ph2 / s
    for i in range(3):
        X[i] += K[i] * y
    # A = I − K H ; P ← A P Aᵀ + K r Kᵀ
    A = W[0]
    for i in range(3):
        A[i, 0] = -K[i]
        A[i, 1] = 0.0
        A[i, 2] = -K[i] * h2
        A[i, i] += 1.0
    AP = W[1]
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += A[i, m] * P[m, j]
            AP[i, j] = acc
    for i in range(3):
        for j in range(i, 3):
            acc = 0.0
            for m in range(3):
                acc += AP[i, m] * A[j, m]
            v = acc + K[i] * r * K[j]
            P[i, j] = v
            P[j, i] = v
    return y, s


@njit(cache=True)
def _sample(X, P, par, aux, pos, fdel, have_f, K, W, out):
    """One sample of one axis: predict, update when possible, write the outputs."""
    tau = par[P_TAU]
    _predict(X, P, par[P_BETA], aux[A_QE], par[P_QTH])
    prev = aux[A_PREV]
    y = np.nan
    s = np.nan
    if have_f and np.isfinite(pos) and np.isfinite(prev):
        th = max(X[2], par[P_THFLOOR])
        r = par[P_KT2] * th + par[P_RN]
        y, s = _update(X, P, pos - prev, tau * fdel, r, K, W)
        lam = par[P_LAM]
        aux[A_SIGT2] = lam * aux[A_SIGT2] + (1.0 - lam) * y * y
        al = par[P_ALPHA]
        if al > 0.0:
            ky = K[0] * y
            aux[A_QE] = min(par[P_QMAX],
                            max(par[P_QE0], al * aux[A_QE] + (1.0 - al) * ky * ky))
    aux[A_PREV] = pos
    _outputs(X, P, tau, y, s, par[P_KT2] / aux[A_SIGT2], out)


@njit(cache=True)
def _outputs(X, P, tau, y, s, tdrag, out):
    th = X[2]
    a = X[0]
    out[O_FORCE] = a / (th * tau)
    out[O_DRAG] = 1.0 / th
    # delta method for F = a/(θτ) and γ = 1/θ
    out[O_VFORCE] = (P[0, 0] / th**2 - 2.0 * a * P[0, 2] / th**3
                     + a * a * P[2, 2] / th**4) / (tau * tau)
    out[O_VDRAG] = P[2, 2] / th**4
    out[O_INNOV] = y
    out[O_S] = s
    out[O_NIS] = y * y / s
    out[O_TDRAG] = tdrag


def packed_layout(n_axes, ring_len):
    """Offsets of X, P, par, aux, ring, counter, out in the online object's one buffer."""
    sizes = (("X", 3 * n_axes), ("P", 9 * n_axes), ("par", N_PAR * n_axes),
             ("aux", N_AUX * n_axes), ("ring", ring_len * n_axes), ("counter", 2),
             ("out", N_OUT * n_axes), ("work", 21))
    out, o = {}, 0
    for name, size in sizes:
        out[name] = (o, o + size)
        o += size
    return out, o


@njit(cache=True)
def online_step(pos, force, buf, n_ax, L):
    """One loop sample for every axis (the online path); returns 1 if ``force`` is not
    finite (nothing is changed then), else 0.

    pos (A,) m (NaN: no frame), force (A,) N model force of this sample; ``buf`` holds,
    in the order of :func:`packed_layout`, X (A, 3), P (A, 3, 3), par (A, N_PAR),
    aux (A, N_AUX), ring (A, L) past model forces, counter [k, d], out (A, N_OUT) and
    21 scratch values.  One buffer keeps the per-call dispatch short.
    """
    for a in range(n_ax):
        if not np.isfinite(force[a]):
            return 1
    o = 0
    X = buf[o:o + 3 * n_ax].reshape((n_ax, 3))
    o += 3 * n_ax
    P = buf[o:o + 9 * n_ax].reshape((n_ax, 3, 3))
    o += 9 * n_ax
    par = buf[o:o + N_PAR * n_ax].reshape((n_ax, N_PAR))
    o += N_PAR * n_ax
    aux = buf[o:o + N_AUX * n_ax].reshape((n_ax, N_AUX))
    o += N_AUX * n_ax
    ring = buf[o:o + L * n_ax].reshape((n_ax, L))
    o += L * n_ax
    k = int(buf[o])
    d = int(buf[o + 1])
    kpos = o
    o += 2
    out = buf[o:o + N_OUT * n_ax].reshape((n_ax, N_OUT))
    o += N_OUT * n_ax
    K = buf[o:o + 3]                          # scratch: no allocation per call
    W = buf[o + 3:o + 21].reshape((2, 3, 3))
    if k == 0:
        for a in range(n_ax):
            aux[a, A_PREV] = pos[a]
            _outputs(X[a], P[a], par[a, P_TAU], np.nan, np.nan,
                     par[a, P_KT2] / aux[a, A_SIGT2], out[a])
    else:
        j = k - 1 - d
        for a in range(n_ax):
            w = par[a, P_W]
            have = j >= 1 if w > 0.0 else j >= 0
            fdel = 0.0
            if have:
                fdel = (1.0 - w) * ring[a, j % L] + w * ring[a, (j - 1) % L]
            _sample(X[a], P[a], par[a], aux[a], pos[a], fdel, have, K, W, out[a])
    for a in range(n_ax):
        ring[a, k % L] = force[a]
    buf[kpos] = k + 1
    return 0


@njit(cache=True)
def batch_filter(pos, force, d, X, P, par, aux, out):
    """The same filter over whole arrays (the offline path).

    pos (n, A) m, force (n, A) N, d whole delay samples (fraction in par), X/P/par/aux as for
    :func:`online_step` (updated in place to the final state), out (n, A, N_OUT).
    """
    n = pos.shape[0]
    n_ax = pos.shape[1]
    K = np.empty(3)
    W = np.empty((2, 3, 3))
    for a in range(n_ax):
        Xa = X[a]
        Pa = P[a]
        for k in range(n):
            if k == 0:
                aux[a, A_PREV] = pos[0, a]
                _outputs(Xa, Pa, par[a, P_TAU], np.nan, np.nan,
                         par[a, P_KT2] / aux[a, A_SIGT2], out[0, a])
                continue
            j = k - 1 - d
            w = par[a, P_W]
            have = j >= 1 if w > 0.0 else j >= 0
            fdel = 0.0
            if have:
                fdel = (1.0 - w) * force[j, a] + w * force[j - 1, a]
            _sample(Xa, Pa, par[a], aux[a], pos[k, a], fdel, have, K, W, out[k, a])
