"""Joint Kalman force/drag estimator: recovery, online = batch, filterpy, bad input."""

import numpy as np
import pytest

from magprobe.constants import BOLTZMANN
from magprobe.estimation import JointEstimator, estimate_force_and_drag, simulate_trap
from magprobe.estimation import _kernel as kn
from magprobe.estimation.allan import allan_drag, residual_motion
from magprobe.estimation.joint import delay_samples, filter_setup
from magprobe.estimation.thermal import thermal_variance_drag

RATE = 1606.0
D = 3
G_WATER = 3.71e-8
NOISE = np.array([0.6e-9, 0.6e-9, 1.2e-9])


def _limit(g):
    return np.pi * g / (2 * (D + 0.5) / RATE)


@pytest.fixture(scope="module")
def step_run():
    """30 s, water, a 1 pN external step at 10 s on every axis, the seed's noise."""
    n = int(30 * RATE)
    fe = np.zeros((n, 3))
    fe[int(10 * RATE):] = 1e-12
    return simulate_trap(30.0, RATE, G_WATER, delay=D, noise=NOISE, external_force=fe,
                         stiffness=0.6 * _limit(G_WATER), seed=11)


def test_no_model_error_recovers_drag_and_a_1pN_step(step_run):
    run = step_run
    # start 30 % off: the filter has to find γ itself
    est = estimate_force_and_drag(run.position, run.model_force, RATE, D, drag=1.3 * G_WATER,
                                  noise=NOISE)
    late = est.window(12.0)
    drag_rel = est.drag[late].mean(axis=0) / G_WATER - 1
    assert np.all(np.abs(drag_rel) < 0.05), drag_rel
    step_err = est.force[late].mean(axis=0) - 1e-12
    assert np.all(np.abs(step_err) < 0.1e-12), step_err * 1e12
    before = est.window(5.0, 10.0)
    assert np.all(np.abs(est.force[before].mean(axis=0)) < 0.1e-12)
    assert est.force.shape == run.position.shape and est.drag.shape == run.position.shape


def test_online_equals_batch_with_dropped_frames(step_run):
    run = step_run
    x = run.position[:4000].copy()
    f = run.model_force[:4000]
    rng = np.random.default_rng(3)
    x[rng.random(x.shape[0]) < 0.05] = np.nan          # dropped frames
    x[100, 1] = np.nan                                  # one axis only
    est = JointEstimator(RATE, D, G_WATER, noise=NOISE, adaptive=0.9)
    online = np.array([est.update(x[k], f[k]).copy() for k in range(x.shape[0])])
    batch = estimate_force_and_drag(x, f, RATE, D, drag=G_WATER, noise=NOISE, adaptive=0.9)
    for name, col in (("force", kn.O_FORCE), ("drag", kn.O_DRAG), ("nis", kn.O_NIS),
                      ("force_var", kn.O_VFORCE), ("thermal_drag", kn.O_TDRAG)):
        a, b = online[:, :, col], getattr(batch, name)
        assert np.array_equal(np.isnan(a), np.isnan(b)), name
        ok = np.isfinite(a)
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-12, atol=0, err_msg=name)
    # a dropped frame and the sample after it get the time update only
    gaps = np.flatnonzero(np.isnan(x[:-1, 0]) & np.isfinite(x[1:, 0]))
    assert gaps.size > 10
    assert np.all(np.isnan(batch.nis[gaps, 0])) and np.all(np.isnan(batch.nis[gaps + 1, 0]))
    assert np.all(np.isfinite(batch.force))


def test_dropped_frames_still_converge(step_run):
    run = step_run
    x = run.position.copy()
    x[np.random.default_rng(5).random(x.shape[0]) < 0.1] = np.nan
    est = estimate_force_and_drag(x, run.model_force, RATE, D, drag=G_WATER, noise=NOISE)
    late = est.window(12.0)
    assert np.all(np.isfinite(est.force)) and np.all(np.isfinite(est.drag))
    assert np.all(np.abs(est.force[late].mean(axis=0) - 1e-12) < 0.1e-12)
    assert np.all(np.abs(est.drag[late].mean(axis=0) / G_WATER - 1) < 0.05)


