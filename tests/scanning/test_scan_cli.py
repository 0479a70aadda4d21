import json

import pytest

from magprobe.cli import main


@pytest.mark.parametrize("args, word", [
    (["--surface", "cheese"], "--surface"),
    (["--surface", "missing.npy"], "--surface"),
    (["--pixels", "1"], "--pixels"),
    (["--contact-force", "10"], "--contact-force"),
    (["--contact-force", "-0.1"], "--contact-force"),
    (["--force", "0.15"], "--contact-force"),       # the old spelling says what replaced it
    (["--calibration", "missing.toml"], "--calibration"),
])
def test_bad_scan_options_are_one_line_errors(capsys, tmp_path, args, word):
    assert main(["scan", *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_scan_command_writes_outputs(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["scan", "--quick", "--pixels", "4", "--surface", "bumps",
                 "--contact-force", "0.2", "--calibration", "nominal", "--out", str(out)]) == 0
    assert "probe settings: nominal" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    for k in ("scan.height_rmse_nm", "scan.mean_force_pN", "scan.force_std_pN",
              "scan.seconds_per_pixel"):
        assert k in m
    assert (out / "height.gsf").read_bytes().startswith(b"Gwyddion Simple Field 1.0\n")
    import h5py
    with h5py.File(out / "scan.h5") as f:
        assert f["height"].shape == (4, 4) and f["uncertainty"].attrs["unit"] == "m"
