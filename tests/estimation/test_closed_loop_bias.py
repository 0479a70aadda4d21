"""The joint filter's closed-loop drag bias: its cause and the simulated correction."""

import numpy as np
import pytest

from magprobe.estimation.offline import estimate_force_and_drag
from magprobe.estimation.simulate import simulate_trap
from magprobe.estimation.studies import closed_loop_drag_bias

RATE = 1606.0
G = np.array([3.71e-8, 3.71e-8, 6.43e-8])
NOISE = np.array([0.6e-9, 0.6e-9, 1.2e-9])
KP = 0.4 * np.pi * G / (2 * 4.5 / RATE)         # 0.4 of the limit of a 4-sample delay


def test_the_bias_comes_from_the_force_bandwidth_and_vanishes_without_it():
    wide = closed_loop_drag_bias(KP, G, RATE, 4, noise=NOISE, force_bandwidth=4.4,
                                 duration=20.0, seed=1)
    narrow = closed_loop_drag_bias(KP, G, RATE, 4, noise=NOISE, force_bandwidth=0.2,
                                   duration=20.0, seed=1)
    assert np.all(wide < -0.03)                  # γ̂ low in a soft trap at 4.4 Hz
    assert np.all(np.abs(narrow) < 0.025)        # the random walk of F_E is the cause


@pytest.mark.slow
def test_the_predicted_bias_corrects_an_independent_run():
    run = simulate_trap(20.0, RATE, G, delay=4, stiffness=KP, noise=NOISE, seed=7)
    est = estimate_force_and_drag(run.position, run.model_force, RATE, 4, drag=G,
                                  noise=NOISE, force_bandwidth=4.4)
    g_hat = np.nanmean(est.drag[run.t >= 2.0], axis=0)
    bias = closed_loop_drag_bias(KP, g_hat, RATE, 4, noise=NOISE, force_bandwidth=4.4,
                                 duration=60.0, seed=8)
    raw, corrected = g_hat / G - 1, g_hat / (1 + bias) / G - 1
    assert raw.mean() < -0.04                    # measured −6.5 % (seeds 7, 9, 11: −6…−6.5 %)
    # each axis within 4 % (the 20 s estimate scatters by ~2 %), the mean within 2 %
    # (seeds 7, 9, 11: −1.4, −1.3, −0.2 %)
    assert np.all(np.abs(corrected) < 0.04)
    assert abs(corrected.mean()) < 0.02


def test_delayed_loop_radius_crosses_one_at_the_exact_discrete_limit():
    from magprobe.estimation.studies import delayed_loop_radius
    for d in (0, 1, 4):
        g_max = 2 * np.sin(np.pi / (2 * (2 * d + 1)))    # x[k] = x[k−1] − g x[k−1−d]
        r = delayed_loop_radius([0.5 * g_max, 0.99 * g_max, 1.01 * g_max], d)
        assert r[0] < r[1] < 1.0 < r[2], (d, r)
    with pytest.raises(ValueError, match="delay"):
        delayed_loop_radius([0.1], -1)


@pytest.mark.parametrize("factor", [0.38, 0.2, 1e-6])
def test_an_absurd_drag_is_a_value_error_not_an_inf_simulation(factor):
    """The trap's K_p is 0.4 of the limit for the drag G; a drag estimate below 0.4 G
    puts it past the limit, where the simulation would diverge to inf (as it did in the
    glycerol drag-step study when a calibrated current model left γ̂ ≈ 0.5 γ at K_p 0.6 of
    the limit)."""
    with pytest.raises(ValueError, match="drag"):
        closed_loop_drag_bias(KP, factor * G, RATE, 4, noise=NOISE, duration=2.0)


def test_a_non_positive_drag_is_rejected():
    with pytest.raises(ValueError, match="drag"):
        closed_loop_drag_bias(KP, -G, RATE, 4, noise=NOISE, duration=2.0)


@pytest.mark.parametrize("rate,match", [(-RATE, "rate"), (0.0, "rate"), (np.nan, "rate"),
                                        (np.inf, "rate")])
def test_the_rate_is_validated_before_the_drag(rate, match):
    with pytest.raises(ValueError, match=match):
        closed_loop_drag_bias(KP, G, rate, 4, noise=NOISE, duration=2.0)


@pytest.mark.parametrize("kp", [-KP, 0 * KP, np.array([KP[0], np.nan, KP[2]]), np.inf])
def test_the_stiffness_is_validated_before_the_drag(kp):
    with pytest.raises(ValueError, match="kp"):
        closed_loop_drag_bias(kp, G, RATE, 4, noise=NOISE, duration=2.0)


def test_a_window_whose_drag_fails_is_nan_and_recorded_not_raised():
    """The studies' per-window bias: a window with an unstable or a NaN γ̂ gets NaN and a
    recorded failure (window index and message); a good window still gets its bias."""
    from magprobe.estimation.studies import _window_bias
    failures = []
    bad = _window_bias(2, failures, KP, 0.2 * G, RATE, 4, 295.0, seed=0, noise=NOISE,
                       duration=2.0)
    nan = _window_bias(3, failures, KP, np.array([G[0], np.nan, G[2]]), RATE, 4, 295.0,
                       seed=0, noise=NOISE, duration=2.0)
    assert np.all(np.isnan(bad)) and np.all(np.isnan(nan))
    assert [f["window"] for f in failures] == [2, 3]
    assert "unstable" in failures[0]["error"] and "drag" in failures[1]["error"]
    good = _window_bias(4, failures, KP, G, RATE, 4, 295.0, seed=0, noise=NOISE,
                        duration=2.0)
    assert np.all(np.isfinite(good)) and len(failures) == 2
    with pytest.raises(ValueError, match="rate"):    # a caller's bug is not a window's
        _window_bias(5, failures, KP, G, 0.0, 4, 295.0, seed=0, noise=NOISE, duration=2.0)
