"""The seed presets' loop delays, as the calibration stage's PSD fit on the twin's
trapping data sees them: 2.9 ms at 1606 Hz and 12 ms at 200 Hz (the seed's calibrated
τ_D), each within 5 %."""

import numpy as np
import pytest

from magprobe.experiments.calibration_studies import psd_settings
from magprobe.experiments.stage_calibration import PSD_KP_FRACTION, PSD_PASSES
from magprobe.twin import TwinConfig


@pytest.mark.slow
@pytest.mark.parametrize("preset,seed_delay,duration", [
    ("seed_1606", 2.9e-3, 30.0),
    # one pass (nominal prior: one Stokes drag for every axis) traps z at a smaller
    # fraction of its own limit and read 12.77 ms (+6.4 %) at 0.45 of the limit; the
    # second pass traps each axis at the same fraction of its own limit
    ("seed_200", 12e-3, 60.0),
])
def test_psd_fitted_delay_matches_the_seed(preset, seed_delay, duration):
    """What the calibration stage does: psd_settings at the stage's K_p fraction (0.3 of
    each axis' limit) and passes (2), the stage's full durations (fast mode, seed 1).
    Measured per axis (x, y, z): 1606 Hz 2.895, 2.922, 2.951 ms (± 0.06; −0.2, +0.8,
    +1.8 %); 200 Hz 12.29, 12.57, 11.73 ms (± 0.43, 0.47, 0.42; +2.4, +4.8, −2.2 %).
    At 0.45 of the limit the 200 Hz fit read 12.17, 12.37, 12.45 ms (± 0.3)."""
    cfg = getattr(TwinConfig, preset)(mode="fast")
    _, run = psd_settings(cfg, seed=1, duration=duration, kp_fraction=PSD_KP_FRACTION,
                          passes=PSD_PASSES)
    fitted = np.atleast_1d(run.fit.delay.value)
    print(preset, "delay ms", np.round(fitted * 1e3, 3), "±",
          np.round(np.atleast_1d(run.fit.delay.stderr) * 1e3, 3))
    np.testing.assert_allclose(fitted, seed_delay, rtol=0.05)


def test_psd_settings_passes_is_validated():
    cfg = TwinConfig.seed_200(mode="fast")
    for bad in (0, 3):
        with pytest.raises(ValueError, match="passes"):
            psd_settings(cfg, duration=1.0, passes=bad)
