"""Force-model recovery on twin data (hysteresis off, known parameters), and the
coverage of the standard errors over many seeds (synthetic thermal data).  Slow."""

import numpy as np
import pytest

import magprobe as mp
from magprobe.actuator import MEASURED_FLUX_MATRIX, parametric_flux_matrix
from magprobe.calibration import evaluate_force_model
from magprobe.calibration.synthetic import sinusoid_inputs, synthetic_recording
from magprobe.control.trajectories import concatenate, star_lines
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.twin import Twin, TwinConfig
from magprobe.twin.config import DEFAULT_TRUE_BIAS

G = 8.5e-6                                    # glycerol-like drag, N·s/m
HALL_TRUE = np.array([1.3e-7, 1.5e-7, 1.4e-7, 1.6e-7, 1.45e-7, 1.35e-7])


def _twin_recording(actuator, seed=1, n_lines=2):
    cfg = TwinConfig.seed_200(drag=np.full(3, G), hysteresis=False, magnetization="linear",
                              mode="fast", actuator=actuator, bead=mp.Bead.m450(),
                              hall_offsets=np.zeros(6))
    # lines in three planes, so that every force axis is excited
    path = concatenate(*(star_lines(length=40e-6, speed=6.5e-6, n_lines=n_lines, plane=pl)
                         for pl in ("xy", "xz", "yz")))
    model = controller_model()
    res = mp.run_loop(Twin(cfg, seed=seed), mp.PController(1e-4), make_allocator("optimal", model),
                      path, path.duration, max_input=model.input_limit)
    assert not res.stopped
    # the camera reports frame k at (delay + exposure/2) frames after the bead was there
    return mp.read_recording(res), (cfg.camera_delay_samples + 0.5) / cfg.camera_rate


@pytest.mark.slow
def test_recovery_on_twin_scaled_measured_matrix():
    """Twin truth: K̂_I with the lower rows × 1.2, no bias, linear M-450: current-scaled
    must find gains 1 and c = 1.2 (tolerance 2 % on gains, 1.5 % on c)."""
    k = MEASURED_FLUX_MATRIX.copy()
    k[[0, 2, 5]] *= 1.2
    rec, delay = _twin_recording(mp.Actuator.hexapole(flux_matrix=k))
    fit = mp.fit_force_model(rec, "current-scaled", drag=G, delay=delay)
    gains = np.array([float(fit.params[f"gain_{a}"].value) for a in "xyz"])
    np.testing.assert_allclose(gains, 1.0, atol=0.02)
    assert float(fit.params["c"].value) == pytest.approx(1.2, rel=0.015)
    wrong = mp.fit_force_model(rec, "current-measured", drag=G, delay=delay)
    assert wrong.error_per_point > 2 * fit.error_per_point


