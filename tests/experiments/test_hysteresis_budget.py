"""hysteresis_force_budget (twin truth, scores only): identities on constructed runs."""

from types import SimpleNamespace

import numpy as np
import pytest

from magprobe.experiments.twin_truth import hysteresis_force_budget, twin_truth_model
from magprobe.twin import Twin, TwinConfig

CFG = TwinConfig.seed_1606()


def _run(offset=0.0, n=800, rate=1606.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    cur = 0.1 * np.sin(2 * np.pi * np.array([1.0, 1.3, 1.7, 2.1, 2.3, 2.9]) * t[:, None]
                       + rng.uniform(0, 6, 6))
    p = 5e-6 * np.column_stack([np.cos(t), np.sin(t), 0 * t])
    model = twin_truth_model(Twin(CFG.replace(hysteresis=False), seed=0))
    flux = cur @ CFG.actuator.current_to_flux.T + offset
    return SimpleNamespace(t=t, currents=cur, true_position=p, rate=rate,
                           extras={"twin_flux": flux, "twin_force": model.force(p, cur)})


def test_budget_of_a_run_that_follows_the_linear_model_is_zero():
    b = hysteresis_force_budget(CFG, [(_run(), 0.0)], tau=0.05, drag=[3.7e-8] * 3)
    assert b["force_error_pN"] < 1e-9 and b["force_error_lowpassed_pN"] < 1e-9
    assert b["flux_error_frac"] == 0.0 and b["flux_offset_frac"] == 0.0
    assert b["force_rms_pN"] > 0.1
    # thermal floor √(4 k_B T γ / (4τ)) for γ = 3.7e-8 N·s/m, T = 295 K, τ = 0.05 s
    assert b["thermal_floor_pN"] == pytest.approx(
        np.sqrt(4 * 1.380649e-23 * 295.0 * 3.7e-8 / 0.2) * 1e12, rel=1e-9)


def test_budget_reports_a_constant_flux_offset():
    run = _run(offset=1e-10)
    phil = run.currents @ CFG.actuator.current_to_flux.T
    b = hysteresis_force_budget(CFG, [(run, 0.0)], drag=[3.7e-8] * 3)
    assert b["flux_offset_frac"] == pytest.approx(1e-10 / np.sqrt(np.mean(phil**2)), rel=1e-9)


def test_budget_rejects_runs_without_the_truth_observer():
    with pytest.raises(ValueError, match="runs"):
        hysteresis_force_budget(CFG, [])
    with pytest.raises(ValueError, match=r"runs\[0\].*twin_flux"):
        hysteresis_force_budget(CFG, [(SimpleNamespace(extras={}), 0.0)])


def test_truth_replay_matches_the_live_observer():
    """The compiled loop's truth (TruthReplay: the magnetics replayed on the recorded
    currents) against the Python loop's TwinTruthObserver on the same hysteretic run."""
    from magprobe.control import trajectories as tj
    from magprobe.control.controllers import PController
    from magprobe.control.loop import run_loop
    from magprobe.experiments.common import make_allocator
    from magprobe.experiments.settings import TrapSettings
    from magprobe.experiments.twin_truth import TruthReplay, TwinTruthObserver
    from magprobe.twin import Twin, TwinConfig
    cfg = TwinConfig.seed_1606()
    st = TrapSettings.nominal(1606)
    path = tj.circle((0, 0, 0), 20e-6, 10e-6, "xy")
    plant = Twin(cfg, seed=3, initial_position=np.asarray(path(0.0)))
    plant.degauss()
    rp = TruthReplay()
    rp.start(plant)
    model = st.model("current")
    res = run_loop(plant, PController(st.kp(0.48)), make_allocator("optimal", model), path,
                   1.5, observers=(TwinTruthObserver(),), max_input=model.input_limit,
                   engine="python")
    f_obs, F_obs = res.extras["twin_flux"].copy(), res.extras["twin_force"].copy()
    b_obs = hysteresis_force_budget(cfg, [(res, 0.0)], drag=st.drag)
    rp.replay(res)
    f_rep = res.extras["twin_flux"]
    lin = res.currents @ cfg.actuator.current_to_flux.T
    hyst_err = np.sqrt(np.mean(((f_rep - lin) - (f_obs - lin)) ** 2))
    assert hyst_err < 2e-3 * np.sqrt(np.mean((f_obs - lin) ** 2))
    assert res.extras["twin_force"].shape == F_obs.shape
    b_rep = hysteresis_force_budget(cfg, [(res, 0.0)], drag=st.drag)
    for k in ("flux_error_frac", "flux_error_lowpassed_frac", "flux_offset_frac"):
        assert b_rep[k] == pytest.approx(b_obs[k], rel=2e-3), k
    for k in ("force_rms_pN", "force_error_lowpassed_pN"):
        assert b_rep[k] == pytest.approx(b_obs[k], rel=0.03), k


def test_truth_replay_needs_a_start():
    from magprobe.experiments.twin_truth import TruthReplay
    with pytest.raises(ValueError, match="start"):
        TruthReplay().replay(SimpleNamespace(currents=np.zeros((2, 6))))
