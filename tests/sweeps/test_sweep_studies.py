"""Built-in studies, the spec of `magprobe sweep`, and the stability map against theory."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import magprobe as mp
from magprobe.cli import main
from magprobe.sweeps import make_grid
from magprobe.sweeps.spec import load_spec, parse_spec
from magprobe.sweeps.stability import stability_summary
from magprobe.sweeps.studies import ForceEnvelope, StabilityMap, fibonacci_directions, spread

MAP = {"study": "stability_map", "backend": "serial",
       "grid": {"kp_fraction": [0.8, 1.2], "delay_samples": [1, 3], "camera_rate": [400.0]}}


@pytest.mark.slow
def test_import_magprobe_loads_no_dask_or_xarray():
    code = ("import sys, magprobe; bad = [m for m in ('dask', 'distributed', 'xarray', "
            "'h5netcdf', 'tqdm') if m in sys.modules]; print(bad); assert not bad")
    src = str(Path(__file__).resolve().parents[2] / "src")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": src, "PATH": ""})
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("change, exc, match", [
    ({"study": "stabilty_map"}, ValueError, "expected one of"),
    ({"study": 3}, TypeError, "study"),
    ({"grid": {}}, ValueError, "empty"),
    ({"grid": {"kp_fraction": [], "delay_samples": [1], "camera_rate": [400.0]}},
     ValueError, "at least one value"),
    ({"grid": {"kp_fraction": 0.5, "delay_samples": [1], "camera_rate": [400.0]}},
     TypeError, "list of values"),
    ({"grid": {"kp_fraction": [0.5], "camera_rate": [400.0]}}, ValueError, "missing"),
    ({"grid": {**MAP["grid"], "gain": [1.0]}}, ValueError, "unknown"),
    ({"grid": [1, 2]}, TypeError, "table"),
    ({"options": {"durration": 1.0}}, ValueError, "unknown"),
    ({"options": {"duration": "long"}}, TypeError, "duration"),
    ({"seed": "zero"}, TypeError, "seed"),
    ({"backend": "mpi"}, ValueError, "backend"),
    ({"workers": 2.5}, TypeError, "workers"),
    ({"colour": "red"}, ValueError, "unknown keys"),
])
def test_bad_specs_are_refused_clearly(change, exc, match):
    with pytest.raises(exc, match=match):
        parse_spec({**MAP, **change})


def test_cli_bad_spec_exits_2(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text('study = "nope"\n[grid]\nx = [1]\n')
    assert main(["sweep", str(bad)]) == 2
    assert "expected one of" in capsys.readouterr().err


def test_bad_point_values_name_the_key():
    with pytest.raises(ValueError, match="kp_fraction"):
        StabilityMap()({"kp_fraction": -1.0, "delay_samples": 1, "camera_rate": 400.0},
                       np.random.default_rng(0))


@pytest.mark.slow
def test_cli_sweep_force_envelope(tmp_path, capsys):
    spec = tmp_path / "env.toml"
    spec.write_text('study = "force_envelope"\nworkers = 2\nstore = "env.h5"\n'
                    '[grid]\ncurrent_limit = [0.5, 1.0, 2.0]\n'
                    'allocator = ["optimal", "constant"]\n[options]\nn_directions = 12\n')
    assert main(["sweep", str(spec), "--no-progress", "--backend", "serial"]) == 0
    assert "6/6 points" in capsys.readouterr().out
    ds = mp.sweeps.open_sweep(tmp_path / "env.h5")
    f = np.asarray(ds["force_min"].sel(allocator="optimal").values)
    ds.close()
    # the exact allocator's force grows with the square of the current limit
    np.testing.assert_allclose(f / f[0], np.array([0.5, 1.0, 2.0]) ** 2 / 0.25, rtol=1e-9)


def test_force_envelope_optimal_beats_constant():
    fe = ForceEnvelope(n_directions=8)
    rng = np.random.default_rng(0)
    opt = fe({"current_limit": 1.0, "allocator": "optimal"}, rng)
    const = fe({"current_limit": 1.0, "allocator": "constant"}, rng)
    assert opt["force_min"] >= const["force_min"] * (1 - 1e-9)
    d = fibonacci_directions(50)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert abs(d.mean(axis=0)).max() < 0.05


@pytest.mark.slow      # the map first calibrates by PSD on the twin's data (5 s simulated)
def test_stability_boundary_agrees_with_nyquist_limit(tmp_path, capsys):
    """The spec example of docs/formats.md through `magprobe sweep`: the measured
    boundary brackets πγ/(2τ_D) on a 0.4-wide grid; a re-run resumes from the store."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "formats.md").read_text("utf-8")
    block = next(b for b in re.findall(r"```toml\n(.*?)```", text, flags=re.S)
                 if "study =" in b)
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(block, encoding="utf-8")
    assert main(["sweep", str(spec_path), "--no-progress", "--figure",
                 str(tmp_path / "map.png")]) == 0
    out = capsys.readouterr().out
    assert "boundary within the grid resolution (0.4 of πγ/(2τ_D)): yes" in out
    assert (tmp_path / "map.png").stat().st_size > 0
    spec = load_spec(spec_path)
    assert spec.grid.describe() == make_grid(MAP["grid"]).describe()
    res = spec.run(progress=False)                    # everything comes from the store
    assert res.timing["computed"] == 0 and res.timing["skipped"] == 4
    summ = stability_summary(res)
    assert summ.agrees, summ.report()
    assert summ.agrees_with_truth, summ.report()     # the twin's own πγ/(2τ_D) scores it
    assert np.all(summ.lower == 0.8) and np.all(summ.upper == 1.2)
    assert summ.delay[1, 0] > summ.delay[0, 0]        # τ_D grows with the delay frames
    ds = res.to_xarray()
    ratio = (np.asarray(ds["std"].sel(kp_fraction=0.8).values)
             / np.asarray(ds["theory_std"].sel(kp_fraction=0.8).values))   # per axis
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio           # Eq. 3.8 spread


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured (seed 0, PSD-calibrated map): 4 of 6 "
                   "setups bracket πγ̂/(2τ̂_D) within ±10 %, but at 1606 Hz with 1 frame the "
                   "trap is still stable at 1.1 (1.16 of the twin's own πγ/(2τ_D)) and at "
                   "400 Hz with 4 frames unstable already at 0.9 (0.923 of it): the "
                   "continuous-delay limit misses the sampled loop with exposure and "
                   "latency by more than the grid step there; not yet explained")
