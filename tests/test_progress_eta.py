"""magprobe.progress: the stage cost model and the ETA clock (fake clock: the wall
seconds are arguments)."""

from __future__ import annotations

import numpy as np
import pytest

from magprobe.progress import EtaClock, StageCost


def _ref():
    # start-up 20 CPU s, then 2 CPU s per sim s for 10 sim s, 0.5 for 20 sim s, 10 of fits
    return StageCost([0, 0, 10, 30, 30], [0, 20, 40, 50, 60], "synthetic")


def test_span_inside_segments_and_at_plateaus():
    c = _ref()
    assert c.span(0) == (0.0, 20.0)
    assert c.span(5) == (30.0, 30.0)
    assert c.span(10) == (40.0, 40.0)
    assert c.span(30) == (50.0, 60.0)
    assert c.span(99) == (50.0, 60.0)
    assert c.total_cpu == 60.0 and c.total_sim == 30.0


@pytest.mark.parametrize("sim, cpu, match", [
    ([0, 1], [0], "same length"),
    ([0, 2, 1], [0, 1, 2], "non-decreasing"),
    ([1, 2], [0, 1], "from 0"),
    ([0, np.nan], [0, 1], "finite"),
    ([0, 1], [0, 0], "positive total"),
])
def test_bad_knots(sim, cpu, match):
    with pytest.raises(ValueError, match=match):
        StageCost(sim, cpu)


def test_bad_cost_type():
    with pytest.raises(TypeError, match="cost"):
        EtaClock(cost=[0, 1])


def _run(speed, load, ref, until):
    """Samples (wall, sim, CPU) every second of a run ``speed`` × the reference's CPU on
    a machine giving it 1/``load`` of a core, up to wall ``until``."""
    out = []
    for w in range(0, int(until) + 1):
        cpu = w / load
        r = cpu / speed
        # invert the reference's CPU → sim
        s = float(np.interp(r, ref.cpu[1:4], ref.sim[1:4])) if r > 20 else 0.0
        out.append((float(w), min(s, 30.0), cpu))
    return out


@pytest.mark.parametrize("speed, load", [(1.0, 1.0), (1.7, 1.0), (0.8, 2.5)])
def test_eta_is_exact_for_a_uniformly_slower_run_after_the_startup(speed, load):
    ref = _ref()
    total_wall = 60.0 * speed * load
    samples = _run(speed, load, ref, until=0.9 * total_wall)
    clock, rate = EtaClock(ref), EtaClock(None, total_sim=30.0)
    errors, rate_errors = [], []
    for w, s, c in samples:
        eta, plain = clock.update(w, s, c), rate.update(w, s, None)
        if c / speed > 0.4 * 60 and s < 30:     # after the start-up, before the last fits
            errors.append(eta / (total_wall - w) - 1)
            rate_errors.append(plain / (total_wall - w) - 1)
    assert errors and np.max(np.abs(errors)) < 0.02, errors
    # the first-minute rate estimate is far off on this profile
    assert np.max(np.abs(rate_errors)) > 0.3


def test_wall_per_cpu_follows_the_recent_load():
    clock = EtaClock(_ref(), window=10.0)
    cpu = 0.0
    for w in range(0, 61):
        cpu += 1.0 if w <= 30 else 0.25           # the load quadruples at 30 s
        clock.update(float(w), 0.0, cpu)
    assert clock.wall_per_cpu() == pytest.approx(4.0)
    # no CPU samples (old 2-field messages): the plain rate
    plain = EtaClock(None, total_sim=10.0)
    assert plain.update(5.0, 0.0) is None and plain.update(10.0, 2.0) == pytest.approx(40.0)


def test_stretched_scales_the_simulated_segments_and_keeps_the_plateaus():
    full = _ref().stretched(90.0)
    np.testing.assert_allclose(full.sim, [0, 0, 30, 90, 90])
    np.testing.assert_allclose(np.diff(full.cpu), [20, 60, 30, 10])
    with pytest.raises(ValueError, match="total_sim"):
        _ref().stretched(-1.0)


