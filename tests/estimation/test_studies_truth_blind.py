"""The force-sensing studies take a calibration, never the twin's truth (issue 11)."""

import ast
from pathlib import Path

import numpy as np
import pytest

import magprobe.estimation.studies as st
from magprobe.estimation.allan import measurement_noise, residual_motion
from magprobe.estimation.joint import delay_samples
from magprobe.estimation.simulate import simulate_trap
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import TwinConfig

#: Twin attributes that hold its truth or its own model (allowed only as scenario
#: keywords of ``config.replace`` and in experiments/twin_truth.py).
TRUTH_NAMES = {"true_drag", "effective_loop_delay", "true_model", "actuator", "camera_noise",
               "magnetization", "bead"}


def test_the_studies_read_no_twin_truth_attribute():
    tree = ast.parse(Path(st.__file__).read_text())
    hits = [(n.lineno, n.attr) for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and n.attr in TRUTH_NAMES
            and isinstance(n.value, ast.Name) and n.value.id in {"config", "cfg", "plant"}]
    assert not hits, hits


def test_twin_run_uses_the_calibration_it_is_given():
    cfg = TwinConfig.seed_1606(mode="fast")
    prior = TrapSettings.nominal(1606)
    cal = TrapSettings(drag=prior.drag * np.array([1.2, 0.9, 1.1]), delay=2.7e-3,
                       current_model=prior.current_model, hall_model=prior.hall_model,
                       source="test calibration")
    noise = np.array([1e-9, 2e-9, 3e-9])
    run, res = st.twin_run(cfg, 0.15, settings=cal, tracking_noise_m=noise, seed=4)
    s = run.settings
    np.testing.assert_array_equal(s["drag"], cal.drag)           # initial 1/γ: calibrated
    np.testing.assert_array_equal(s["noise"], noise)
    # delay from τ̂_D (measured currents lag the applied inputs by one sample)
    assert s["delay"] == pytest.approx(delay_samples(cal.delay, 1606.0) - 1.0, abs=1e-12)
    # the model force is the calibration's model of the measured currents
    np.testing.assert_allclose(run.model_force,
                               st.estimator_model(cal.current_model).force(res.position,
                                                                           res.currents))
    assert run.extras["calibration"]["source"] == "test calibration"
    assert np.all(run.twin_drag == cfg.true_drag)                 # scores: the twin's


def test_tracking_noise_of_a_stuck_bead_recovers_the_camera_noise():
    cfg = TwinConfig.seed_1606(mode="fast", camera_noise=np.array([0.6e-9, 1.5e-9, 3e-9]))
    sig = st.tracking_noise(cfg, seed=1, duration=0.5)
    # 800 frames: the std is within ~5 % (2.5 sigma of its sampling error)
    np.testing.assert_allclose(sig, [0.6e-9, 1.5e-9, 3e-9], rtol=0.07)
    zero = st.tracking_noise(cfg.replace(camera_noise=np.zeros(3)), seed=1, duration=0.1)
    assert np.all(zero < 0.01e-9)                 # the stuck bead's own motion: negligible


def test_allan_measurement_noise_recovers_a_known_noise():
    g = 8.5e-6                                    # glycerol: noise comparable to the steps
    run = simulate_trap(8.0, 1606.0, g, delay=3, noise=[1e-9, 2e-9, 4e-9], seed=3)
    r = residual_motion(run.position, run.model_force, g, 1606.0, 3)
    q = measurement_noise(r, 1606.0, exposure=0.0)
    np.testing.assert_allclose(q.value, [1e-9, 2e-9, 4e-9], rtol=0.05)   # measured ≤ 2.3 %
    assert np.all(q.stderr > 0)
    with pytest.raises(ValueError, match="exposure"):
        measurement_noise(r, 1606.0, exposure=1.5)
