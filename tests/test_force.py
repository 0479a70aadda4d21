"""Field and force model: identities, limits, Jacobians, frames, magnitudes, bad input."""

import numpy as np
import pytest

import magprobe as mp
from magprobe import field as fk

RNG = np.random.default_rng(20261214)


def random_points(n, half=45e-6, rng=RNG):
    return rng.uniform(-half, half, size=(n, 3))


@pytest.fixture(scope="module")
def act():
    return mp.Actuator.hexapole()


@pytest.fixture(scope="module")
def lin(act):
    return mp.ForceModel(act, mp.Bead.m450())


@pytest.fixture(scope="module")
def lang(act):
    return mp.ForceModel(act, mp.Bead.m450(), magnetization="langevin")


def test_centre_magnitudes_coil1(lin):
    """Nominal K_I, b = 0, linear bead: 1 A in coil 1 -> |B(0)| ≈ 109 G, F ≈ +30 pN along x."""
    u = np.array([1.0, 0, 0, 0, 0, 0])
    b = lin.field(np.zeros(3), u)
    f = lin.force(np.zeros(3), u)
    assert np.linalg.norm(b) * 1e4 == pytest.approx(109.0, rel=0.01)
    assert f[0] * 1e12 == pytest.approx(30.0, rel=0.02)
    assert abs(f[1]) < 1e-20 and abs(f[2]) < 1e-20
    # the field points away from pole 1's positive charge, the force toward it
    assert b[0] < 0 < f[0]


@pytest.mark.parametrize("model_name", ["lin", "lang"])
def test_sign_symmetry(request, model_name):
    m = request.getfixturevalue(model_name)
    p = random_points(50)
    u = RNG.normal(size=(50, 6))
    np.testing.assert_allclose(m.force(p, -u), m.force(p, u), rtol=1e-12, atol=0)


def test_quadratic_scaling_linear(lin):
    p = random_points(50)
    u = RNG.normal(size=(50, 6))
    for s in (0.3, 2.0, 7.5):
        np.testing.assert_allclose(lin.force(p, s * u), s**2 * lin.force(p, u), rtol=1e-12)


def test_quadratic_form_matches_force(lin):
    p = random_points(40)
    u = RNG.normal(size=(40, 6))
    m = lin.quadratic_form(p)
    f = np.einsum("...i,...kij,...j->...k", u, m, u)
    np.testing.assert_allclose(f, lin.force(p, u), rtol=1e-10, atol=1e-24)
    np.testing.assert_allclose(m, np.swapaxes(m, -1, -2), rtol=1e-12, atol=1e-30)


def test_field_jacobian_symmetric_traceless(act):
    p = random_points(100)
    phi = RNG.normal(size=(100, 6)) * 1e-7
    j = fk.field_jacobian(p, act.charges, phi)
    scale = np.max(np.abs(j))
    np.testing.assert_allclose(j, np.swapaxes(j, -1, -2), atol=1e-12 * scale)
    np.testing.assert_allclose(np.trace(j, axis1=-2, axis2=-1), 0.0, atol=1e-12 * scale)


def test_field_hessian_matches_finite_difference(act):
    p = random_points(10)
    phi = RNG.normal(size=(10, 6)) * 1e-7
    h = fk.field_hessian(p, act.charges, phi)
    eps = 1e-8
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = eps
        fd = (fk.field_jacobian(p + dp, act.charges, phi)
              - fk.field_jacobian(p - dp, act.charges, phi)) / (2 * eps)
        np.testing.assert_allclose(h[..., k], fd, rtol=1e-6, atol=1e-9 * np.max(np.abs(h)))


def _fd(fun, x, eps):
    cols = []
    for k in range(x.shape[-1]):
        dx = np.zeros(x.shape[-1])
        dx[k] = eps
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("model_name", ["lin", "lang"])
@pytest.mark.parametrize("frame", ["actuation", "measurement"])
def test_jacobians_match_central_differences(request, model_name, frame):
    m = request.getfixturevalue(model_name).with_(frame=frame, gain=[1.0, 0.9, 1.2])
    p = random_points(8)
    u = RNG.normal(size=(8, 6)) * 1.5
    ju = m.input_jacobian(p, u)
    fdu = _fd(lambda x: m.force(p, x), u, 1e-6)
    np.testing.assert_allclose(ju, fdu, rtol=1e-6, atol=1e-6 * np.max(np.abs(ju)))
    jp = m.position_jacobian(p, u)
    fdp = _fd(lambda x: m.force(x, u), p, 1e-9)
    np.testing.assert_allclose(jp, fdp, rtol=1e-6, atol=1e-6 * np.max(np.abs(jp)))


