"""Pole magnetics of the twin: hysteresis behaviours (issue 4, item 2; docs/physics.md §3, §9).

Numbers asserted here are physical bands for the documented defaults, not recorded
outputs: remanence a few % of full scale, degauss below 5 % of the remanence before it,
return-point memory to rounding, the linear model bit for bit when disabled.
"""

from __future__ import annotations

import math
import tomllib

import numba
import numpy as np
import pytest
import tomli_w
from scipy import integrate

from magprobe.actuator import Actuator
from magprobe.twin.magnetics import (
    HysteresisLoop,
    HysteresisParams,
    PoleMagnetics,
    degauss_waveform,
    hysteresis_loop,
    magnetics_step,
)

RATE = 100e3
DT = 1.0 / RATE


@pytest.fixture(scope="module")
def actuator():
    return Actuator.hexapole(flux_matrix="measured")


def sine(amplitude, frequency, periods, pattern, rate=RATE):
    """amplitude·sin(2π f t)·pattern for ``periods`` periods (n, 6) A."""
    t = np.arange(int(round(periods * rate / frequency)) + 1) / rate
    return amplitude * np.sin(2 * np.pi * frequency * t)[:, None] * np.asarray(pattern)[None, :]


def ramp(start, stop, n=2000):
    """Linear ramp between two current vectors (n, 6) A, excluding the start."""
    s = np.linspace(0.0, 1.0, n + 1)[1:, None]
    return np.asarray(start)[None, :] * (1 - s) + np.asarray(stop)[None, :] * s


def own_coil_loop(pole, amplitude=3.0, frequency=10.0):
    """2¼ periods of a sine on one coil (ends at +amplitude), then back down to zero."""
    e = np.zeros(6)
    e[pole] = 1.0
    up = sine(amplitude, frequency, 2.25, e)
    down = ramp(up[-1], np.zeros(6), 5000)
    return np.vstack([up, down])


# ------------------------------------------------------------------ remanence
def test_remanent_flux_after_full_scale_loop(actuator):
    """A ±3 A loop of a pole's own coil leaves a remanent flux of a few % of full scale
    (3.3 % with the defaults; band 2–5 %), positive after coming down from +3 A, and
    the coupled poles keep a remanence of the opposite sign (their flux returns)."""
    for pole in (0, 1):
        pm = PoleMagnetics(actuator)
        fs = pm.full_scale_flux
        flux = pm.simulate(own_coil_loop(pole), DT)
        frac = flux[-1] / fs
        assert 0.02 < frac[pole] < 0.05, frac
        others = np.delete(frac, pole)
        coupled = np.delete(actuator.flux_matrix[:, pole], pole) < -0.05
        assert np.all(others[coupled] < 0), others


def test_reset_is_demagnetised(actuator):
    pm = PoleMagnetics(actuator)
    flux = pm.simulate(np.zeros((10, 6)), DT)
    assert np.max(np.abs(flux[-1] / pm.full_scale_flux)) < 1e-5
    pm.simulate(own_coil_loop(2), DT)
    pm.reset()
    np.testing.assert_allclose(pm.simulate(np.zeros((10, 6)), DT), flux, rtol=0, atol=1e-20)


# ------------------------------------------------------------------ reversal
def test_reversing_all_currents_gives_different_flux(actuator):
    """With a remanent history, I(t) and −I(t) do not give opposite fluxes (the quadratic
    force model would predict the same force); the linear model gives exactly −Φ."""
    rng = np.random.default_rng(7)
    pattern = rng.uniform(-1.0, 1.0, 6)
    wave = sine(1.5, 20.0, 2.0, pattern)
    history = own_coil_loop(1)
    a = PoleMagnetics(actuator)
    a.simulate(history, DT)
    b = a.copy()
    fa = a.simulate(wave, DT)
    fb = b.simulate(-wave, DT)
    fs = a.full_scale_flux
    asym = np.max(np.abs(fa + fb) / fs)
    assert asym > 0.01, asym
    lin = PoleMagnetics(actuator, enabled=False)
    np.testing.assert_array_equal(lin.simulate(wave, DT), -lin.simulate(-wave, DT))


