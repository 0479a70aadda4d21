"""The seed's Chapter 5 studies on the twin (slow): the behaviour the seed reports."""

import numpy as np
import pytest

from magprobe.estimation import studies as st
from magprobe.twin import TwinConfig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fast():
    return TwinConfig.seed_1606(mode="fast")


@pytest.fixture(scope="module")
def cal():
    """A calibration from the twin's data (PSD fit, steered water circles): truth-blind."""
    return st.calibrate_settings(TwinConfig.seed_1606(), seed=11)


@pytest.fixture(scope="module")
def cal_glycerol(fast, cal):
    return st.liquid_settings(fast.replace(drag=np.full(3, st.GLYCEROL_DRAG)), cal, seed=12,
                              duration=5.0)


@pytest.fixture(scope="module")
def glycerol(fast, cal_glycerol):
    noisy = st.drag_step_study(fast, settings=cal_glycerol, liquid="glycerol", period=3.0,
                               seed=1)
    clean = st.drag_step_study(fast, settings=cal_glycerol, liquid="glycerol", period=3.0,
                               noise=0.0, seed=1)
    return noisy, clean


def test_glycerol_thermal_variance_biased_low_unless_noise_free(glycerol):
    noisy, clean = glycerol
    assert np.all(noisy.relative["thermal"] < -0.5)          # the seed's Fig. 5.5
    assert np.all(np.abs(clean.relative["thermal"]) < 0.1)   # Fig. 5.6
    # Fig. 5.4: the Kalman drag is far less biased by the noise than the thermal one
    assert np.all(np.abs(noisy.relative["kalman"]) < 0.5 * np.abs(noisy.relative["thermal"]))
    assert np.all(np.abs(noisy.relative["allan"]) < 0.2)


def test_glycerol_kalman_drag_within_5_percent_at_the_first_level(glycerol):
    # the estimator's model has a saturating bead (studies.estimator_model): with the
    # calibration's linear bead the glycerol trap's currents made γ̂ read +9…+21 %
    noisy, _ = glycerol
    assert np.all(np.abs(noisy.relative["kalman"][0]) < 0.05)


def test_force_step_and_bandwidth_with_a_simultaneous_drag_change(fast, cal):
    s = st.force_drag_step_study(fast, settings=cal, duration=10.0, step_time=5.0, seed=2)
    assert np.all(np.abs(s.force_step_error) < 0.1e-12)
    # the closed-loop bias of γ̂ (estimation.joint) is predicted: the correction helps
    assert np.mean(np.abs(s.drag_rel_error_corrected)) < np.mean(np.abs(s.drag_rel_error))
    assert 2.0 < s.force_bandwidth < 10.0                     # seed: 4.42 Hz
    assert np.all(s.noise_to_thermal_limit < 1.5)             # the goal
    assert s.adaptive["bandwidth_gain"] > 1.0


def test_current_model_biases_drag_on_magnetized_iron_hall_model_does_not(cal):
    hc = st.hall_vs_current_study(TwinConfig.seed_1606(), settings=cal, duration=4.0,
                                  settle=1.0, seed=3)
    # the seed's Fig. 5.10: γ̂ with the current-based model is off, with the Hall one not
    assert np.max(np.abs(hc.drag_rel["current"])) > 2 * np.max(np.abs(hc.drag_rel["hall"]))
    assert np.all(np.abs(hc.drag_rel["hall"]) < 0.1)
    assert np.all(hc.force_rms["hall"] < 0.2e-12)             # seed: free F̂_E < 0.2 pN
