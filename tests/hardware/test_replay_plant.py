"""ReplayPlant: a recorded twin run replayed through the loop (bit for bit), open-loop
replay through another controller, the end of a recording, the CLI round trip."""

import numpy as np
import pytest

from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import loop_fields, run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.io import RunLog, read_recording, write_recording_csv
from magprobe.plant import Plant
from magprobe.plants import ReplayPlant
from magprobe.schema import Flags
from magprobe.twin import Twin, TwinConfig

CFG = TwinConfig.seed_1606(mode="fast", frame_drop_probability=0.02)


def _parts():
    model = controller_model()
    kp = 0.48 * stability_limit(CFG.true_drag, Twin(CFG).effective_loop_delay())
    return model, kp


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    """A 0.3 s trap on the fast twin (dropped frames included), logged."""
    path = tmp_path_factory.mktemp("replay") / "trap.h5"
    model, kp = _parts()
    # bit-for-bit replay needs the exact float64 log (fixed point rounds the positions)
    with RunLog.create(path, fields=loop_fields(6), attrs={"twin": CFG.to_dict()},
                       seed=7, quantize=False) as log:
        res = run_loop(Twin(CFG, seed=7), PController(kp), make_allocator("optimal", model),
                       np.zeros(3), 0.3, log=log, max_input=model.input_limit)
    return path, res


def _replay(source, kp=None, allocator="optimal", duration=None):
    model, kp0 = _parts()
    plant = ReplayPlant(source)
    res = run_loop(plant, PController(kp0 if kp is None else kp),
                   make_allocator(allocator, model), np.zeros(3),
                   plant.duration if duration is None else duration,
                   max_input=model.input_limit)
    return plant, res


def test_replay_reproduces_the_logged_commands_bit_for_bit(twin_run):
    path, res = twin_run
    assert np.count_nonzero(res.flags & int(Flags.FRAME_DROPPED)) > 0   # drops exercised
    plant, rep = _replay(path)
    assert isinstance(plant, Plant) and len(rep) == len(res) and not rep.stopped
    logged = RunLog.load(path)["current_commanded"]
    assert np.array_equal(plant.commands, logged)         # exact, not allclose
    assert np.array_equal(rep.inputs, res.inputs)
    assert np.array_equal(rep.flags, res.flags)
    assert np.array_equal(rep.true_position, res.true_position)   # truth carried along
    assert plant.command_difference() == 0.0


def test_csv_form_of_the_log_replays_the_same(twin_run, tmp_path):
    path, res = twin_run
    csv = tmp_path / "trap.csv"
    RunLog.load(path).to_csv(csv)
    plant, rep = _replay(csv)
    assert plant.camera_period == Twin(CFG).camera_period     # from the logged twin rate
    assert plant.command_difference() == 0.0
    assert np.array_equal(rep.inputs, res.inputs)


def test_another_controller_is_replayed_open_loop(twin_run):
    path, res = twin_run
    plant, rep = _replay(path, kp=0.5 * _parts()[1])
    assert np.array_equal(rep.position, res.position)      # the recorded positions, unmoved
    np.testing.assert_allclose(rep.desired_force, 0.5 * res.desired_force, rtol=1e-12,
                               atol=1e-30)
    assert plant.command_difference() > 1e-3               # its own commands, A


def test_replay_past_the_end_stops_cleanly(twin_run):
    path, res = twin_run
    plant, rep = _replay(path, duration=res.t.size * CFG.camera_period + 0.01)
    assert rep.stopped and "recording ends" in rep.stop_reason
    assert len(rep) == len(res) + 1 and rep.flags[-1] & int(Flags.STOPPED)
    assert np.isnan(rep.position[-1]).all() and not rep.inputs[-1].any()
    assert plant.zeroed == [len(res)]


def test_plain_csv_recording_and_bad_input(twin_run, tmp_path):
    path, res = twin_run
    rec = read_recording(path)
    csv = write_recording_csv(rec, tmp_path / "plain.csv")
    plant = ReplayPlant(csv)
    m = plant.measure()
    assert m.truth is None and m.t == rec.time[0]
    np.testing.assert_array_equal(m.position, rec.position[0])
    with pytest.raises(ValueError, match="recording: has no logged commands"):
        plant.command_difference()
    with pytest.raises(ValueError, match="dt: expected a whole number"):
        plant.advance(0.4 * plant.camera_period)
    with pytest.raises(ValueError, match="inputs: expected shape"):
        plant.apply(np.zeros(5))
    with pytest.raises(TypeError, match="recording: expected a path"):
        ReplayPlant(42)
    with pytest.raises(FileNotFoundError, match="recording"):
        ReplayPlant(tmp_path / "missing.h5")


def test_cli_replay_of_a_simulated_log(tmp_path, capsys):
    from magprobe.cli import main
    cfg_path = tmp_path / "fast.toml"
    TwinConfig.seed_1606(mode="fast").save(cfg_path)
    log = tmp_path / "run.h5"
    fixed = tmp_path / "fixed.h5"
    for path, extra in ((log, ["--float64"]), (fixed, [])):
        assert main(["simulate", "--twin-config", str(cfg_path), "--duration", "0.2",
                     "--trajectory", "circle", "--out", str(path), *extra]) == 0
    capsys.readouterr()
    assert main(["replay", str(log)]) == 0
    out = capsys.readouterr().out
    assert "largest |replayed - logged| command: 0 A" in out
    # a fixed-point log: the commands (1e-4 A steps) and the positions the controller
    # sees (1e-11 m) are rounded, so the replay agrees to a few steps, not bit for bit
    assert main(["replay", str(fixed)]) == 0
    diff = float(capsys.readouterr().out.split("command: ")[1].split()[0])
    assert 0 < diff < 5e-4
    assert main(["replay", str(log), "--allocator", "constant"]) == 0
    out = capsys.readouterr().out
    assert "different controller" in out and "command: 0 A" not in out
    plain = tmp_path / "plain.h5"
    with RunLog.create(plain, attrs={}, seed=0) as lg:
        lg.append(time=0.0, position_measured=np.zeros(3), position_true=np.zeros(3),
                  position_desired=np.zeros(3), force_desired=np.zeros(3),
                  current_commanded=np.zeros(6), current_actual=np.zeros(6),
                  hall_voltage=np.zeros(6))
    assert main(["replay", str(plain)]) == 2
    assert "lack" in capsys.readouterr().err
