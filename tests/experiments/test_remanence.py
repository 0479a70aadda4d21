"""Remanence seen by the Hall sensors: symmetric offsets and the remanence current."""

import numpy as np
import pytest

from magprobe.actuator import MEASURED_FLUX_MATRIX, Actuator
from magprobe.experiments.calibration_studies import remanence_current, with_current_offset
from magprobe.experiments.hall import estimate_hall_offsets, symmetric_hall_offsets
from magprobe.io import Recording
from magprobe.twin import Twin, TwinConfig
from magprobe.twin.config import DEFAULT_HALL_OFFSETS


def test_symmetric_offsets_cancel_the_default_degauss_remanence():
    """One degauss leaves ≈ ±0.1–0.17 V of remanent reading on ±2.5 mV sensor offsets;
    the two opposite degausses recover the offsets (0.2 mV: the Hall noise over 0.05 s,
    measured 0.08 mV) and leave the plant in the default degaussed state."""
    cfg = TwinConfig.seed_1606()
    plant = Twin(cfg, seed=3)
    off = symmetric_hall_offsets(plant)
    np.testing.assert_allclose(off, DEFAULT_HALL_OFFSETS, atol=0.2e-3)
    single = estimate_hall_offsets(plant)
    assert np.all(np.abs(single - DEFAULT_HALL_OFFSETS) > 20e-3), single
    # ends in the default pattern's remanence (+ − + − + −), at zero current
    assert np.all(np.sign(single - off) == [1, -1, 1, -1, 1, -1])
    np.testing.assert_allclose(plant.measure().currents, 0.0, atol=1e-12)


def test_symmetric_offsets_without_hysteresis_are_the_plain_offsets():
    plant = Twin(TwinConfig.seed_1606(mode="fast"), seed=4)
    np.testing.assert_allclose(symmetric_hall_offsets(plant), DEFAULT_HALL_OFFSETS,
                               atol=0.2e-3)


def _synthetic(i_r, n=400, seed=0):
    rng = np.random.default_rng(seed)
    act = Actuator.hexapole().replace(hall_gains=np.linspace(5.5e-8, 6.5e-8, 6))
    cur = 0.1 * rng.standard_normal((n, 6))
    flux = (act.mmf_gain * MEASURED_FLUX_MATRIX @ (cur + i_r).T).T
    off = 1e-3 * np.arange(1, 7)
    hv = flux / act.hall_gains + off
    t = np.arange(n) / 400.0
    rec = Recording.from_arrays(t, np.zeros((n, 3)), cur, hv, max_nan_run=n)
    return rec, off, act


def test_remanence_current_recovers_the_equivalent_currents():
    i_r = np.array([0.03, -0.05, 0.02, -0.04, 0.05, -0.06])
    rec, off, act = _synthetic(i_r)
    np.testing.assert_allclose(remanence_current(rec, off, act), i_r, atol=1e-12)
    # a wrong offset (the remanent reading taken for an offset) hides the remanence
    hidden = remanence_current(rec, np.mean(rec.hall_voltages, 0), act)
    np.testing.assert_allclose(hidden, -np.mean(rec.currents, 0), atol=1e-12)
    shifted = with_current_offset(rec, i_r)
    np.testing.assert_allclose(shifted.currents, rec.currents + i_r)
    np.testing.assert_array_equal(shifted.hall_voltages, rec.hall_voltages)


def test_remanence_current_needs_hall_voltages():
    rec, off, act = _synthetic(np.zeros(6))
    bare = Recording.from_arrays(rec.time, rec.position, rec.currents, max_nan_run=len(rec))
    with pytest.raises(ValueError, match="recording"):
        remanence_current(bare, off, act)
