"""N-pole actuators through the force model and every allocator (n = 4, 6, 8)."""

import ctypes
import shutil
import subprocess

import numpy as np
import pytest
from scipy.optimize import minimize

import magprobe as mp
from magprobe.allocation import (
    CompactAllocator,
    ConstantConstraints,
    LangevinAllocator,
    OptimalAllocator,
    UnreachableForceError,
    force_envelope,
)

N_OF = {"quadrupole": 4, "hexapole": 6, "octupole": 8}


def model_of(name, **kw):
    return mp.ForceModel(mp.Actuator.preset(name), mp.Bead.m450(), **kw)


def planar_cases(n, seed, h=30e-6, in_plane=False):
    """Random positions in a cube and 10 pN forces (z = 0 for in-plane cases)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-h, h, (n, 3))
    d = rng.normal(size=(n, 3))
    if in_plane:
        p[:, 2] = 0.0
        d[:, 2] = 0.0
    return p, 10e-12 * d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("name", sorted(N_OF))
def test_shapes_follow_n(name):
    n = N_OF[name]
    m = model_of(name)
    p, f = planar_cases(5, seed=n, in_plane=True)
    u = np.random.default_rng(0).normal(size=(5, n))
    assert m.n_poles == n
    assert m.flux(u).shape == (5, n)
    assert m.force(p, u).shape == (5, 3)
    assert m.quadratic_form(p).shape == (5, 3, n, n)
    assert m.input_jacobian(p, u).shape == (5, 3, n)
    assert m.parameters(("flux", "bias")).values.shape == (n * n + 3 * n,)
    with pytest.raises(ValueError, match=rf"u: expected shape \(\.\.\., {n}\)"):
        m.force(p, np.zeros((5, n + 1)))
    res = OptimalAllocator(m).solve_detailed(p, f)
    assert res.inputs.shape == (5, n) and res.extra["lambda"].shape == (5, 3)
    np.testing.assert_array_less(res.force_error, 1e-9)
    lan = LangevinAllocator(model_of(name, magnetization="langevin"))
    ul = lan.solve(p, f)
    assert ul.shape == (5, n)
    np.testing.assert_allclose(lan.model.force(p, ul), f, rtol=0, atol=1e-9 * 10e-12)
    tr = OptimalAllocator(m).tracker("warm")
    assert tr.solve(p[0], f[0]).shape == (n,)
    if n >= 6:
        assert ConstantConstraints(m).solve(p, f).shape == (5, n)
        assert ConstantConstraints(m).c0.shape == (n // 2,)
    else:
        with pytest.raises(ValueError, match="2 pole pairs give constant constraints of rank"):
            ConstantConstraints(m)


@pytest.mark.parametrize("name", sorted(N_OF))
def test_quadratic_form_matches_force(name):
    """F_k = uᵀM_k u (einsum over G_k) against the compiled J·B force kernel."""
    n = N_OF[name]
    m = model_of(name, frame="measurement")
    rng = np.random.default_rng(n)
    p = rng.uniform(-40e-6, 40e-6, (20, 3))
    u = rng.normal(size=(20, n))
    fq = np.einsum("na,nkab,nb->nk", u, m.quadratic_form(p), u)
    np.testing.assert_allclose(fq, m.force(p, u), rtol=1e-10, atol=1e-24)


@pytest.mark.parametrize("name", sorted(N_OF))
def test_single_coil_force_at_centre_analytic(name):
    """Coil 1 alone, nominal K_I, centre: B = −g I u₁/(4πρ²) and
    F = α (3 g² I²/(16π²ρ⁵)) (E − S/n) u₁ with S = Σ u_i u_iᵀ, g = N_c/ℜ_a
    (derived from Eq. 2.1 with Σ Φ_i = 0)."""
    n = N_OF[name]
    m = model_of(name)
    a = m.actuator
    g = a.turns / a.reluctance
    u1 = a.directions[0]
    s = a.directions.T @ a.directions
    i = np.zeros(n)
    i[0] = 1.0
    b = m.field(np.zeros(3), i)
    np.testing.assert_allclose(b, -g * u1 / (4 * np.pi * a.rho**2), rtol=1e-12)
    f_exp = (m.bead.susceptibility * 3 * g**2 / (16 * np.pi**2 * a.rho**5)
             * (u1 - s @ u1 / n))
    np.testing.assert_allclose(m.force(np.zeros(3), i), f_exp, rtol=1e-12, atol=1e-27)
    # the returned flux cancels at the centre (Σ u_i = 0), so every preset gives the
    # seed's |B| ≈ 109 G per ampere (docs/physics.md §5 magnitudes)
    assert np.linalg.norm(b) * 1e4 == pytest.approx(109.2, rel=2e-3)


def test_octupole_symmetry_of_the_optimum():
    """The cube's symmetry maps ±x, ±y, ±z (and the eight corners) onto each other, so
    the least |u| for 10 pN along each must agree."""
    al = OptimalAllocator(model_of("octupole"))
    axes = np.vstack([np.eye(3), -np.eye(3)]) * 10e-12
    corners = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
    corners = corners / np.sqrt(3.0) * 10e-12
    for dirs in (axes, corners):
        norms = np.linalg.norm(al.solve(np.zeros(3), dirs), axis=1)
        np.testing.assert_allclose(norms, norms[0], rtol=1e-9)
    # inversion p → −p swaps each antipodal pair (P1↔P2, …) and reverses the force:
    # u*(−p, −F) is u*(p, F) with the pairs swapped
    p, f = planar_cases(10, seed=3)
    u = al.solve(p, f)
    v = al.solve(-p, -f)
    swap = np.array([1, 0, 3, 2, 5, 4, 7, 6])
    same = np.minimum(np.max(np.abs(v - u[:, swap]), axis=1),
                      np.max(np.abs(v + u[:, swap]), axis=1))     # up to the ± branch
    np.testing.assert_array_less(same, 1e-9 * np.max(np.abs(u), axis=1))


def _slsqp_min_norm(m3, f, starts, rng):
    """Least |u|² with uᵀM_k u = F_k by multi-start SLSQP (scaled problem)."""
    sc = np.max(np.abs(m3))
    ms, d = m3 / sc, f / np.linalg.norm(f)
    n = ms.shape[1]
    best = np.inf
    for _ in range(starts):
        r = minimize(lambda u: u @ u, rng.normal(size=n), jac=lambda u: 2 * u,
                     constraints=[{"type": "eq",
                                   "fun": lambda u: np.einsum("a,kab,b->k", u, ms, u) - d,
                                   "jac": lambda u: 2 * np.einsum("kab,b->ka", ms, u)}],
                     method="SLSQP", options={"maxiter": 400, "ftol": 1e-15})
        if np.max(np.abs(np.einsum("a,kab,b->k", r.x, ms, r.x) - d)) < 1e-9:
            best = min(best, r.fun)
    return best * np.linalg.norm(f) / sc                               # |u|², A²


def test_octupole_allocator_is_the_global_minimum():
    m = model_of("octupole", frame="measurement")
    al = OptimalAllocator(m)
    p, f = planar_cases(8, seed=11, h=40e-6)
    res = al.solve_detailed(p, f)
    np.testing.assert_array_less(res.force_error, 1e-10)
    rng = np.random.default_rng(5)
    mq = m.quadratic_form(p)
    for k in range(len(p)):
        ref = _slsqp_min_norm(mq[k], f[k], 24, rng)
        got = float(res.inputs[k] @ res.inputs[k])
        assert got <= ref * (1 + 1e-7), (k, got, ref)       # never worse than any start
        assert got >= ref * (1 - 1e-3), (k, got, ref)       # SLSQP found the same optimum


def test_quadrupole_cannot_push_along_z():
    m = model_of("quadrupole")
    al = OptimalAllocator(m)
    # in its plane F_z = 0 for every current (mirror symmetry), so any z part is refused
    rng = np.random.default_rng(2)
    u = rng.normal(size=(50, 4))
    pin = np.column_stack([rng.uniform(-40e-6, 40e-6, (50, 2)), np.zeros(50)])
    np.testing.assert_array_equal(m.force(pin, u)[:, 2], 0.0)
    for f in ([0, 0, 10e-12], [10e-12, 0, 1e-13], [3e-12, -4e-12, -5e-12]):
        with pytest.raises(UnreachableForceError, match="not reachable with this 4-pole"):
            al.solve(np.zeros(3), f)
        with pytest.raises(ValueError, match="poles lie in one plane"):
            al.tracker().solve(np.array([20e-6, 0, 0]), np.asarray(f, dtype=float))
    # in-plane forces are exact; off the plane a force toward it is reachable
    p, f = planar_cases(6, seed=4, in_plane=True)
    np.testing.assert_array_less(al.solve_detailed(p, f).force_error, 1e-10)
    res = al.solve_detailed([0, 0, 10e-6], [0, 0, -1e-12])
    assert res.force_error.item() < 1e-10
    # the envelope along z is zero, in the plane it is finite
    env = force_envelope(al, np.zeros(3), [[1, 0, 0], [0, 0, 1], [1, 0, 1]])
    assert env[0] > 100e-12 and env[1] == 0.0 and env[2] == 0.0


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.slow
def test_octupole_compact_and_c_export(tmp_path):
    m = model_of("octupole")
    comp = CompactAllocator.fit(m, n_theta=5, n_phi=8, n_grid=4, flag_tolerance=None)
    assert comp.coef.shape[3] == 8 and comp.n_poles == 8
    p, f = planar_cases(500, seed=9, h=40e-6)
    u = comp.solve(p, f)
    assert u.shape == (500, 8)
    np.testing.assert_array_less(np.median(comp.force_errors(n=500)[1]), 0.5)
    loaded = CompactAllocator.load(comp.save(tmp_path / "oct"), model=m)
    np.testing.assert_array_equal(loaded.solve(p, f), u)
    with pytest.raises(ValueError, match="8-pole model"):
        CompactAllocator.load(tmp_path / "oct.npz", model=model_of("hexapole"))
    h, c = comp.to_c(tmp_path, name="oct")
    assert "#define OCT_N_INPUTS 8" in h.read_text()
    lib = tmp_path / "liboct.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Werror", "-pedantic", "-shared", "-fPIC",
                    "-o", str(lib), str(c), "-lm"], check=True, capture_output=True)
    so = ctypes.CDLL(str(lib))
    out = np.zeros((len(p), 8))
    dp = ctypes.POINTER(ctypes.c_double)
    bad = so.oct_solve_batch(len(p), np.ascontiguousarray(p).ctypes.data_as(dp),
                             np.ascontiguousarray(f).ctypes.data_as(dp), out.ctypes.data_as(dp),
                             None)
    assert bad == 0
    scale = np.max(np.abs(u), axis=1, keepdims=True)
    assert np.all(np.abs(out - u) <= 1e-9 * scale)


def test_octupole_constant_constraints_exact_at_centre():
    """Inversion swaps each opposite pair, so at the centre F is exactly bilinear in the
    pair sums and differences: the linearized allocation has no error there, and it
    never beats the optimum; off centre its error grows (the seed's baseline)."""
    m = model_of("octupole")
    cc, opt = ConstantConstraints(m), OptimalAllocator(m)
    rng = np.random.default_rng(8)
    d = rng.normal(size=(20, 3))
    f = 10e-12 * d / np.linalg.norm(d, axis=1, keepdims=True)
    res = cc.solve_detailed(np.zeros(3), f)
    np.testing.assert_array_less(res.force_error, 1e-12)
    np.testing.assert_allclose(res.inputs[:, 0::2] + res.inputs[:, 1::2],
                               np.broadcast_to(cc.c0, (20, 4)), rtol=1e-12)
    assert np.all(np.linalg.norm(res.inputs, axis=1)
                  >= np.linalg.norm(opt.solve(np.zeros(3), f), axis=1) * (1 - 1e-12))
    off = cc.solve_detailed([20e-6, 0, 0], f).force_error
    assert 1e-3 < np.max(off) < 0.2
    exact = ConstantConstraints(m, exact=True).solve_detailed([20e-6, 0, 0], f)
    np.testing.assert_array_less(exact.force_error, 1e-9)
