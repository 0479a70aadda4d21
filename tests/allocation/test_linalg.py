"""The compiled small dense linear algebra of the allocation kernels, against LAPACK."""

import numpy as np
import pytest

from magprobe.allocation import _linalg as la


@pytest.mark.parametrize("n", [3, 6, 9])
def test_jacobi_eigh_matches_lapack(n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=(n, n))
    a = a + a.T
    a[0, 1] = a[1, 0] = 0.0          # a zero off-diagonal entry is skipped, not divided by
    w, v = la.eigh_jacobi(a)
    np.testing.assert_allclose(w, np.linalg.eigvalsh(a), rtol=0, atol=1e-12 * np.abs(w).max())
    np.testing.assert_allclose(v.T @ v, np.eye(n), atol=1e-13)
    np.testing.assert_allclose(a @ v, v * w, atol=1e-12 * np.abs(w).max())


def test_jacobi_eigh_double_eigenvalue():
    q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(6, 6)))
    d = np.array([-1.0, 0.5, 1.0, 2.0, 3.0, 3.0])
    w, v = la.eigh_jacobi(q @ np.diag(d) @ q.T)
    np.testing.assert_allclose(w, d, atol=1e-13)
    # the top two vectors span the same plane as q's last two columns
    p_true = q[:, 4:] @ q[:, 4:].T
    np.testing.assert_allclose(v[:, 4:] @ v[:, 4:].T, p_true, atol=1e-12)


def test_solve_dense_matches_lapack_and_reports_singularity():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(9, 9))
    a[[0, 3]] = a[[3, 0]] * [[1e-3], [1.0]]     # forces pivoting
    b = rng.normal(size=9)
    x, ok = la.solve_dense(a, b)
    assert ok
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-10)
    sing = a.copy()
    sing[5] = 2.0 * sing[2]
    _, ok = la.solve_dense(sing, b)
    assert not ok


def test_dot_matvec_quad():
    rng = np.random.default_rng(3)
    a, v, w = rng.normal(size=(6, 6)), rng.normal(size=6), rng.normal(size=6)
    assert la.dot(v, w) == pytest.approx(float(np.dot(v, w)), rel=1e-14)
    np.testing.assert_allclose(la.matvec(a, v), a @ v, rtol=1e-14)
    assert la.quad(v, a) == pytest.approx(float(v @ a @ v), rel=1e-13)
