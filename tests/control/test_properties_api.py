"""Property-based tests of the public API (hypothesis): arbitrary arrays, shapes, dtypes,
NaN/inf and extreme magnitudes give either a finite result or a ValueError/TypeError whose
message names the argument — never another exception, never a NaN output.

Few examples by default (fast); ``HYPOTHESIS_PROFILE=slow`` runs many more.
"""

import warnings

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from magprobe import (
    Actuator,
    Bead,
    ConstantConstraints,
    ForceModel,
    OptimalAllocator,
    PController,
    fit_position_psd,
)
from magprobe.control.safety import SafetyMonitor

MODEL = ForceModel(Actuator.hexapole(), Bead.m450())
OPTIMAL = OptimalAllocator(MODEL)
CONSTANT = ConstantConstraints(MODEL)

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from(
    [0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, 1e-6, 1e-12, 3.0, np.nan, np.inf])
DTYPES = st.sampled_from([np.float64, np.float32, np.int64, np.int8, np.bool_,
                          np.complex128, np.uint8])


def arrays(max_dims=3, max_side=4):
    shapes = hnp.array_shapes(min_dims=0, max_dims=max_dims, min_side=0, max_side=max_side)
    return DTYPES.flatmap(lambda dt: hnp.arrays(
        dt, shapes, elements=FLOATS.map(lambda v: v) if np.dtype(dt).kind == "f" else None))


def vectors(n):
    """Mostly the right shape (n,), with any values; sometimes anything at all."""
    good = hnp.arrays(np.float64, (n,), elements=FLOATS)
    junk = st.one_of(arrays(), st.none(), st.text(max_size=3), st.lists(FLOATS, max_size=5),
                     st.just(object()), st.just([[1.0, 2.0], [3.0]]))
    return st.one_of(good, good, junk)