def _stream(ref, startup, speed, load, plateau_speed=None, step=0.5):
    """A synthetic progress stream with a known answer: a run whose start-up plateau
    costs ``startup`` CPU s (the reference: ref.span(0)[1]), whose later work costs
    ``speed`` × the reference's (``plateau_speed`` for the later plateaus), on 1/``load``
    of a core.  Returns [(wall, sim, cpu)] every ``step`` wall s and the total wall."""
    s0 = ref.span(0.0)[1]
    # the run's CPU at each reference knot after the start-up
    knots_cpu = [0.0, startup]
    for i in range(2, ref.sim.size):
        d = ref.cpu[i] - ref.cpu[i - 1]
        plateau = ref.sim[i] == ref.sim[i - 1]
        knots_cpu.append(knots_cpu[-1] + d * (plateau_speed or speed if plateau else speed))
    assert ref.cpu[1] == s0
    total_cpu = knots_cpu[-1]
    out, w = [], 0.0
    while w / load <= total_cpu:
        cpu = w / load
        out.append((w, float(np.interp(cpu, knots_cpu, ref.sim)), cpu))
        w += step
    return out, total_cpu * load


@pytest.mark.parametrize("startup, speed, load", [(2.0, 1.5, 2.0), (20.0, 0.7, 1.0),
                                                  (40.0, 1.2, 3.0)])
def test_eta_ignores_a_different_startup(startup, speed, load):
    """A warm compile cache shortens the start-up (or a cold one lengthens it); the ETA
    measures the run's speed after it, so it stays right once 5 % of the rest is done,
    where the whole-CPU ratio is far off."""
    ref = _ref()                              # 20 CPU s start-up, then 40 CPU s of work
    samples, total_wall = _stream(ref, startup, speed, load)
    clock = EtaClock(ref, window=10.0)
    errs, old_errs = [], []
    for w, s, c in samples:
        eta = clock.update(w, s, c)
        left = total_wall - w
        if c > startup + 0.1 * 40 * speed and left > 5:
            errs.append(eta / left - 1)
            old = ref.remaining_cpu(s, c) * load           # the whole-CPU ratio
            old_errs.append(old / left - 1)
    assert errs and np.max(np.abs(errs)) < 0.05, np.max(np.abs(errs))
    assert np.max(np.abs(old_errs)) > 0.3
    assert clock.speed == pytest.approx(speed, rel=0.02)


def test_eta_uses_the_prior_speed_until_the_stage_has_a_measure():
    """Before 5 % of a stage's work is done its speed is the prior (the run's other
    stages): a stage 2× slower than its reference gets a 2× longer ETA at once."""
    ref = _ref()
    samples, total_wall = _stream(ref, 40.0, 2.0, 1.0)
    clock, plain = EtaClock(ref, prior=2.0), EtaClock(ref)
    w, s, c = samples[10]                          # 5 CPU s into the 40 s start-up
    assert s == 0.0
    eta = clock.update(w, s, c)
    assert eta == pytest.approx(total_wall - w, rel=0.01)
    assert plain.update(w, s, c) == pytest.approx(60 - c)   # k = 1: the reference's CPU
    with pytest.raises(ValueError, match="sim"):
        StageCost([0, 1], [0, 1]).remaining_cpu(float("nan"), 1.0)
    with pytest.raises(ValueError, match="cpu"):
        StageCost([0, 1], [0, 1]).remaining_cpu(0.5, float("inf"))


