"""Incomplete degauss (HysteresisParams.degauss_residual): the remanence a degauss leaves.

Long 2016 §4.5.2 (Fig. 4.25) notes the flux does not start from zero "due to remnant
magnetization", §4.4.1 (Fig. 4.5) that most current→Hall curves are biased; the ideal
degauss of the twin leaves < 0.1 % of full scale, ``degauss_residual`` leaves more.
"""

import numpy as np
import pytest

from magprobe.actuator import Actuator
from magprobe.twin.magnetics import HysteresisParams, PoleMagnetics, degauss_waveform


def _remanence(residual):
    mag = PoleMagnetics(Actuator.hexapole(flux_matrix="measured"),
                        HysteresisParams(degauss_residual=residual))
    mag.degauss(cycles=10)
    return mag.flux() / mag.full_scale_flux


def test_ideal_degauss_leaves_no_remanence_and_the_residual_pulse_does():
    r0, r_third, r1 = _remanence(0.0), _remanence(1 / 3), _remanence(1.0)
    assert np.max(np.abs(r0)) < 1e-3
    # the residual pulse follows the degauss pattern (+ − + − + −): alternating signs
    assert np.all(np.sign(r1) == [1, -1, 1, -1, 1, -1])
    assert np.all(np.abs(r1) > 0.03) and np.all(np.abs(r1) < 0.05), r1
    # a smaller excursion leaves less remanence in every pole (return-point memory)
    assert np.all(np.abs(r_third) < np.abs(r1)) and np.all(np.abs(r_third) > 0.005)


def test_degauss_waveform_residual_pulse_ends_at_zero():
    w0 = degauss_waveform(3.0, cycles=4, frequency=100.0, rate=10e3)
    w = degauss_waveform(3.0, cycles=4, frequency=100.0, rate=10e3, residual=0.5)
    assert len(w) == len(w0) + 100
    np.testing.assert_array_equal(w[:len(w0)], w0)
    assert np.max(np.abs(w[len(w0):, 0])) == pytest.approx(1.5, rel=1e-3)
    assert np.all(w[-1] == 0.0)


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_degauss_residual_outside_unit_interval_is_rejected(bad):
    with pytest.raises(ValueError, match="degauss_residual"):
        HysteresisParams(degauss_residual=bad)
    with pytest.raises(ValueError, match="residual"):
        degauss_waveform(3.0, residual=bad)


def test_degauss_residual_round_trips():
    p = HysteresisParams(degauss_residual=0.4)
    assert HysteresisParams.from_dict(p.to_dict()) == p
    assert HysteresisParams().degauss_residual == 1.0      # the default: seed-like remanence
