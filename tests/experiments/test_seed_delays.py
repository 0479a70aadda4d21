"""The seed presets' loop delays, as a PSD fit on the twin's trapping data sees them:
2.9 ms at 1606 Hz and 12 ms at 200 Hz (the seed's calibrated τ_D), each within 5 %."""

import numpy as np
import pytest

from magprobe.experiments.calibration_studies import psd_settings
from magprobe.experiments.psd_run import psd_calibration_run
from magprobe.twin import TwinConfig


@pytest.mark.slow
def test_psd_fitted_delay_matches_the_seed_at_1606_hz():
    """Measured (full mode, 60 s, seed 1): 2.905, 2.865, 2.867 ms in x, y, z."""
    cfg = TwinConfig.seed_1606(mode="fast")
    run = psd_calibration_run(cfg, duration=30.0, seed=1)
    np.testing.assert_allclose(np.atleast_1d(run.fit.delay.value), 2.9e-3, rtol=0.05)


@pytest.mark.slow
def test_psd_fitted_delay_matches_the_seed_at_200_hz():
    """One pass at the nominal prior (isotropic bulk drag) runs z at 0.13 of its
    stability limit (x, y 0.32): z's delay is the least determined (measured, fast mode,
    60 s, seeds 1–5: z 12.77 ± 1.07, 11.35 ± 1.06, 11.05 ± 0.90, 12.47 ± 1.29,
    12.35 ± 1.13 ms, mean 12.00, std 0.75 ms, against x, y ±0.29–0.40 ms; the twin's
    latency sources sum to 11.97 ms), so a per-axis 5 % check on it is a coin toss at
    1σ ≈ 9 %.  The stderr-weighted delay of that pass (what the calibration stage
    uses) is within 5 %; a second pass at the same fraction of each axis' measured
    limit determines every axis to ≈ 2 % (the seed calibrated its 12 ms in x, Fig. 3.15).

    Measured (seed 1): pass 1 11.67 ± 0.29, 12.02 ± 0.29, 12.77 ± 1.07 ms (weighted
    11.87 ms); pass 2 12.17 ± 0.25, 12.37 ± 0.28, 12.45 ± 0.33 ms.
    """
    cfg = TwinConfig.seed_200(mode="fast")
    first = psd_calibration_run(cfg, duration=60.0, kp_fraction=0.45, seed=1)
    d, e = np.atleast_1d(first.fit.delay.value), np.atleast_1d(first.fit.delay.stderr)
    assert np.sum(d / e**2) / np.sum(1 / e**2) == pytest.approx(12e-3, rel=0.05)
    assert e[2] > 2 * max(e[0], e[1]), e          # z at a smaller fraction of its limit
    settings, second = psd_settings(cfg, seed=1, duration=60.0, kp_fraction=0.45, passes=2)
    fitted = np.atleast_1d(second.fit.delay.value)
    print("pass 1:", d, e, "pass 2:", fitted, second.fit.delay.stderr)
    np.testing.assert_allclose(fitted, 12e-3, rtol=0.05)
    assert np.all(np.atleast_1d(second.fit.delay.stderr) < 0.5 * e[2])
    assert settings.delay == pytest.approx(12e-3, rel=0.05)


@pytest.mark.parametrize("bad", [0, 1.5])
def test_psd_settings_rejects_a_bad_pass_count(bad):
    with pytest.raises((ValueError, TypeError), match="passes"):
        psd_settings(TwinConfig.seed_200(mode="fast"), passes=bad)
