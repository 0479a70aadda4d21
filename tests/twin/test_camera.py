"""Camera model of the twin: integer delay, exposure, noise, frame drops."""

import numpy as np
import pytest

from magprobe.twin import Twin, TwinConfig


@pytest.mark.parametrize("preset,delay", [("seed_1606", 3), ("seed_200", 2)])
@pytest.mark.parametrize("mode", ["fast", "full"])
def test_step_in_true_position_appears_after_delay(preset, delay, mode):
    cfg = getattr(TwinConfig, preset)(mode=mode, drag=np.full(3, 1e3), camera_noise=np.zeros(3))
    assert cfg.camera_delay_samples == delay
    plant = Twin(cfg, seed=1)
    for _ in range(5):
        plant.step()
    jump = np.array([1e-6, -2e-6, 0.5e-6])
    plant.set_position(jump)           # at a frame boundary: frames >= 5 see the new position
    seen = []
    for _ in range(delay + 3):
        seen.append(plant.step().position)
    seen = np.array(seen)
    # the frame that ends at the step ends, and is seen camera_delay_samples frames later
    for j, pos in enumerate(seen):
        if j < delay:
            np.testing.assert_allclose(pos, 0.0, atol=1e-10)
        else:
            np.testing.assert_allclose(pos, jump, atol=1e-10)


def test_exposure_fraction():
    """Half exposure: a jump in the middle of a frame is seen fully in that frame."""
    cfg = TwinConfig.seed_1606(mode="full", exposure=0.5, drag=np.full(3, 1e3),
                               camera_noise=np.zeros(3), hysteresis=False)
    plant = Twin(cfg, seed=2)
    assert abs(plant.effective_exposure - 0.5) <= 1 / 8    # 8 bead steps per frame
    start = round((1 - plant.effective_exposure) * 62)
    assert start > 20
    plant.advance_steps(20)                    # 20 of 62 inner steps: before the window
    plant.set_position([1e-6, 0, 0])
    plant.advance_steps(42)
    for _ in range(cfg.camera_delay_samples):
        plant.step()
    assert plant.measure().position[0] == pytest.approx(1e-6, rel=1e-9)


def test_camera_noise_levels():
    """Noise σ (0.6, 0.6, 1.2) nm: 5 000 frames of a still bead, tolerance 5 %."""
    plant = Twin(TwinConfig.seed_1606(mode="fast", drag=np.full(3, 1e3)), seed=3)
    pos = np.array([plant.step().position for _ in range(5000)])[10:]
    np.testing.assert_allclose(pos.std(axis=0), [0.6e-9, 0.6e-9, 1.2e-9], rtol=0.05)


def test_frame_drops_repeat_last_frame():
    cfg = TwinConfig.seed_1606(mode="fast", frame_drop_probability=0.3)
    plant = Twin(cfg, seed=4)
    ms = [plant.step() for _ in range(3000)]
    ok = np.array([m.frame_ok for m in ms])
    pos = np.array([m.position for m in ms])
    assert 0.25 < 1 - ok[10:].mean() < 0.35
    dropped = np.flatnonzero(~ok)
    dropped = dropped[dropped > 0]
    np.testing.assert_array_equal(pos[dropped], pos[dropped - 1])
    good = np.flatnonzero(ok[1:]) + 1
    good = good[good > 10]
    assert np.all(np.any(pos[good] != pos[good - 1], axis=1))


def test_frame_index_and_time():
    plant = Twin(TwinConfig.seed_200(mode="fast"), seed=5)
    for k in range(1, 4):
        m = plant.step()
        assert m.frame_index == k
        assert m.t == pytest.approx(k / 200.0, rel=1e-12)


def test_fast_mode_exposure_substeps():
    """Fast mode picks bead sub-steps that represent the exposure fraction."""
    for e, expected in ((1.0, 1.0), (0.5, 0.5)):
        plant = Twin(TwinConfig.seed_1606(mode="fast", exposure=e), seed=0)
        assert plant.effective_exposure == pytest.approx(expected)
    plant = Twin(TwinConfig.seed_1606(mode="fast", exposure=0.3), seed=0)
    assert abs(plant.effective_exposure - 0.3) <= 0.02
    T = plant.camera_period
    assert plant.effective_loop_delay() == pytest.approx(
        (3 + plant.effective_exposure / 2 + 0.5) * T + 1 / (2 * np.pi * 10e3))