# ------------------------------------------------------------------ non-proportional steps
def test_flux_steps_not_proportional_to_current_steps(actuator):
    """Equal 0.5 A steps of one coil (each held 2 ms ≫ τ_eddy) give unequal flux steps:
    the spread of ΔΦ/ΔI exceeds 2 % (the linear model: equal to 1e-12), and the flux
    steps on the way down differ from those on the way up."""
    pm = PoleMagnetics(actuator)
    levels = np.concatenate([np.arange(0.0, 3.01, 0.5), np.arange(2.5, -0.01, -0.5)])
    hold = 200
    cur = np.zeros((levels.size * hold, 6))
    cur[:, 3] = np.repeat(levels, hold)
    flux = pm.simulate(cur, DT)[hold - 1::hold, 3]
    gain = np.diff(flux) / np.diff(levels)
    lin_gain = pm.actuator.current_to_flux[3, 3]
    up, down = gain[:6], gain[6:]
    assert (up.max() - up.min()) / lin_gain > 0.02, up / lin_gain
    assert np.max(np.abs(up[::-1] - down)) / lin_gain > 0.02
    linear = PoleMagnetics(actuator, enabled=False).simulate(cur, DT)[hold - 1::hold, 3]
    lg = np.diff(linear) / np.diff(levels)
    np.testing.assert_allclose(lg, lin_gain, rtol=1e-12)


# ------------------------------------------------------------------ degauss
def test_degauss_removes_remanence(actuator):
    """After loops of every coil (each pole ≥ 1 % FS remanent), the ideal degauss
    (3 A, 40 cycles at 100 Hz, linear decay, ``degauss_residual=0``; the default
    leaves 3.6–4.2 % of full scale, tests/twin/test_degauss_residual.py) leaves < 5 %
    of each pole's remanence."""
    pm = PoleMagnetics(actuator, HysteresisParams(degauss_residual=0.0))
    fs = pm.full_scale_flux
    for pole in (0, 3, 4, 1):
        pm.simulate(own_coil_loop(pole, frequency=50.0), DT)
    before = pm.simulate(np.zeros((100, 6)), DT)[-1]
    assert np.all(np.abs(before / fs) > 0.01), before / fs
    pm.degauss()
    after = pm.simulate(np.zeros((100, 6)), DT)[-1]
    ratio = np.abs(after) / np.abs(before)
    assert np.all(ratio < 0.05), ratio
    assert pm.overflows == 0


def test_degauss_waveform_shape():
    w = degauss_waveform(3.0, cycles=10, frequency=100.0, rate=RATE)
    assert w.shape == (10001, 6)
    np.testing.assert_array_equal(w[-1], 0.0)
    # first peak about a quarter period in, after a 1/40 linear decay
    np.testing.assert_allclose(np.abs(w).max(), 3.0 * (1 - 1 / 40), rtol=1e-3)
    peaks = np.abs(w[:, 0]).reshape(-1)[:-1].reshape(10, -1).max(axis=1)
    assert np.all(np.diff(peaks) < 0)
    np.testing.assert_array_equal(w[:, 1], -w[:, 0])
    e = degauss_waveform(2.0, cycles=10, frequency=50.0, rate=10e3, decay="exponential",
                         pattern=np.ones(6), ratio=0.7)
    np.testing.assert_array_equal(e[-1], 0.0)
    pk = np.abs(e[:-1, 0]).reshape(10, -1).max(axis=1)
    assert np.all(np.diff(pk) < 0)


