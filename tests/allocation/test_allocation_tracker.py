"""AllocationTracker "fast" mode: warm Newton + certificate + scheduled full search."""

import numpy as np
import pytest

import magprobe as mp
from magprobe.allocation import OptimalAllocator


@pytest.fixture(scope="module")
def measured():
    model = mp.ForceModel(mp.Actuator.hexapole("measured"), mp.Bead.m450(),
                          frame="measurement")
    return OptimalAllocator(model)


def tour(n):
    t = np.arange(n) / 1606.0
    p = np.stack([20e-6 * np.cos(2 * np.pi * 0.5 * t), 20e-6 * np.sin(2 * np.pi * 0.5 * t),
                  2e-6 * np.sin(2 * np.pi * t)], 1)
    f = 10e-12 * np.stack([np.cos(3 * t), np.sin(3 * t), 0.5 + 0 * t], 1)
    return p, f


def test_fast_tracker_counts_and_global(measured):
    p, f = tour(300)
    fast = measured.tracker("fast", recheck=50)
    glob = measured.tracker("global")
    uf = np.array([fast.solve(p[i], f[i]) for i in range(len(p))])
    ug = np.array([glob.solve(p[i], f[i]) for i in range(len(p))])
    c = fast.counts
    assert c["calls"] == len(p)
    assert c["certified"] + c["continued"] + c["remembered"] + c["full"] == len(p)
    assert c["fallbacks"] == 1                   # the first call only
    assert c["rechecks"] == c["full"] - c["fallbacks"]
    assert c["rechecks"] <= len(p) // 50
    assert np.all(np.sum(uf[1:] * uf[:-1], axis=1) > 0)           # no sign flip
    np.testing.assert_allclose(measured.model.force(p, uf), f, rtol=0, atol=1e-9 * 10e-12)
    nf, ng = np.sum(uf**2, 1), np.sum(ug**2, 1)
    # global at every sample: the continued candidates follow the optimum's branch
    np.testing.assert_allclose(nf, ng, rtol=1e-8)
    assert c["switches"] == 0
    fast.reset()
    assert fast.counts["calls"] == 0 and fast.previous is None


def test_fast_tracker_certifies_nominal():
    """Nominal hexapole near the centre: the dual certifies almost every sample, so
    full searches are rare (the first, and a few where Newton from the previous sample
    fails at the symmetric, degenerate optimum)."""
    a = OptimalAllocator(mp.ForceModel(mp.Actuator.hexapole(), mp.Bead.m450()))
    trk = a.tracker("fast")
    for i in range(50):
        trk.solve(0.5e-6 * np.array([np.sin(i / 10), np.cos(i / 10), 0.0]),
                  [10e-12 * np.cos(i / 60), 0, 5e-12])
    c = trk.counts
    assert c["full"] == c["fallbacks"] <= 5
    assert c["certified"] >= 40
    assert c["certified"] + c["continued"] + c["remembered"] + c["full"] == 50


def test_tracker_bad_mode(measured):
    with pytest.raises(ValueError, match="mode"):
        measured.tracker("fastest")
    with pytest.raises(ValueError, match="recheck"):
        measured.tracker("fast", recheck=0)


def test_fast_tracker_global_while_trapping(measured):
    """A trap: the bead within ±0.3 µm, the feedback force turning at random; the fast
    tracker (stored searches after each jump) matches the full search at every sample."""
    rng = np.random.default_rng(8)
    n = 200
    p = np.array([5e-6, -3e-6, 2e-6]) + rng.uniform(-0.3e-6, 0.3e-6, (n, 3))
    f = 3e-12 * rng.normal(size=(n, 3))
    fast = measured.tracker("fast")
    glob = measured.tracker("global")
    nf = np.array([np.sum(fast.solve(p[i], f[i]) ** 2) for i in range(n)])
    ng = np.array([np.sum(glob.solve(p[i], f[i]) ** 2) for i in range(n)])
    np.testing.assert_allclose(nf, ng, rtol=1e-8)
    c = fast.counts
    assert c["remembered"] + c["certified"] > 0 and c["full"] < n


@pytest.mark.parametrize("bad", ["p", "F_d"])
def test_fast_tracker_rejects_non_finite_without_counting(measured, bad):
    """The compiled decision checks finiteness itself (solve() leaves it the check):
    a NaN in p or F_d is a ValueError naming them, and changes no state."""
    trk = measured.tracker("fast")
    trk.solve(np.array([1e-6, 0.0, 0.0]), np.array([0.0, 0.0, 5e-12]))
    before = (trk.counts, trk.previous)
    p, f = np.array([1e-6, 0.0, 0.0]), np.array([0.0, 0.0, 5e-12])
    (p if bad == "p" else f)[1] = np.nan
    with pytest.raises(ValueError, match="p, F_d"):
        trk.solve(p, f)
    assert trk.counts == before[0]
    np.testing.assert_array_equal(trk.previous, before[1])


def test_newton_workspace_reuse_leaves_no_trace(measured):
    """The multi-start loops reuse one Newton workspace over many starts: a solve on a
    workspace left dirty by another solve gives the bits of one on a fresh workspace
    (kkt_newton), from random starts, with and without regularization."""
    from magprobe.allocation import _kernels as kern
    a = measured
    rng = np.random.default_rng(7)
    n = a._t.shape[1]
    dirty = kern.newton_workspace(n)
    for _ in range(20):
        pa = rng.uniform(-30e-6, 30e-6, 3)
        f = rng.normal(size=3) * 1e-11
        ms, sc, d, fac = kern.scaled_point_form(pa, f, a._charges, a._t, a._alpha, a._w)
        u0 = rng.normal(size=n)
        lam0 = rng.normal(size=3)
        for reg in (0.0, 1e-12):
            u, lam, res = kern.kkt_newton(ms, d, u0, lam0, 30, reg)
            dirty[0][:] = u0
            dirty[1][:] = lam0
            res2 = kern.kkt_newton_into(ms, d, 30, reg, dirty)
            assert res2 == res or (np.isnan(res) and np.isnan(res2))
            np.testing.assert_array_equal(dirty[0], u)
            np.testing.assert_array_equal(dirty[1], lam)
            for w in dirty[2:]:                    # leave garbage for the next solve
                w[...] = rng.normal(size=w.shape)


