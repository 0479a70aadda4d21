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


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_remanence_current_round_trip_and_settings(tmp_path, fit, suffix):
    """The remanence as equivalent currents travels: file → Calibration → TrapSettings,
    fed forward (−I_r) only when asked."""
    from magprobe.allocation import OffsetAllocator
    from magprobe.experiments.settings import TrapSettings
    i_r = np.array([0.03, -0.049, 0.03, -0.046, 0.054, -0.047])
    cal = mp.Calibration.from_fit(fit, drag=8.5e-6, loop_delay=2.9e-3, remanence_current=i_r)
    back = mp.Calibration.load(cal.save(tmp_path / f"cal{suffix}"))
    np.testing.assert_array_equal(back.remanence_current, i_r)
    assert back.to_dict() == cal.to_dict() and "remanence as currents" in back.report()
    assert mp.Calibration.load(mp.Calibration.from_fit(fit).save(
        tmp_path / f"plain{suffix}")).remanence_current is None       # optional
    plain = TrapSettings.from_calibration(back)
    np.testing.assert_array_equal(plain.remanence_current, i_r)
    assert plain.input_offset() is None and not isinstance(plain.allocator(),
                                                           OffsetAllocator)
    ff = TrapSettings.from_calibration(back, feed_forward=True)
    np.testing.assert_array_equal(ff.input_offset("current"), -i_r)
    assert ff.input_offset("hall") is None
    alloc = ff.allocator()
    assert isinstance(alloc, OffsetAllocator)
    p, f = np.zeros(3), np.array([0.0, 0.0, 1e-12])
    np.testing.assert_allclose(alloc.solve(p, f),
                               plain.allocator().solve(p, f) - i_r, rtol=0, atol=1e-12)
    assert ff.with_models(hall_model=ff.hall_model).feed_forward
    assert ff.with_models(current_model=ff.current_model).input_offset() is None
    assert ff.to_dict()["remanence_current_A"] == i_r.tolist()


def test_remanence_current_validation(fit):
    from magprobe.experiments.settings import TrapSettings
    with pytest.raises(ValueError, match="remanence_current"):
        mp.Calibration.from_fit(fit, remanence_current=[0.1, 0.2])
    hall_like = mp.Calibration.from_fit(fit).to_dict()
    with pytest.raises(ValueError, match="unknown keys"):
        mp.Calibration.from_dict(hall_like | {"remanence": [0.0] * 6})
    st = TrapSettings.nominal()
    with pytest.raises(ValueError, match="feed_forward"):
        TrapSettings(st.drag, st.delay, st.current_model, st.hall_model, feed_forward=True)
    with pytest.raises(TypeError, match="feed_forward"):
        TrapSettings(st.drag, st.delay, st.current_model, st.hall_model,
                     remanence_current=np.zeros(6), feed_forward=1)
    with pytest.raises(ValueError, match="remanence_current"):
        TrapSettings(st.drag, st.delay, st.current_model, st.hall_model,
                     remanence_current=np.zeros(4))
