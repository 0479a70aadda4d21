"""End to end: `magprobe simulate --config octupole.toml` traps a bead with eight poles."""

import numpy as np

import magprobe as mp
from magprobe.cli import main
from magprobe.io import RunLog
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


def test_quadrupole_simulate_stops_with_an_infeasibility_flag(tmp_path, capsys):
    """Four poles in a plane cannot hold the bead along z: the loop stops on the first
    unreachable force and flags it (no silent wrong currents)."""
    log = _simulate(tmp_path, mp.Actuator.quadrupole(), "quadrupole", 0.2)
    out = capsys.readouterr().out
    assert "stopped: allocation failed" in out and "not reachable" in out
    flags = np.asarray(log["flags"])
    assert flags[-1] & Flags.INFEASIBLE and flags[-1] & Flags.STOPPED
    assert log["current_commanded"].shape[1] == 4
    np.testing.assert_array_equal(log["current_commanded"][-1], 0.0)
