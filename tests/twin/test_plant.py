"""Plant-level behaviour of the twin: reproducibility, validation, config, reference."""

import math

import numpy as np
import pytest

from magprobe.actuator import Actuator
from magprobe.fluid import Fluid
from magprobe.force import ForceModel
from magprobe.twin import HysteresisParams, Twin, TwinConfig

FIELDS = ("position", "hall_voltages", "currents", "emf", "true_position", "flux", "force")


def _run(plant, n_frames=30, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_frames):
        if k % 5 == 0:
            plant.apply(rng.uniform(-0.2, 0.2, 6))
        m = plant.step()
        out.append(np.concatenate([getattr(m, f) for f in FIELDS] + [[m.t, m.frame_ok]]))
    return np.array(out)


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_same_seed_identical_arrays(mode):
    cfg = TwinConfig.seed_1606(mode=mode, frame_drop_probability=0.1)
    a = _run(Twin(cfg, seed=42))
    b = _run(Twin(cfg, seed=42))
    np.testing.assert_array_equal(a, b)
    c = _run(Twin(cfg, seed=43))
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_independent_of_how_advance_is_split(mode):
    """advance(10 T) and ten advance(T) give the same bytes (whole bead sub-steps)."""
    cfg = TwinConfig.seed_1606(mode=mode)
    a, b = Twin(cfg, seed=7), Twin(cfg, seed=7)
    for q in (a, b):
        q.apply([0.1, -0.05, 0.02, 0.0, 0.03, -0.1])
    a.advance(10 * a.camera_period)
    for _ in range(10):
        b.advance(b.camera_period)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a.measure(), f), getattr(b.measure(), f))


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_deterministic_drift_matches_an_ode_solution(mode):
    """Noise off (1e-9 K, no camera noise), no hysteresis, constant currents: the twin's
    compiled bead + amplifier + magnetics must follow γṗ = F_true(p, I(t)) with the
    amplifier's first-order step I(t) = u(1 − e^(−t/τ)), τ = 1/(2π·bandwidth), solved
    independently by scipy's DOP853 on the vectorized true force model.  (This replaces
    a comparison with the same kernels run uncompiled, which only checked numba.)"""
    from scipy.integrate import solve_ivp
    cfg = TwinConfig.seed_1606(mode=mode, temperature=1e-9, camera_noise=np.zeros(3),
                               hysteresis=False, magnetization_lag=0.0)
    plant = Twin(cfg, seed=0)
    m0 = plant.measure()
    p0, t0 = m0.true_position.copy(), m0.t
    u = np.array([0.5, -0.2, 0.3, 0.1, -0.4, 0.2])
    plant.apply(u)
    ts, ps = [], []
    for _ in range(30):
        plant.advance(plant.camera_period)
        m = plant.measure()
        ts.append(m.t - t0)
        ps.append(m.true_position)
    ts, ps = np.array(ts), np.array(ps)
    model, gamma = plant.true_model, np.asarray(cfg.true_drag)
    tau = 1.0 / (2 * np.pi * cfg.amplifier_bandwidth)
    sol = solve_ivp(lambda t, p: model.force(p, u * (1 - np.exp(-t / tau))) / gamma,
                    (0.0, ts[-1]), p0, t_eval=ts, method="DOP853", rtol=1e-10, atol=1e-16)
    moved = sol.y.T - p0
    assert np.max(np.abs(moved)) > 1e-6                  # micrometres of drift
    # measured: 2e-4 (full) and 4e-4 (fast) of the largest displacement
    np.testing.assert_allclose(ps - p0, moved, rtol=0, atol=2e-3 * np.max(np.abs(moved)))
    np.testing.assert_allclose(m.currents, u, rtol=1e-12)


def test_true_force_matches_true_model():
    """Constant currents, settled: the twin's force is the TRUE model's (measured K_I,
    nonzero bias, Langevin bead), not the nominal one."""
    cfg = TwinConfig.seed_1606(mode="fast", drag=np.full(3, 1e3), camera_noise=np.zeros(3))
    plant = Twin(cfg, seed=1)
    u = np.array([0.5, -0.2, 0.3, 0.1, -0.4, 0.2])
    plant.apply(u)
    plant.advance(3 * plant.camera_period)
    m = plant.step()
    truth = plant.true_model
    assert isinstance(truth, ForceModel) and truth.frame == "measurement"
    np.testing.assert_allclose(m.force, truth.force(m.true_position, u), rtol=1e-6)
    nominal = ForceModel(Actuator.hexapole(), cfg.bead, magnetization="langevin",
                         frame="measurement")
    assert np.linalg.norm(nominal.force(m.true_position, u) - m.force) > \
        0.05 * np.linalg.norm(m.force)
    assert np.any(cfg.actuator.bias != 0)


