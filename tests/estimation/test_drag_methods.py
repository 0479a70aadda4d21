"""Allan variance, first-order bandwidth fit, NIS band and thermal limit: analytic checks."""

import numpy as np
import pytest

from magprobe.constants import BOLTZMANN
from magprobe.estimation.allan import allan_drag, allan_variance, residual_motion
from magprobe.estimation.offline import nis_band, nis_in_band_fraction
from magprobe.estimation.studies import first_order_bandwidth, thermal_limit
from magprobe.estimation.thermal import thermal_variance_drag


def test_allan_variance_limits():
    rng = np.random.default_rng(0)
    m = np.array([1, 4, 16, 64])
    white = rng.standard_normal(200_000)
    np.testing.assert_allclose(allan_variance(white, m) * m, 1.0, rtol=0.05)   # σ²/m
    walk = np.cumsum(rng.standard_normal(200_000))                             # D τ = 1/2
    np.testing.assert_allclose(allan_variance(walk, m), 0.5 * (2 * m**2 + 1) / (3 * m),
                               rtol=0.1)
    with pytest.raises(ValueError, match="m: expected window lengths"):
        allan_variance(white[:10], [5])


def test_allan_drag_separates_noise_from_diffusion():
    rate, g, kt = 1606.0, 8.5e-6, BOLTZMANN * 295.0
    rng = np.random.default_rng(1)
    n = 40_000
    x = np.cumsum(rng.standard_normal(n)) * np.sqrt(2 * kt / (g * rate))
    noisy = x + 0.6e-9 * rng.standard_normal(n)
    q = allan_drag(noisy, rate, max_window=64)
    assert abs(q.value / g - 1) < 0.1
    th = thermal_variance_drag(np.diff(noisy), rate, forgetting=0.999)
    assert th[n // 2:].mean() / g < 0.6        # the thermal variance is biased low


def test_residual_motion_removes_the_model_motion():
    rate, g, d = 1000.0, 1e-7, 2
    f = np.sin(np.arange(500) / 20.0) * 1e-12
    x = np.zeros(500)
    for k in range(1, 500):
        x[k] = x[k - 1] + (f[k - 1 - d] if k - 1 - d >= 0 else 0.0) / (g * rate)
    np.testing.assert_allclose(residual_motion(x, f, g, rate, d), 0.0, atol=1e-20)


def test_first_order_bandwidth_recovers_a_known_time_constant():
    t = np.arange(0, 4, 1e-3)
    tau = 0.05
    y = np.where(t > 1, 1 - np.exp(-(t - 1) / tau), 0.0) * 1e-12
    y = y + 1e-15 * np.random.default_rng(2).standard_normal(t.size)
    bw, fitted, se = first_order_bandwidth(t, y, 1.0, 1.0)
    assert fitted == pytest.approx(tau, rel=0.01)
    assert bw == pytest.approx(1 / (2 * np.pi * tau), rel=0.01) and se < 0.1


def test_nis_band_and_fraction_for_consistent_innovations():
    lo, hi = nis_band(100)
    assert lo < 1 < hi
    nis = np.random.default_rng(3).standard_normal((20_000, 2)) ** 2
    frac = nis_in_band_fraction(nis, window=100)
    assert np.all(np.abs(frac - 0.95) < 0.04)
    assert nis_in_band_fraction(4 * nis[:, 0], window=100) < 0.05


def test_thermal_limit_value():
    # √(4 k_B T γ B) for water at 4.4 Hz: ≈ 0.052 pN
    assert thermal_limit(3.71e-8, 4.4, 295.0) == pytest.approx(
        np.sqrt(4 * BOLTZMANN * 295.0 * 3.71e-8 * 4.4))
    assert 0.05e-12 < thermal_limit(3.71e-8, 4.4, 295.0) < 0.054e-12