@pytest.mark.slow
def test_recovery_on_twin_parametric_and_hall():
    """Twin truth: parametric K_I, the twin's charge bias, Hall gains off nominal.

    current-parametric fixes the gauge δ ≡ 0 (K_I + c·11ᵀ, the same extra flux in every
    pole, changes the force only at O(|p|²/ρ²) near the centre; before the gauge the
    fitted K_I drifted along it, all entries ≈ +0.9), so it must find the gauge-invariant
    (k_i + δ, m − δ, s − δ) and explain the data as well as the twin's true model (error
    per point within 5 % of the truth's), stated tolerances 0.01 on the K_I parameters and
    2.5 µm on each transverse bias component, both within 4 standard errors.  hall
    recovers the d_H ratios (2 %) and the transverse bias within 4 standard errors."""
    kk = np.array([0.6, 0.93, 0.63, 0.9, 0.9, 0.61])
    k_true = parametric_flux_matrix(kk, 0.15, 0.07, 0.02)
    act = mp.Actuator.hexapole(flux_matrix=k_true, bias=DEFAULT_TRUE_BIAS,
                               hall_gains=HALL_TRUE)
    rec, delay = _twin_recording(act, n_lines=3)
    par = mp.fit_force_model(rec, "current-parametric", drag=G, delay=delay)
    truth = evaluate_force_model(rec, mp.ForceModel(act, frame="measurement"), drag=G,
                                 delay=delay)
    assert par.error_per_point <= 1.05 * truth.error_per_point
    names = [f"k[{i}]" for i in range(6)] + ["m", "s"]
    got = np.array([float(par.params[n].value) for n in names])
    se = np.array([float(par.params[n].stderr) for n in names])
    want = np.r_[kk + 0.02, 0.15 - 0.02, 0.07 - 0.02]
    print("parametric K_I error:", np.round(got - want, 4).tolist(), "z:",
          np.round((got - want) / se, 2).tolist())
    keys = [(i, j) for i in range(6) for j in range(3) if j != i // 2]   # transverse
    bp = np.array([float(par.params[f"b[{i},{j}]"].value) for i, j in keys])
    bse = np.array([float(par.params[f"b[{i},{j}]"].stderr) for i, j in keys])
    b_true = np.array([DEFAULT_TRUE_BIAS[i, j] for i, j in keys])
    print("parametric bias error (µm):", np.round((bp - b_true) * 1e6, 2).tolist(), "z:",
          np.round((bp - b_true) / bse, 2).tolist())
    # measured: K_I errors ≤ 0.0035, bias errors ≤ 1.6 µm (true components 1.1–2.6 µm)
    np.testing.assert_allclose(got, want, atol=0.01)
    assert np.max(np.abs(bp - b_true)) < 2.5e-6
    assert np.max(np.abs((got - want) / se)) < 4 and np.max(np.abs((bp - b_true) / bse)) < 4
    hall = mp.fit_force_model(rec, "hall", drag=G, delay=delay)
    ratio = np.array([float(hall.params[f"d_H[{i}]"].value) for i in range(1, 6)])
    ratio /= mp.Actuator.hexapole().hall_gains[0]
    np.testing.assert_allclose(ratio, HALL_TRUE[1:] / HALL_TRUE[0], rtol=0.02)
    keys = [(i, j) for i in range(6) for j in range(3) if j != i // 2]   # transverse
    b = np.array([float(hall.params[f"b[{i},{j}]"].value) for i, j in keys])
    se = np.array([float(hall.params[f"b[{i},{j}]"].stderr) for i, j in keys])
    b_true = np.array([DEFAULT_TRUE_BIAS[i, j] for i, j in keys])
    z = (b - b_true) / se
    print("bias error (µm):", np.round((b - b_true) * 1e6, 2).tolist())
    print("bias z:", np.round(z, 2).tolist())
    # 4 lines per plane of ±20 µm resolve the bias only to ~1 µm (standard errors
    # 0.8–1 µm; measured errors up to 3.4 µm against true components of 1.1–2.6 µm):
    # the check is that the errors are consistent with their standard errors
    assert np.max(np.abs(z)) < 4.0
    assert hall.error_per_point < 0.5 * mp.fit_force_model(
        rec, "current-nominal", drag=G, delay=delay).error_per_point


#: Seeds of the many-seed check (about 1.2 s CPU each).
SEEDS_MC = 200


def _gain_z_scores(seeds):
    """(fit − truth) / stderr of the three current-measured gains, one row per seed of
    synthetic thermal data (15 s at 200 Hz, sinusoidal currents, true gains 1.1, 0.9,
    1.2)."""
    rate = 200.0
    act = mp.Actuator.hexapole(flux_matrix="measured")
    true = mp.ForceModel(act, frame="measurement", gain=[1.1, 0.9, 1.2])
    u = sinusoid_inputs(int(15 * rate), rate, 0.6, seed=3)
    zs = []
    for seed in seeds:
        rec = synthetic_recording(true, u, 3.7e-8 * 20, rate, thermal=295.0, seed=seed)
        fit = mp.fit_force_model(rec, "current-measured", drag=3.7e-8 * 20)
        zs.append((fit.values() - true.gain) / fit.stderrs())
    return np.array(zs)


@pytest.mark.slow
def test_standard_errors_cover_the_truth():
    """60 seeds of synthetic data with a thermal force: the fraction of |fit − truth|
    below 2 standard errors must be near 95 % (accepted ≥ 88 %) and the std of the
    z-scores below 1.25 for every gain.

    The filtered residuals are AR(1)-like (lag-1 correlation 0.82 at 100 points/s).
    Measured on seeds 0–59 with the AR(1)-prewhitened Parzen covariance: coverage
    (0.98, 0.93, 0.93), std(z) (0.88, 1.05, 1.14); the Newey–West (Bartlett, 20τ)
    covariance used before gave (0.95, 0.92, 0.88) and (1.03, 1.24, 1.29) on the same
    seeds.  Over seeds 0–99: coverage (0.97, 0.93, 0.90) against (0.93, 0.88, 0.87),
    empirical/estimated error (1.00, 1.05, 1.15) against (1.07, 1.18, 1.23): the z
    errors still read ~15 % small (seeds 40–99: z coverage 0.87).
    """
    zs = _gain_z_scores(range(60))
    rate_in = np.mean(np.abs(zs) < 2, axis=0)
    print("fraction within 2 stderr (x, y, z):", rate_in, "std z:", zs.std(axis=0))
    assert np.all(rate_in >= 0.88), rate_in
    assert np.all(zs.std(axis=0) < 1.25), zs.std(axis=0)


@pytest.mark.slow
def test_z_gain_standard_error_coverage_over_many_seeds():
    """The z gain's standard error over SEEDS_MC seeds (about 4 min CPU): the 60-seed
    check above cannot tell a ~15 % small z stderr from chance (binomial sd of a 95 %
    coverage over 60 seeds: 2.8 %).  Measured on seeds 1000–1199 (1.06 s CPU per seed,
    machine under load): coverage of ±2 stderr (x, y, z) 0.955, 0.950, 0.935 against
    0.954 for a right standard error; empirical / estimated error 0.986, 0.989, 1.065 —
    the z stderr reads about 6 % small (±5 % at 1σ for 200 seeds), within the bounds
    below (coverage > 0.954 − 3 binomial sd = 0.910, |std z − 1| < 3/√(2n) = 0.15)."""
    zs = _gain_z_scores(range(1000, 1000 + SEEDS_MC))
    cover = np.mean(np.abs(zs) < 2, axis=0)
    ratio = zs.std(axis=0)                 # empirical / estimated error
    print("coverage (x, y, z):", cover, "std z:", ratio)
    p = 0.9545                              # P(|z| < 2) for a right standard error
    sd = np.sqrt(p * (1 - p) / SEEDS_MC)
    assert cover[2] > p - 3 * sd, cover
    # std of z is 1 for a right standard error; its sampling sd is ≈ 1/√(2 n)
    assert abs(ratio[2] - 1) < 3 / np.sqrt(2 * SEEDS_MC), ratio
