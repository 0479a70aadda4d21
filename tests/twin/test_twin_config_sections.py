"""TwinConfig sections: flat keywords vs sections, derived values, nested TOML, cache guard."""

import tomllib
import warnings

import numpy as np
import pytest

from magprobe.actuator import Actuator
from magprobe.fluid import Fluid
from magprobe.twin import (
    AmplifierConfig,
    CameraConfig,
    FluidConfig,
    HallConfig,
    HysteresisParams,
    MagneticsConfig,
    SimulationConfig,
    SurfaceConfig,
    Twin,
    TwinConfig,
)
from magprobe.twin.kernel import _guard_stale_cache


def _measurements(cfg, frames=15):
    plant = Twin(cfg, seed=4)
    plant.apply(np.resize([0.1, -0.05, 0.08, -0.02, 0.06, -0.12], cfg.n_poles))
    rows = []
    for _ in range(frames):
        m = plant.step()
        rows.append(np.concatenate([m.position, m.hall_voltages, m.currents, m.truth.flux]))
    return np.array(rows)


def test_flat_keywords_build_the_same_sections():
    flat = TwinConfig(camera_rate=200.0, exposure=0.2, camera_noise=[1e-9, 1e-9, 2e-9],
                      dac_bits=12, hall_noise=2e-3, hysteresis=False, drag=None,
                      fluid=Fluid.glycerol(), height=5e-6, temperature=300.0, mode="fast")
    nested = TwinConfig(simulation=SimulationConfig(mode="fast"),
                        camera=CameraConfig(rate=200.0, exposure=0.2,
                                            noise=np.array([1e-9, 1e-9, 2e-9])),
                        amplifier=AmplifierConfig(dac_bits=12), hall=HallConfig(noise=2e-3),
                        magnetics=MagneticsConfig(hysteresis=False),
                        fluid=FluidConfig(drag=None, medium=Fluid.glycerol(),
                                          temperature=300.0),
                        surface=SurfaceConfig(height=5e-6))
    assert flat == nested and flat.camera == nested.camera
    assert flat != flat.replace(dac_bits=10)
    assert flat.camera.rate == flat.camera_rate == 200.0
    assert flat.amplifier.dac_bits == flat.dac_bits == 12
    np.testing.assert_array_equal(flat.true_drag, Fluid.glycerol().drag(flat.bead.radius, 5e-6))
    # the same numbers give the same bytes
    np.testing.assert_array_equal(_measurements(flat), _measurements(nested))


def test_derived_values_follow_replace_and_sections():
    c = TwinConfig()
    assert c.camera.delay_samples is None and c.camera_delay_samples == 3
    assert c.amplifier_limit == c.actuator.current_limit
    c2 = c.replace(camera=CameraConfig(rate=200.0))
    assert c2.inner_rate == 100e3 and c2.camera_delay_samples == 2 and c2.bead_block == 8
    c3 = c2.replace(mode="fast")
    assert c3.hysteresis is False and c3.simulation.mode == "fast"
    assert c3.replace(amplifier_limit=1.5).amplifier_limit == 1.5
    with pytest.raises(ValueError, match="unknown"):
        c.replace(camera_rat=3.0)
    with pytest.raises(ValueError, match="unknown"):
        TwinConfig(hall_nois=1.0)
    with pytest.raises(TypeError, match="camera"):
        TwinConfig(camera=HallConfig())


def test_nested_toml_round_trip_gives_the_same_twin(tmp_path):
    hp = HysteresisParams(weight=[0.05, 0.06, 0.07, 0.05, 0.06, 0.07], eddy_time_constant=2e-5)
    cfg = TwinConfig.seed_200(mode="full", hysteresis_params=hp, dac_bits=14, drag=None,
                              height=6e-6, frame_drop_probability=0.02, hall_rise_time=0.4e-3,
                              magnetization="linear", hall_offsets=np.linspace(-2e-3, 2e-3, 6))
    path = cfg.save(tmp_path / "twin.toml")
    raw = tomllib.loads(path.read_text())["twin"]
    assert set(raw) >= {"simulation", "camera", "amplifier", "hall", "magnetics", "bead",
                        "fluid", "surface", "actuator"}
    assert raw["bead"]["magnetization"] == "linear" and raw["fluid"]["drag"] == "medium"
    back = TwinConfig.load(path)
    assert back == cfg
    assert back.hysteresis_params == hp and back.magnetization == "linear"
    np.testing.assert_array_equal(_measurements(back, 5), _measurements(cfg, 5))
    # an octupole round trip keeps its eight offsets
    octo = TwinConfig.seed_1606(mode="fast", actuator=Actuator.octupole())
    back8 = TwinConfig.load(octo.save(tmp_path / "octo.toml"))
    assert back8.n_poles == 8 and back8 == octo


def test_flat_dict_of_earlier_versions_still_loads():
    old = {"camera_rate": 200.0, "camera_delay_samples": 2, "exposure": 0.2,
           "drag": "fluid", "fluid": {"viscosity": 1e-3, "temperature": 295.0, "name": "w"},
           "height": 7e-6, "hysteresis_params": {"weight": 0.04}, "mode": "full"}
    cfg = TwinConfig.from_dict(old)
    assert cfg.camera.rate == 200.0 and cfg.fluid.drag is None
    assert cfg.fluid.medium.viscosity == 1e-3 and cfg.surface.height == 7e-6
    assert cfg.hysteresis_params.weight == 0.04
    with pytest.raises(ValueError, match="unknown"):
        TwinConfig.from_dict({"camera": {"rat": 3.0}})


def test_cache_guard_warns_when_it_cannot_write(tmp_path):
    blocker = tmp_path / "not_a_directory"
    blocker.write_text("x")
    with pytest.warns(RuntimeWarning, match="numba cache"):
        _guard_stale_cache(kernels=(), cache_dir=blocker / "cache")
    ok_dir = tmp_path / "cache"
    assert _guard_stale_cache(kernels=(), cache_dir=ok_dir) is True      # first: stamp
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _guard_stale_cache(kernels=(), cache_dir=ok_dir) is False  # up to date
    (ok_dir / "twin_kernel_deps.sha256").write_text("stale")
    assert _guard_stale_cache(kernels=(), cache_dir=ok_dir) is True
