"""Acceptance checks of the closed-loop issue, on the digital twin (seeded).

Statistical tolerances: the std of a trapped position estimated from T seconds has a
relative standard error of about sqrt(τ_c/T) with τ_c = γ/K_p ≈ 3.4 ms at the 1606 Hz
optimum (≈ 2 % for 10 s, 1.2 % for 20 s), well inside the 10 % bands below.
"""

import numpy as np
import pytest

from magprobe.experiments.hall import hall_vs_current_trapping
from magprobe.experiments.psd_run import psd_calibration_run
from magprobe.experiments.tracking import compare_allocators
from magprobe.experiments.trapping import trapping_sweep
from magprobe.experiments.twin_truth import twin_truth_settings
from magprobe.twin import TwinConfig

# These checks test the twin's physics against theory, so the controller is given the
# twin's true drag, delay and force model (twin_truth_settings): a perfectly calibrated
# controller.  The truth-blind main job is tested in tests/experiments/.

NEAR_OPTIMUM = (0.40, 0.47, 0.55)       # fractions of the stability limit (optimum ≈ 0.47)


@pytest.fixture(scope="module")
def sweep_1606():
    # one gain at the optimum of Eq. 3.8 (the theory is flat there: ±0.07 of the limit
    # changes the std by about 1 %); the slow 200 Hz test sweeps NEAR_OPTIMUM
    cfg = TwinConfig.seed_1606()
    return trapping_sweep(cfg, fractions=(0.47,), duration=10.0, seed=1,
                          settings=twin_truth_settings(cfg).with_models(
                              current_model=_nominal()))


@pytest.fixture(scope="module")
def sweep_200():
    cfg = TwinConfig.seed_200()
    return trapping_sweep(cfg, fractions=NEAR_OPTIMUM, duration=40.0, seed=2,
                          settings=twin_truth_settings(cfg).with_models(
                              current_model=_nominal()))


def _nominal():
    from magprobe.experiments.common import controller_model
    return controller_model()


def test_trapping_1606_minimum_within_10_percent_of_theory(sweep_1606):
    sw = sweep_1606
    assert np.all(sw.stable)
    rel = sw.min_std / sw.theory_min_std - 1
    assert np.all(np.abs(rel) < 0.10), rel


@pytest.mark.slow   # 120 s of simulated trapping at 200 Hz (the quick-run regression covers it)
def test_trapping_200_worse_by_the_theory_ratio(sweep_1606, sweep_200):
    ratio = sweep_200.min_std / sweep_1606.min_std
    theory = sweep_200.theory_min_std / sweep_1606.theory_min_std
    assert np.all(np.abs(ratio / theory - 1) < 0.10), (ratio, theory)
    assert np.all(ratio > 1.3)


def test_kp_beyond_the_stability_limit_goes_unstable():
    """K_p sweep across πγ/(2τ_D): below it the bead is trapped at the Brownian spread;
    above it the delayed loop oscillates (bounded on the twin by the saturating bead)."""
    cfg = TwinConfig.seed_1606()
    sw = trapping_sweep(cfg, fractions=(0.9, 1.3), duration=3.0, seed=3,
                        settings=twin_truth_settings(cfg).with_models(current_model=_nominal()))
    assert sw.stable[0] and not sw.stable[1]
    growth = sw.std[1] / sw.std[0]
    assert np.all(growth[:2] > 5), growth          # x and y oscillate


@pytest.mark.slow   # 60 s of simulated trapping, ~80 s on 2 cores (synthetic-data recovery
# of the same fit runs by default in the calibration tests)
def test_psd_fit_recovers_twin_parameters_within_3_percent():
    cfg = TwinConfig.seed_1606(hysteresis=False)
    run = psd_calibration_run(cfg, duration=60.0, seed=4, settings=twin_truth_settings(cfg))
    rel = run.relative_errors()
    for name, err in rel.items():
        assert np.all(np.abs(err) < 0.03), (name, err)


def test_optimal_allocation_uses_less_current_and_tracks_closer():
    """Short tracking path; the optimal allocator needs less current on every sample and
    the constant-constraint baseline carries a large steady force offset on the twin."""
    from magprobe.control import trajectories as tj
    path = tj.circle((0, 0, 0), 10e-6, 5e-6, "xy", turns=0.5, approach_from=(0, 0, 0))
    cfg = TwinConfig.seed_1606().replace(mode="fast")
    comp = compare_allocators(path, cfg, seed=5, settings=twin_truth_settings(cfg).with_models(
        current_model=_nominal()))
    assert comp.current_norm["optimal"] < 0.6 * comp.current_norm["constant"]
    rms = {k: np.sqrt(np.mean(r.tracking_error()[r.window(0.5)] ** 2, axis=0))
           for k, r in comp.results.items()}
    assert np.all(rms["optimal"] < rms["constant"]), rms


@pytest.mark.slow
def test_hall_inner_loop_removes_the_remanence_offset():
    cfg = TwinConfig.seed_1606()
    comp = hall_vs_current_trapping(cfg, dwell=2.5, seed=6, settings=twin_truth_settings(
        cfg).with_models(current_model=_nominal()))
    off_c = np.linalg.norm(comp.offset_current, axis=1)
    off_h = np.linalg.norm(comp.offset_hall, axis=1)
    # standard error of a 1.5 s mean of a ~50 nm, τ_c ≈ 4 ms process ≈ 3 nm per axis
    assert np.mean(off_c) > 10e-9
    assert np.mean(off_h) < 0.3 * np.mean(off_c), (off_c, off_h)
    rem = np.max(np.abs(comp.remanent_flux)) / comp.full_scale_flux
    assert 0.005 < rem < 0.1


def test_hall_inner_loop_step_response():
    """Rise time of the Hall inner loop ≈ 0.3 ms (seed 0.32 ms), small overshoot, and the
    rise-time helper is exact on a first-order response."""
    from magprobe.experiments.hall import hall_step_response, rise_time
    r = hall_step_response(TwinConfig.seed_1606(), seed=7)
    assert np.all((r.rise_time > 0.1e-3) & (r.rise_time < 0.5e-3)), r.rise_time
    assert np.all(r.overshoot < 0.2)
    t = np.linspace(0, 5e-3, 5001)
    tau = 0.2e-3
    assert rise_time(t, 1 - np.exp(-t / tau), 1.0) == pytest.approx(tau * np.log(9), rel=1e-4)
