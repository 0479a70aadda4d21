"""ConstantConstraints (Eq. 2.11–2.14, 3.1–3.3) and the optimum at the centre (Eq. 2.16–2.17)."""

import numpy as np
import pytest

from magprobe.allocation import ConstantConstraints, OptimalAllocator, optimal_at_centre
from magprobe.allocation.constant import inputs_from_constraints


def test_centre_formula_eq_2_14(model):
    cc = ConstantConstraints(model, c0=[0.3, 0.2, -0.6])
    c = cc.c0
    kappa = cc.kappa()
    a = np.diag([2 * c[0] - c[1] - c[2], -c[0] + 2 * c[1] - c[2], -c[0] - c[1] + 2 * c[2]])
    np.testing.assert_allclose(cc.j_delta, 2 * kappa * a, rtol=1e-12, atol=1e-25)
    # exact at the centre: F = 2κ A(c) δI for any δ (the force is linear in δ there)
    rng = np.random.default_rng(0)
    delta = rng.normal(size=(10, 3))
    u = inputs_from_constraints(c, delta)
    np.testing.assert_allclose(model.force(np.zeros(3), u), 2 * kappa * delta @ a.T,
                               rtol=1e-10, atol=1e-24)
    np.testing.assert_allclose(np.sum(u**2, axis=1), (c @ c + np.sum(delta**2, axis=1)) / 2)
    f = 10e-12 * rng.normal(size=(10, 3))
    res = cc.solve(np.zeros(3), f, full_output=True)
    assert np.max(res.force_error) <= 1e-12


def test_default_c0_and_position_term(model):
    cc = ConstantConstraints(model)
    np.testing.assert_allclose(cc.c0 / cc.c0[0], [1, 1, -2], rtol=1e-12)
    assert 0.1 < np.linalg.norm(cc.c0) < 1.5            # sensible for ~10 pN (A)
    # J_p is the exact first-order term: central finite differences of F(p, u0)
    h = 1e-7
    fd = np.stack([(model.force(h * e, cc.u0) - model.force(-h * e, cc.u0)) / (2 * h)
                   for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(cc.j_p, fd, rtol=1e-6)
    # the linearization error grows with distance; exact=True removes it
    f = np.array([10e-12, 0, 0])
    errs = [cc.solve([r, 0.5 * r, 0], f, full_output=True).force_error for r in (5e-6, 20e-6)]
    assert errs[0] < errs[1]
    ex = ConstantConstraints(model, exact=True)
    res = ex.solve(np.array([[20e-6, 10e-6, -5e-6], [30e-6, 0, 0], [40e-6, 0, 0]]), [f, -f, -f],
                   full_output=True)
    assert np.max(res.force_error[:2]) <= 1e-9
    # at 40 µm the constant constraints cannot pull 10 pN back toward the centre
    # (F_x(δ) is a parabola whose extreme stays above −10 pN): reported, not hidden
    assert res.extra["newton_failed"].tolist() == [False, False, True]
    assert res.force_error[2] > 1e-3


def test_frames_and_zero(model):
    rot = model.actuator.rotation
    p = np.array([10e-6, -5e-6, 3e-6])
    f = np.array([3e-12, -4e-12, 5e-12])
    ua = ConstantConstraints(model).solve(p, f)
    um = ConstantConstraints(model.with_(frame="measurement")).solve(rot @ p, rot @ f)
    np.testing.assert_allclose(um, ua, rtol=1e-10)
    assert np.all(ConstantConstraints(model).solve(p, np.zeros(3)) == 0)
    with pytest.raises(ValueError, match="F_d"):
        ConstantConstraints(model).solve(p, [np.nan, 0, 0])
    with pytest.raises(ValueError, match="c0"):
        ConstantConstraints(model, c0=[1.0, 1.0])
    with pytest.raises(ValueError, match="c0"):
        ConstantConstraints(model, c0=[1.0, 1.0, 1.0])     # A(c) singular


def test_optimal_at_centre_matches_exact(model):
    dirs = np.array([[1, 0, 0], [1, 1, 1], [0.3, -0.5, 0.8], [0, 0, -1]], float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    f = 10e-12 * dirs
    opt = optimal_at_centre(model, f)
    assert opt.norm[0] == pytest.approx(0.520, abs=1e-3)
    assert opt.norm[1] == pytest.approx(0.685, abs=1e-3)
    exact = np.linalg.norm(OptimalAllocator(model).solve(np.zeros(3), f), axis=1)
    np.testing.assert_allclose(opt.norm, exact, rtol=1e-6)
    np.testing.assert_allclose(model.force(np.zeros(3), opt.inputs), f, atol=1e-9 * 10e-12)
    # constant constraints cost more than the optimum
    cc = np.linalg.norm(ConstantConstraints(model).solve(np.zeros(3), f), axis=1)
    assert np.all(cc >= opt.norm * (1 - 1e-9))


def test_hall_model(model):
    hall = model.with_(inputs="hall")
    cc = ConstantConstraints(hall)                 # default c0 in volts, scaled for 10 pN
    assert 0.05 < np.linalg.norm(cc.c0) < hall.input_limit
    ex = ConstantConstraints(hall, exact=True)
    p = np.array([[0, 0, 0], [15e-6, -10e-6, 5e-6]])
    f = np.array([[5e-12, -3e-12, 8e-12], [-6e-12, 2e-12, 1e-12]])
    res = ex.solve(p, f, full_output=True)
    assert np.max(res.force_error) <= 1e-9
    lin = cc.solve(p, f, full_output=True)
    assert np.all(lin.force_error < 0.2)           # linearization: close, not exact
