"""The estimator as a loop observer on the twin: estimates in the HDF5 log, offline = online,
and ``magprobe estimate LOG``."""

import numpy as np
import pytest

from magprobe.cli import main
from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import loop_fields, run_loop
from magprobe.estimation import JointEstimator, delay_samples, estimate_force_and_drag
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.io import RunLog
from magprobe.twin import Twin, TwinConfig


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory):
    cfg = TwinConfig.seed_1606(mode="fast", frame_drop_probability=0.02)
    plant = Twin(cfg, seed=8)
    tau_d = plant.effective_loop_delay()
    d = delay_samples(tau_d, cfg.camera_rate)
    g = cfg.true_drag
    est = JointEstimator(cfg.camera_rate, d, g, noise=cfg.camera_noise,
                         exposure=plant.effective_exposure)
    path = tmp_path_factory.mktemp("est") / "run.h5"
    with RunLog.create(path, fields=loop_fields(6, [est]), quantize=False) as log:  # exact
        res = run_loop(plant, PController(0.5 * stability_limit(g, tau_d)),
                       make_allocator("optimal", controller_model()), np.zeros(3), 1.0,
                       log=log, observers=[est])
    return path, res, est, d, cfg


def test_observer_writes_estimates_into_the_log(logged_run):
    path, res, est, d, cfg = logged_run
    data = RunLog.load(path)
    for name in ("kalman_force", "kalman_drag", "kalman_force_var", "kalman_drag_var",
                 "kalman_nis", "kalman_thermal_drag", "kalman_model_force"):
        assert name in data and data[name].shape == (len(res), 3), name
        np.testing.assert_array_equal(data[name], res.extras[name])
    assert data.units["kalman_force"] == "N"
    assert np.all(np.isfinite(data["kalman_force"])) and np.all(data["kalman_drag"] > 0)
    # the loop's model force reached the estimator (not NaN)
    assert np.all(np.isfinite(data["kalman_model_force"]))
    assert np.any(data.flagged(1))          # some frames were dropped ...
    assert np.isnan(data["kalman_nis"][data.flagged(1)]).all()   # ... and not used


def test_offline_on_the_log_equals_online(logged_run):
    path, res, est, d, cfg = logged_run
    st = est.settings
    off = estimate_force_and_drag(path, rate=cfg.camera_rate, delay=d, drag=st["drag"],
                                  noise=st["noise"], exposure=st["exposure"])
    on = res.extras["kalman_force"]
    np.testing.assert_allclose(off.force, on, rtol=1e-12, atol=1e-12 * np.max(np.abs(on)))
    np.testing.assert_allclose(off.drag, res.extras["kalman_drag"], rtol=1e-12)


def test_cli_estimate_on_the_log(logged_run, tmp_path, capsys):
    path, res, est, d, cfg = logged_run
    out = tmp_path / "est.json"
    code = main(["estimate", str(path), "--delay", str(d), "--drag", "3.71e-8",
                 "--noise", "6e-10", "--json", str(out)])
    assert code == 0
    assert "Joint Kalman" in capsys.readouterr().out
    assert out.is_file() and "nis_in_band_fraction" in out.read_text()
    assert main(["estimate", str(tmp_path / "missing.h5")]) == 2
