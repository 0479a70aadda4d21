"""Flux-matrix identification from measurement-coil EMFs (Faraday) on the twin."""

import numpy as np
import pytest

from magprobe.calibration.fluxmatrix import FluxMatrixFit, fit_flux_matrix, identify_flux_matrix
from magprobe.twin import Twin, TwinConfig


def _twin(hysteresis):
    # a 20 kHz inner loop keeps the sinusoidal drive cheap; glycerol holds the bead
    cfg = TwinConfig.seed_200(drag=np.full(3, 8.5e-6), hysteresis=hysteresis,
                              inner_rate=20000.0)
    return Twin(cfg, seed=0), cfg.actuator.flux_matrix


def test_recovers_the_twins_coupling_matrix_without_hysteresis():
    twin, k_true = _twin(False)
    fit = identify_flux_matrix(twin, amplitude=0.3, frequency=40.0, cycles=2)
    assert fit.max_error(k_true) < 1e-4            # measured: 6e-6 at 20 Hz
    assert np.max(np.abs(fit.phase)) < 1e-2        # lossless core: in phase (discrete dt)
    back = FluxMatrixFit.from_dict(fit.to_dict())
    np.testing.assert_array_equal(back.flux_matrix, fit.flux_matrix)
    assert "K̂_I" in fit.report()


@pytest.mark.slow
def test_with_hysteresis_the_in_phase_matrix_stays_close():
    """Hysteresis on: the poles' differential permeability changes the in-phase gains;
    measured max |K̂ − K| = 0.038 at 0.3 A, 20 Hz (the pattern of K is kept)."""
    twin, k_true = _twin(True)
    fit = identify_flux_matrix(twin, amplitude=0.3, frequency=20.0, cycles=3)
    assert fit.max_error(k_true) < 0.06
    assert np.corrcoef(fit.flux_matrix.ravel(), k_true.ravel())[0, 1] > 0.999


def test_fit_from_arrays_and_errors():
    rng = np.random.default_rng(0)
    t_mat = 1e-7 * (np.eye(6) - 1 / 6) + 1e-9 * rng.normal(size=(6, 6))
    f, n_m, dt = 10.0, 20.0, 1e-4
    rows_t, rows_i, rows_x = [], [], []
    for j in range(6):
        t = np.arange(2000) * dt
        i = np.zeros((2000, 6))
        i[:, j] = 0.5 * np.sin(2 * np.pi * f * t)
        rows_t.append(t)
        rows_i.append(i)
        rows_x.append(np.full(2000, j))
    t, cur, ex = np.concatenate(rows_t), np.vstack(rows_i), np.concatenate(rows_x)
    didt = np.zeros_like(cur)
    for j in range(6):
        m = ex == j
        didt[m, j] = 0.5 * 2 * np.pi * f * np.cos(2 * np.pi * f * t[m])   # analytic dI/dt
    emf = -n_m * didt @ t_mat.T
    fit = fit_flux_matrix(t, cur, emf, ex, f, turns=n_m)
    np.testing.assert_allclose(fit.transfer.real, t_mat, rtol=1e-9, atol=1e-18)
    with pytest.raises(ValueError, match="coil 5"):
        fit_flux_matrix(t, cur, emf, np.where(ex == 5, -1, ex), f, turns=n_m)
    with pytest.raises(ValueError, match="emf"):
        fit_flux_matrix(t, cur, emf[:, :5], ex, f, turns=n_m)
