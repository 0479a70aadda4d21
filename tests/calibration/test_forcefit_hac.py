"""The force fit's HAC standard errors against a large Monte Carlo of the exact thermal
residuals (why the z errors of the 100-seed coverage run read ~15 % small)."""

import numpy as np
import pytest
from scipy.signal import lfilter

import magprobe as mp
from magprobe.calibration import forcefit
from magprobe.calibration.forcefit import evaluate_force_model, lowpass_filters
from magprobe.calibration.synthetic import sinusoid_inputs, synthetic_recording
from magprobe.constants import BOLTZMANN

RATE, DRAG, TEMP, TAU = 200.0, 3.7e-8 * 20, 295.0, 0.05


@pytest.mark.slow
def test_hac_errors_match_a_monte_carlo_of_thermal_residuals():
    """The design of ``test_standard_errors_cover_the_truth`` (current-measured gains,
    15 s of sinusoids at 200 Hz): the model is linear in the gains, so with the
    regressors J of the noise-free path the error is −(JᵀJ)⁻¹Jᵀr, and the residual r
    of a thermal recording is the low-passed thermal force, −γ·LPF'(W) of the Brownian
    path W (the fit's own filters).  Measured: on the fits of seeds 0–59 this Monte
    Carlo reproduces each seed's z-score to ≤ 0.29, and over seeds 0–99 it shows the
    same z shortfall as the fits (coverage 0.97, 0.93, 0.90, std z 1.03, 1.08, 1.20),
    but over 2000 fresh seeds std z is 1.035, 0.996, 1.053 (±0.017) and coverage
    0.940, 0.956, 0.946: the covariance is right to ≤ 5 %; the 100-seed shortfall in z
    is that draw's sampling noise (the std of a 100-sample std is ±7 %)."""
    act = mp.Actuator.hexapole(flux_matrix="measured")
    true = mp.ForceModel(act, frame="measurement", gain=[1.1, 0.9, 1.2])
    u = sinusoid_inputs(int(15 * RATE), RATE, 0.6, seed=3)
    rec = synthetic_recording(true, u, DRAG, RATE)
    unit = evaluate_force_model(rec, mp.ForceModel(act, frame="measurement"), drag=DRAG)
    keep = np.rint(unit.time * RATE).astype(int)
    n_pts = len(keep)
    jac = np.zeros((n_pts, 3, 3))
    for k in range(3):
        jac[:, k, k] = unit.predicted[:, k]
    step = keep[1] - keep[0]
    lag = int(np.ceil(2 * TAU * RATE / step))            # as fit_force_model
    b, a = lowpass_filters(TAU, RATE)[1]
    rng = np.random.default_rng(0)
    m_runs = 600
    kicks = rng.normal(0.0, 1.0, (m_runs, len(u), 3)) * np.sqrt(
        2 * BOLTZMANN * TEMP / (RATE * DRAG))
    kicks[:, 0] = 0.0
    walk = np.cumsum(kicks, axis=1)                      # starts at rest: zero state
    resid = -DRAG * lfilter(b, a, walk, axis=1)[:, keep]
    jj = np.einsum("nkp,nkp->p", jac, jac)
    z = np.empty((m_runs, 3))
    for i in range(m_runs):
        err = -np.einsum("nkp,nk->p", jac, resid[i]) / jj
        cov, _ = forcefit._hac_covariance(jac, resid[i] + jac @ err, [n_pts], lag)
        z[i] = err / np.sqrt(np.diag(cov))
    cover = np.mean(np.abs(z) < 2, axis=0)
    print("coverage", cover, "std z", z.std(axis=0), "mean z", z.mean(axis=0))
    assert np.all((cover > 0.92) & (cover < 0.98)), cover
    assert np.all((z.std(axis=0) > 0.9) & (z.std(axis=0) < 1.12)), z.std(axis=0)
    assert np.all(np.abs(z.mean(axis=0)) < 0.15), z.mean(axis=0)