def _corrupt_to_runner_up(trk):
    """Leave only the tracked runner-up (a local, non-global branch) in the fast state."""
    from magprobe.allocation import _kernels as kern
    assert trk._ts[kern.TS_COUNT] >= 2
    trk._cu[0] = trk._cu[1]
    trk._cl[0] = trk._cl[1]
    trk._ts[kern.TS_COUNT] = 1
    trk._uprev[:] = trk._cu[0]


@pytest.mark.parametrize("rolling", [True, False])
def test_rolling_search_finds_a_branch_it_does_not_track(measured, rolling):
    """A branch below the tracked ones (as if born between searches) is found by the
    rolling sheet search within one cycle (ROLL_EVERY × rays of the grid uncertified
    samples), with no full search; without the rolling search (and no scheduled full
    search) the tracker stays on the local branch: the test can fail."""
    from magprobe.allocation import _kernels as kern
    p, f = tour(400)
    trk = measured.tracker("fast", recheck=10**9)
    if not rolling:
        trk._tp[kern.TP_ROLL_RAYS] = 0
    glob = measured.tracker("global")
    for i in range(20):
        trk.solve(p[i], f[i])
    _corrupt_to_runner_up(trk)
    full0 = trk.counts["full"]
    cycle = trk.ROLL_EVERY * (1 + measured.sheet_rings * measured.sheet_phi)
    nf = np.array([np.sum(trk.solve(p[i], f[i]) ** 2) for i in range(20, 20 + cycle + 20)])
    ng = np.array([np.sum(glob.solve(p[i], f[i]) ** 2) for i in range(20, 20 + cycle + 20)])
    excess = nf / ng - 1.0
    assert excess[0] > 1e-3                         # the corrupted state is not global
    assert trk.counts["full"] == full0              # no full search did the work
    if rolling:
        found = np.flatnonzero(excess <= 1e-8)
        assert found.size and found[0] < cycle
        assert np.all(excess[found[0]:] <= 1e-8)    # and it stays on the found branch
        assert trk.counts["births"] >= 1
    else:
        assert np.all(excess > 1e-3)


def test_primed_tracker_holds_a_trap_without_full_searches(measured):
    """prime() stores full searches at the set point before the loop: a held bead's
    jumps then land next to a stored search (no misses, no full search in the loop),
    global at every sample against the full search."""
    rng = np.random.default_rng(8)
    n = 200
    sp = np.array([5e-6, -3e-6, 2e-6])
    p = sp + rng.uniform(-0.3e-6, 0.3e-6, (n, 3))
    f = 3e-12 * rng.normal(size=(n, 3))
    fast = measured.tracker("fast").prime(sp, 1000)
    assert fast.counts["calls"] == 0
    glob = measured.tracker("global")
    nf = np.array([np.sum(fast.solve(p[i], f[i]) ** 2) for i in range(n)])
    ng = np.array([np.sum(glob.solve(p[i], f[i]) ** 2) for i in range(n)])
    np.testing.assert_allclose(nf, ng, rtol=1e-8)
    c = fast.counts
    assert c["misses"] == 0
    assert c["full"] <= 1                          # the first call (no previous inputs)


def test_prime_rejects_bad_input(measured):
    with pytest.raises(ValueError, match="mode"):
        measured.tracker("global").prime(np.zeros(3))
    with pytest.raises(ValueError, match="n_directions"):
        measured.tracker("fast").prime(np.zeros(3), 0)
    with pytest.raises(ValueError, match=r"^p: expected a finite"):
        measured.tracker("fast").prime(np.array([np.nan, 0.0, 0.0]))


def test_prime_reuses_a_fresh_trackers_memory(measured, monkeypatch):
    """A second fresh tracker primed at the same point takes the stored memory: the same
    state arrays as a tracker primed from scratch (cache emptied), and the same inputs
    along a held bead's path; a used tracker is primed from scratch."""
    from magprobe.allocation import optimal
    monkeypatch.setattr(optimal, "_PRIMED", {})
    sp = np.array([-4e-6, 2e-6, 1e-6])
    a = measured.tracker("fast").prime(sp, 60)
    assert len(optimal._PRIMED) == 1
    b = measured.tracker("fast").prime(sp, 60)          # from the stored memory
    optimal._PRIMED.clear()
    c = measured.tracker("fast").prime(sp, 60)          # from scratch again
    for x, y, z in zip(a.fast_state(), b.fast_state(), c.fast_state(), strict=True):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    rng = np.random.default_rng(3)
    p = sp + rng.uniform(-0.2e-6, 0.2e-6, (50, 3))
    f = 2e-12 * rng.normal(size=(50, 3))
    ub = np.array([b.solve(p[i], f[i]) for i in range(50)])
    uc = np.array([c.solve(p[i], f[i]) for i in range(50)])
    np.testing.assert_array_equal(ub, uc)
    n_before = len(optimal._PRIMED)
    b.prime(sp + 1e-6, 10)                                # not fresh: not stored
    assert len(optimal._PRIMED) == n_before