def test_stability_boundary_fine_grid_two_rates():
    grid = {"kp_fraction": [0.9, 1.1], "delay_samples": [1, 2, 4],
            "camera_rate": [400.0, 1606.0]}
    summ = stability_summary(mp.sweep(StabilityMap(), grid, backend="serial",
                                      progress=False))
    assert summ.agrees, summ.report()
    assert summ.agrees_with_truth, summ.report()


@pytest.mark.slow
def test_nominal_priors_move_the_boundary():
    """Nominal priors (the nominal model delivers 0.5-0.7 of its commanded K_p) keep
    stable what the calibrated map calls unstable: the boundary sits above 1.2."""
    grid = {"kp_fraction": [0.8, 1.2], "delay_samples": [2], "camera_rate": [400.0]}
    summ = stability_summary(mp.sweep(StabilityMap(settings="nominal"), grid,
                                      backend="serial", progress=False))
    assert not summ.agrees and np.all(summ.stable), summ.report()


def test_frame_delay_plus_one_latency_is_the_twins_delay_at_every_setup():
    """The map's delay model: the twin's effective loop delay minus the camera's frames
    is the same latency at every (rate, frames) of the map, so one calibration at the
    settings' setup carries over."""
    from magprobe.sweeps.studies import SETTINGS_SETUP, frame_delay
    from magprobe.twin import Twin
    study = StabilityMap()
    latency = [Twin(study.config(r, d), seed=0).effective_loop_delay() - frame_delay(r, d)
               for r, d in ((SETTINGS_SETUP[0], SETTINGS_SETUP[1]), (200.0, 1), (400.0, 4),
                            (1606.0, 1))]
    # the twin rounds its command latency to whole inner steps (≤ 10 µs apart)
    np.testing.assert_allclose(latency, latency[0], rtol=0, atol=1e-5)
    assert 0 < latency[0] < 1e-3


def test_map_settings_are_checked(tmp_path):
    with pytest.raises(TypeError, match="settings"):
        StabilityMap(settings=3.0)
    with pytest.raises(ValueError, match="settings.*existing calibration file"):
        StabilityMap(settings=str(tmp_path / "missing.toml"))
    st, gain = StabilityMap(settings="nominal").controller_settings()
    assert st.source == "nominal" and np.all(gain == 1.0)


@pytest.mark.slow
def test_monte_carlo_spread_over_seeds(tmp_path):
    spec = tmp_path / "mc.toml"
    spec.write_text('study = "monte_carlo"\nbackend = "serial"\nreplicas = 3\n'
                    '[options]\nduration = 5.0\n')
    res = load_spec(spec).run(progress=False)
    err = res.outputs["stiffness_error"]
    assert err.shape == (3, 3) and np.all(np.isfinite(err))
    # the PSD run traps with the nominal priors (truth-blind): the nominal model delivers
    # 0.54-0.71 of the commanded stiffness (issue 10's delivered/commanded numbers), so
    # the fitted K_p sits below the commanded one: -0.24 ... -0.47 measured
    assert np.all((err < 0.0) & (err > -0.6)), err
    assert np.all(np.abs(res.outputs["drag_error"]) < 0.1)
    assert np.all(np.abs(res.outputs["delay_error"]) < 0.1)
    assert len({e.tobytes() for e in err}) == 3          # different seeds, different runs
    delay = np.broadcast_to(res.outputs["delay_error"].reshape(3, -1), (3, 3))
    worst = np.max(np.abs(np.stack([err, res.outputs["drag_error"], delay])), axis=0)
    np.testing.assert_array_equal(res.outputs["calibration_error"], worst)
    mean, std = spread(res)["std"]
    np.testing.assert_allclose(mean, res.outputs["std"].mean(axis=0))
    np.testing.assert_allclose(std, res.outputs["std"].std(axis=0, ddof=1))


@pytest.mark.slow
def test_quick_stage_and_resume(tmp_path):
    from magprobe.experiments.pipeline import RunContext
    from magprobe.experiments.stage_sweep import stage_stability_map
    ctx = RunContext(out=str(tmp_path), quick=True, progress=False)
    metrics, section = stage_stability_map(ctx)
    assert metrics["stability_map.agrees_with_theory"]["value"] is True
    assert section["figures"] and "Stability map" in section["title"]
    again, _ = stage_stability_map(ctx)                   # resumes from the store: no work
    assert again["stability_map.measured_bracket_fraction"] == \
        metrics["stability_map.measured_bracket_fraction"]
    assert np.all(np.asarray(metrics["stability_map.measured_bracket_fraction"]["value"])
                  == [0.9, 1.1])
