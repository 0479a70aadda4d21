"""Position-PSD fit and the delayed-loop theory (docs/physics.md §8, Eq. 3.8).

The recovery tests use two small seeded simulators written here, independent of the
fit's spectral formulas:

* ``simulate_camera_loop`` — the twin's loop: camera at rate 1/T averaging the true
  position over the last e·T of each period, frame delivered d periods later with white
  noise, force K_p(x_d − y) held for one period through a first-order amplifier
  (τ_a = 1/(2π·10 kHz)), bead integrated exactly (Brownian increment and its time
  integral drawn jointly, the amplifier transient integrated analytically).  Its "true"
  delay is τ_D = (d + e/2 + 1/2)T + τ_a.
* ``simulate_continuous`` — Eq. 3.8's delay equation γẋ = −K_p x(t − τ) + F_T on a fine
  grid (32 sub-steps per sample), point-sampled.
"""

from __future__ import annotations

import json
import math

import matplotlib
import numpy as np
import pytest
from numba import njit
from scipy import integrate

matplotlib.use("Agg")

from magprobe.calibration import (  # noqa: E402
    PSDFit,
    closed_loop_variance,
    fit_log_psd,
    fit_position_psd,
    optimal_trapping,
    psd_aliased,
    psd_continuous,
    psd_discrete,
)
from magprobe.calibration.psd import BOLTZMANN, U_OPTIMAL  # noqa: E402

KT = BOLTZMANN * 295.0
TAU_AMP = 1.0 / (2.0 * np.pi * 10e3)


# --------------------------------------------------------------------------- simulators


@njit(cache=True)
def _camera_loop(z, nz, k_p, drag, t, d, e, tau_a, kt):
    n = nz.shape[0]
    y = np.zeros(n)
    dcoef = kt / drag
    s2d = math.sqrt(2.0 * dcoef)
    x = 0.0
    a = 0.0
    h1 = (1.0 - e) * t
    h2 = e * t
    for j in range(n - 1):
        f_cmd = -k_p * y[j - d] if j - d >= 0 else 0.0
        # part 1 of period j (not exposed)
        if h1 > 0:
            ea = math.exp(-h1 / tau_a)
            x += (f_cmd * h1 + (a - f_cmd) * tau_a * (1.0 - ea)) / drag \
                + s2d * math.sqrt(h1) * z[j, 0]
            a = f_cmd + (a - f_cmd) * ea
        # part 2 (exposed): position and its time integral
        if h2 > 0:
            ea = math.exp(-h2 / tau_a)
            w = math.sqrt(h2) * z[j, 1]
            iw = 0.5 * h2 * w + math.sqrt(h2**3 / 12.0) * z[j, 2]
            integ = x * h2 + (f_cmd * h2 * h2 / 2.0
                              + (a - f_cmd) * tau_a * (h2 - tau_a * (1.0 - ea))) / drag \
                + s2d * iw
            x += (f_cmd * h2 + (a - f_cmd) * tau_a * (1.0 - ea)) / drag + s2d * w
            a = f_cmd + (a - f_cmd) * ea
            y[j + 1] = integ / h2 + nz[j + 1]
        else:
            y[j + 1] = x + nz[j + 1]
    return y


def simulate_camera_loop(k_p, drag, rate, duration, *, delay_frames=3, exposure=1.0,
                         noise=(0.6e-9, 0.6e-9, 1.2e-9), tau_amp=TAU_AMP, seed=0,
                         burn_in=2000):
    """Measured positions (n, n_axes) of the camera-rate P loop; see the module docstring."""
    rng = np.random.default_rng(seed)
    k_p = np.broadcast_to(np.asarray(k_p, float), np.shape(noise))
    drag = np.broadcast_to(np.asarray(drag, float), np.shape(noise))
    n = int(round(duration * rate)) + burn_in
    out = []
    for i, sig in enumerate(noise):
        z = rng.standard_normal((n, 3))
        nz = sig * rng.standard_normal(n)
        y = _camera_loop(z, nz, k_p[i], drag[i], 1.0 / rate, delay_frames, exposure,
                         tau_amp, KT)
        out.append(y[burn_in:])
    return np.stack(out, axis=1)