# ------------------------------------------------------------------ return-point memory
def test_minor_loops_close_and_are_wiped_out(actuator):
    """Return-point memory (no eddy lag so the input returns exactly): a minor loop
    h_a → h_b → h_a comes back to the same flux, and after passing h_a the flux is the
    same as without the minor loop."""
    params = HysteresisParams(eddy_time_constant=0.0)
    a, b = PoleMagnetics(actuator, params), PoleMagnetics(actuator, params)
    e = np.zeros(6)
    e[2] = 1.0
    pre = np.vstack([ramp(np.zeros(6), 3 * e, 300), ramp(3 * e, -1.0 * e, 300),
                     ramp(-1.0 * e, 1.2 * e, 300)])
    a.simulate(pre, DT)
    b.simulate(pre, DT)
    at_a = a.simulate((1.2 * e)[None, :], DT)[0]
    minor = np.vstack([ramp(1.2 * e, 0.3 * e, 200), ramp(0.3 * e, 0.8 * e, 100),
                       ramp(0.8 * e, 0.5 * e, 100), ramp(0.5 * e, 1.2 * e, 200)])
    fm = a.simulate(minor, DT)
    np.testing.assert_allclose(fm[-1], at_a, rtol=0, atol=1e-12 * a.full_scale_flux.max())
    assert np.max(np.abs(fm[:, 2] - at_a[2])) > 0.005 * a.full_scale_flux[2]
    assert a.stack_sizes[2] == b.stack_sizes[2]
    onward = ramp(1.2 * e, 2.5 * e, 300)
    np.testing.assert_allclose(a.simulate(onward, DT), b.simulate(onward, DT), rtol=0,
                               atol=1e-12 * a.full_scale_flux.max())


def test_rate_dependence_from_eddy_lag(actuator):
    """The loop widens with frequency: the zero crossing of the descending branch moves
    to more negative current at 1 kHz than at 10 Hz."""
    def coercive(frequency):
        pm = PoleMagnetics(actuator)
        e = np.zeros(6)
        e[1] = 1.0
        cur = sine(3.0, frequency, 2.0, e, rate=RATE)
        flux = pm.simulate(cur, DT)[:, 1]
        half = cur.shape[0] // 2
        i0, i1 = half + cur.shape[0] // 8, half + 3 * cur.shape[0] // 8   # descending
        k = i0 + int(np.argmin(np.abs(flux[i0:i1])))
        return cur[k, 1]
    slow, fast = coercive(10.0), coercive(1000.0)
    assert slow < 0 and fast < slow - 0.05, (slow, fast)
    no_lag = HysteresisParams(eddy_time_constant=0.0)
    assert PoleMagnetics(actuator, no_lag).params.eddy_time_constant == 0.0


# ------------------------------------------------------------------ linear limit
def test_disabled_equals_linear_model_exactly(actuator):
    rng = np.random.default_rng(3)
    cur = rng.uniform(-3.0, 3.0, (500, 6))
    ref = np.array([actuator.current_to_flux @ c for c in cur])
    for pm in (PoleMagnetics(actuator, enabled=False),
               PoleMagnetics(actuator, HysteresisParams(weight=0.0, eddy_time_constant=0.0))):
        assert pm.linear
        np.testing.assert_array_equal(pm.simulate(cur, DT), ref)
        ms, mp = pm.pack()
        out = np.empty(6)
        magnetics_step(ms, mp, cur[7].copy(), DT, out)
        np.testing.assert_array_equal(out, actuator.current_to_flux @ cur[7])


