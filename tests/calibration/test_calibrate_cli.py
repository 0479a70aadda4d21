"""`magprobe calibrate FILE... --model NAME --drag ... --out cal.toml`."""

import numpy as np
import pytest

import magprobe as mp
from magprobe.calibration.synthetic import sinusoid_inputs, synthetic_recording
from magprobe.cli import main
from magprobe.io.recording import write_recording_csv


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory):
    true = mp.ForceModel(mp.Actuator.hexapole(flux_matrix="measured"), frame="measurement",
                         gain=[1.2, 0.9, 1.1])
    rec = synthetic_recording(true, sinusoid_inputs(600, 100.0, 1.0), 8.5e-6, 100.0)
    return write_recording_csv(rec, tmp_path_factory.mktemp("cal") / "run.csv")


def test_calibrate_writes_a_loadable_calibration(tmp_path, csv_file, capsys):
    out = tmp_path / "cal.toml"
    rc = main(["calibrate", str(csv_file), "--model", "current-measured", "--drag", "8.5e-6",
               "--loop-delay", "0.012", "--out", str(out), "--json", str(tmp_path / "f.json")])
    assert rc == 0
    assert "error per point" in capsys.readouterr().out
    cal = mp.Calibration.load(out)
    assert cal.force_model_name == "current-measured" and cal.loop_delay == 0.012
    np.testing.assert_allclose([cal.params[f"gain_{a}"] for a in "xyz"], [1.2, 0.9, 1.1],
                               rtol=1e-7)
    assert cal.sources == [str(csv_file)]


@pytest.mark.parametrize("argv, match", [
    (["--drag", "1e-6", "2e-6"], "--drag"),
    (["--drag", "8.5e-6", "--model", "hall"], "Hall"),
    (["--drag", "8.5e-6", "--out", "cal.txt"], "--out"),
])
def test_calibrate_errors_are_one_line(tmp_path, csv_file, capsys, argv, match):
    argv = [a if a != "cal.txt" else str(tmp_path / "cal.txt") for a in argv]
    rc = main(["calibrate", str(csv_file), *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


def test_calibrate_missing_file(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path / "none.csv"), "--drag", "1e-6"]) == 2
    assert "FILE" in capsys.readouterr().err


def test_help_documents_the_csv_columns(capsys):
    assert main(["calibrate", "--help"]) == 0       # --help exits 0 through main()
    out = capsys.readouterr().out
    for col in ("time_s", "x_m", "I1_A", "VH1_V", "temperature_K"):
        assert col in out
