"""Every subcommand, fed bad options and bad files, answers with one line on stderr and a
non-zero exit code (issue 9), and the defects of the issue stay fixed."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from magprobe.cli import CLIError, main

SRC = str(Path(__file__).parents[2] / "src")


def one_error_line(capsys, code, argv, match=None):
    """Run main(argv): the exit code, and exactly one stderr line, an error."""
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code, (argv, rc, err)
    assert len(err) == 1 and err[0].startswith("magprobe: error: "), (argv, err)
    if match is not None:
        assert match in err[0], (argv, err)
    return err[0]


@pytest.fixture(scope="module")
def trap_log(tmp_path_factory):
    """A 2 s trapped run written by `magprobe simulate`."""
    d = tmp_path_factory.mktemp("cli")
    log = d / "trap.h5"
    assert main(["simulate", "--duration", "2", "--out", str(log), "--seed", "5"]) == 0
    return log


def test_psd_default_path_without_exclude(trap_log, tmp_path, capsys):
    """Defect: `magprobe psd LOG` without --exclude raised TypeError."""
    assert main(["psd", str(trap_log)]) == 0
    assert "stiffness" in capsys.readouterr().out.lower()
    from magprobe.io import RunLog
    csv = tmp_path / "trap.csv"
    RunLog.load(trap_log).to_csv(csv)
    assert main(["psd", str(csv)]) == 0


def test_psd_truncated_and_corrupt_logs(trap_log, tmp_path, capsys):
    """Defect: a truncated .h5 hung (> 400 s); a zeroed 4 kB block gave a traceback."""
    raw = trap_log.read_bytes()
    half = tmp_path / "half.h5"
    half.write_bytes(raw[:len(raw) // 2])
    # a real process with a timeout: a hang fails the test instead of blocking it, and
    # the one line is all a user sees (no traceback)
    r = subprocess.run([sys.executable, "-m", "magprobe", "psd", str(half)], timeout=120,
                       capture_output=True, text=True, env={"PYTHONPATH": SRC, "PATH": ""})
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "truncated" in err[0], r.stderr
    assert "Traceback" not in r.stderr
    for offset in (len(raw) // 3, len(raw) // 2, 2 * len(raw) // 3):
        bad = bytearray(raw)
        bad[offset:offset + 4096] = bytes(4096)
        z = tmp_path / f"zero{offset}.h5"
        z.write_bytes(bytes(bad))
        line = one_error_line(capsys, 2, ["psd", str(z)], "cannot read")
        assert "corrupt" in line
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    one_error_line(capsys, 2, ["psd", str(empty)], "not an HDF5 file")


def test_outputs_checked_before_work(trap_log, tmp_path, capsys):
    """Defect: --plot into a missing folder / --json under a file: traceback after the fit."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    one_error_line(capsys, 2, ["psd", str(trap_log), "--plot", str(tmp_path / "no/x.png")],
                   "--plot")
    one_error_line(capsys, 2, ["psd", str(trap_log), "--json", str(afile / "fit.json")],
                   "--json")
    one_error_line(capsys, 2, ["psd", str(trap_log), "--plot", str(tmp_path / "x.gif")],
                   "--plot")
    one_error_line(capsys, 2, ["psd", str(trap_log), "--exclude", "73:70"], "--exclude")
    one_error_line(capsys, 2, ["psd", str(trap_log), "--exclude", "a:b"], "--exclude")
    one_error_line(capsys, 2, ["psd", str(trap_log), "--skip", "1e9"], "256 samples")
    js = tmp_path / "fit.json"
    assert main(["psd", str(trap_log), "--json", str(js)]) == 0
    assert "stiffness" in json.loads(js.read_text())