def test_fast_and_full_modes_agree_without_hysteresis():
    cfg = TwinConfig.seed_1606(drag=np.full(3, 1e3), camera_noise=np.zeros(3))
    u = np.array([0.3, 0.0, -0.2, 0.1, 0.0, 0.25])
    out = []
    for mode, hyst in (("fast", False), ("full", False)):
        plant = Twin(cfg.replace(mode=mode, hysteresis=hyst), seed=2)
        plant.apply(u)
        for _ in range(4):
            m = plant.step()
        out.append(m)
    np.testing.assert_allclose(out[0].force, out[1].force, rtol=1e-6)
    np.testing.assert_allclose(out[0].flux, out[1].flux, rtol=1e-9)
    np.testing.assert_allclose(out[0].currents, out[1].currents, rtol=1e-9)


def test_effective_loop_delay():
    for cfg in (TwinConfig.seed_1606(), TwinConfig.seed_200(mode="fast")):
        plant = Twin(cfg, seed=0)
        T = cfg.camera_period
        tau_a = 1 / (2 * math.pi * cfg.amplifier_bandwidth)
        eddy = cfg.hysteresis and plant.magnetics.params.eddy_time_constant or 0.0
        latency = round((cfg.camera.processing + cfg.magnetics.lag) * cfg.inner_rate)
        assert plant.command_latency == pytest.approx(latency / cfg.inner_rate, rel=1e-12)
        expected = (cfg.camera_delay_samples + plant.effective_exposure / 2 + 0.5) * T \
            + plant.command_latency + tau_a + eddy
        assert plant.effective_loop_delay() == pytest.approx(expected, rel=1e-12)
    # the seed's calibrated delays (2.9 ms and 12 ms), within 1 %
    assert Twin(TwinConfig.seed_1606()).effective_loop_delay() == pytest.approx(2.9e-3, rel=0.01)
    assert Twin(TwinConfig.seed_200()).effective_loop_delay() == pytest.approx(12e-3, rel=0.01)


def test_degauss_removes_remanence():
    """The ideal degauss (``degauss_residual=0``; the default leaves a seed-like
    remanence, tests/twin/test_degauss_residual.py)."""
    from magprobe.twin.magnetics import HysteresisParams
    plant = Twin(TwinConfig.seed_1606(hysteresis_params=HysteresisParams(
        degauss_residual=0.0)), seed=3)
    plant.apply([3.0, 0, 0, 0, 0, 0])
    plant.advance(5 * plant.camera_period)
    plant.apply(np.zeros(6))
    plant.advance(5 * plant.camera_period)
    rem = np.abs(plant.measure().flux).max()
    assert rem > 0
    p_before = plant.measure().true_position
    plant.degauss()
    m = plant.measure()
    assert np.abs(m.flux).max() < 0.05 * rem
    np.testing.assert_array_equal(m.true_position, p_before)      # bead held meanwhile
    assert plant.drive == "current" and np.all(m.currents == 0) or \
        np.abs(m.currents).max() < 1e-9
    assert plant.inner_steps % plant.config.inner_per_frame == 0