def test_weight_zero_is_lagged_linear(actuator):
    """w = 0 with τ > 0: the linear flux seen through the first-order eddy lag (exact ZOH)."""
    tau = 40e-6
    pm = PoleMagnetics(actuator, HysteresisParams(weight=0.0, eddy_time_constant=tau))
    assert not pm.linear
    step = np.tile([1.0, 0.0, -0.5, 0.0, 2.0, 0.0], (50, 1))
    flux = pm.simulate(step, DT)
    lin = actuator.current_to_flux @ step[0]
    k = np.arange(1, 51)[:, None]
    np.testing.assert_allclose(flux, lin[None, :] * (1 - np.exp(-k * DT / tau)), rtol=1e-12,
                               atol=1e-12 * np.abs(lin).max())


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("kwargs, match", [
    (dict(weight=float("nan")), "weight"),
    (dict(weight=1.5), "weight"),
    (dict(weight=[[0.1] * 6]), "weight"),
    (dict(coercive_field=-0.01), "coercive_field"),
    (dict(switching_width=-0.2), "switching_width"),
    (dict(switching_width=0.0), "switching_width"),
    (dict(switching_width=[0.2, 0.2, 0.2, float("nan"), 0.2, 0.2]), "switching_width"),
    (dict(saturation=0.0), "saturation"),
    (dict(saturation=float("inf")), "saturation"),
    (dict(eddy_time_constant=-1e-6), "eddy_time_constant"),
    (dict(eddy_time_constant=float("nan")), "eddy_time_constant"),
    (dict(distribution="cauchy"), "distribution"),
    (dict(stack_depth=10), "stack_depth"),
    (dict(stack_depth=100.5), "stack_depth"),
])
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HysteresisParams(**kwargs)


def test_per_pole_length_checked_against_the_actuator(actuator):
    with pytest.raises(ValueError, match="weight: expected a float or 6 values"):
        PoleMagnetics(actuator, HysteresisParams(weight=[0.1] * 5))


def test_bad_arguments_raise(actuator):
    pm = PoleMagnetics(actuator)
    with pytest.raises(ValueError, match="currents"):
        pm.simulate(np.zeros((5, 5)), DT)
    with pytest.raises(ValueError, match="currents"):
        pm.simulate(np.full((5, 6), np.nan), DT)
    with pytest.raises(ValueError, match="dt"):
        pm.simulate(np.zeros((5, 6)), -1e-5)
    with pytest.raises(ValueError, match="rate"):
        degauss_waveform(3.0, 10, 100.0, 150.0)
    with pytest.raises(ValueError, match="ratio"):
        degauss_waveform(3.0, 10, 100.0, 1e4, decay="exponential", ratio=1.2)
    with pytest.raises(ValueError, match="amplitude"):
        degauss_waveform(-3.0, 10, 100.0, 1e4)
    with pytest.raises(ValueError, match="decay"):
        degauss_waveform(3.0, 10, 100.0, 1e4, decay="cosine")
    with pytest.raises(TypeError, match="params"):
        PoleMagnetics(actuator, params={"weight": 0.1})
    with pytest.raises(ValueError, match="unknown"):
        HysteresisParams.from_dict({"weigth": 0.1})


def test_params_toml_round_trip():
    p = HysteresisParams(weight=[0.05, 0.06, 0.07, 0.05, 0.06, 0.07], distribution="gaussian")
    text = tomli_w.dumps({"hysteresis": p.to_dict()})
    q = HysteresisParams.from_dict(tomllib.loads(text)["hysteresis"])
    assert q == p
    np.testing.assert_array_equal(q.per_pole("weight"), [0.05, 0.06, 0.07, 0.05, 0.06, 0.07])
    assert p.replace(weight=0.1).weight == 0.1


# ------------------------------------------------------------------ reference model
def _cdf(name, x, hc, sig):
    if x == -math.inf:
        return 0.0
    if x == math.inf:
        return 1.0
    if name == "logistic":
        s = sig * math.sqrt(3.0) / math.pi
        return 1.0 / (1.0 + math.exp(-(x - hc) / s))
    if name == "gaussian":
        return 0.5 * (1.0 + math.erf((x - hc) / (sig * math.sqrt(2.0))))
    return 0.5 + math.atan((x - hc) / sig) / math.pi


def _everett(name, alpha, beta, hc, sig):
    f = lambda x: _cdf(name, x, hc, sig)  # noqa: E731
    return (f(alpha) - f(beta)) * (f(-beta) - f(-alpha))