@pytest.mark.parametrize("argv, match", [
    (["simulate", "--duration", "nan"], "--duration"),
    (["simulate", "--duration", "inf"], "--duration"),
    (["simulate", "--duration", "0"], "--duration"),
    (["simulate", "--kp-fraction", "-1"], "--kp-fraction"),
    (["simulate", "--seed", "-3"], "--seed"),
    (["simulate", "--rate", "100"], "--rate"),
    (["summary", "--current", "nan"], "--current"),
    (["summary", "--current", "inf"], "--current"),
    (["summary", "--current", "100"], "3 A"),
    (["summary", "--current", "0"], "--current"),
    (["run", "--workers", "0"], "--workers"),
    (["run", "--workers", "-1"], "--workers"),
    (["run", "--stages", ","], "--stages"),
    (["run", "--stages", "models,nope"], "unknown stage"),
    (["run", "--seed", "abc"], "--seed"),
    (["psd"], "LOG"),
    (["psd", "x.h5", "--rate", "-5"], "--rate"),
    (["psd", "x.h5", "--temperature", "nan"], "--temperature"),
    (["psd", "x.h5", "--skip", "-1"], "--skip"),
    (["psd", "x.h5", "--model", "magic"], "--model"),
    (["estimate", "x.h5", "--drag", "-1"], "--drag"),
    (["estimate", "x.h5", "--delay", "nan"], "--delay"),
    (["estimate", "x.h5", "--noise", "-1e-9"], "--noise"),
    (["estimate", "x.h5", "--rate", "0"], "--rate"),
    (["estimate", "none.h5"], "no such file"),
    (["nosuchcommand"], "invalid choice"),
])
def test_bad_options_one_line(capsys, argv, match):
    one_error_line(capsys, 2, argv, match)