def camera_loop_delay(rate, delay_frames=3, exposure=1.0, tau_amp=TAU_AMP):
    """The twin's definition of the loop delay, s."""
    return (delay_frames + exposure / 2 + 0.5) / rate + tau_amp


@njit(cache=True)
def _dde(z, k_p, drag, dt, nd, sub, kt):
    n = z.shape[0]
    x = np.zeros(n + 1)
    s = math.sqrt(2.0 * kt / drag * dt)
    for i in range(n):
        xd = x[i - nd] if i - nd >= 0 else 0.0
        x[i + 1] = x[i] - k_p * xd * dt / drag + s * z[i]
    return x[sub::sub]


def simulate_continuous(k_p, drag, delay, rate, duration, *, sub=32, seed=0, burn_in=2000,
                        exposure=0.0):
    """Samples at ``rate`` of γẋ = −K_p x(t−τ) + F_T (fine-grid Euler, force held dt).

    ``exposure`` > 0 averages the fine grid over the last e·T of each period (a camera
    whose exposure does not feed back: the loop runs on the fine grid).

    The held force over dt adds dt/2 of delay, so the grid delay is τ − dt/2 (rounded to dt).
    """
    dt = 1.0 / (rate * sub)
    nd = int(round(delay / dt - 0.5))
    rng = np.random.default_rng(seed)
    n = (int(round(duration * rate)) + burn_in) * sub
    x = _dde(rng.standard_normal(n), k_p, drag, dt, nd, 1, KT)
    if exposure > 0:  # camera average over the last e·T of each period
        m = int(round(exposure * sub))
        x = x[: x.size // sub * sub].reshape(-1, sub)[:, sub - m:].mean(axis=1)
    else:
        x = x[sub - 1::sub]
    return x[burn_in:], (nd + 0.5) * dt


# --------------------------------------------------------------------------- theory


@pytest.mark.parametrize("u", [0.05, 0.4, U_OPTIMAL, 1.2, 1.5])
def test_variance_equals_integral_of_eq_3_8(u):
    gamma, tau = 3.71e-8, 2.9e-3
    k = u * gamma / tau
    num, _ = integrate.quad(lambda f: psd_continuous(f, k, gamma, tau), 0, np.inf,
                            limit=2000, epsabs=0, epsrel=1e-10)
    assert num == pytest.approx(closed_loop_variance(k, gamma, tau), rel=1e-6)


def test_variance_limits_and_instability():
    gamma, tau = 3.71e-8, 2.9e-3
    k = 1e-6
    assert closed_loop_variance(k, gamma, 0.0) == pytest.approx(KT / k, rel=1e-12)
    kmax = np.pi * gamma / (2 * tau)
    v = closed_loop_variance(np.array([0.99 * kmax, kmax, 1.5 * kmax]), gamma, tau)
    assert np.isfinite(v[0]) and np.all(np.isinf(v[1:]))
    with pytest.raises(ValueError, match="stiffness"):
        closed_loop_variance(-1.0, gamma, tau)
    with pytest.raises(ValueError, match="delay"):
        closed_loop_variance(k, gamma, [np.nan])


def test_optimal_trapping_matches_seed_and_numeric_minimum():
    # seed: 31.68 / 30.65 nm at 1606 Hz (τ_D = 2.9 ms), 51.97 nm at 200 Hz (τ_D = 12 ms)
    k1, s1 = optimal_trapping(3.71e-8, 2.9e-3)
    k2, s2 = optimal_trapping(5.51e-8, 12e-3)
    assert s1 == pytest.approx(31.2e-9, rel=0.01)
    assert s2 == pytest.approx(52.1e-9, rel=0.01)
    assert s1 == pytest.approx(31.68e-9, rel=0.03) and s2 == pytest.approx(51.97e-9, rel=0.01)
    assert U_OPTIMAL == pytest.approx(math.cos(U_OPTIMAL), abs=1e-14)
    # brute-force minimum of the variance over K_p
    ks = np.linspace(0.2, 1.5, 20001) * 3.71e-8 / 2.9e-3
    std = np.sqrt(closed_loop_variance(ks, 3.71e-8, 2.9e-3))
    assert std.min() == pytest.approx(s1, rel=1e-7)
    assert ks[np.argmin(std)] == pytest.approx(k1, rel=1e-3)


# --------------------------------------------------------------------------- models


def test_discrete_model_variance_matches_simulation_free_of_fitting():
    """Integral of the discrete-loop PSD equals the variance of the simulated loop.

    Statistical: 60 s, 3 axes; the sample variance of an AR-like series with ~10-sample
    correlation time has a relative standard error ~ 2 %, tolerance 6 %.
    """
    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate)
    k = U_OPTIMAL * gamma / tau
    y = simulate_camera_loop(k, gamma, rate, 60.0, seed=11, noise=(0.0, 0.0, 0.0))
    f = np.linspace(0, rate / 2, 20001)[1:]
    var_model = integrate.trapezoid(psd_discrete(f, k, gamma, tau, rate), f)
    assert np.var(y, axis=0) == pytest.approx(np.full(3, var_model), rel=0.06)