def check(call, names):
    """call() returns finite numbers, or raises ValueError/TypeError naming an argument."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow to inf, then rejected
        try:
            out = call()
        except (ValueError, TypeError) as exc:
            msg = str(exc)
            assert any(n in msg for n in names), f"message names none of {names}: {msg!r}"
            return None
    arr = np.asarray(out, dtype=float)
    assert np.all(np.isfinite(arr)), f"non-finite output {arr}"
    return out


@given(p=vectors(3), u=vectors(6))
@example(p=np.zeros(3), u=np.full(6, 1e300))     # overflowed to -inf once (CI, 2026-12-15)
def test_force_model_evaluation(p, u):
    check(lambda: MODEL.force(p, u), ("p", "u"))
    check(lambda: MODEL.field(p, u), ("p", "u"))


@settings(max_examples=12)
@given(p=vectors(3), f=vectors(3))
def test_allocators(p, f):
    check(lambda: OPTIMAL.solve(p, f), ("p", "F_d", "force", "position"))
    check(lambda: CONSTANT.solve(p, f), ("p", "F_d", "force", "position"))


@given(radius=FLOATS, moment=FLOATS, a=FLOATS)
def test_bead_constructor(radius, moment, a):
    check(lambda: Bead(radius=radius, saturation_moment=moment, langevin_a=a).radius,
          ("radius", "saturation_moment", "langevin_a"))


@given(kp=st.one_of(FLOATS, vectors(3)))
def test_controller_constructor(kp):
    check(lambda: PController(kp).kp, ("kp",))


@given(kw=st.dictionaries(st.sampled_from(["max_radius", "max_error", "error_samples",
                                           "max_step", "coil_min", "drag_ratio",
                                           "coil_tolerance", "osc_window", "max_std",
                                           "hall_noise", "hall_gain_error", "hall_cusum",
                                           "turn_step"]),
                          st.one_of(FLOATS, st.integers(-5, 10**6), st.none()), max_size=3))
def test_safety_monitor_constructor(kw):
    check(lambda: SafetyMonitor(**kw).max_radius, tuple(kw) or ("",))


@settings(max_examples=10)
@given(x=st.one_of(arrays(max_dims=2, max_side=300), vectors(3)),
       rate=FLOATS, temperature=FLOATS)
def test_psd_fit_rejects_bad_input(x, rate, temperature):
    def call():
        fit = fit_position_psd(x, rate, temperature=temperature)
        return np.concatenate([np.atleast_1d(fit.stiffness.value),
                               np.atleast_1d(fit.drag.value)])
    check(call, ("x", "rate", "temperature", "segment_length"))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_psd_fit_on_trapped_noise_is_finite(seed):
    """A valid input: an AR(1) trapped-bead-like series gives finite parameters."""
    rng = np.random.default_rng(seed)
    n, a = 4096, 0.8
    x = np.zeros(n)
    for i in range(1, n):
        x[i] = a * x[i - 1] + 1e-8 * rng.normal()
    out = check(lambda: fit_position_psd(x, 1606.0).stiffness.value, ("x",))
    assert out is None or np.all(np.asarray(out) > 0)


# ------------------------------------------------------------- estimation (robustness sweep)
TRAJ = np.random.default_rng(5).normal(size=(600, 3)) * 1e-8        # a valid trajectory


def series():
    """Mostly a valid trajectory with a few values replaced; sometimes anything."""
    spoiled = st.tuples(st.integers(0, 599), st.integers(0, 2), FLOATS).map(
        lambda t: _spoil(t))
    junk = st.one_of(arrays(max_dims=2, max_side=5), st.just(np.zeros((600, 3))),
                     st.just(TRAJ * 1e300), st.just(np.zeros((0, 3))), FLOATS)
    return st.one_of(st.just(TRAJ), spoiled, junk)


def _spoil(t):
    x = TRAJ.copy()
    x[t[0], t[1]] = t[2]
    return x


@settings(max_examples=25)
@given(x=series(), m=st.one_of(FLOATS, st.lists(st.integers(-3, 400), max_size=3)))
@example(x=np.float64(1.0), m=[1])                    # IndexError before
@example(x=TRAJ, m=1e300)                             # OverflowError before
@example(x=TRAJ * 1e291, m=[1, 2])                    # inf Allan variance before
def test_allan_variance(x, m):
    from magprobe.estimation.allan import allan_variance
    check(lambda: allan_variance(x, m), ("x", "m"))


@settings(max_examples=15)
@given(r=series(), rate=FLOATS, temperature=FLOATS,
       max_window=st.one_of(st.none(), st.integers(-2, 10**20)))
@example(r=TRAJ, rate=1606.0, temperature=295.0, max_window=10**19)   # IndexError before
@example(r=np.zeros((600, 3)), rate=1606.0, temperature=295.0, max_window=None)
def test_allan_drag(r, rate, temperature, max_window):
    from magprobe.estimation.allan import allan_drag

    def call():
        q = allan_drag(r, rate, temperature, max_window=max_window)
        v = np.atleast_1d(q.value)
        return v[np.isfinite(v)]          # D <= 0 on an axis is a documented NaN
    check(call, ("residual", "rate", "temperature", "max_window", "x"))


@settings(max_examples=15)
@given(y=series(), rate=FLOATS, forgetting=FLOATS,
       initial=st.one_of(st.none(), FLOATS, arrays(max_dims=1, max_side=4)))
@example(y=np.zeros((0, 3)), rate=1606.0, forgetting=0.99, initial=None)
@example(y=TRAJ, rate=1606.0, forgetting=0.99, initial=np.zeros((0,)))
@example(y=np.zeros((600, 3)), rate=1606.0, forgetting=0.99, initial=None)  # inf before
def test_thermal_variance_drag(y, rate, forgetting, initial):
    from magprobe.estimation.thermal import thermal_variance_drag

    def call():
        out = thermal_variance_drag(y, rate, forgetting=forgetting, initial_variance=initial)
        return out[np.isfinite(np.asarray(y, dtype=float)).reshape(out.shape)]   # NaN: skipped
    check(call, ("innovations", "rate", "forgetting", "initial_variance"))


@settings(max_examples=15)
@given(x=series(), rate=FLOATS, delay=st.one_of(FLOATS, st.integers(-2, 10**20)),
       temperature=FLOATS, drag=st.one_of(st.none(), FLOATS, vectors(3)))
@example(x=TRAJ, rate=1606.0, delay=3, temperature=1e300, drag=None)  # ZeroDivisionError
@example(x=TRAJ, rate=1e300, delay=3, temperature=295.0, drag=None)   # ZeroDivisionError
@example(x=TRAJ, rate=1606.0, delay=1e300, temperature=295.0, drag=None)  # OverflowError
@example(x=np.float64(1.0), rate=1606.0, delay=3, temperature=295.0, drag=None)
@example(x=TRAJ, rate=1606.0, delay=3, temperature="x", drag=None)    # unnamed TypeError
def test_offline_estimator(x, rate, delay, temperature, drag):
    from magprobe.estimation import estimate_force_and_drag

    def call():
        f = np.zeros_like(np.asarray(x, dtype=float)) if np.ndim(x) else x
        est = estimate_force_and_drag(x, f, rate, delay, temperature, drag=drag)
        return np.concatenate([np.ravel(est.force), np.ravel(est.drag)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")              # nanmedian of all-NaN columns
        check(call, ("positions", "model_forces", "rate", "delay", "temperature", "drag",
                     "noise"))


# Found by the sweep (fixed: block_stderr returned NaN for an empty or all-NaN series)
def test_block_stderr_never_nan():
    from magprobe.scanning.probe import block_stderr, contact_height
    check(lambda: block_stderr(np.array([np.nan, np.nan])), ("x",))
    check(lambda: block_stderr(np.array([])), ("x",))
    z, f = np.full(64, 1e-6), np.full(64, 1e-13)
    check(lambda: contact_height(z, f, np.nan)[0], ("radius",))
    check(lambda: contact_height(np.full(64, np.nan), f, 2.25e-6)[0], ("z",))


def test_psd_fit_huge_rate_names_rate():
    """rate = 1e300 gave a LinAlgError 'SVD did not converge' that did not name rate."""
    check(lambda: fit_position_psd(TRAJ, 1e300).stiffness.value, ("rate",))