def test_bad_files_one_line(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("this is = = not toml")
    one_error_line(capsys, 2, ["simulate", "--out", str(afile / "x.h5")], "--out")
    one_error_line(capsys, 2, ["simulate", "--out", str(tmp_path / "new/dir/x.h5")],
                   "does not exist")
    assert not (tmp_path / "new").exists()
    one_error_line(capsys, 2, ["simulate", "--out", str(afile)], "--out")
    one_error_line(capsys, 2, ["simulate", "--twin-config", str(bad_toml), "--out",
                               str(tmp_path / "s.h5")], "--twin-config")
    one_error_line(capsys, 2, ["simulate", "--faults", str(bad_toml), "--out",
                               str(tmp_path / "s.h5")], "--faults")
    one_error_line(capsys, 2, ["summary", "--config", str(bad_toml)], "--config")
    one_error_line(capsys, 2, ["run", "--config", str(bad_toml)], "--config")
    one_error_line(capsys, 2, ["run", "--out", str(afile)], "--out")
    one_error_line(capsys, 2, ["run", "--out", str(tmp_path / "no/such/dir")], "--out")
    one_error_line(capsys, 2, ["psd", str(tmp_path / "none.h5")], "no such file")
    one_error_line(capsys, 2, ["psd", str(afile)], "cannot read")
    one_error_line(capsys, 2, ["estimate", str(afile)], "cannot read")
    one_error_line(capsys, 2, ["estimate", str(afile), "--exposure", "2"], "--exposure")
    one_error_line(capsys, 2, ["estimate", str(afile), "--plot", str(tmp_path / "n/e.png")],
                   "--plot")
    csv = tmp_path / "bad.csv"
    csv.write_text("time,position_measured_0\n0.0,1e-9\n0.1,2e-9\n0.05,1e-9\n")
    one_error_line(capsys, 2, ["psd", str(csv)], "non-monotonic time")
    csv.write_text("time,position_measured_0\n0.0,1e-9\n0.1,2e-9\n0.2\n")
    one_error_line(capsys, 2, ["psd", str(csv)], "truncated")
    csv.write_text("time,x\n0.0,1e-9\n0.1,2e-9\n")
    one_error_line(capsys, 2, ["psd", str(csv)], "missing field")
    csv.write_bytes(b"\xff\xfe\x00garbage")
    one_error_line(capsys, 2, ["psd", str(csv)], "cannot read")
    with h5py.File(tmp_path / "foreign.h5", "w") as f:
        f["time"] = np.arange(3.0)
    one_error_line(capsys, 2, ["psd", str(tmp_path / "foreign.h5")], "not a magprobe run log")


def test_psd_names_nan_bursts(tmp_path, capsys):
    from magprobe.io import RunLog
    n = 2000
    x = np.random.default_rng(0).normal(size=(n, 3)) * 3e-8
    x[900:950] = np.nan
    with RunLog.create(tmp_path / "nan.h5", fields=["time", "position_measured"]) as log:
        log.extend(time=np.arange(n) / 1606.0, position_measured=x)
    rc = main(["psd", str(tmp_path / "nan.h5")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("magprobe: error:") and "900–949" in err[-1]
    assert any(e.startswith("magprobe: warning:") and "900–949" in e for e in err[:-1])


def tiny_stage(ctx):
    return {"tiny.answer": {"value": 42, "unit": ""}}, {"title": "tiny", "text": ""}


def test_existing_outputs_need_force(trap_log, tmp_path, capsys, monkeypatch):
    """Defect: simulate overwrote an .h5 silently; run --out left stale logs."""
    from magprobe.experiments import pipeline
    monkeypatch.setitem(pipeline.STAGES, "tiny", tiny_stage)
    out = tmp_path / "s.h5"
    out.write_bytes(trap_log.read_bytes())
    one_error_line(capsys, 2, ["simulate", "--duration", "0.1", "--out", str(out)], "--force")
    assert main(["simulate", "--duration", "0.1", "--out", str(out), "--force"]) == 0
    rep = tmp_path / "rep"
    (rep / "logs").mkdir(parents=True)
    (rep / "logs" / "stale.h5").write_bytes(b"old")
    (rep / "metrics.json").write_text("{}")
    (rep / "notes.txt").write_text("mine")
    capsys.readouterr()
    one_error_line(capsys, 2, ["run", "--stages", "tiny", "--workers", "1", "--out",
                               str(rep)], "--force")
    assert (rep / "logs" / "stale.h5").exists()
    assert main(["run", "--stages", "tiny", "--workers", "1", "--out", str(rep),
                 "--force"]) == 0
    assert not (rep / "logs").exists() and (rep / "notes.txt").read_text() == "mine"
    m = json.loads((rep / "metrics.json").read_text())
    assert m["run.status"]["value"] == "complete" and "run.seconds" not in m


def test_tour_with_constant_allocator_starts_on_the_path(tmp_path, capsys):
    """Defect: the bead started at the origin, diverged after 21 samples, NaN std, exit 0."""
    out = tmp_path / "tour.h5"
    assert main(["simulate", "--trajectory", "tour", "--allocator", "constant",
                 "--duration", "0.5", "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert "nan" not in line.lower()
    from magprobe.io import RunLog
    data = RunLog.load(out)
    assert len(data) == 803 and not np.any(data.flagged(8))


def test_unstable_trap_warns_and_a_stopped_run_fails(tmp_path, capsys):
    """Defect: --kp-fraction 3 was accepted without a word; a stop/NaN exited 0."""
    rc = main(["simulate", "--kp-fraction", "3", "--duration", "1", "--out",
               str(tmp_path / "u.h5")])
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("magprobe: warning: --kp-fraction 3")
    from magprobe.io import RunLog
    data = RunLog.load(tmp_path / "u.h5")
    # OSCILLATING (a limit cycle) or ESCAPED (the bead thrown out): flagged either way
    assert np.any(data.flagged(128)) or np.any(data.flagged(4))
    if rc != 0:
        assert len(err) == 2 and err[1].startswith("magprobe: error: simulate: the run "
                                                   "stopped")
    faults = tmp_path / "f.toml"
    faults.write_text('[[faults]]\nkind = "open_coil"\npole = 1\nstart = 0.2\n')
    line = one_error_line(capsys, 1, ["simulate", "--duration", "0.5", "--faults",
                                      str(faults), "--out", str(tmp_path / "f.h5")],
                          "coil_fault")
    assert "log kept" in line
    assert RunLog.load(tmp_path / "f.h5").flagged(512).sum() == 1


def test_unexpected_errors_are_one_line_and_debug_shows_them(monkeypatch, tmp_path, capsys):
    import magprobe.cli as cli

    def boom(args):
        raise RuntimeError("kaboom\nsecond line")
    monkeypatch.setattr(cli, "cmd_summary", boom)
    line = one_error_line(capsys, 1, ["summary"], "RuntimeError: kaboom second line")
    assert "--debug" in line
    with pytest.raises(RuntimeError):
        main(["summary", "--debug"])
    with pytest.raises(CLIError):
        main(["--debug", "psd", str(tmp_path / "none.h5")])


def test_sweep_store_of_other_options_is_one_line(tmp_path, capsys):
    """Defect: a store written with settings = "nominal" resumed with "psd" mixed the two
    studies' results; now the CLI refuses in one line naming the option."""
    grid = "[grid]\nkp_fraction = [0.5]\ndelay_samples = [1]\ncamera_rate = [400.0]\n"
    for settings in ("nominal", "psd"):
        (tmp_path / f"{settings}.toml").write_text(
            f'study = "stability_map"\nbackend = "serial"\nstore = "map.h5"\n{grid}'
            f'[options]\nsettings = "{settings}"\n')
    # --max-points 0 writes the store's identity and computes nothing (then errors)
    one_error_line(capsys, 2, ["sweep", str(tmp_path / "nominal.toml"), "--max-points", "0",
                               "--no-progress"], "no point computed")
    one_error_line(capsys, 2, ["sweep", str(tmp_path / "psd.toml"), "--max-points", "0",
                               "--no-progress"],
                   'study options settings ("nominal" there, "psd" here)')