def test_discrete_model_tends_to_continuous_at_low_frequency():
    rate, gamma, k = 1606.0, 3.71e-8, 5e-6
    tau = 4.0 / rate
    f = np.array([0.5, 1.0, 2.0])
    sd = psd_discrete(f, k, gamma, tau, rate, exposure=1.0)
    sc = psd_continuous(f, k, gamma, tau)
    np.testing.assert_allclose(sd, sc, rtol=2e-3)


def test_aliased_model_sums_aliases():
    rate, gamma, k, tau = 1000.0, 3.71e-8, 5e-6, 2e-3
    f = np.array([10.0, 250.0, 499.0])
    brute = sum(psd_continuous(f + n * rate, k, gamma, tau) for n in range(-4000, 4001))
    np.testing.assert_allclose(psd_aliased(f, k, gamma, tau, rate), brute, rtol=1e-4)


# --------------------------------------------------------------------------- recovery


def _rel(q, true):
    return np.abs(np.asarray(q.value) - true) / true


def test_recovers_camera_loop_at_1606hz():
    """60 s of 1606 Hz camera-loop data: K_p, γ, τ_D within 3 % on every axis.

    Statistical: relative standard errors ≈ 1.0 % (K_p), 0.7 % (γ), 0.4 % (τ_D), so 3 %
    is a ≥ 3 σ bound (over 10 other seeds the largest error was 2.2 %).
    """
    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate)
    k = U_OPTIMAL * gamma / tau
    y = simulate_camera_loop(k, gamma, rate, 60.0, seed=1)
    fit = fit_position_psd(y, rate)
    assert isinstance(fit, PSDFit)
    assert np.all(_rel(fit.stiffness, k) < 0.03), fit.report()
    assert np.all(_rel(fit.drag, gamma) < 0.03), fit.report()
    assert np.all(_rel(fit.delay, tau) < 0.03), fit.report()
    # the standard errors are honest (errors within 4 σ) and the fit is good
    for q, true in ((fit.stiffness, k), (fit.drag, gamma), (fit.delay, tau)):
        assert np.all(np.abs(q.value - true) < 4 * q.stderr), fit.report()
    assert np.all(fit.p_value > 1e-3), fit.report()
    assert np.all(fit.noise.value < 5e-9)


