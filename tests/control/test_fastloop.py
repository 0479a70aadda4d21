"""The compiled closed loop (magprobe.control.fastloop) against the Python run_loop."""

import numpy as np
import pytest

from magprobe.allocation import ConstantConstraints, OptimalAllocator
from magprobe.control.controllers import PController, PIController, stability_limit
from magprobe.control.fastloop import run_loop_compiled
from magprobe.control.loop import run_loop
from magprobe.control.safety import SafetyMonitor
from magprobe.experiments.common import controller_model
from magprobe.schema import Flags
from magprobe.twin import Twin, TwinConfig

FIELDS = ("t", "position", "true_position", "desired_position", "desired_force", "inputs",
          "currents", "hall_voltages")


def _setup(mode="fast", pi=False, seed=3, **cfg_changes):
    # no command latency (the tests of the command queue use the preset: _preset_run)
    cfg = TwinConfig.seed_1606().replace(mode=mode, processing_latency=0.0,
                                         magnetization_lag=0.0, **cfg_changes)
    plant = Twin(cfg, seed=seed)
    kp = 0.47 * stability_limit(cfg.true_drag, plant.effective_loop_delay())
    ctrl = PIController(kp, 0.2 * kp / 0.05) if pi else PController(kp)
    return plant, ctrl, OptimalAllocator(controller_model()).tracker()


def _both(duration, target, mode="fast", pi=False, safety_factory=lambda: None,
          allocation="global", **cfg_changes):
    p0, c0, a0 = _setup(mode, pi, **cfg_changes)
    r0 = run_loop(p0, c0, a0, target, duration, safety=safety_factory())
    p1, c1, a1 = _setup(mode, pi, **cfg_changes)
    r1 = run_loop_compiled(p1, c1, a1, target, duration, safety=safety_factory(),
                           allocation=allocation, block=37)     # blocks split the run
    return (p0, r0), (p1, r1)


def _assert_same(r0, r1, rtol=1e-11):
    assert len(r0) == len(r1)
    np.testing.assert_array_equal(r0.flags, r1.flags)
    for name in FIELDS:
        a, b = getattr(r0, name), getattr(r1, name)
        scale = np.nanmax(np.abs(a)) if np.isfinite(a).any() else 1.0
        np.testing.assert_allclose(b, a, rtol=0, atol=rtol * max(scale, 1e-300),
                                   err_msg=name)
    assert r0.stopped == r1.stopped


def test_refuses_what_it_cannot_run():
    plant, ctrl, alloc = _setup()
    with pytest.raises(TypeError, match="allocator"):
        run_loop_compiled(plant, ctrl, ConstantConstraints(controller_model(), exact=True),
                          np.zeros(3), 0.01)
    with pytest.raises(ValueError, match="affine"):        # only for ConstantConstraints
        run_loop_compiled(plant, ctrl, alloc, np.zeros(3), 0.01, allocation="affine")
    with pytest.raises(TypeError, match="controller"):
        run_loop_compiled(plant, object(), alloc, np.zeros(3), 0.01)
    with pytest.raises(TypeError, match="plant"):
        run_loop_compiled(object(), ctrl, alloc, np.zeros(3), 0.01)
    with pytest.raises(ValueError, match="allocation"):
        run_loop_compiled(plant, ctrl, alloc, np.zeros(3), 0.01, allocation="local")
    with pytest.raises(ValueError, match="allocation"):     # "fast" needs a fast tracker
        run_loop_compiled(plant, ctrl, alloc, np.zeros(3), 0.01, allocation="fast")
    with pytest.raises(ValueError, match="engine"):
        run_loop(plant, ctrl, alloc, np.zeros(3), 0.01, engine="compiled", observers=[object()])
    with pytest.raises(ValueError, match="engine"):
        run_loop(plant, ctrl, alloc, np.zeros(3), 0.01, engine="numba")
    plant.set_external_force(lambda t, p: np.zeros(3))
    with pytest.raises(ValueError, match="callable external force"):
        run_loop_compiled(plant, ctrl, alloc, np.zeros(3), 0.01)


@pytest.mark.slow
@pytest.mark.parametrize("mode,pi", [("fast", False), ("full", True)])
def test_equals_python_loop(mode, pi):
    """Same seed → the same samples as run_loop (hold, then a 2 µm step)."""
    target = lambda t: np.array([2e-6, 0.0, 0.0]) * (t > 0.05)  # noqa: E731
    (_, r0), (_, r1) = _both(0.12, target, mode=mode, pi=pi)
    _assert_same(r0, r1)
    nonzero = int(np.count_nonzero(np.any(r1.desired_force != 0, axis=1)))
    assert not r1.stopped and int(r1.extras["allocation_searches"]) == nonzero


