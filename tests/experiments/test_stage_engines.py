"""The standard stages on the compiled loop: the same results as on the Python loop.

The stages (trapping, tracking, stabilization, PSD, the calibration's steered runs) run
through :func:`magprobe.experiments.common.run_standard_loop`, which picks the compiled
engine for the twin with P control and the optimal or constant-constraint allocator.
"""

import numpy as np
import pytest

from magprobe import progress
from magprobe.allocation import ConstantConstraints, OptimalAllocator
from magprobe.control.controllers import PController
from magprobe.control.loop import run_loop
from magprobe.control.safety import SafetyMonitor
from magprobe.experiments import common
from magprobe.experiments.common import controller_model, loop_engine
from magprobe.twin import Twin, TwinConfig


def test_loop_engine_picks_compiled_only_for_standard_pieces(monkeypatch):
    monkeypatch.setenv(common.ENGINE_ENV, "auto")
    plant = Twin(TwinConfig.seed_1606().replace(mode="fast"), seed=0)
    model = controller_model()
    ctl = PController(np.full(3, 1e-6))
    assert loop_engine(plant, ctl, OptimalAllocator(model).tracker("fast")) == "compiled"
    assert loop_engine(plant, ctl, ConstantConstraints(model)) == "compiled"
    assert loop_engine(plant, ctl, ConstantConstraints(model, exact=True)) == "python"
    assert loop_engine(plant, ctl, OptimalAllocator(model), observers=[object()]) == "python"
    assert loop_engine(plant, ctl, OptimalAllocator(model), progress=True) == "python"
    assert loop_engine(object(), ctl, OptimalAllocator(model)) == "python"
    monkeypatch.setenv(common.ENGINE_ENV, "python")
    assert loop_engine(plant, ctl, ConstantConstraints(model)) == "python"
    monkeypatch.setenv(common.ENGINE_ENV, "numba")
    with pytest.raises(ValueError, match="MAGPROBE_LOOP_ENGINE"):
        loop_engine(plant, ctl, ConstantConstraints(model))


def _constant_run(engine, duration=0.15):
    cfg = TwinConfig.seed_1606().replace(mode="fast")
    plant = Twin(cfg, seed=4)
    model = controller_model()
    target = lambda t: np.array([3e-6, -2e-6, 1e-6]) * (t > 0.05)  # noqa: E731
    kp = np.array([1.2e-6, 1.2e-6, 2.0e-6])
    return run_loop(plant, PController(kp), ConstantConstraints(model), target, duration,
                    safety=SafetyMonitor(max_radius=80e-6), engine=engine)


@pytest.mark.slow           # the compiled loop kernel compiles (tens of s) on a fresh machine
def test_constant_constraints_compiled_equals_python_loop():
    """The affine allocation mode reproduces ConstantConstraints in the Python loop (a
    set-point step: nonzero forces off the centre), and the compiled loop reports the
    planned simulated seconds to the progress sink."""
    r0 = _constant_run("python")
    seen = []
    old = progress.set_sink(seen.append)
    try:
        r1 = _constant_run("compiled")
    finally:
        progress.set_sink(old)
    assert len(r0) == len(r1) and not r1.stopped
    np.testing.assert_array_equal(r0.flags, r1.flags)
    for name in ("position", "true_position", "desired_force", "inputs", "currents"):
        a, b = getattr(r0, name), getattr(r1, name)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-11 * np.max(np.abs(a)), err_msg=name)
    assert np.max(np.abs(r1.inputs)) > 0.05                 # the allocator did work
    assert sum(seen) == pytest.approx(len(r1) / r1.rate, rel=1e-12)     # n samples


