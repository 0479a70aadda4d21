"""Command latency (processing + magnetization lag): a command takes effect a fixed
number of inner steps after apply(), in both modes; the presets' τ_D come from it."""

import math

import numpy as np
import pytest

from magprobe.twin import Twin, TwinConfig


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_command_waits_out_the_latency(mode):
    cfg = TwinConfig.seed_1606(mode=mode, hysteresis=False)
    plant = Twin(cfg, seed=1)
    n_lat = round(plant.command_latency / plant.inner_period)
    assert n_lat == 37 and plant.command_latency == pytest.approx(37 * plant.inner_period)
    tau = 1 / (2 * math.pi * cfg.amplifier_bandwidth)
    plant.apply([1.0, 0, 0, 0, 0, 0])
    plant.advance_steps(n_lat)
    assert plant.measure().currents[0] == 0.0          # not yet
    rest = cfg.inner_per_frame - n_lat
    plant.advance_steps(rest)
    expected = 1 - math.exp(-rest * plant.inner_period / tau)
    assert plant.measure().currents[0] == pytest.approx(expected, rel=1e-12)


def test_latency_sources_add_up_and_round_trip(tmp_path):
    cfg = TwinConfig.seed_1606(processing_latency=0.1e-3, magnetization_lag=0.2e-3)
    plant = Twin(cfg, seed=0)
    assert plant.command_latency == pytest.approx(round(0.3e-3 * cfg.inner_rate)
                                                  / cfg.inner_rate, rel=1e-12)
    assert TwinConfig.load(cfg.save(tmp_path / "twin.toml")) == cfg
    with pytest.raises(ValueError, match="processing_latency"):
        TwinConfig(processing_latency=-1e-3)
    with pytest.raises(ValueError, match="magnetization_lag"):
        TwinConfig(magnetization_lag=float("nan"))


def test_zero_currents_drops_pending_commands():
    plant = Twin(TwinConfig.seed_1606(mode="fast"), seed=0)
    plant.apply(np.full(6, 0.5))
    plant.zero_currents()
    plant.advance(3 * plant.camera_period)
    assert np.all(plant.measure().currents == 0.0)