@pytest.mark.slow
def test_trajectory_object_equals_python_loop():
    """A trajectory object (evaluated per block, vectorized) gives the same run."""
    from magprobe.control import circle
    traj = circle(np.zeros(3), 4e-6, 20e-6, approach_from=np.zeros(3))
    (_, r0), (_, r1) = _both(0.1, traj)
    _assert_same(r0, r1)


@pytest.mark.slow
def test_certified_allocation_equals_global():
    """Certified warm solutions are the global search's (to Newton tolerance)."""
    (_, r0), (_, r1) = _both(0.12, np.zeros(3), allocation="certified")
    _assert_same(r0, r1, rtol=1e-9)
    n_cert = int(r1.extras["allocation_certified"])
    nonzero = int(np.count_nonzero(np.any(r1.desired_force != 0, axis=1)))
    assert n_cert > 0 and n_cert + int(r1.extras["allocation_searches"]) == nonzero


@pytest.mark.slow
def test_escape_trip_matches_python():
    """A radius trip: same stop sample, flags and reason kind; currents zeroed."""
    (p0, r0), (p1, r1) = _both(0.1, np.zeros(3),
                               safety_factory=lambda: SafetyMonitor(max_radius=20e-9))
    _assert_same(r0, r1)
    assert r1.stopped and r1.flags[-1] & int(Flags.ESCAPED) and r1.flags[-1] & int(
        Flags.STOPPED)
    assert r1.stop_reason.split(":")[0] == r0.stop_reason.split(":")[0]
    np.testing.assert_array_equal(p1._st.setpoint, 0.0)


@pytest.mark.slow
def test_lost_frames_trip_matches_python():
    (_, r0), (_, r1) = _both(0.2, np.zeros(3), frame_drop_probability=0.6,
                             safety_factory=lambda: SafetyMonitor(max_lost_frames=3))
    _assert_same(r0, r1)
    assert r1.stopped and r1.flags[-1] & int(Flags.LOST)
    assert np.count_nonzero(r1.flags & int(Flags.FRAME_DROPPED)) >= 3


@pytest.mark.slow
def test_plant_failure_matches_python():
    """A bead pushed out of the valid region (no safety monitor): the same stop."""
    from magprobe.twin import ConstantForce
    runs = []
    for compiled in (False, True):
        plant, ctrl, alloc = _setup()
        plant.set_external_force(ConstantForce([500e-12, 0.0, 0.0]))
        fn = run_loop_compiled if compiled else run_loop
        runs.append(fn(plant, ctrl, alloc, np.zeros(3), 0.1, safety=False))
    r0, r1 = runs
    _assert_same(r0, r1)
    assert r1.stopped and r1.flags[-1] & int(Flags.STOPPED)
    assert r1.stop_reason.split(":")[0] == r0.stop_reason.split(":")[0]


def _preset_run(compiled, mode="fast", duration=0.08, seed=5, safety=None, **changes):
    """The default 1606 Hz preset (command latency 37 inner steps: processing +
    magnetization lag), PI with the fast tracker, hold then a 1 µm step."""
    cfg = TwinConfig.seed_1606().replace(mode=mode, **changes)
    plant = Twin(cfg, seed=seed)
    kp = 0.47 * stability_limit(cfg.true_drag, plant.effective_loop_delay())
    ctrl = PIController(kp, 0.2 * kp / 0.05)
    trk = OptimalAllocator(controller_model()).tracker("fast")
    target = lambda t: np.array([0.0, 1e-6, 0.0]) * (t > 0.03)  # noqa: E731
    if compiled:
        res = run_loop_compiled(plant, ctrl, trk, target, duration, block=29, safety=safety)
    else:
        res = run_loop(plant, ctrl, trk, target, duration, safety=safety)
    return plant, trk, res


