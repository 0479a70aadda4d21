"""The Calibration bundle: TOML/JSON round trip, the calibrated model, validation."""

import numpy as np
import pytest

import magprobe as mp
from magprobe.calibration.synthetic import sinusoid_inputs, synthetic_recording


@pytest.fixture(scope="module")
def fit():
    rate = 100.0
    act = mp.Actuator.hexapole(flux_matrix="measured")
    true = mp.ForceModel(act, frame="measurement", gain=[1.3, 0.8, 1.1])
    u = sinusoid_inputs(600, rate, 1.0)
    return mp.fit_force_model(synthetic_recording(true, u, 8.5e-6, rate), "current-measured",
                              drag=8.5e-6)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip(tmp_path, fit, suffix):
    cal = mp.Calibration.from_fit(fit, drag=[5.5e-8, 5.5e-8, 1.3e-7], loop_delay=2.9e-3,
                                  seed=11, sources=["a.csv", "b.h5"], notes="test")
    path = cal.save(tmp_path / f"cal{suffix}")
    back = mp.Calibration.load(path)
    assert back.to_dict() == cal.to_dict()
    np.testing.assert_array_equal(back.drag, [5.5e-8, 5.5e-8, 1.3e-7])
    assert back.seed == 11 and back.sources == ["a.csv", "b.h5"]
    p = np.array([[5e-6, -3e-6, 2e-6]])
    u = np.array([[0.5, -0.4, 0.3, 0.1, -0.2, 0.6]])
    np.testing.assert_allclose(back.force_model().force(p, u), fit.model.force(p, u),
                               rtol=1e-12)
    assert back.force_model().frame == "measurement"
    assert "current-measured" in back.report()


def test_validation(tmp_path, fit):
    cal = mp.Calibration.from_fit(fit)
    d = cal.to_dict()
    with pytest.raises(ValueError, match="unknown keys"):
        mp.Calibration.from_dict(d | {"gain": 1.0})
    with pytest.raises(ValueError, match="drag"):
        mp.Calibration.from_dict(d | {"drag": [-1.0, 1.0, 1.0]})
    with pytest.raises(ValueError, match="force_model_name"):
        mp.Calibration.from_dict(d | {"force_model": "magic"})
    bad = dict(d)
    bad["params"] = {"gain_x": 1.0}
    with pytest.raises(ValueError, match="missing"):
        mp.Calibration.from_dict(bad).force_model()
    with pytest.raises(ValueError, match=".toml or .json"):
        cal.save(tmp_path / "cal.txt")
    (tmp_path / "broken.toml").write_text("[calibration\n")
    with pytest.raises(ValueError, match="not valid"):
        mp.Calibration.load(tmp_path / "broken.toml")


def test_drag_and_delay_from_a_psd_fit(fit):
    from types import SimpleNamespace

    from magprobe.results import Quantity
    psd = SimpleNamespace(drag=Quantity(np.array([5.5e-8, 5.6e-8, 1.3e-7]),
                                        np.array([1e-9, 1e-9, 2e-9]), "N·s/m"),
                          delay=Quantity(np.array([0.011, 0.012, 0.013]),
                                         np.array([3e-4, 3e-4, 3e-4]), "s"))
    cal = mp.Calibration.from_fit(fit, psd=psd)
    np.testing.assert_array_equal(cal.drag, [5.5e-8, 5.6e-8, 1.3e-7])
    assert cal.loop_delay == pytest.approx(0.012)
    assert cal.loop_delay_stderr == pytest.approx(3e-4 / np.sqrt(3))
    np.testing.assert_array_equal(cal.drag_stderr, [1e-9, 1e-9, 2e-9])
    with pytest.raises(TypeError, match="psd"):
        mp.Calibration.from_fit(fit, psd=object())
