"""The magprobe command: help, summary, clear errors."""

import subprocess
import sys

from magprobe.cli import main


def test_summary_prints_table(capsys):
    assert main(["summary"]) == 0
    out = capsys.readouterr().out
    assert "coil" in out and "109.16" in out


def test_bad_config_is_one_line_error(capsys, tmp_path):
    assert main(["summary", "--config", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("magprobe: error: --config")


def test_help_exits_zero():
    r = subprocess.run([sys.executable, "-m", "magprobe.cli", "--help"], capture_output=True,
                       text=True, check=False)
    assert r.returncode == 0 and "summary" in r.stdout


def test_simulate_then_psd_on_the_log(tmp_path, capsys):
    log = tmp_path / "trap.h5"
    # 2 s (3212 frames): enough for the psd command's fit; the physics of the fit is
    # checked in tests of calibration and experiments
    assert main(["simulate", "--duration", "2", "--out", str(log), "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and log.is_file()
    from magprobe.io import RunLog
    data = RunLog.load(log)
    assert data.seed == 3 and data["position_measured"].shape[1] == 3
    assert data.units["position_measured"] == "m"
    js = tmp_path / "fit.json"
    assert main(["psd", str(log), "--json", str(js), "--exclude", "70:73"]) == 0
    out = capsys.readouterr().out
    assert "stiffness" in out.lower() and js.is_file()


def test_bad_options_are_one_line_errors(capsys, tmp_path):
    assert main(["psd", str(tmp_path / "none.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such file" in err[0]
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    assert main(["psd", str(bad)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["run", "--stages", "nope", "--out", str(tmp_path / "r")]) == 2
    assert "unknown stage" in capsys.readouterr().err
    assert main(["simulate", "--duration", "-1", "--out", str(tmp_path / "x.h5")]) == 2
    assert "--duration" in capsys.readouterr().err
    assert main(["simulate", "--duration", "0.1", "--out", str(tmp_path / "x.txt")]) == 2
    assert "--out" in capsys.readouterr().err
    r = subprocess.run([sys.executable, "-m", "magprobe.cli", "run", "--seed", "abc"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_run_models_stage_writes_report(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["run", "--stages", "models", "--out", str(out), "--workers", "1"]) == 0
    import json
    m = json.loads((out / "metrics.json").read_text())
    assert abs(m["model.Fx_pN_coil1_1A"]["value"] - 30.16) < 0.01
    assert m["allocation.norm_A_10pN_x"]["seed"] == 0.520
    html = (out / "index.html").read_text()
    assert "<table>" in html and "model.Fx_pN_coil1_1A" in html
