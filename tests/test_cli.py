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
