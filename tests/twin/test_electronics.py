"""Amplifiers, Hall sensors, measurement coils and the Hall drive of the twin."""

import math

import numpy as np
import pytest

from magprobe.twin import Twin, TwinConfig
from magprobe.twin.electronics import cascade_end, default_hall_gains, pi_step


def test_amplifier_first_order_and_saturation():
    cfg = TwinConfig.seed_1606(hysteresis=False, magnetization_lag=0.0)
    plant = Twin(cfg, seed=1)
    tau = 1 / (2 * np.pi * cfg.amplifier_bandwidth)
    n = int(round(tau / plant.inner_period))
    plant.apply([1.0, 0, 0, 0, 0, 0])
    plant.advance_steps(n)
    expected = 1 - math.exp(-n * plant.inner_period / tau)
    assert plant.measure().currents[0] == pytest.approx(expected, rel=1e-12)
    plant.apply([5.0, -7.0, 0, 0, 0, 0])              # beyond ±3 A: saturates
    plant.advance_steps(200)
    np.testing.assert_allclose(plant.measure().currents[:2], [3.0, -3.0], rtol=1e-6)


def test_dac_quantization():
    plant = Twin(TwinConfig.seed_1606(mode="fast", dac_bits=8), seed=1)
    step = 2 * 3.0 / 256
    plant.apply([0.1234, -0.5, 0.0101, 0, 0, 0])
    plant.advance(20 * plant.camera_period)
    cur = plant.measure().currents
    np.testing.assert_allclose(cur / step, np.round(cur / step), atol=1e-6)
    assert cur[0] == pytest.approx(round(0.1234 / step) * step, rel=1e-9)


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_hall_reading_proportional_to_flux(mode):
    """V_H − offset = Φ/d_H within the Hall noise (σ = 1 mV; 4σ bound per sample)."""
    cfg = TwinConfig.seed_1606(mode=mode)
    plant = Twin(cfg, seed=2)
    rng = np.random.default_rng(0)
    res = []
    for _ in range(40):
        plant.apply(rng.uniform(-0.3, 0.3, 6))
        plant.advance(2 * plant.camera_period)      # settled (τ_a = 16 µs, τ_H = 1.6 µs)
        m = plant.measure()
        res.append(m.hall_voltages - cfg.hall_offsets - m.flux / cfg.actuator.hall_gains)
        plant.zero_currents()
        plant.advance(plant.camera_period)
    res = np.array(res)
    assert np.max(np.abs(res)) < 4 * cfg.hall_noise + 1e-6
    assert res.std() == pytest.approx(cfg.hall_noise, rel=0.2)


def test_measurement_coil_emf_integrates_to_flux_change():
    plant = Twin(TwinConfig.seed_1606(hysteresis=True), seed=3)
    dt = plant.inner_period
    n_m = plant.config.measurement_coil_turns
    phi0 = plant.measure().flux
    plant.apply([0.4, 0, -0.2, 0, 0, 0])
    integral = np.zeros(6)
    for _ in range(300):
        plant.advance_steps(1)
        integral += plant.measure().emf * dt
    np.testing.assert_allclose(-integral / n_m, plant.measure().flux - phi0, atol=1e-18)
    assert np.abs(plant.measure().emf).max() < 1e-6      # settled: no EMF


@pytest.mark.parametrize("hysteresis", [False, True])
def test_hall_drive_rise_time_and_tracking(hysteresis):
    """Default gains: 10–90 % rise of a pole's Hall voltage ≈ 0.3 ms (linear poles:
    0.25–0.4 ms; hysteretic poles respond faster: 0.15–0.4 ms), zero steady error."""
    cfg = TwinConfig.seed_1606(hysteresis=hysteresis, hall_noise=0.0)
    plant = Twin(cfg, seed=4)
    plant.set_drive("hall")
    v0 = plant.measure().hall_voltages
    target = v0.copy()
    target[0] += 0.2
    plant.apply(target)
    y = []
    for _ in range(400):
        plant.advance_steps(1)
        y.append(plant.measure().hall_voltages[0])
    y = (np.array(y) - v0[0]) / 0.2
    rise = (np.argmax(y > 0.9) - np.argmax(y > 0.1)) * plant.inner_period
    lo = 0.25e-3 if not hysteresis else 0.15e-3
    assert lo < rise < 0.4e-3
    np.testing.assert_allclose(plant.measure().hall_voltages, target, atol=1e-5)