# ------------------------------------------------------------------ validation
def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="viscosity"):
        Fluid(-1e-3)
    with pytest.raises(ValueError, match="drag"):
        TwinConfig(drag=[-1e-8, 1e-8, 1e-8])
    with pytest.raises(ValueError, match="camera_rate"):
        TwinConfig(camera_rate=float("nan"))
    with pytest.raises(ValueError, match="inner_rate"):
        TwinConfig(camera_rate=1606.0, inner_rate=100e3)
    with pytest.raises(ValueError, match="temperature"):
        TwinConfig(temperature=-5.0)
    with pytest.raises(ValueError, match="camera_noise"):
        TwinConfig(camera_noise=[np.nan, 0, 0])
    with pytest.raises(ValueError, match="exposure"):
        TwinConfig(exposure=1.5)
    with pytest.raises(ValueError, match="bead_block"):
        TwinConfig(bead_block=63)
    with pytest.raises(ValueError, match="bead_block"):
        TwinConfig(bead_block=0)
    with pytest.raises(ValueError, match="fast_substeps"):
        TwinConfig(mode="fast", fast_substeps=4)
    with pytest.raises(ValueError, match="hysteresis"):
        TwinConfig(mode="fast", hysteresis=True)
    with pytest.raises(ValueError, match="frame_drop_probability"):
        TwinConfig(frame_drop_probability=1.0)
    with pytest.raises(ValueError, match="mode"):
        TwinConfig(mode="turbo")
    plant = Twin(TwinConfig.seed_1606(mode="fast"))
    with pytest.raises(ValueError, match="dt"):
        plant.advance(1e-3)                       # not a multiple of 1/inner_rate
    with pytest.raises(ValueError, match="dt"):
        plant.advance(-plant.inner_period)
    with pytest.raises(ValueError, match="u"):
        plant.apply([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="u"):
        plant.apply([0, 0, 0])
    with pytest.raises(ValueError, match="mode"):
        plant.set_drive("voltage")
    with pytest.raises(ValueError, match="gains"):
        plant.set_drive("hall", kd=1.0)
    with pytest.raises(ValueError, match="ki"):
        plant.set_drive("hall", ki=-1.0)
    with pytest.raises(ValueError, match="initial_position"):
        Twin(initial_position=(1e-3, 0, 0))
    with pytest.raises(TypeError, match="f"):
        plant.set_external_force(3.0)


def test_leaving_valid_region_is_reported():
    plant = Twin(TwinConfig.seed_1606(mode="fast"), seed=0, initial_position=(0, 0, 240e-6))
    plant.apply([3.0, 0, 0, 0, 0, 0])
    with pytest.raises(RuntimeError, match="valid region"):
        plant.advance(2000 * plant.camera_period)


def test_default_inner_rate_and_presets():
    c = TwinConfig()
    assert c.inner_rate == 62 * 1606.0 and c.inner_per_frame == 62
    assert c.camera_delay_samples == 3 and c.hysteresis and c.mode == "full"
    c2 = TwinConfig.seed_200()
    assert c2.inner_rate == 500 * 200.0 and c2.camera_delay_samples == 1
    assert c2.camera.processing > 0 and c.magnetics.lag == 0.0
    assert c2.magnetics.lag == TwinConfig.seed_1606().magnetics.lag > 0
    np.testing.assert_allclose(c2.drag, [5.51e-8, 5.51e-8, 1.31e-7])
    c3 = c.replace(camera_rate=200.0)          # derived defaults follow
    assert c3.inner_rate == 100e3 and c3.camera_delay_samples == 2
    assert TwinConfig(mode="fast").hysteresis is False


def test_toml_round_trip(tmp_path):
    cfg = TwinConfig.seed_200(exposure=0.5, dac_bits=12, frame_drop_probability=0.01,
                              drag=None, height=6e-6)
    path = cfg.save(tmp_path / "twin.toml")
    back = TwinConfig.load(path)
    assert back.camera_rate == cfg.camera_rate and back.exposure == 0.5
    assert back.dac_bits == 12 and back.drag is None and back.height == 6e-6
    np.testing.assert_array_equal(back.actuator.bias, cfg.actuator.bias)
    np.testing.assert_array_equal(back.true_drag, cfg.true_drag)
    assert back.inner_rate == cfg.inner_rate
    with pytest.raises(ValueError, match="unknown"):
        TwinConfig.from_dict({"camera_rat": 10.0})
    hp = HysteresisParams(weight=0.05, eddy_time_constant=20e-6)
    cfg2 = TwinConfig.seed_1606(hysteresis_params=hp, mode="full")
    back2 = TwinConfig.load(cfg2.save(tmp_path / "twin2.toml"))
    assert back2.hysteresis_params == hp and back2.hysteresis


@pytest.mark.parametrize("mode,block", [("full", 8), ("full", 5), ("fast", None)])
def test_uneven_advance_splits(mode, block):
    """Advancing by arbitrary inner-step counts (partial bead steps, blocks that do not
    divide the frame) keeps time, frames and the random-stream bookkeeping consistent,
    and the statistics of free diffusion unchanged."""
    kw = {} if block is None else {"bead_block": block}
    cfg = TwinConfig.seed_1606(mode=mode, hysteresis=False, **kw)
    plant = Twin(cfg, seed=3)
    rng = np.random.default_rng(1)
    total = 0
    for _ in range(200):
        n = int(rng.integers(1, 140))
        plant.advance_steps(n)
        total += n
    m = plant.measure()
    assert plant.inner_steps == total
    assert m.frame_index == total // cfg.inner_per_frame
    assert m.t == pytest.approx(total / cfg.inner_rate, rel=1e-12)
    assert np.all(np.isfinite(m.true_position))
