"""Hall sensor offsets measured at zero current when the degauss leaves a remanence."""

import numpy as np

from magprobe.experiments.hall import estimate_hall_offsets
from magprobe.twin import Twin, TwinConfig


def test_offsets_from_two_opposite_degausses_cancel_the_remanence():
    """The default degauss leaves 3–5 % of full scale per pole (~0.1–0.17 V of Hall
    voltage): one zero-current reading is the offset plus that remanence; the mean over
    degausses of opposite final polarity is the offset (twin truth scores it; 80
    samples of 1 mV noise: stderr 0.11 mV per sensor)."""
    cfg = TwinConfig.seed_1606()
    plant = Twin(cfg, seed=4)
    plant.degauss()
    one = estimate_hall_offsets(plant, symmetric=False)
    assert np.all(np.abs(one - cfg.hall_offsets) > 0.05), one
    sym = estimate_hall_offsets(plant)
    np.testing.assert_allclose(sym, cfg.hall_offsets, atol=6e-4)
    # the plant is left in the default degaussed state: the one-reading value again
    again = estimate_hall_offsets(plant, symmetric=False)
    np.testing.assert_allclose(again, one, atol=6e-4)