def test_hall_drive_anti_windup():
    """An unreachable set-point saturates the amplifier; once it is lowered the loop
    recovers within ~1 ms instead of unwinding a huge integrator."""
    cfg = TwinConfig.seed_1606(hysteresis=False, hall_noise=0.0)
    plant = Twin(cfg, seed=5)
    plant.set_drive("hall")
    v0 = plant.measure().hall_voltages
    high = v0.copy()
    high[1] += 50.0
    plant.apply(high)
    plant.advance(20 * plant.camera_period)
    assert plant.measure().currents[1] == pytest.approx(3.0, rel=1e-6)
    ok = v0.copy()
    ok[1] += 0.3
    plant.apply(ok)
    # 1.5 ms after the command takes effect (the preset's command latency delays it)
    plant.advance_steps(150 + round(plant.command_latency / plant.inner_period))
    assert plant.measure().hall_voltages[1] == pytest.approx(ok[1], abs=0.01)


def test_fast_mode_hall_drive_settles():
    plant = Twin(TwinConfig.seed_1606(mode="fast", hall_noise=0.0), seed=6)
    plant.set_drive("hall")
    target = plant.config.hall_offsets + np.array([0.3, -0.1, 0.0, 0.05, 0.0, 0.0])
    plant.apply(target)
    plant.advance(10 * plant.camera_period)
    m = plant.measure()
    np.testing.assert_allclose(m.hall_voltages, target, atol=1e-9)
    np.testing.assert_allclose(plant.config.actuator.current_to_flux @ m.currents, m.flux,
                               rtol=1e-9, atol=1e-20)


def test_electronics_kernels():
    # PI: saturation with conditional integration
    u, xi = pi_step(1.0, 2.9, 0.0, 1000.0, 1e-3, 3.0)
    assert u == 3.0 and xi == 2.9
    u, xi = pi_step(-1.0, 2.9, 0.0, 1000.0, 1e-3, 3.0)
    assert u == pytest.approx(1.9) and xi == pytest.approx(1.9)
    # cascade: constant input -> first-order relaxation; equal time constants handled
    assert cascade_end(0.0, 1.0, 0.0, 1e-5, 2e-6, 2e-6) == pytest.approx(1 - math.exp(-1))
    a = cascade_end(0.0, 0.0, 1.0, 2e-6 * (1 + 1e-12), 2e-6, 1e-6)
    b = cascade_end(0.0, 0.0, 1.0, 2e-6, 2e-6, 1e-6)
    assert a == pytest.approx(b, rel=1e-6)
    kp, ki = default_hall_gains(TwinConfig().actuator, 0.3e-3)
    assert np.all(kp == 0) and np.all(ki > 0)


def test_hall_drive_removes_remanence_error():
    """After a current excursion the poles keep remanent flux at zero current; the Hall
    loop driving every sensor to its zero-flux reading (the offsets) removes it."""
    cfg = TwinConfig.seed_1606(hall_noise=0.0)
    plant = Twin(cfg, seed=7)
    plant.apply([2.5, 0, -2.0, 0, 1.5, 0])
    plant.advance(10 * plant.camera_period)
    plant.apply(np.zeros(6))
    plant.advance(10 * plant.camera_period)
    remanent = np.abs(plant.measure().flux).max()
    full_scale = plant.magnetics.full_scale_flux.max()
    assert remanent > 0.005 * full_scale
    plant.set_drive("hall")
    plant.apply(cfg.hall_offsets)
    plant.advance(10 * plant.camera_period)
    m = plant.measure()
    assert np.abs(m.flux).max() < 1e-3 * remanent
    assert np.abs(m.currents).max() > 0.01          # currents now cancel the remanence