class ReferencePoles:
    """Plain-Python model: reversal list, P from the full Everett sum every step."""

    def __init__(self, actuator, params: HysteresisParams):
        self.t = actuator.current_to_flux
        self.fs = actuator.mmf_gain * np.abs(np.diag(actuator.flux_matrix)) \
            * actuator.current_limit
        self.p = params
        self.w = params.per_pole("weight")
        self.hc = params.per_pole("coercive_field")
        self.sig = params.per_pole("switching_width")
        self.hist = [[-math.inf] for _ in range(6)]
        self.u = [-math.inf] * 6
        self.rising = [True] * 6
        self.xe = np.zeros(6)

    def _move(self, i, v):
        hist, u = self.hist[i], self.u[i]
        if v > u:
            if not self.rising[i]:
                hist.append(u)
                self.rising[i] = True
            while len(hist) >= 3 and v >= hist[-2]:
                del hist[-2:]
        elif v < u:
            if self.rising[i]:
                hist.append(u)
                self.rising[i] = False
            while len(hist) >= 3 and v <= hist[-2]:
                del hist[-2:]
        self.u[i] = v
        pts = hist + [v]
        up = 0.0
        for k in range(1, len(pts)):
            a, b = max(pts[k - 1], pts[k]), min(pts[k - 1], pts[k])
            up += (-1) ** (k + 1) * _everett(self.p.distribution, a, b, self.hc[i], self.sig[i])
        return 2.0 * up - 1.0

    def step(self, currents, dt):
        x = self.t @ currents
        tau = self.p.eddy_time_constant
        self.xe = x + (self.xe - x) * math.exp(-dt / tau) if tau > 0 else x
        out = np.empty(6)
        for i in range(6):
            p = self._move(i, self.xe[i] / self.fs[i])
            out[i] = (1 - self.w[i]) * self.xe[i] + self.w[i] * self.p.saturation * self.fs[i] * p
        return out


@pytest.mark.parametrize("distribution", ["logistic", "gaussian", "lorentzian"])
def test_compiled_step_matches_python_reference(actuator, distribution):
    """After an excursion beyond every stored reversal (h = 2: 6 A on each coil), the
    compiled model and the plain-Python reference (from negative saturation) agree."""
    params = HysteresisParams(distribution=distribution, coercive_field=0.05,
                              weight=[0.06, 0.08, 0.05, 0.07, 0.06, 0.1])
    pm = PoleMagnetics(actuator, params)
    ref = ReferencePoles(actuator, params)
    # drive every pole's field to ≥ 2 full scales (beyond the demagnetised staircase)
    big = 2.2 * np.linalg.solve(actuator.flux_matrix, np.diag(actuator.flux_matrix)) * 3.0
    rng = np.random.default_rng(11)
    smooth = np.cumsum(rng.normal(0.0, 0.05, (800, 6)), axis=0)
    wave = np.vstack([ramp(np.zeros(6), big, 50), ramp(big, np.zeros(6), 50),
                      smooth, -smooth[::-1] * 0.7])
    ms, mp = pm.pack()
    out = np.empty(6)
    fs = pm.full_scale_flux
    for k, c in enumerate(wave):
        c = np.ascontiguousarray(c)
        magnetics_step(ms, mp, c, DT, out)
        r = ref.step(c, DT)
        if k >= 50:                 # from the top of the excursion on
            np.testing.assert_allclose(out, r, rtol=0, atol=1e-11 * fs.max(), err_msg=str(k))
    assert pm.overflows == 0


@pytest.mark.parametrize("distribution", ["logistic", "gaussian", "lorentzian"])
def test_everett_function_is_the_integral_of_the_density(distribution):
    """E(α, β) = ∫∫_{β ≤ b ≤ a ≤ α} μ(a, b) with μ = f(a) f(−b) + f(b) f(−a)."""
    hc, sig = 0.05, 0.2
    dx = 1e-6

    def f(x):
        return (_cdf(distribution, x + dx, hc, sig)
                - _cdf(distribution, x - dx, hc, sig)) / (2 * dx)

    def mu(b, a):
        return f(a) * f(-b) + f(b) * f(-a)

    for alpha, beta in [(0.3, -0.2), (0.6, 0.1), (-0.05, -0.4)]:
        # dblquad(func(y, x), x: a from beta..alpha, y: b from beta..a)
        num, _ = integrate.dblquad(mu, beta, alpha, lambda a, lo=beta: lo, lambda a: a,
                                   epsabs=1e-10, epsrel=1e-8)
        np.testing.assert_allclose(_everett(distribution, alpha, beta, hc, sig), num,
                                   rtol=1e-6)
    # total measure 1 (saturation ±1)
    assert _everett(distribution, math.inf, -math.inf, hc, sig) == 1.0


