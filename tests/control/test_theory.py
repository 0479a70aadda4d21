"""The delayed-loop theory's one home (control/theory.py) and its re-exports."""

import math

import numpy as np
import pytest
from scipy import optimize

from magprobe.control import theory


def test_one_home_for_the_theory():
    import magprobe.calibration as cal
    import magprobe.calibration.psd as psd
    from magprobe.control import controllers
    for name in ("closed_loop_variance", "stability_limit", "optimal_trapping"):
        assert getattr(psd, name) is getattr(theory, name)
        assert getattr(cal, name) is getattr(theory, name)
    assert controllers.stability_limit is theory.stability_limit
    assert psd.U_OPTIMAL == theory.U_OPTIMAL


def test_dottie_number_against_scipy_and_the_variance_minimum():
    ref = optimize.brentq(lambda u: u - math.cos(u), 0.1, 1.5, xtol=1e-300, rtol=8.9e-16)
    assert theory.U_OPTIMAL == pytest.approx(ref, rel=2e-15, abs=0)
    u = theory.U_OPTIMAL
    assert abs(u - math.cos(u)) <= 2 * math.ulp(u)
    # the minimum of (1 + sin u)/(u cos u), found numerically
    res = optimize.minimize_scalar(lambda u: (1 + math.sin(u)) / (u * math.cos(u)),
                                   bounds=(0.1, 1.5), method="bounded",
                                   options={"xatol": 1e-10})
    assert res.x == pytest.approx(theory.U_OPTIMAL, abs=1e-6)


def test_variance_diverges_exactly_at_the_stability_limit():
    gamma, tau = 3.7e-8, 2.5e-3
    kmax = theory.stability_limit(gamma, tau)
    assert kmax == pytest.approx(math.pi * gamma / (2 * tau), rel=1e-15)
    below = theory.closed_loop_variance(kmax * (1 - 1e-6), gamma, tau)
    assert np.isfinite(below) and below > 1e3 * theory.closed_loop_variance(0.5 * kmax,
                                                                             gamma, tau)
    assert np.isinf(theory.closed_loop_variance(kmax * (1 + 1e-9), gamma, tau))
    with pytest.raises(ValueError, match="drag"):
        theory.stability_limit(-1.0, tau)