def test_langevin_reduces_to_linear_at_small_field(lin, lang):
    # own generator: the draw must not depend on which tests ran before (pytest-xdist)
    rng = np.random.default_rng(112)
    p = rng.uniform(-40e-6, 40e-6, size=(20, 3))
    u = rng.normal(size=(20, 6)) * 1e-3          # |B| ~ 1e-5 T: a|B| ~ 2e-3
    np.testing.assert_allclose(lang.force(p, u), lin.force(p, u), rtol=1e-5)


def test_langevin_force_grows_linearly_in_field_at_saturation(lang):
    """At large a|B| the moment saturates: F = m_s ∇|B| is then linear in the input scale."""
    p = np.array([10e-6, -5e-6, 3e-6])
    u = np.array([1.0, -0.3, 0.4, 0.2, -0.6, 0.1])
    f1 = np.linalg.norm(lang.force(p, 40 * u))
    f2 = np.linalg.norm(lang.force(p, 80 * u))
    ratio = f2 / f1
    assert 1.9 < ratio < 2.1          # linear (2) rather than quadratic (4)
    # and F/(m_s |∇|B||) -> L(a|B|) -> 1
    b = lang.field(p, 80 * u)
    assert lang.bead.langevin_a * np.linalg.norm(b) > 30


def test_langevin_function_series_and_closed_form_agree():
    x = np.array([1e-6, 1e-3, 0.049, 0.051, 0.5, 5.0, 50.0])
    closed = 1 / np.tanh(x) - 1 / x
    np.testing.assert_allclose(fk.langevin(x[2:]), closed[2:], rtol=1e-12)
    np.testing.assert_allclose(fk.langevin(x[:2]), x[:2] / 3 - x[:2] ** 3 / 45, rtol=1e-12)
    # the slope helper against a finite difference of L(x)/x
    xs = np.array([0.02, 0.09, 0.11, 0.7, 3.0])
    h = 1e-3   # five-point stencil: truncation ~h⁴, rounding ~1e-13
    r = fk.langevin_ratio
    fd = (-r(xs + 2 * h) + 8 * r(xs + h) - 8 * r(xs - h) + r(xs - 2 * h)) / (12 * h) / xs
    np.testing.assert_allclose(fk.langevin_ratio_slope(xs), fd, rtol=1e-6)


def test_compiled_force_equals_numpy(act, lin, lang):
    """ForceModel.force runs the compiled kernel; the NumPy kernel is its plain twin."""
    p = random_points(200)
    u = RNG.normal(size=(200, 6))
    phi = lin.flux(u)
    bd = lin.bead
    for lg, m in ((False, lin), (True, lang)):
        f_np = fk.force_from_flux(p, act.charges, phi, bd.susceptibility,
                                  bd.saturation_moment, bd.langevin_a, lg)
        scale = np.max(np.abs(f_np))
        np.testing.assert_allclose(m.force(p, u), f_np, rtol=1e-12, atol=1e-13 * scale)
    # broadcasting over leading axes: one position, many inputs
    f_b = lin.force(p[0], u[:7])
    np.testing.assert_allclose(f_b, lin.force(np.tile(p[0], (7, 1)), u[:7]), rtol=1e-14)
    assert lin.force(p[0], u[0]).shape == (3,)


def test_hall_model_equals_current_model(act):
    cur = mp.ForceModel(act, mp.Bead.m450(), inputs="current")
    hall = mp.ForceModel(act, mp.Bead.m450(), inputs="hall")
    p = random_points(30)
    i = RNG.normal(size=(30, 6))
    v_h = cur.flux(i) / act.hall_gains                # V_H = Φ/d_H
    np.testing.assert_allclose(hall.force(p, v_h), cur.force(p, i), rtol=1e-12)
    np.testing.assert_allclose(hall.field(p, v_h), cur.field(p, i), rtol=1e-12)


def test_frame_rotation_round_trip(act, lin):
    r = act.rotation
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # z_m (optical axis) points at the upper poles P2, P4, P5
    zm = r[2]
    assert np.all(act.directions[[1, 3, 4]] @ zm > 0)
    assert np.all(act.directions[[0, 2, 5]] @ zm < 0)
    v = RNG.normal(size=(10, 3))
    np.testing.assert_allclose(act.to_actuation(act.to_measurement(v)), v, atol=1e-15)
    mm = lin.with_(frame="measurement")
    pa = random_points(10)
    u = RNG.normal(size=(10, 6))
    np.testing.assert_allclose(mm.force(act.to_measurement(pa), u),
                               act.to_measurement(lin.force(pa, u)), rtol=1e-12, atol=1e-25)
    qa = lin.quadratic_form(pa)
    qm = mm.quadratic_form(act.to_measurement(pa))
    np.testing.assert_allclose(qm, np.einsum("lk,...kab->...lab", r, qa), atol=1e-22)


