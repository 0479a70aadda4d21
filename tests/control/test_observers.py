"""Loop observers (issue 8): declared outputs reach LoopResult.extras and the run log;
truth is recorded only when the plant reports it."""

import numpy as np
import pytest

import magprobe as mp
from magprobe.control.controllers import PController
from magprobe.control.loop import loop_fields, run_loop
from magprobe.io import RunLog, load_hdf5
from magprobe.schema import FieldSpec


class CountingObserver:
    """Counts the samples it sees and echoes the model force and the applied inputs."""

    fields = {"obs_count": FieldSpec((), "", "int64", "samples seen"),
              "obs_model_force": FieldSpec((3,), "N", description="model force echoed"),
              "obs_inputs": FieldSpec((6,), "A", description="applied inputs echoed")}

    def __init__(self):
        self.n = 0

    def observe(self, measurement, inputs, model_force):
        self.n += 1
        return {"obs_count": self.n, "obs_model_force": model_force,
                "obs_inputs": np.array(inputs, copy=True)}


def test_observer_outputs_reach_extras_and_the_log(tmp_path, controller_force_model,
                                                  fast_twin_config):
    ob = CountingObserver()
    assert isinstance(ob, mp.Observer)
    twin = mp.Twin(fast_twin_config, seed=0)
    model = controller_force_model
    alloc = mp.OptimalAllocator(model).tracker()
    path = tmp_path / "observed.h5"
    with RunLog.create(path, fields=loop_fields(6, [ob]), seed=0) as log:
        res = run_loop(twin, PController(5e-6), alloc, np.zeros(3), 0.05, log=log,
                       observers=[ob])
    n = len(res)
    assert n == round(0.05 * 1606) and res.has_truth and not res.stopped
    np.testing.assert_array_equal(res.extras["obs_count"], np.arange(1, n + 1))
    np.testing.assert_array_equal(res.extras["obs_inputs"], res.inputs)
    # the loop passes the force its model predicts for the applied inputs at the
    # measured position: recompute it from the logged columns
    expected = model.force(res.position, res.inputs)
    np.testing.assert_allclose(res.extras["obs_model_force"], expected, rtol=1e-12, atol=0)
    assert np.any(np.abs(expected) > 1e-15)   # the trap does push

    data = load_hdf5(path)
    assert data.units["obs_model_force"] == "N" and data.units["obs_inputs"] == "A"
    for name in ob.fields:
        np.testing.assert_array_equal(data[name], res.extras[name])
    assert data["obs_count"].dtype == np.int64
    # stored in fixed point: 1e-11 m steps
    np.testing.assert_allclose(data["position_true"], res.true_position, rtol=0, atol=0.5e-11)


class TruthlessPlant:
    """A hardware-like plant double: γṗ = F with u[:3] as forces in pN, no truth."""

    camera_period = 1e-3
    n_poles = 6
    drive = "current"

    def __init__(self):
        self.t, self.p, self.u = 0.0, np.array([1e-6, 0.0, 0.0]), np.zeros(6)

    def measure(self):
        return mp.Measurement(t=self.t, position=self.p.copy(), hall_voltages=np.zeros(6),
                              currents=self.u.copy())

    def apply(self, inputs):
        self.u = np.array(inputs, dtype=float)

    def advance(self, dt):
        self.p = self.p + dt * self.u[:3] * 1e-12 / 1e-7
        self.t += dt

    def zero_currents(self):
        self.u = np.zeros(6)


class ForceAllocator:
    class model:  # noqa: N801 - a namespace standing in for a ForceModel
        input_limit = 50.0

        @staticmethod
        def force(p, u):
            return np.asarray(u)[:3] * 1e-12

    def solve(self, p, f):
        return np.concatenate([np.asarray(f) * 1e12, np.zeros(3)])


def test_plant_without_truth_logs_no_true_position(tmp_path):
    plant = TruthlessPlant()
    assert isinstance(plant, mp.Plant)
    ob = CountingObserver()
    fields = loop_fields(6, [ob], truth=False)
    assert "position_true" not in fields
    path = tmp_path / "hardware.h5"
    with RunLog.create(path, fields=fields) as log:
        res = run_loop(plant, PController(2e-5), ForceAllocator(), np.zeros(3), 0.05, log=log,
                       observers=[ob], safety=False)
    assert not res.has_truth
    assert np.all(np.isnan(res.true_position))
    with pytest.raises(ValueError, match="no true positions"):
        res.tracking_error(true=True)
    data = load_hdf5(path)
    assert "position_true" not in data
    np.testing.assert_allclose(data["obs_model_force"], res.inputs[:, :3] * 1e-12)
    assert abs(res.position[-1, 0]) < 0.5 * 1e-6          # it converged toward 0


def test_observer_field_clash_and_bad_observer_are_rejected():
    class Clash:
        fields = {"flags": FieldSpec(())}

        def observe(self, m, u, f):
            return {"flags": 0}

    with pytest.raises(ValueError, match="already a field"):
        loop_fields(6, [Clash()])
    with pytest.raises(TypeError, match="observers"):
        loop_fields(6, [object()])


def test_observer_without_log_fields_stays_in_extras(tmp_path, controller_force_model,
                                                     fast_twin_config):
    """A log created without an observer's fields (a scores-only observer, e.g. the
    twin's truth) gets none of them; the outputs stay in LoopResult.extras."""
    from magprobe.experiments.twin_truth import TwinTruthObserver
    ob = TwinTruthObserver()
    assert ob.scores_only
    twin = mp.Twin(fast_twin_config, seed=0)
    alloc = mp.OptimalAllocator(controller_force_model).tracker()
    path = tmp_path / "instrument.h5"
    with RunLog.create(path, fields=loop_fields(6, [], truth=False), seed=0) as log:
        res = run_loop(twin, PController(5e-6), alloc, np.zeros(3), 0.03, log=log,
                       observers=[ob])
    assert np.all(np.isfinite(res.extras["twin_force"]))
    data = load_hdf5(path)
    for name in ("position_true", "twin_flux", "twin_force"):
        assert name not in data