def test_same_states_as_filterpy_kalman_filter(step_run):
    filterpy = pytest.importorskip("filterpy.kalman")
    run = step_run
    x = run.position[:3000, 0].copy()
    f = run.model_force[:3000, 0]
    x[[500, 501, 1700]] = np.nan
    beta = 0.5
    d, X, P, par, aux, st = filter_setup(RATE, D, G_WATER, n_axes=1, noise=NOISE[0],
                                         beta=beta)
    kf = filterpy.KalmanFilter(dim_x=3, dim_z=1)
    kf.x = X[0].copy()
    kf.P = P[0].copy()
    kf.F = np.array([[1 + beta, -beta, 0], [1, 0, 0], [0, 0, 1.0]])
    kf.Q = np.diag([st["q_E"][0], 0.0, st["q_theta"][0]])
    tau = 1 / RATE
    states = [kf.x.copy()]
    for k in range(1, x.size):
        kf.predict()
        j = k - 1 - d
        if j >= 0 and np.isfinite(x[k]) and np.isfinite(x[k - 1]):
            th = max(kf.x[2], par[0, kn.P_THFLOOR])
            kf.R = np.array([[par[0, kn.P_KT2] * th + par[0, kn.P_RN]]])
            kf.update(np.array([x[k] - x[k - 1]]), H=np.array([[1.0, 0.0, tau * f[j]]]))
        states.append(kf.x.copy())
    ref = np.array(states)
    est = estimate_force_and_drag(x, f, RATE, D, drag=G_WATER, noise=NOISE[0], beta=beta)
    ours_theta = 1 / est.drag
    ours_dxe = est.force * ours_theta * tau
    np.testing.assert_allclose(ours_theta, ref[:, 2], rtol=1e-10)
    scale = np.max(np.abs(ref[:, 0]))
    np.testing.assert_allclose(ours_dxe / scale, ref[:, 0] / scale, rtol=0, atol=1e-10)


def test_thermal_drag_matches_the_standalone_recursion_and_its_bias():
    g = 8.5e-6            # glycerol: thermal step ~ measurement noise
    out = {}
    for noise in (0.0, 0.6e-9):
        run = simulate_trap(12.0, RATE, g, delay=D, noise=noise, n_axes=1,
                            stiffness=0.6 * _limit(g), seed=21)
        x, f = run.position[:, 0], run.model_force[:, 0]
        est = estimate_force_and_drag(x, f, RATE, D, drag=g, noise=noise)
        r0 = 2 * BOLTZMANN * 295.0 / RATE / g + 2 * noise**2
        alone = thermal_variance_drag(est.innovation, RATE, initial_variance=r0)
        ok = np.isfinite(est.thermal_drag) & (np.arange(est.t.size) > 0)
        np.testing.assert_allclose(alone[ok], est.thermal_drag[ok], rtol=1e-10)
        late = est.window(4.0)
        out[noise] = (est.thermal_drag[late].mean() / g,
                      allan_drag(residual_motion(x, f, est.drag, RATE, D)[late],
                                 RATE).value / g,
                      est.drag[late].mean() / g)
    assert abs(out[0.0][0] - 1) < 0.05                     # unbiased without noise
    assert out[0.6e-9][0] < 0.7                            # biased low with it
    assert abs(out[0.6e-9][1] - 1) < 0.1                   # Allan separates the noise
    assert abs(out[0.6e-9][2] - 1) < 0.05                  # Kalman drag unbiased