@pytest.mark.slow
def test_stage_metrics_agree_between_engines(monkeypatch):
    """A short stabilization grid (both allocators) and a two-K_p trapping sweep (one
    beyond the stability limit) give the same numbers on either engine."""
    from magprobe.experiments.tracking import stabilization_experiment
    from magprobe.experiments.trapping import trapping_sweep
    cfg = TwinConfig.seed_1606().replace(mode="fast")

    def both(fn):
        monkeypatch.setenv(common.ENGINE_ENV, "auto")
        out = {"compiled": fn()}
        monkeypatch.setenv(common.ENGINE_ENV, "python")
        out["python"] = fn()
        return out

    stab = both(lambda: stabilization_experiment(cfg, dwell=0.3, analysed=0.2, side=2,
                                                 layers=1, seed=2))
    for k in ("optimal", "constant"):
        np.testing.assert_allclose(stab["compiled"].error_std[k], stab["python"].error_std[k],
                                   rtol=1e-8)
        assert stab["compiled"].current_norm[k] == pytest.approx(
            stab["python"].current_norm[k], rel=1e-9)
    trap = both(lambda: trapping_sweep(cfg, fractions=(0.45, 1.3), duration=0.6, settle=0.2,
                                       seed=5))
    np.testing.assert_array_equal(trap["compiled"].stable, trap["python"].stable)
    assert trap["python"].stable.tolist() == [True, False]
    np.testing.assert_allclose(trap["compiled"].std, trap["python"].std, rtol=1e-8)


def test_oscillation_replay_equals_safety_monitor():
    """The trapping stage's replay of the oscillation detector on the recorded error flags
    the same samples as SafetyMonitor did live in the Python loop (a trap at 1.6 of the
    stability limit: it oscillates)."""
    from magprobe.control.controllers import stability_limit
    from magprobe.experiments.trapping import oscillating_samples
    from magprobe.schema import Flags
    cfg = TwinConfig.seed_1606().replace(mode="fast")
    plant = Twin(cfg, seed=6)
    kp = 1.6 * stability_limit(cfg.true_drag, plant.effective_loop_delay())
    mon = SafetyMonitor(max_radius=20e-6, max_error=3e-6, error_samples=50)
    res = run_loop(plant, PController(kp), common.make_allocator("optimal", controller_model()),
                   np.zeros(3), 2.0, safety=mon)
    live = (res.flags & int(Flags.OSCILLATING)) != 0
    replay = oscillating_samples(res.desired_position - res.position, mon.osc_window,
                                 mon.max_std)
    assert live.sum() > 100                                  # it did oscillate
    assert np.count_nonzero(live != replay) <= 2             # rounding at the threshold
    quiet = oscillating_samples(np.zeros((600, 3)))
    assert not quiet.any()
    # a lost frame (NaN error) is skipped, as the monitor skips it; it no longer
    # un-flags every later sample (an lfilter through NaN did)
    err = res.desired_position - res.position
    lost = err.copy()
    lost[700] = np.nan
    skipped = oscillating_samples(lost, mon.osc_window, mon.max_std)
    assert not skipped[700]
    np.testing.assert_array_equal(np.delete(skipped, 700), oscillating_samples(
        np.delete(err, 700, axis=0), mon.osc_window, mon.max_std))
    assert skipped[701:].sum() > 100


def test_fast_tracker_starts_on_the_global_trackers_branch():
    """The stages' allocator (the fast tracker) starts with the sign the global search
    gives (largest |u_i| positive): with remanent iron, +u and −u pull differently, and
    a run that began on the other branch changed the magnetized-pole results (the
    estimation stage's current-model drag error, 0.018 → 0.346 in x)."""
    model = controller_model()
    rng = np.random.default_rng(7)
    for _ in range(6):
        p, f = rng.uniform(-20e-6, 20e-6, 3), rng.normal(size=3) * 20e-12
        g = OptimalAllocator(model).tracker("global").solve(p, f)
        u = common.make_allocator("optimal", model).solve(p, f)
        np.testing.assert_allclose(u, g, rtol=1e-9, atol=1e-12)
        assert u[np.argmax(np.abs(u))] > 0