def test_makespan_schedules_like_the_pipeline():
    from magprobe.progress import makespan
    rem = {"cal": 100.0, "studies": 80.0, "map": 60.0, "stab": 200.0, "track": 60.0}
    needs = {"stab": ("cal",), "track": ("cal",)}
    order = ["cal", "stab", "studies", "track", "map"]
    # cal 0-100 | studies 0-80, map 80-140, track 140-200; stab 100-300
    assert makespan(rem, order, 2, needs) == 300.0
    # one worker: everything in a row
    assert makespan(rem, order, 1, needs) == 500.0
    # running: cal has 30 s left, studies 50 s: stab 30-230, track 50-110, map 110-170
    rem = {"cal": 30.0, "studies": 50.0, "map": 60.0, "stab": 200.0, "track": 60.0}
    assert makespan(rem, ["stab", "track", "map"], 2, needs, running=("cal", "studies")) \
        == 230.0
    # without the calibration in the run nothing waits
    assert makespan({"stab": 10.0, "track": 5.0}, ["stab", "track"], 2, needs) == 10.0
    with pytest.raises(ValueError, match="workers"):
        makespan(rem, order, 0)


@pytest.mark.parametrize("first_block_cpu", [2.0, 50.0])
def test_eta_ignores_the_compile_in_the_first_block(first_block_cpu):
    """The reference compiled inside its first loop block (24 CPU s for the first 1 sim
    s, then 1 CPU s per sim s for 99 s); this run loads a warm cache (2 CPU s) or
    compiles cold (50), then runs 1.3× slower on a half core.  After 5 % of the rest the
    ETA is within 2 %; the whole-CPU ratio misses by > 30 %."""
    ref = StageCost([0, 1, 100], [0, 24, 123], "synthetic")
    clock = EtaClock(ref, window=10.0)
    speed, load = 1.3, 2.0
    total_cpu = first_block_cpu + 99 * speed
    errs, old = [], []
    for i in range(1, 400):
        cpu = min(i * 0.5, total_cpu)
        sim = 1.0 + (cpu - first_block_cpu) / speed if cpu >= first_block_cpu else 0.0
        w = cpu * load
        eta = clock.update(w, sim, cpu)
        left = total_cpu * load - w
        if sim > 1 + 0.05 * 99 and left > 2:
            errs.append(eta / left - 1)
            old.append(ref.remaining_cpu(sim, cpu) * load / left - 1)
        if cpu >= total_cpu:
            break
    assert errs and np.max(np.abs(errs)) < 0.02, np.max(np.abs(errs))
    assert np.max(np.abs(old)) > 0.3


def _clock_at(speed, reports):
    """An EtaClock of :func:`_ref` fed ``reports`` (sim s) of a run ``speed`` × slower
    than the reference after its start-up (wall = CPU)."""
    ref = _ref()
    clock = EtaClock(ref, prior=1.0)
    for sim in reports:
        cpu = ref.span(sim)[0] * speed
        clock.update(cpu, sim, cpu)
    return clock


def test_measured_only_once_the_speed_has_reference_work():
    """The first report with simulated time has no reference work after it yet: its
    speed is the prior, not a measure; the next report (8 reference CPU s later, > 5 %
    of what is left) measures it."""
    clock = _clock_at(2.0, [0.0])
    assert clock.speed == 1.0 and not clock.measured
    clock = _clock_at(2.0, [0.0, 1.0])
    assert clock.speed == 1.0 and not clock.measured      # sim > 0, still the prior
    clock = _clock_at(2.0, [0.0, 1.0, 5.0])
    assert clock.measured and clock.speed == pytest.approx(2.0)
    plain = EtaClock(None, total_sim=10.0)
    plain.update(1.0, 1.0, 1.0)
    assert not plain.measured                            # no cost model: no speed


def test_prior_speed_is_the_median_of_the_measured_stages_only():
    from magprobe.experiments.pipeline import StageBars
    bars = StageBars(quick=False, enabled=False)
    bars.clocks = {"a": _clock_at(2.0, [1.0, 5.0]), "b": _clock_at(4.0, [1.0, 5.0]),
                   "fresh": _clock_at(1.5, [1.0]), "me": _clock_at(0.5, [1.0, 5.0])}
    assert not bars.clocks["fresh"].measured and bars.clocks["fresh"].speed == 1.0
    assert bars.prior_speed("me") == pytest.approx(3.0)   # median of 2 and 4, not of 1, 2, 4
    assert bars.prior_speed("a") == pytest.approx(2.25)   # median of 4 and 0.5
    bars.clocks = {"fresh": _clock_at(1.5, [1.0])}
    assert bars.prior_speed("x") == 1.0                  # none measured: 1