@pytest.mark.slow
def test_preset_latency_and_fast_tracker_equal_python_loop():
    """With the preset's command latency (the command queue) and the fast tracker (the
    same compiled decision), the compiled loop reproduces the Python loop (1e-11 of each
    field's scale: T_I u is summed in another order than NumPy's; flags, tracker
    decisions and counts identical), hands the queued commands back to the twin and
    leaves the tracker where the Python loop leaves it."""
    p0, t0, r0 = _preset_run(False)
    p1, t1, r1 = _preset_run(True)
    assert 0 < p0._latency < p0._m and not r0.stopped
    _assert_same(r0, r1)
    assert t1.counts == t0.counts and t1.counts["calls"] == len(r0)
    assert int(r1.extras["allocation_searches"]) == t0.counts["full"]
    np.testing.assert_allclose(t1.previous, t0.previous, rtol=1e-11)
    # a latency longer than a frame (1.5 ms processing): commands still queued at the end
    # (no safety monitor: the Python loop's coil detector, which the compiled loop does
    # not run, reads the delayed currents as a coil fault)
    p0, t0, r0 = _preset_run(False, duration=0.03, safety=False, processing_latency=1.5e-3)
    p1, t1, r1 = _preset_run(True, duration=0.03, safety=False, processing_latency=1.5e-3)
    assert p0._latency > 2 * p0._m
    _assert_same(r0, r1)
    assert [d for d, _, _ in p1._pending] == [d for d, _, _ in p0._pending] != []
    for (_, u0, f0), (_, u1, f1) in zip(p0._pending, p1._pending, strict=True):
        np.testing.assert_allclose(u1, u0, rtol=1e-11)
        np.testing.assert_allclose(f1, f0, rtol=1e-11)
    for p in (p0, p1):                      # Python stepping commits the handed-back queue
        p.advance(p.camera_period)
    np.testing.assert_allclose(p1._st.setpoint, p0._st.setpoint, rtol=1e-11)
    np.testing.assert_allclose(p1.measure().true_position, p0.measure().true_position,
                               rtol=1e-9)


@pytest.mark.slow
def test_preset_latency_full_twin_equals_python_loop():
    """The same with the full twin (hysteresis, 100 kHz inner loop)."""
    _, t0, r0 = _preset_run(False, mode="full", duration=0.06)
    _, t1, r1 = _preset_run(True, mode="full", duration=0.06)
    _assert_same(r0, r1)
    assert t1.counts == t0.counts


@pytest.mark.slow
def test_offset_allocator_equals_python_loop():
    """An OffsetAllocator (−I_r, the remanence fed forward in current drive) around the
    fast tracker: the compiled loop adds the offsets as the Python loop does."""
    from magprobe.allocation import OffsetAllocator
    offsets = np.array([-0.03, 0.049, -0.03, 0.046, -0.054, 0.047])
    target = lambda t: np.array([0.0, 1e-6, 0.0]) * (t > 0.03)  # noqa: E731
    p0, c0, a0 = _setup()
    r0 = run_loop(p0, c0, OffsetAllocator(a0, offsets), target, 0.08)
    p1, c1, a1 = _setup()
    r1 = run_loop_compiled(p1, c1, OffsetAllocator(a1, offsets), target, 0.08, block=37)
    _assert_same(r0, r1)
    p2, c2, a2 = _setup()
    plain = run_loop_compiled(p2, c2, a2, target, 0.08, block=37)
    assert not np.any(r1.desired_force[0])            # no frame yet: F_d = 0, u = offsets
    assert np.max(np.abs(r1.inputs[0] - offsets)) < 1e-12
    assert np.max(np.abs(r1.inputs - plain.inputs)) > 0.01    # the offsets act
    with pytest.raises(ValueError, match="offsets"):
        run_loop_compiled(*_setup()[:2], OffsetAllocator(_setup()[2], np.zeros(4)),
                          np.zeros(3), 0.01)


def test_loop_engine_runs_an_offset_allocator_compiled(monkeypatch):
    from magprobe.allocation import OffsetAllocator
    from magprobe.experiments.common import loop_engine
    monkeypatch.setenv("MAGPROBE_LOOP_ENGINE", "auto")
    plant, ctrl, alloc = _setup()
    assert loop_engine(plant, ctrl, OffsetAllocator(alloc, np.zeros(6))) == "compiled"
    assert loop_engine(plant, ctrl, OffsetAllocator(object(), np.zeros(6))) == "python"


def test_set_point_run_primes_the_fast_tracker_in_both_engines():
    """A set-point run primes a fresh fast tracker (prime_for_set_point) in both engines:
    the same samples, the same tracker decisions and counts; a used tracker is not
    primed again, a path run is not primed."""
    from magprobe.control.loop import prime_for_set_point
    res, trk = [], []
    for compiled in (False, True):
        plant, ctrl, _ = _setup()
        t = OptimalAllocator(controller_model()).tracker("fast")
        run = run_loop_compiled if compiled else run_loop
        res.append(run(plant, ctrl, t, np.zeros(3), 0.05))
        trk.append(t)
    _assert_same(res[0], res[1])
    assert trk[0].counts == trk[1].counts
    assert not trk[0].fresh and trk[0].counts["misses"] == 0
    for x, y in zip(trk[0].fast_state(), trk[1].fast_state(), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-11)
    assert not prime_for_set_point(trk[0], np.zeros(3))        # used: not primed again
    fresh = OptimalAllocator(controller_model()).tracker("fast")
    assert not prime_for_set_point(fresh, lambda t: np.zeros(3))
    assert not prime_for_set_point(fresh, np.array([1e-3, 0.0, 0.0]))  # outside: unprimed
    assert fresh.fresh