# ------------------------------------------------------------------ contract
def test_pack_contract_and_user_loop(actuator):
    pm = PoleMagnetics(actuator)
    ms, mp = pm.pack()
    assert ms.dtype == np.float64 and mp.dtype == np.float64 and ms.ndim == mp.ndim == 1
    cur = sine(2.0, 200.0, 1.0, [1, -0.5, 0.3, 0.2, -1, 0.7])

    @numba.njit
    def run(ms, mp, cur, dt, res):
        out = np.empty(6)
        c = np.empty(6)
        for k in range(cur.shape[0]):
            for j in range(6):
                c[j] = cur[k, j]
            magnetics_step(ms, mp, c, dt, out)
            res[k] = out

    res = np.empty_like(cur)
    run(ms, mp, cur, DT, res)
    np.testing.assert_allclose(pm.flux(), res[-1], rtol=1e-14)
    pm.reset()
    np.testing.assert_array_equal(pm.simulate(cur, DT), res)      # same arrays, same state
    assert np.all(np.isfinite(res))
    # absurd fields (hundreds of full scales) stay finite, saturated at ±Φ_sat
    big = pm.simulate(np.full((3, 6), 1e4) * [1, -1, 1, -1, 1, -1], DT)
    assert np.all(np.isfinite(big))


def test_stack_overflow_forgets_a_loop_without_jumps(actuator):
    """A decaying oscillation nests one minor loop per half period.  With a small stack
    (56 points) it overflows; forgetting a stored loop keeps the output exact during the
    degauss (the input never re-enters a forgotten loop), and within 1 % of full scale
    of a deep-stack (1024) run when a random walk re-enters them afterwards."""
    cur = degauss_waveform(3.0, cycles=120, frequency=1000.0, rate=RATE,
                           pattern=[1.0, 0.4, -0.7, 0.2, 1.0, -0.3])
    walk = np.cumsum(np.random.default_rng(0).normal(0.0, 0.02, (20000, 6)), axis=0)
    small = PoleMagnetics(actuator, HysteresisParams(stack_depth=56))
    deep = PoleMagnetics(actuator, HysteresisParams(stack_depth=1024))
    fs = small.full_scale_flux
    np.testing.assert_allclose(small.simulate(cur, DT), deep.simulate(cur, DT), rtol=0,
                               atol=1e-15 * fs.max())
    assert small.overflows > 0 and deep.overflows == 0
    fw_small, fw_deep = small.simulate(walk, DT), deep.simulate(walk, DT)
    assert np.all(np.isfinite(fw_small))
    assert np.max(np.abs(fw_small - fw_deep) / fs) < 0.01


def test_hysteresis_loop_helper(actuator):
    pm = PoleMagnetics(actuator)
    e = np.zeros(6)
    e[4] = 1.0
    loop = hysteresis_loop(pm, sine(3.0, 10.0, 2.0, e), DT)
    assert isinstance(loop, HysteresisLoop)
    assert loop.flux.shape == loop.currents.shape == loop.equivalent_current.shape
    np.testing.assert_allclose(loop.equivalent_current[:, 4], loop.currents[:, 4], rtol=1e-12)
    # the two branches through zero current differ by about twice the remanence
    at_zero = np.abs(loop.currents[:, 4]) < 1e-9
    vals = loop.flux[at_zero, 4][1:] / pm.full_scale_flux[4]
    assert vals.max() - vals.min() > 0.04