def test_recovers_camera_loop_at_200hz():
    """200 Hz, d = 2, γ = 5.51e-8 N·s/m: 10 min of data (120 000 frames), within 3 %.

    Statistical: the relative standard error of K_p is ≈ 0.85 % for 10 min at 200 Hz
    (≈ 2.7 % for 1 min, too wide for a 3 % check), so 3 % is a 3.5 σ bound.
    """
    rate, gamma = 200.0, 5.51e-8
    tau = camera_loop_delay(rate, delay_frames=2)
    k = U_OPTIMAL * gamma / tau
    y = simulate_camera_loop(k, gamma, rate, 600.0, delay_frames=2, seed=2)
    fit = fit_position_psd(y, rate)
    assert np.all(_rel(fit.stiffness, k) < 0.03), fit.report()
    assert np.all(_rel(fit.drag, gamma) < 0.03), fit.report()
    assert np.all(_rel(fit.delay, tau) < 0.03), fit.report()


def test_partial_exposure_and_low_gain():
    """e = 0.4, K_p = 0.4γ/τ, 3 min: stderr ≈ 0.8 % (K_p), 3 % is a 3.7 σ bound."""
    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate, exposure=0.4)
    k = 0.4 * gamma / tau
    y = simulate_camera_loop(k, gamma, rate, 180.0, exposure=0.4, seed=3, noise=(1e-9,))
    fit = fit_position_psd(y[:, 0], rate, exposure=0.4)
    assert isinstance(fit.stiffness.value, float)
    assert _rel(fit.stiffness, k) < 0.03 and _rel(fit.drag, gamma) < 0.03
    assert _rel(fit.delay, tau) < 0.03, fit.report()


def test_noise_comparable_to_motion_and_fixed_drag():
    """Glycerol (γ = 8.5e-6 N·s/m): thermal spread ≈ 2 nm, noise 0.6–1.2 nm per frame.

    Statistical: relative standard errors ≈ 1.2 % (K_p, γ), 0.4 % (τ_D), 0.4 % (σ); 5 %
    bound on K_p, γ (> 4 σ), 3 % on τ_D and the noise.
    """
    rate, gamma = 1606.0, 8.5e-6
    tau = camera_loop_delay(rate)
    k = U_OPTIMAL * gamma / tau
    noise = np.array([0.6e-9, 0.6e-9, 1.2e-9])
    y = simulate_camera_loop(k, gamma, rate, 60.0, seed=7, noise=tuple(noise))
    fit = fit_position_psd(y, rate)
    assert np.all(_rel(fit.stiffness, k) < 0.05) and np.all(_rel(fit.drag, gamma) < 0.05)
    assert np.all(_rel(fit.delay, tau) < 0.03) and np.all(_rel(fit.noise, noise) < 0.03)
    fixed = fit_position_psd(y, rate, fixed={"drag": gamma})
    np.testing.assert_array_equal(fixed.drag.value, gamma)
    np.testing.assert_array_equal(fixed.drag.stderr, 0.0)
    assert np.all(fixed.stiffness.stderr < fit.stiffness.stderr)
    assert np.all(_rel(fixed.stiffness, k) < 0.03), fixed.report()
    with pytest.raises(ValueError, match="fixed"):
        fit_position_psd(y, rate, fixed={"mass": 1.0})
    with pytest.raises(ValueError, match="fixed"):
        fit_position_psd(y, rate, fixed={"drag": [1.0, 2.0]})


def test_recovers_continuous_model_data():
    """Point samples of Eq. 3.8's process, fitted with model="continuous", exposure=0.

    Statistical: stderr ≈ 0.9 % (K_p), 0.5 % (γ, τ_D); 3 % is a ≥ 3 σ bound.
    """
    rate, gamma = 1606.0, 3.71e-8
    k = 0.7 * gamma / 2.9e-3
    x, tau = simulate_continuous(k, gamma, 2.9e-3, rate, 60.0, seed=4)
    fit = fit_position_psd(x, rate, model="continuous", exposure=0.0, noise=0.0)
    assert _rel(fit.stiffness, k) < 0.03, fit.report()
    assert _rel(fit.drag, gamma) < 0.03, fit.report()
    assert _rel(fit.delay, tau) < 0.03, fit.report()
    assert fit.noise.value == 0.0 and fit.noise.stderr == 0.0