def test_bad_input_raises_clear_errors():
    x = np.zeros((100, 3))
    f = np.zeros((100, 3))
    with pytest.raises(ValueError, match="model_forces: expected shape"):
        estimate_force_and_drag(x, f[:, :2], RATE, D, drag=G_WATER)
    bad = f.copy()
    bad[10, 1] = np.nan
    with pytest.raises(ValueError, match="model_forces: expected finite"):
        estimate_force_and_drag(x, bad, RATE, D, drag=G_WATER)
    with pytest.raises(ValueError, match="delay: expected a number of samples >= 0"):
        estimate_force_and_drag(x, f, RATE, -1, drag=G_WATER)
    with pytest.raises(TypeError, match="delay: expected a number of samples"):
        estimate_force_and_drag(x, f, RATE, "3", drag=G_WATER)
    with pytest.raises(ValueError, match="delay: expected the loop delay"):
        estimate_force_and_drag(x, f, RATE, None, drag=G_WATER)
    with pytest.raises(ValueError, match="drag: expected values > 0"):
        estimate_force_and_drag(x, f, RATE, D, drag=-1.0)
    with pytest.raises(ValueError, match="positions: expected shape"):
        estimate_force_and_drag(np.zeros((2, 2, 2)), np.zeros((2, 2, 2)), RATE, D, drag=1e-8)
    with pytest.raises(ValueError, match="positions: expected finite values or NaN"):
        estimate_force_and_drag(np.full((10, 3), np.inf), f[:10], RATE, D, drag=G_WATER)
    est = JointEstimator(RATE, D, G_WATER)
    with pytest.raises(ValueError, match=r"position: expected shape \(3,\)"):
        est.update(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="model_force: expected finite"):
        est.update(np.zeros(3), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="beta"):
        JointEstimator(RATE, D, G_WATER, beta=1.0)
    with pytest.raises(TypeError, match="model: expected a magprobe.ForceModel"):
        JointEstimator(RATE, D, G_WATER, model=object())


def test_delay_samples_from_a_psd_loop_delay():
    # τ_D = (c + 1/2 ZOH) samples → d = c; the twin's (3 + 1/2 exposure + 1/2 ZOH) → 3.5
    assert delay_samples(3.5 / RATE, RATE) == pytest.approx(3.0)
    assert delay_samples(4.0 / RATE, RATE) == pytest.approx(3.5)
    assert delay_samples(4.03 / RATE, RATE, integer=True) == 4
    assert delay_samples(0.0, RATE) == 0.0


def test_fractional_delay_matches_an_interpolated_model_force():
    """delay d + 1/2 is the integer-delay filter fed with (F[k] + F[k−1])/2."""
    run = simulate_trap(3.0, RATE, G_WATER, delay=D, noise=NOISE, seed=4)
    f = run.model_force
    half = f.copy()
    half[1:] = 0.5 * (f[1:] + f[:-1])
    x = run.position.copy()
    x[D + 1] = np.nan          # both filters then start updating at the same sample
    a = estimate_force_and_drag(x, f, RATE, D + 0.5, drag=G_WATER)
    b = estimate_force_and_drag(x, half, RATE, D, drag=G_WATER)
    k = D + 3
    np.testing.assert_allclose(a.force[k:], b.force[k:], rtol=1e-9, atol=1e-25)
    est = JointEstimator(RATE, D + 0.5, G_WATER)
    online = np.array([est.update(x[i], f[i])[:, kn.O_FORCE].copy()
                       for i in range(200)])
    np.testing.assert_allclose(online, a.force[:200], rtol=1e-12)


def test_result_report_json_and_figure(step_run, tmp_path):
    run = step_run
    est = estimate_force_and_drag(run.position[:3000], run.model_force[:3000], RATE, D,
                                  drag=G_WATER, noise=NOISE)
    assert "Joint Kalman" in est.report()
    text = est.to_json(tmp_path / "est.json")
    assert '"nis_in_band_fraction"' in text and (tmp_path / "est.json").is_file()
    fig = est.plot(true_force=run.external_force[:3000], true_drag=run.drag[:3000])
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "external force (pN)" in labels and "drag (N·s/m)" in labels
    assert fig.axes[-1].get_xlabel() == "time (s)"
