"""Small dense linear algebra, compiled (numba), for the allocation kernels.

Matrices here are a few rows (n_poles × n_poles, or the KKT system of size n_poles + 3),
called millions of times from compiled loops: hand-written loops avoid LAPACK's
workspace queries and allocations.  Checked against NumPy/LAPACK in the tests.

* :func:`eigh_jacobi` — symmetric eigen-decomposition by cyclic Jacobi rotations;
* :func:`solve_dense` — Gaussian elimination with partial pivoting (reports singularity;
  :func:`solve_inplace` without copies);
* :func:`dot`, :func:`matvec`, :func:`quad` — vᵀw, A x, vᵀ A v.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def eigh_jacobi(a_in):
    """Eigen-decomposition of a symmetric n×n matrix by cyclic Jacobi rotations.

    Returns (w ascending, V with eigenvectors in columns).  Faster than LAPACK for
    the 6×6 matrices here (no workspace queries), accurate to machine precision.
    """
    n = a_in.shape[0]
    a = a_in.copy()
    v = np.eye(n)
    for _sweep in range(30):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += a[p, p] * a[p, p]
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off <= 1e-32 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                if theta >= 0.0:
                    tt = 1.0 / (theta + np.sqrt(1.0 + theta * theta))
                else:
                    tt = -1.0 / (-theta + np.sqrt(1.0 + theta * theta))
                c = 1.0 / np.sqrt(1.0 + tt * tt)
                sn = tt * c
                for k in range(n):
                    akp = a[k, p]
                    akq = a[k, q]
                    a[k, p] = c * akp - sn * akq
                    a[k, q] = sn * akp + c * akq
                for k in range(n):
                    apk = a[p, k]
                    aqk = a[q, k]
                    a[p, k] = c * apk - sn * aqk
                    a[q, k] = sn * apk + c * aqk
                for k in range(n):
                    vkp = v[k, p]
                    vkq = v[k, q]
                    v[k, p] = c * vkp - sn * vkq
                    v[k, q] = sn * vkp + c * vkq
    w = np.empty(n)
    for i in range(n):
        w[i] = a[i, i]
    order = np.argsort(w)
    ws = np.empty(n)
    vs = np.empty((n, n))
    for j in range(n):
        ws[j] = w[order[j]]
        for k in range(n):
            vs[k, j] = v[k, order[j]]
    return ws, vs


@numba.njit(cache=True)
def solve_dense(a_in, b_in):
    """Solve a x = b (n×n, partial pivoting).  Returns (x, ok)."""
    b = b_in.copy()
    ok = solve_inplace(a_in.copy(), b)
    return b, ok


@numba.njit(cache=True)
def solve_inplace(a, b):
    """Solve a x = b in place (``a`` is destroyed, ``b`` becomes x); returns ok."""
    n = a.shape[0]
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale = max(scale, abs(a[i, j]))
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[piv, c]):
                piv = r
        if abs(a[piv, c]) <= 1e-300 + 1e-15 * scale:
            return False
        if piv != c:
            for j in range(n):
                tmp = a[c, j]
                a[c, j] = a[piv, j]
                a[piv, j] = tmp
            tmp = b[c]
            b[c] = b[piv]
            b[piv] = tmp
        for r in range(c + 1, n):
            fct = a[r, c] / a[c, c]
            if fct != 0.0:
                for j in range(c, n):
                    a[r, j] -= fct * a[c, j]
                b[r] -= fct * b[c]
    for c in range(n - 1, -1, -1):
        acc = b[c]
        for j in range(c + 1, n):
            acc -= a[c, j] * b[j]
        b[c] = acc / a[c, c]
    return True


@numba.njit(cache=True)
def dot(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@numba.njit(cache=True)
def matvec(a, x):
    n = a.shape[0]
    out = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(x.shape[0]):
            acc += a[i, j] * x[j]
        out[i] = acc
    return out


@numba.njit(cache=True)
def quad(v, a):
    acc = 0.0
    for i in range(v.shape[0]):
        row = 0.0
        for j in range(v.shape[0]):
            row += a[i, j] * v[j]
        acc += v[i] * row
    return acc


__all__ = ["dot", "eigh_jacobi", "matvec", "quad", "solve_dense", "solve_inplace"]