def test_recovers_continuous_model_data_with_exposure_blur():
    """Same process seen by a camera averaging over the whole period (sinc² blur).

    Statistical: stderr ≈ 1.05 % (K_p), 0.7 % (γ), 0.5 % (τ_D); 3 % is a ≥ 2.9 σ bound.
    """
    rate, gamma = 1606.0, 3.71e-8
    k = 0.7 * gamma / 2.9e-3
    x, tau = simulate_continuous(k, gamma, 2.9e-3, rate, 60.0, seed=9, exposure=1.0)
    fit = fit_position_psd(x, rate, model="continuous", exposure=1.0)
    for q, true in ((fit.stiffness, k), (fit.drag, gamma), (fit.delay, tau)):
        assert _rel(q, true) < 0.03, fit.report()
    assert fit.p_value > 1e-3
    # ignoring the blur biases the fit (γ by > 5 %)
    naive = fit_position_psd(x, rate, model="continuous", exposure=0.0)
    assert _rel(naive.drag, gamma) > 0.05, naive.report()


@pytest.mark.parametrize("rate, gamma, frames", [(1606.0, 3.71e-8, 3), (200.0, 5.51e-8, 2)])
def test_model_bias_on_the_expected_camera_loop_spectrum(rate, gamma, frames):
    """Why "discrete" is the default: systematic error of each model, free of noise.

    Both models are fitted to the exact expected spectrum of the camera loop (the
    discrete model at the true parameters; that this is the simulator's spectrum is
    checked by the recovery tests).  The discrete fit returns the truth to ~1e-6 (the
    model's bin averages are 6-node Gauss–Legendre means, the data's raw means); Eq. 3.8
    with aliasing and blur stays within 3 % but is biased (≈ 0.8 % in K_p at 1606 Hz,
    ≈ 2 % at 200 Hz), which would use up most of the 3 % budget.
    """
    from magprobe.calibration.psd_fit import _Binning, _fit_axis, _model_fn

    tau = camera_loop_delay(rate, frames)
    k = U_OPTIMAL * gamma / tau
    nper = 4096 if rate > 1000 else 512
    f = np.fft.rfftfreq(nper, 1 / rate)[1:-1]
    p = psd_discrete(f, k, gamma, tau, rate, exposure=1.0, noise=0.6e-9)
    binning = _Binning(f, f[1] - f[0], max(1, f.size // 256))
    errs = {}
    for model in ("discrete", "continuous"):
        fn = _model_fn(model, rate, 295.0, 1.0)
        (kk, g, t, _), *_ = _fit_axis(f, p, 20, binning, fn, rate, 295.0, {}, None)
        errs[model] = np.abs([kk / k - 1, g / gamma - 1, t / tau - 1])
    assert np.all(errs["discrete"] < 2e-5), errs  # Gauss–Legendre bin averages: ~1e-6
    assert np.all(errs["continuous"] < 0.03), errs
    assert errs["continuous"].max() > 10 * errs["discrete"].max() + 1e-3, errs


def test_excluded_structural_peak():
    """A 71 Hz vibration in the measurement spoils the fit unless its band is excluded.

    Statistical: stderr ≈ 1 % (K_p), 0.7 % (γ), 0.4 % (τ_D); 3 % is a ≥ 3 σ bound.
    """
    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate)
    k = U_OPTIMAL * gamma / tau
    y = simulate_camera_loop(k, gamma, rate, 60.0, seed=5, noise=(0.6e-9,))[:, 0]
    t = np.arange(y.size) / rate
    y = y + 15e-9 * np.sin(2 * np.pi * 71.0 * t)
    bad = fit_position_psd(y, rate)
    good = fit_position_psd(y, rate, exclude=[(69.0, 73.0)])
    assert bad.p_value < 1e-6
    assert good.p_value > 1e-3
    for q, true in ((good.stiffness, k), (good.drag, gamma), (good.delay, tau)):
        assert _rel(q, true) < 0.03, good.report()
    assert np.all((good.frequency < 69.0) | (good.frequency > 73.0))


def test_result_object_report_json_plot(tmp_path):
    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate)
    y = simulate_camera_loop(U_OPTIMAL * gamma / tau, gamma, rate, 20.0, seed=6)
    fit = fit_position_psd(y, rate, exclude=[(69, 73)])
    assert fit.stiffness.value.shape == (3,) and fit.stiffness.stderr.shape == (3,)
    assert fit.stiffness.unit == "N/m" and fit.drag.unit == "N*s/m" and fit.delay.unit == "s"
    text = fit.report()
    assert "stiffness" in text and "69–73 Hz" in text
    d = json.loads(fit.to_json(tmp_path / "fit.json"))
    assert d["delay"]["unit"] == "s" and len(d["stiffness"]["value"]) == 3
    assert json.loads((tmp_path / "fit.json").read_text()) == d
    full = fit.to_dict(spectrum=True)
    assert len(full["spectrum"]["psd"]) == 3 and np.shape(full["correlation"]) == (3, 4, 4)
    fig = fit.plot()
    assert len(fig.axes) == 3
    fig.savefig(tmp_path / "psd.png")


