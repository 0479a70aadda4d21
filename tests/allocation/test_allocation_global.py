"""OptimalAllocator is global for every model: nominal, measured, parametric and
calibrated flux matrices, both frames, 4, 6 and 8 poles, against a 64-start reference
(KKT Newton from random inputs) and, on a subset, multi-start SLSQP (scipy)."""

import numpy as np
import pytest
from scipy.optimize import minimize

import magprobe as mp
from magprobe.allocation import OptimalAllocator
from magprobe.allocation import _kernels as kern
from magprobe.allocation._base import prepare

HALF = 45e-6
FORCE = 10e-12


def hexapole_models():
    """The four model kinds of the seed, keyed by name (frame appended by the caller)."""
    k = np.diag(mp.actuator.MEASURED_FLUX_MATRIX)
    bias = np.random.default_rng(7).normal(scale=20e-6, size=(6, 3))
    return {
        "nominal": lambda fr: mp.ForceModel(mp.Actuator.hexapole(), mp.Bead.m450(), frame=fr),
        "measured": lambda fr: mp.ForceModel(mp.Actuator.hexapole("measured"), mp.Bead.m450(),
                                             frame=fr),
        "parametric": lambda fr: mp.ForceModel(
            mp.Actuator.hexapole(mp.parametric_flux_matrix(k, 0.16, 0.03, 0.012)),
            mp.Bead.m450(), frame=fr),
        # a calibrated model: measured K_I, fitted charge bias, per-axis gains, Hall inputs
        "calibrated": lambda fr: mp.ForceModel(
            mp.Actuator.hexapole("measured", bias=bias), mp.Bead.m450_recalibrated(),
            inputs="hall", gain=[0.8, 1.1, 1.3], frame=fr),
    }


def cases(n, seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-HALF, HALF, (n, 3))
    d = rng.normal(size=(n, 3))
    return p, FORCE * d / np.linalg.norm(d, axis=1, keepdims=True)


def compare(model, n, seed):
    """(relative excess of the allocator's |u|² over the best found, force errors)."""
    a = OptimalAllocator(model)
    p, f = cases(n, seed)
    res = a.solve_detailed(p, f)
    _, pa, ff, _ = prepare(model, p, f)
    best, _, _ = kern.multistart_batch(pa, ff, a._charges, a._t, a._alpha, a._w, 64, 30,
                                       seed)
    ne = np.sum(res.inputs**2, axis=1)
    ref = np.minimum(best, ne)
    return ne / ref - 1.0, res.force_error, best


def slsqp_best(m, f, rng, starts):
    """Least |u|² of multi-start SLSQP for uᵀM_k u = F_k (inf if none converged)."""
    fs = np.linalg.norm(f)
    cons = [{"type": "eq", "fun": lambda x: (np.einsum("a,kab,b->k", x, m, x) - f) / fs,
             "jac": lambda x: 2 * np.einsum("kab,b->ka", m, x) / fs}]
    best = np.inf
    for _ in range(starts):
        r = minimize(lambda x: (x @ x, 2 * x), rng.normal(size=m.shape[1]), jac=True,
                     method="SLSQP", constraints=cons, options={"ftol": 1e-14, "maxiter": 500})
        if np.linalg.norm(np.einsum("a,kab,b->k", r.x, m, r.x) - f) < 1e-7 * fs:
            best = min(best, r.x @ r.x)
    return best


def check_global(excess, ferr, n):
    assert np.max(ferr) <= 1e-9
    assert np.mean(excess <= 1e-6) >= 0.9999, f"{np.sum(excess > 1e-6)} of {n} not global"
    assert np.max(excess) <= 1e-3, f"worst excess {np.max(excess):.3g}"


MODELS = [(k, fr) for k in ("nominal", "measured", "parametric", "calibrated")
          for fr in ("actuation", "measurement")]


@pytest.mark.slow
@pytest.mark.acceptance
@pytest.mark.parametrize("kind,frame", MODELS)
def test_global_every_hexapole_model(kind, frame):
    model = hexapole_models()[kind](frame)
    n = 40_000
    excess, ferr, _ = compare(model, n, seed=11)
    check_global(excess, ferr, n)


@pytest.mark.slow
@pytest.mark.acceptance
def test_global_octupole():
    model = mp.ForceModel(mp.Actuator.octupole(), mp.Bead.m450(), frame="actuation")
    n = 40_000
    excess, ferr, _ = compare(model, n, seed=12)
    check_global(excess, ferr, n)


def test_sheet_search_beats_the_eigenspace_starts():
    """Measured model, camera frame: cases where the starts in the dual's top eigenspace
    stop on a local branch; the sheet search reaches the 64-start reference."""
    model = hexapole_models()["measured"]("measurement")
    p, f = cases(2000, seed=1)
    old = OptimalAllocator(model, sheet_rings=0)
    new = OptimalAllocator(model)
    n_old = np.sum(old.solve(p, f) ** 2, axis=1)
    res = new.solve_detailed(p, f)
    n_new = np.sum(res.inputs ** 2, axis=1)
    assert np.all(n_new <= n_old * (1 + 1e-9))
    worse = np.nonzero(n_old > n_new * (1 + 1e-6))[0]
    assert len(worse) >= 1                           # the old search misses some
    _, pa, ff, _ = prepare(model, p[worse], f[worse])
    best, _, _ = kern.multistart_batch(pa, ff, new._charges, new._t, new._alpha, new._w,
                                       64, 30, 0)
    assert np.all(n_new[worse] <= best * (1 + 1e-6))
    assert np.max(res.force_error) <= 1e-9


def test_reference_agrees_with_slsqp():
    """The compiled 64-start reference against 8-start SLSQP (an independent solver)."""
    model = hexapole_models()["calibrated"]("measurement")
    p, f = cases(30, seed=5)
    _, pa, ff, _ = prepare(model, p, f)
    a = OptimalAllocator(model)
    best, u, _ = kern.multistart_batch(pa, ff, a._charges, a._t, a._alpha, a._w, 64, 30, 5)
    np.testing.assert_allclose(model.force(p, u), f, rtol=0, atol=1e-9 * FORCE)
    m = model.quadratic_form(p)
    rng = np.random.default_rng(0)
    same = 0
    for i in range(len(p)):
        sl = slsqp_best(m[i], f[i], rng, 8)
        assert best[i] <= sl * (1 + 1e-6)
        same += abs(sl / best[i] - 1) <= 1e-6
    assert same >= 0.8 * len(p)          # the same problem: SLSQP mostly finds it too
