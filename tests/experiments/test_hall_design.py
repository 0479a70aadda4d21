"""Hall inner loop designed on an identified plant: FOPDT identification on the twin,
SIMC PI rule."""

import numpy as np
import pytest

from magprobe.experiments.hall import HallPlantModel, design_hall_pi, identify_hall_plant
from magprobe.twin import TwinConfig
from magprobe.twin.electronics import hall_loop_gain


def test_identification_recovers_the_known_plant():
    """Without hysteresis the current → Hall path is the 10 kHz amplifier (τ_a = 15.9 µs)
    behind a 100 kHz sensor (1.6 µs) with gain T_ii/d_H: the fit recovers the gain to
    0.3 %, τ to 5 % of τ_a, a dead time below one inner period, and a residual at the
    Hall noise (1 mV)."""
    cfg = TwinConfig.seed_1606(hysteresis=False)
    m = identify_hall_plant(cfg, duration=1e-3, seed=3)
    np.testing.assert_allclose(m.gain, hall_loop_gain(cfg.actuator), rtol=3e-3)
    np.testing.assert_allclose(m.time_constant, 1 / (2 * np.pi * cfg.amplifier_bandwidth),
                               rtol=0.05)
    assert np.all(m.dead_time < cfg.inner_period)
    np.testing.assert_allclose(m.rms_residual, cfg.hall_noise, rtol=0.25)


def test_simc_rule():
    m = HallPlantModel(gain=np.array([0.5, -2.0]), time_constant=np.array([40e-6, 1e-3]),
                       dead_time=np.array([5e-6, 20e-6]), rms_residual=np.zeros(2),
                       sample_period=10e-6)
    kp, ki = design_hall_pi(m)
    theta = np.array([15e-6, 30e-6])
    np.testing.assert_allclose(kp, m.time_constant / (np.abs(m.gain) * 2 * theta))
    np.testing.assert_allclose(ki, kp / np.minimum(m.time_constant, 8 * theta))
    kp2, _ = design_hall_pi(m, tau_c=1e-4)
    assert np.all(kp2 < kp)
    with pytest.raises(ValueError, match="tau_c"):
        design_hall_pi(m, tau_c=-1.0)