def test_bad_input():
    x = np.zeros(1000)
    with pytest.raises(ValueError, match="rate"):
        fit_position_psd(x, -1.0)
    with pytest.raises(ValueError, match="x"):
        fit_position_psd(np.r_[x, np.nan], 1000.0)
    with pytest.raises(ValueError, match="x"):
        fit_position_psd(np.zeros((10, 10, 3)), 1000.0)
    with pytest.raises(ValueError, match="model"):
        fit_position_psd(x, 1000.0, model="nope")
    with pytest.raises(ValueError, match="exposure"):
        fit_position_psd(x, 1000.0, exposure=2.0)
    with pytest.raises(ValueError, match="exclude"):
        fit_position_psd(x, 1000.0, exclude=[(10, 5)])
    with pytest.raises(ValueError, match="exclude"):
        fit_position_psd(x, 1000.0, exclude=[(1, 1000)])
    with pytest.raises(ValueError, match="noise"):
        fit_position_psd(x, 1000.0, noise="guess")


def test_fit_from_run_log(tmp_path):
    """The same fit through a RunLog file (positions relative to the set-point)."""
    from magprobe.io import RunLog

    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate)
    k = U_OPTIMAL * gamma / tau
    y = simulate_camera_loop(k, gamma, rate, 20.0, seed=8)
    n = y.shape[0]
    setpoint = np.array([1e-6, -2e-6, 5e-6])
    path = tmp_path / "trap.h5"
    direct = fit_position_psd(y, rate)
    # float64 log: the same numbers; fixed point (1e-11 m steps, the default): within
    # the 2e-5 that the rounding noise (q²/12 against the 0.6 nm camera noise) implies
    for quantize, rtol in ((False, 1e-6), (True, 2e-5)):
        with RunLog.create(path, fields=["time", "position_measured", "position_desired"],
                           attrs={"rate": rate}, quantize=quantize) as log:
            log.extend(time=np.arange(n) / rate, position_measured=y + setpoint,
                       position_desired=np.broadcast_to(setpoint, (n, 3)))
        data = RunLog.load(path)
        fit = fit_log_psd(data)
        np.testing.assert_allclose(fit.stiffness.value, direct.stiffness.value, rtol=rtol)
    half = fit_log_psd(data, start=0.0, stop=10.0)
    assert half.frequency.size < fit.frequency.size or half.bin_shape[0] < fit.bin_shape[0]
    data.data["position_measured"][100, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_log_psd(data)
    assert fit_log_psd(data, start=1.0).stiffness.value.shape == (3,)


@pytest.mark.parametrize("rate, gamma, frames", [(1606.0, 3.71e-8, 3), (200.0, 5.51e-8, 2)])
def test_camera_loop_optimum_close_to_eq_3_8_theory(rate, gamma, frames):
    """The sampled loop's best measured spread is within 3 % of the Eq. 3.8 optimum.

    Deterministic (integral of the exact discrete spectrum, minimized over K_p): the
    exposure-averaged frames read ≈ 1.8 % (1606 Hz) and ≈ 2.6 % (200 Hz) below
    √(k_BTτ(1 + sin u*)/(γu*²)), at a gain within 3 % of u*γ/τ_D.
    """
    from scipy import optimize

    tau = camera_loop_delay(rate, frames)
    f = np.linspace(0, rate / 2, 40001)[1:]
    k_opt, s_opt = optimal_trapping(gamma, tau)

    def std(k):
        return np.sqrt(integrate.trapezoid(psd_discrete(f, k, gamma, tau, rate), f))

    res = optimize.minimize_scalar(std, bounds=(0.5 * k_opt, 1.5 * k_opt), method="bounded",
                                   options={"xatol": 1e-4 * k_opt})
    assert res.fun == pytest.approx(s_opt, rel=0.03)
    assert res.x == pytest.approx(k_opt, rel=0.03)


@pytest.mark.slow
def test_recovery_over_many_seeds():
    """Acceptance margin: 10 seeds × 3 axes of 60 s at 1606 Hz, all within 3 %.

    Statistical: per-parameter stderr ≤ 1 %, so each of the 90 checks fails with
    probability ≲ 0.3 %; the largest error seen in development was 2.6 %.
    """
    rate, gamma = 1606.0, 3.71e-8
    tau = camera_loop_delay(rate)
    k = U_OPTIMAL * gamma / tau
    worst = 0.0
    for seed in range(100, 110):
        fit = fit_position_psd(simulate_camera_loop(k, gamma, rate, 60.0, seed=seed), rate)
        for q, true in ((fit.stiffness, k), (fit.drag, gamma), (fit.delay, tau)):
            worst = max(worst, float(np.max(_rel(q, true))))
    assert worst < 0.03


def test_psd_run_rejects_an_unknown_drive():
    from magprobe.experiments.psd_run import psd_calibration_run
    with pytest.raises(ValueError, match="drive"):
        psd_calibration_run(duration=1.0, drive="voltage")


@pytest.mark.slow
def test_psd_stiffness_after_the_degauss_current_vs_hall_drive():
    """From the default incomplete degauss (≈ 0.3 A of remanence as equivalent
    currents), a current-drive trap on the twin's own model (the reference "perfect"
    calibration: truth, tests only) delivers about half of the commanded stiffness on
    x and z (the remanent flux's cross terms with the coils' field are not in the
    model), while the same truth's Hall model on the Hall inner loop, which reads the
    flux, delivers it.  Measured (seed 7, 20 s, K_p 0.45 of the limit): never-magnetised
    poles 0.995, 0.995, 0.966; after the degauss, current drive 0.478, 0.642, 0.576,
    Hall drive 0.996, 0.963, 0.903 (z near the bound: the Hall-drive z stiffness reads
    0.90–0.94 of K_p also with calibrated models, unexplained)."""
    from magprobe.experiments.psd_run import psd_calibration_run
    from magprobe.experiments.twin_truth import twin_truth_settings
    from magprobe.twin import TwinConfig
    cfg = TwinConfig.seed_1606()
    st = twin_truth_settings(cfg)
    kw = dict(duration=20.0, seed=7, settings=st)
    fresh = psd_calibration_run(cfg, **kw)
    cur = psd_calibration_run(cfg, degauss=True, **kw)
    hall = psd_calibration_run(cfg, drive="hall", **kw)
    print("fresh", fresh.stiffness_ratio, "degaussed current", cur.stiffness_ratio,
          "degaussed hall", hall.stiffness_ratio)
    assert np.max(np.abs(cur.stiffness_ratio - 1)) > 0.25, cur.stiffness_ratio
    # x, y: within 5 % (stderr ≈ 2.5 %); z: the known, unexplained shortfall of the
    # vertical PSD stiffness (0.90–0.97 here) is bounded separately, not passed as "within"
    for run in (hall, fresh):
        assert np.max(np.abs(run.stiffness_ratio[:2] - 1)) < 0.05, run.stiffness_ratio
        assert 0.85 < run.stiffness_ratio[2] < 1.05, run.stiffness_ratio
