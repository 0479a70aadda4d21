"""Force-model calibration: exact recovery on noise-free synthetic data, analytic vs
numerical Jacobians, the linear-solve start, JSON round trip, prediction."""

import functools
import json

import numpy as np
import pytest

import magprobe as mp
from magprobe.actuator import MEASURED_FLUX_MATRIX, parametric_flux_matrix
from magprobe.calibration.forcefit import ForceModelFit, make_variant
from magprobe.calibration.synthetic import sinusoid_inputs, synthetic_recording
from magprobe.twin.config import DEFAULT_TRUE_BIAS

#: the transverse bias components (the twin's bias has none along the pole axes)
BIAS = {f"b[{i},{j}]": DEFAULT_TRUE_BIAS[i, j] for i in range(6) for j in range(3)
        if j != i // 2}
RATE = 50.0                        # Hz: the bilinear filters stay exact at any rate
DRAG = 8.5e-6                      # glycerol, N·s/m
HALL_TRUE = np.array([1.3e-7, 1.5e-7, 1.4e-7, 1.6e-7, 1.45e-7, 1.35e-7])


def _truth(name):
    """(true model, input amplitude, expected parameter values) for a variant."""
    bead = mp.Bead.m450()
    if name == "current-nominal":
        act = mp.Actuator.hexapole()
        return mp.ForceModel(act, bead, frame="measurement", gain=[1.3, 0.8, 1.1]), 1.0, \
            {"gain_x": 1.3, "gain_y": 0.8, "gain_z": 1.1}
    if name == "current-measured":
        act = mp.Actuator.hexapole(flux_matrix="measured")
        return mp.ForceModel(act, bead, frame="measurement", gain=[0.7, 1.2, 0.9]), 1.0, \
            {"gain_x": 0.7, "gain_y": 1.2, "gain_z": 0.9}
    if name == "current-scaled":
        k = MEASURED_FLUX_MATRIX.copy()
        k[[0, 2, 5]] *= 1.2
        act = mp.Actuator.hexapole(flux_matrix=k)
        return mp.ForceModel(act, bead, frame="measurement", gain=[1.3, 0.8, 1.1]), 1.0, \
            {"gain_x": 1.3, "gain_y": 0.8, "gain_z": 1.1, "c": 1.2}
    if name.startswith("current-parametric"):
        # "current-parametric": δ at the gauge δ ≡ 0 (exact model); "…-offgauge": δ = 0.02
        delta = 0.02 if name.endswith("offgauge") else 0.0
        kk = [0.6, 0.93, 0.63, 0.9, 0.9, 0.61]
        act = mp.Actuator.hexapole(flux_matrix=parametric_flux_matrix(kk, 0.15, 0.07, delta),
                                   bias=DEFAULT_TRUE_BIAS)
        exp = {f"k[{i}]": v for i, v in enumerate(kk)} | {"m": 0.15, "s": 0.07}
        exp |= BIAS
        return mp.ForceModel(act, bead, frame="measurement"), 1.0, exp
    act = mp.Actuator.hexapole(hall_gains=HALL_TRUE, bias=DEFAULT_TRUE_BIAS)
    r = HALL_TRUE[0] / mp.Actuator.hexapole().hall_gains[0]     # d_H1 fixed at nominal
    exp = {f"d_H[{i}]": HALL_TRUE[i] / r for i in range(1, 6)}
    exp |= BIAS
    if name == "hall":
        return mp.ForceModel(act, bead, inputs="hall", frame="measurement"), 0.5, \
            exp | {"gain": r**2}
    true_bead = mp.Bead.m450_recalibrated()
    exp |= {"gain": r * true_bead.saturation_moment / bead.saturation_moment,
            "a": true_bead.langevin_a * r}
    return mp.ForceModel(act, true_bead, inputs="hall", magnetization="langevin",
                         frame="measurement"), 1.5, exp


@functools.lru_cache(maxsize=None)
def _recording(name, seconds=10.0, seed=1):
    true, amp, exp = _truth(name)
    u = sinusoid_inputs(int(seconds * RATE), RATE, amp, seed=seed)
    return synthetic_recording(true, u, DRAG, RATE), exp, true


@pytest.mark.parametrize("name", mp.calibration.VARIANTS)
def test_exact_recovery_on_noise_free_synthetic_data(name):
    # current-parametric: with the gauge δ = δ₀ fixed the fit is identifiable (before the
    # gauge, K + c·11ᵀ left it ill-conditioned)
    rec, exp, _ = _recording(name)
    fit = mp.fit_force_model(rec, name, drag=DRAG)
    assert fit.success
    assert set(fit.params) == set(exp)
    for k, v in exp.items():
        tol = 1e-12 if k.startswith("b[") else 1e-7 * abs(v)      # b in m, others relative
        assert abs(float(fit.params[k].value) - v) <= tol, (k, fit.params[k], v)
    # noise-free data with the true model structure: the residual is numerical only
    assert fit.error_per_point < 1e-4 * np.sqrt(np.mean(fit.measured**2))


def test_parametric_gauge_recovers_the_gauge_invariant_combinations():
    """Truth δ = 0.02 ≠ 0 (the gauge): the fit returns the same K_I moved along K + c·11ᵀ with
    c = δ (k_i + c, m − c, s − c), within the common mode's weak O(|p|²/ρ²)
    signature; stated tolerances 2e-3 on the K_I parameters (absolute, against
    values 0.07–0.93) and 0.2 µm on the bias; the force fit stays within 1e-3 of the rms
    force.  The condition number is what the gauge buys (the un-gauged 9-parameter fit
    was singular along the common mode)."""
    rec, exp, _ = _recording("current-parametric-offgauge")
    fit = mp.fit_force_model(rec, "current-parametric", drag=DRAG)
    assert fit.success
    c = 0.02
    assert set(fit.params) == set(exp)
    for k, v in exp.items():
        if k.startswith("b["):
            assert abs(float(fit.params[k].value) - v) <= 0.2e-6, (k, fit.params[k], v)
        else:
            shift = c if k.startswith("k[") else -c
            assert abs(float(fit.params[k].value) - (v + shift)) <= 2e-3, (k, fit.params[k])
    assert fit.error_per_point < 1e-3 * np.sqrt(np.mean(fit.measured**2))
    # identifiable: the scaled Jacobian's condition stays finite and moderate (3.9e3
    # measured) where the un-gauged fit was singular along the common mode
    assert fit.condition < 1e5, fit.condition


def test_nominal_model_on_measured_truth_leaves_an_error():
    rec, _, _ = _recording("current-measured")
    nominal = mp.fit_force_model(rec, "current-nominal", drag=DRAG)
    measured = mp.fit_force_model(rec, "current-measured", drag=DRAG)
    assert nominal.error_per_point > 1e3 * measured.error_per_point
    assert nominal.normality["statistic"] > 0


@pytest.mark.parametrize("name, bias", [("current-scaled", None),
                                        ("current-parametric", "transverse"),
                                        ("hall-langevin", "full")])
def test_analytic_jacobian_matches_central_differences(name, bias):
    rng = np.random.default_rng(4)
    var = make_variant(name, fit_bias=bias)
    theta = var.scale * (1 + 0.2 * rng.uniform(-1, 1, var.scale.size))
    theta[var.scale == 1e-6] = rng.normal(0, 2e-6, np.count_nonzero(var.scale == 1e-6))
    pm = rng.uniform(-40e-6, 40e-6, (7, 3))
    pa = pm @ var.actuator.rotation
    u = rng.uniform(-1.5, 1.5, (7, 6))
    _, jac = var.evaluate(theta, pa, u)
    num = np.empty_like(jac)
    for j in range(theta.size):
        h = 1e-6 * var.scale[j]
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        num[:, :, j] = (var.evaluate(tp, pa, u, False)[0] - var.evaluate(tm, pa, u, False)[0]) \
            / (2 * h)
    scale = np.max(np.abs(num), axis=(0, 1)) + 1e-300
    assert np.max(np.abs(jac - num) / scale) < 1e-6


def test_forward_model_of_the_variant_equals_forcemodel():
    rng = np.random.default_rng(2)
    var = make_variant("hall-langevin")
    theta = var.scale * (1 + 0.1 * rng.uniform(-1, 1, var.scale.size))
    theta[var.scale == 1e-6] = rng.normal(0, 2e-6, 12)
    pm = rng.uniform(-40e-6, 40e-6, (5, 3))
    u = rng.uniform(-2, 2, (5, 6))
    f, _ = var.evaluate(theta, pm @ var.actuator.rotation, u, False)
    np.testing.assert_allclose(f, var.model(theta).force(pm, u), rtol=1e-10, atol=1e-25)


def test_numerical_jacobian_fit_agrees_with_analytic():
    rec, _, true = _recording("current-scaled", seconds=8.0)
    noisy = mp.Recording.from_arrays(
        rec.time, rec.position + np.random.default_rng(0).normal(0, 2e-9, rec.position.shape),
        rec.currents)
    a = mp.fit_force_model(noisy, "current-scaled", drag=DRAG)
    n = mp.fit_force_model(noisy, "current-scaled", drag=DRAG, jac="3-point")
    np.testing.assert_allclose(a.values(), n.values(), rtol=1e-6)
    assert a.error_per_point > 0


def test_start_is_the_linear_solve_and_gain_fits_are_exact_in_one_step():
    rec, exp, _ = _recording("current-measured", seconds=6.0)
    fit = mp.fit_force_model(rec, "current-measured", drag=DRAG)
    for k, v in exp.items():
        assert fit.start[k] == pytest.approx(v, rel=1e-9)


def test_json_round_trip_and_prediction(tmp_path):
    rec, _, true = _recording("hall", seconds=8.0)
    fit = mp.fit_force_model(rec, "hall", drag=DRAG)
    path = tmp_path / "fit.json"
    fit.to_json(path)
    back = ForceModelFit.from_dict(json.loads(path.read_text()))
    assert back.params.keys() == fit.params.keys()
    assert back.error_per_point == fit.error_per_point
    p = np.array([[10e-6, -5e-6, 3e-6]])
    u = np.array([[0.3, -0.2, 0.1, 0.4, -0.5, 0.2]])
    np.testing.assert_allclose(back.model.force(p, u), true.force(p, u), rtol=1e-6)
    other, _, _ = _recording("hall", seconds=8.0, seed=7)
    pred = back.predict(other)
    assert pred.error_per_point < 1e-4 * np.sqrt(np.mean(pred.measured**2))
    assert "error per point" in fit.report() and "d_H[1]" in fit.report()


def test_plot_returns_a_figure():
    rec, _, _ = _recording("current-nominal", seconds=5.0)
    fig = mp.fit_force_model(rec, "current-nominal", drag=DRAG).plot()
    assert type(fig).__name__ == "Figure"
    assert "pN" in fig.axes[0].get_ylabel()


def test_bad_arguments():
    rec, _, _ = _recording("current-nominal", seconds=4.0)
    with pytest.raises(ValueError, match="model"):
        mp.fit_force_model(rec, "current-magic", drag=DRAG)
    with pytest.raises(ValueError, match="drag"):
        mp.fit_force_model(rec, "current-nominal", drag=-1.0)
    with pytest.raises(ValueError, match="Hall"):
        mp.fit_force_model(mp.Recording.from_arrays(rec.time, rec.position, rec.currents),
                           "hall", drag=DRAG)
    with pytest.raises(ValueError, match="fit_bias"):
        mp.fit_force_model(rec, "current-nominal", drag=DRAG, fit_bias=True)
    with pytest.raises(ValueError, match="settle"):
        mp.fit_force_model(rec, "current-nominal", drag=DRAG, settle=10.0)


def test_evaluate_force_model_matches_the_fit_and_the_truth():
    rec, _, true = _recording("current-nominal")
    fit = mp.fit_force_model(rec, "current-nominal", drag=DRAG)
    same = mp.calibration.evaluate_force_model(rec, fit.model, drag=DRAG)
    assert same.error_per_point == pytest.approx(fit.error_per_point, rel=1e-9)
    exact = mp.calibration.evaluate_force_model(rec, true, drag=DRAG)
    assert exact.error_per_point < 1e-4 * np.sqrt(np.mean(exact.measured**2))
    with pytest.raises(ValueError, match="frame"):
        mp.calibration.evaluate_force_model(rec, mp.ForceModel(mp.Actuator.hexapole()),
                                            drag=DRAG)


def test_hessian_contraction_equals_the_field_kernel():
    from magprobe import field as fk
    from magprobe.calibration.forcefit import _hessian_dot
    rng = np.random.default_rng(5)
    p = rng.uniform(-50e-6, 50e-6, (4, 3))
    c = mp.Actuator.hexapole(bias=DEFAULT_TRUE_BIAS).charges
    b = rng.normal(0, 1e-2, (4, 3))
    ref = np.einsum("nakli,na->nkil", fk.distribution_hessian(p, c), b)
    np.testing.assert_allclose(_hessian_dot(p, c, b), ref, rtol=1e-12, atol=0)


def test_fixed_geometry_cache_gives_the_same_fit(monkeypatch):
    """A variant without bias parameters (current-scaled; hall with fit_bias=False)
    reuses its field geometry across iterations: the problem's cache fills, and the
    fit is bit-identical to computing the geometry per θ."""
    from magprobe.calibration import forcefit as ff
    rec = _recording("hall", seconds=3.0)[0]
    problems = []

    class Recorded(ff._Problem):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            problems.append(self)

    monkeypatch.setattr(ff, "_Problem", Recorded)
    cases = {"current-scaled": {}, "hall": {"fit_bias": False}}
    cached = {}
    for n, kw in cases.items():
        cached[n] = mp.fit_force_model(rec, n, drag=DRAG, **kw)
        assert problems[-1].variant.n_bias == 0, n
        assert problems[-1]._geometry, n                 # the cache was used
    monkeypatch.setattr(ff.Variant, "geometry", lambda self, pa: None)
    for n, fit in cached.items():
        ref = mp.fit_force_model(rec, n, drag=DRAG, **cases[n])
        assert all(g is None for g in problems[-1]._geometry.values()), n   # not used
        assert fit.error_per_point == ref.error_per_point
        assert {k: getattr(v, "value", v) for k, v in fit.params.items()} == \
            {k: getattr(v, "value", v) for k, v in ref.params.items()}