def test_gain_vector_scales_axes(lin):
    p = random_points(5)
    u = RNG.normal(size=(5, 6))
    g = np.array([0.5, 2.0, 1.5])
    np.testing.assert_allclose(lin.with_(gain=g).force(p, u), lin.force(p, u) * g, rtol=1e-14)


def test_parameter_vector_round_trip(lin):
    pv = lin.parameters()
    assert len(pv.names) == 3 + 36 + 18
    vals = pv.values.copy()
    vals[pv.names.index("gain_y")] = 1.3
    vals[pv.names.index("b[0,1]")] = 4e-6
    m2 = lin.with_parameters(pv.names, vals)
    assert m2.gain[1] == 1.3
    assert m2.actuator.bias[0, 1] == 4e-6
    np.testing.assert_allclose(m2.parameters().values, vals)
    with pytest.raises(ValueError, match="unknown parameter"):
        lin.with_parameters(["nope"], [1.0])
    with pytest.raises(ValueError, match="values"):
        lin.with_parameters(pv.names, vals[:-1])
    with pytest.raises(ValueError, match="finite"):
        lin.with_parameters(["gain_x"], [np.nan])


def test_bias_moves_charges(act):
    b = np.zeros((6, 3))
    b[0] = [0, 20e-6, 0]
    a2 = act.replace(bias=b)
    np.testing.assert_allclose(a2.charges[0], [900e-6, 20e-6, 0])
    m = mp.ForceModel(a2)
    f = m.force(np.zeros(3), np.array([1.0, 0, 0, 0, 0, 0]))
    assert f[1] > 0            # the bead is pulled toward the displaced charge


def test_bad_input_raises(lin):
    u = np.ones(6)
    with pytest.raises(ValueError, match=r"p: expected shape \(\.\.\., 3\)"):
        lin.force(np.zeros(2), u)
    with pytest.raises(ValueError, match=r"u: expected shape \(\.\.\., 6\)"):
        lin.force(np.zeros(3), np.ones(5))
    with pytest.raises(ValueError, match="p: expected finite"):
        lin.force([np.nan, 0, 0], u)
    with pytest.raises(ValueError, match="u: expected finite"):
        lin.force(np.zeros(3), [np.inf, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="valid region"):
        lin.force([0.8 * 900e-6, 0, 0], u)          # within the margin of charge 1
    with pytest.raises(TypeError, match="p: expected a numeric array"):
        lin.force("origin", u)
    with pytest.raises(ValueError, match="inputs"):
        mp.ForceModel(lin.actuator, inputs="voltage")
    with pytest.raises(ValueError, match="magnetization"):
        mp.ForceModel(lin.actuator, magnetization="cubic")
    with pytest.raises(ValueError, match="gain"):
        mp.ForceModel(lin.actuator, gain=[1.0, 2.0])
    with pytest.raises(TypeError, match="actuator"):
        mp.ForceModel("hexapole")


@pytest.mark.parametrize("frame", ["actuation", "measurement"])
@pytest.mark.parametrize("magnetization", ["linear", "langevin"])
def test_single_point_fast_path_same_bits_as_batch(act, frame, magnetization):
    """One float64 point takes the cheap path (ForceModel._force_one); it must give the
    general path's bits for the same point (list input goes the general way), agree with
    a batch evaluation (BLAS rounds a (k, 3) product differently: 1e-12) and raise the
    same errors."""
    model = mp.ForceModel(act, mp.Bead.m450(), magnetization=magnetization, frame=frame,
                          gain=[1.0, 1.1, 0.9])
    rng = np.random.default_rng(7)
    p = random_points(200, rng=rng)
    u = rng.normal(0.0, 1.5, size=(200, 6))
    batch = model.force(p, u)
    one = np.array([model.force(p[k], u[k]) for k in range(200)])
    general = np.array([model.force(list(p[k]), list(u[k])) for k in range(200)])
    np.testing.assert_array_equal(one, general)
    np.testing.assert_allclose(one, batch, rtol=1e-12, atol=1e-12 * np.abs(batch).max())
    strided = np.asfortranarray(p)[5]               # a non-contiguous (3,) view
    np.testing.assert_array_equal(model.force(strided, u[5]), general[5])
    with pytest.raises(ValueError, match="p: expected finite"):
        model.force(np.array([np.nan, 0.0, 0.0]), u[0])
    with pytest.raises(ValueError, match="u: expected finite"):
        model.force(p[0], np.full(6, np.inf))
    with pytest.raises(ValueError, match="valid region"):
        model.force(np.array([0.8 * 900e-6, 0.0, 0.0]), u[0])
