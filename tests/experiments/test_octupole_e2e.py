"""End to end: `magprobe simulate --config octupole.toml` traps a bead with eight poles."""

import numpy as np

import magprobe as mp
from magprobe.cli import main
from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import run_loop
from magprobe.experiments.common import make_allocator
from magprobe.io import RunLog
from magprobe.plant import Measurement
from magprobe.schema import Flags


def _simulate(tmp_path, actuator, name, duration):
    cfg = actuator.save(tmp_path / f"{name}.toml")
    out = tmp_path / f"{name}.h5"
    rc = main(["simulate", "--config", str(cfg), "--duration", str(duration),
               "--out", str(out), "--seed", "3"])
    assert rc == 0
    return RunLog.load(out)


def test_octupole_simulate_traps_a_bead(tmp_path, capsys):
    log = _simulate(tmp_path, mp.Actuator.octupole(), "octupole", 1.0)
    assert "stopped" not in capsys.readouterr().out
    n = len(log["time"])
    assert n == 1606
    assert log["current_commanded"].shape == (n, 8)
    assert log["current_actual"].shape == log["hall_voltage"].shape == (n, 8)
    flags = np.asarray(log["flags"])
    assert not np.any(flags & (Flags.STOPPED | Flags.INFEASIBLE | Flags.ESCAPED))
    # trapped: after 0.3 s the tracking error std is tens of nm (free diffusion over the
    # same 0.7 s would be ~300 nm), and the true position never leaves the centre
    late = np.asarray(log["time"]) >= 0.3
    err = np.asarray(log["position_desired"])[late] - np.asarray(log["position_measured"])[late]
    std = err.std(axis=0) * 1e9
    assert np.all(std < 60.0), std
    assert np.max(np.abs(log["position_true"])) < 300e-9
    # all eight coils carry current (the allocation uses every pole)
    assert np.all(np.abs(log["current_actual"][late]).mean(axis=0) > 1e-3)


class _ModelPlant:
    """A bead moved by a force model: overdamped, no noise, one Euler step per frame
    (enough to see what the loop does with an actuator's allocations)."""

    camera_period = 1.0 / 1606
    drive = "current"

    def __init__(self, model, position, drag=3.7e-8):
        self.model, self.p, self.drag = model, np.asarray(position, float), drag
        self.n_poles = model.n_poles
        self.u = np.zeros(self.n_poles)
        self.t = 0.0

    def measure(self):
        return Measurement(self.t, self.p.copy(), np.zeros(self.n_poles), self.u.copy())

    def apply(self, inputs):
        self.u = np.asarray(inputs, dtype=float)

    def zero_currents(self):
        self.u = np.zeros(self.n_poles)

    def advance(self, dt):
        self.p = self.p + dt * self.model.force(self.p, self.u) / self.drag
        self.t += dt


def _hold(name, start, target):
    model = mp.ForceModel(mp.Actuator.preset(name), frame="measurement")
    plant = _ModelPlant(model, start)
    assert isinstance(plant, mp.Plant)
    kp = 0.3 * stability_limit(np.full(3, plant.drag), 3 * plant.camera_period)
    return run_loop(plant, PController(kp), make_allocator("optimal", model), target, 0.05)


def test_quadrupole_loop_stops_with_an_infeasibility_flag():
    """Four poles in a plane hold a bead in that plane, but cannot lift it out: the loop
    stops on the first unreachable force and flags it (no silent wrong currents)."""
    res = _hold("quadrupole", [0.2e-6, -0.1e-6, 0.0], np.zeros(3))
    assert not res.stopped and np.linalg.norm(res.position[-1]) < 1e-9
    res = _hold("quadrupole", [0.2e-6, -0.1e-6, 0.0], [0.0, 0.0, 0.5e-6])
    assert res.stopped and "not reachable with this 4-pole actuator" in res.stop_reason
    assert res.flags[-1] & Flags.INFEASIBLE and res.flags[-1] & Flags.STOPPED
    assert res.inputs.shape[1] == 4
    np.testing.assert_array_equal(res.inputs[-1], 0.0)
    # the same loop with the octupole lifts it
    res = _hold("octupole", [0.2e-6, -0.1e-6, 0.0], [0.0, 0.0, 0.5e-6])
    assert not res.stopped
    np.testing.assert_allclose(res.position[-1], [0, 0, 0.5e-6], atol=1e-9)


def test_summary_and_run_with_an_octupole_config(tmp_path, capsys):
    cfg = mp.Actuator.octupole().save(tmp_path / "octupole.toml")
    assert main(["summary", "--config", str(cfg)]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines()[2:] if ln.strip()]
    assert [int(r.split()[0]) for r in rows] == list(range(1, 9))
    # every coil alone: 109 G at the centre (the returned flux cancels, Σ u_i = 0)
    np.testing.assert_allclose([float(r.split()[1]) for r in rows], 109.2, rtol=2e-3)
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "rep")]) == 2
    assert "need a six-pole actuator, got 8 poles" in capsys.readouterr().err