def _cold_stream(speed, load, compile_cpu, compile_at, report_jit, step=0.5):
    """A run of the reference ``StageCost([0, 1, 100], [0, 2, 101])`` (2 CPU s of
    start-up and first block, then 1 CPU s per sim s) ``speed`` × its CPU on 1/``load``
    of a core, with a ``compile_cpu`` CPU s numba compile starting at simulated second
    ``compile_at``, reported as compile CPU (``report_jit``) or not.  Returns
    [(wall, sim, cpu, jit)] and the total wall."""
    knots_cpu = [0.0, 2.0 * speed, 101.0 * speed]
    total = knots_cpu[-1] + compile_cpu
    c_at = float(np.interp(compile_at, [0, 1, 100], knots_cpu))
    out, w = [], 0.0
    while w / load <= total:
        cpu = w / load
        jit = min(max(cpu - c_at, 0.0), compile_cpu)
        sim = float(np.interp(cpu - jit, knots_cpu, [0, 1, 100]))
        out.append((w, sim, cpu, jit if report_jit else None))
        w += step
    return out, total * load


@pytest.mark.parametrize("compile_at", [0.5, 30.0])
@pytest.mark.parametrize("speed", [0.5, 1.3])
def test_reported_compile_cpu_is_not_progress(speed, compile_at):
    """A cold cache compiles 40 CPU s (in the first block, or mid-stage), on a loop 2×
    faster or 1.3× slower than the cost table, on half a core: with the compile CPU
    reported the ETA is within 2 % once 5 % of the work is done and the compile is
    over, and no burst is needed."""
    ref = StageCost([0, 1, 100], [0, 2, 101], "synthetic")
    samples, total_wall = _cold_stream(speed, 2.0, 40.0, compile_at, True)
    clock = EtaClock(ref, window=10.0)
    errs = []
    for w, s, c, j in samples:
        eta = clock.update(w, s, c, j)
        left = total_wall - w
        if s > 6 and j == 40.0 and left > 2:
            errs.append(eta / left - 1)
    assert errs and np.max(np.abs(errs)) < 0.02, np.max(np.abs(errs))
    assert clock.bursts == 0 and clock.speed == pytest.approx(speed, rel=0.01)


def test_an_unreported_compile_mid_stage_moves_the_origin():
    """The same mid-stage compile, not reported: the segment that holds it is a burst,
    the speed is measured after it, and once 5 % more work is done the ETA is within
    2 %; the stage's whole-CPU speed (the old measure) misses by more than 30 %."""
    ref = StageCost([0, 1, 100], [0, 2, 101], "synthetic")
    samples, total_wall = _cold_stream(0.5, 2.0, 40.0, 30.0, False)
    clock = EtaClock(ref, window=10.0)
    errs, whole = [], []
    for w, s, c, _ in samples:
        eta = clock.update(w, s, c)
        left = total_wall - w
        if s > 36 and left > 2:
            errs.append(eta / left - 1)
            whole.append(ref.remaining_cpu(s, c, start=(1.0, 1.0)) * 2.0 / left - 1)
    assert clock.bursts == 1
    assert errs and np.max(np.abs(errs)) < 0.02, np.max(np.abs(errs))
    assert np.max(np.abs(whole)) > 0.3


def test_load_ratio_falls_back_until_measurable():
    clock = EtaClock(_ref())
    clock.update(0.0, 0.0, 0.0)
    assert clock.load_ratio() is None and clock.wall_per_cpu() == 1.0
    clock.fallback_ratio = 3.0
    assert clock.wall_per_cpu() == 3.0
    clock.update(10.0, 0.0, 5.0)
    assert clock.load_ratio() == pytest.approx(2.0) and clock.wall_per_cpu() == 2.0
