"""The seed presets' loop delays, as a PSD fit on the twin's trapping data sees them:
2.9 ms at 1606 Hz and 12 ms at 200 Hz (the seed's calibrated τ_D), each within 5 %."""

import numpy as np
import pytest

from magprobe.experiments.calibration_studies import psd_settings
from magprobe.experiments.psd_run import psd_calibration_run
from magprobe.twin import TwinConfig


@pytest.mark.slow
@pytest.mark.parametrize("preset,seed_delay,duration,passes", [
    ("seed_1606", 2.9e-3, 30.0, 1),
    # one pass (nominal prior: one Stokes drag for every axis) traps z at a smaller
    # fraction of its own limit and read 12.77 ms (+6.4 %); the second pass traps each
    # axis at the same fraction of its own limit (psd_settings(passes=2))
    ("seed_200", 12e-3, 60.0, 2),
])
def test_psd_fitted_delay_matches_the_seed(preset, seed_delay, duration, passes):
    """Measured (fast mode, seed 1): 1606 Hz one pass 30 s; 200 Hz two passes of 60 s
    at 0.45 of each axis' limit (numbers in the report of branch cal10d)."""
    cfg = getattr(TwinConfig, preset)(mode="fast")
    if passes == 1:
        run = psd_calibration_run(cfg, duration=duration, seed=1)
    else:
        _, run = psd_settings(cfg, seed=1, duration=duration, kp_fraction=0.45,
                              passes=passes)
    fitted = np.atleast_1d(run.fit.delay.value)
    np.testing.assert_allclose(fitted, seed_delay, rtol=0.05)


def test_psd_settings_passes_is_validated():
    cfg = TwinConfig.seed_200(mode="fast")
    for bad in (0, 3):
        with pytest.raises(ValueError, match="passes"):
            psd_settings(cfg, duration=1.0, passes=bad)
