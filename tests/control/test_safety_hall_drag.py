"""Two safety detectors on synthetic samples: the Hall-drive coil CUSUM (an open coil
whose set-points stay small is found in a few samples, a live pole with lag, gain error
and noise never), and the drag detector on a steered path (a line's turn is no jump; a
real drag jump during steering still is)."""

import numpy as np

from magprobe.control.safety import FLAG_COIL_FAULT, FLAG_DRAG_JUMP, FLAG_SATURATED, SafetyMonitor

HALL_NOISE = 0.7e-3          # V, the seed twin's


def hall_run(n, amplitude, seed, gain=0.85, pole_gain=None, settle=0.7):
    """Hall readings of a Hall-driven plant: set-points u (slowly varying, sign changes),
    readings h[k] answering u[k−1] with a first-order inner loop (``settle`` of the step
    reached in a frame), a gain shortfall, noise; ``pole_gain`` (pole, g) scales one
    pole's flux (0: open)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)[:, None]
    u = amplitude * np.sin(2 * np.pi * k / 300 + np.arange(6)) \
        + 0.2 * amplitude * rng.normal(size=(n, 6))
    flux = np.zeros((n, 6))
    g = np.full(6, gain)
    if pole_gain is not None:
        g[pole_gain[0]] = pole_gain[1]
    for i in range(1, n):
        target = g * u[i - 1]
        flux[i] = flux[i - 1] + settle * (target - flux[i - 1])
    return u, flux + HALL_NOISE * rng.normal(size=(n, 6))


def feed_hall(mon, u, h):
    flags = np.zeros(len(u), dtype=int)
    for i in range(1, len(u)):
        flags[i] = mon.check(np.zeros(3), np.zeros(3), hall_voltages=h[i], setpoints=u[i - 1])
    return flags


def test_live_hall_poles_never_flagged():
    for seed in range(3):
        for amplitude in (0.003, 0.02, 0.15):
            mon = SafetyMonitor()
            u, h = hall_run(1000, amplitude, seed)
            flags = feed_hall(mon, u, h)
            assert not np.any(flags & FLAG_COIL_FAULT), (seed, amplitude, mon.reason)


def test_open_coil_with_small_setpoints_found_in_a_few_samples():
    """The defect: set-points below hall_min (0.04 V) were never judged, so a pole whose
    set-points stayed small took up to 182 samples (or forever) to be found open."""
    for amplitude in (0.01, 0.003):
        mon = SafetyMonitor()
        # expected: hall_cusum over the mean evidence per sample, m(m − 2h)/(2σ²) with
        # h ≈ 0 and <m²> = amplitude²/2 (a sine), capped; bound: 1.5× that + 2 samples
        m2 = amplitude ** 2 / 2
        per = min(mon.hall_cusum / mon.coil_samples,
                  m2 / (2 * (mon.hall_noise ** 2 + mon.hall_gain_error ** 2 * m2)))
        bound = 2 + 1.5 * mon.hall_cusum / per
        for seed in range(3):
            mon = SafetyMonitor()
            u, h = hall_run(400, amplitude, seed, pole_gain=(2, 0.0))
            u[:, 0] = 0.1 * np.sign(u[:, 0] + 1e-9)  # one large pole shows the plant reads
            h[1:, 0] = 0.85 * u[:-1, 0] + HALL_NOISE * 0.1
            flags = feed_hall(mon, u, h)
            hit = np.flatnonzero(flags & FLAG_COIL_FAULT)
            assert hit.size and hit[0] <= bound, (amplitude, seed, hit[:1])
            assert "coil(s) [2] give no flux" in mon.reason


def test_weak_pole_is_reported_as_not_following():
    mon = SafetyMonitor()
    u, h = hall_run(400, 0.05, 1, pole_gain=(4, 0.3))
    flags = feed_hall(mon, u, h)
    hit = np.flatnonzero(flags & FLAG_COIL_FAULT)
    assert hit.size and flags[hit[0]] & FLAG_SATURATED
    assert "[4] do not follow" in mon.reason


def test_deaf_hall_plant_not_judged():
    mon = SafetyMonitor()
    u, _ = hall_run(200, 0.1, 0)
    assert not np.any(feed_hall(mon, u, np.zeros_like(u)))


def steered(n_lines, seg, step, drag_factor_at=None, seed=0, a=0.1, thermal=1e-9):
    """A P-trapped bead (x ← x + a (target − x) + thermal kick) on a line path going back
    and forth (``seg`` samples per leg, ``step`` m per sample): errors and targets.  From
    sample ``drag_factor_at`` the drag is 3×: a/3 and the kicks /√3."""
    rng = np.random.default_rng(seed)
    n = n_lines * seg
    k = np.arange(n)
    phase = (k // seg) % 2
    pos_in = k % seg
    tx = np.where(phase == 0, pos_in, seg - pos_in) * step
    target = np.zeros((n, 3))
    target[:, 0] = tx
    x = np.zeros((n, 3))
    for i in range(1, n):
        aa, th = (a, thermal) if drag_factor_at is None or i < drag_factor_at else (
            a / 3, thermal / np.sqrt(3))
        x[i] = x[i - 1] + aa * (target[i - 1] - x[i - 1]) + th * rng.normal(size=3)
    return target - x, target


def feed(mon, err, target):
    return np.array([mon.check(t - e, e) for e, t in zip(err, target, strict=True)])


def test_line_turns_are_not_drag_jumps():
    """The defect: a steered glycerol run (lines at 6.5 µm/s) carried a DRAG_JUMP after
    every turn — the error's transient after a turn changes the error increments."""
    for seed in range(2):
        mon = SafetyMonitor()
        err, target = steered(4, 1500, 4e-9, seed=seed)
        flags = feed(mon, err, target)
        assert not np.any(flags & FLAG_DRAG_JUMP), (seed, np.flatnonzero(flags)[:5])


def test_drag_jump_during_steering_still_flagged():
    mon = SafetyMonitor()
    jump = 2 * 2500 + 1200                       # mid-leg, after the reference formed
    err, target = steered(4, 2500, 4e-9, drag_factor_at=jump, seed=4)
    flags = feed(mon, err, target)
    hit = np.flatnonzero(flags & FLAG_DRAG_JUMP)
    # ≈ 2.2 windows here (the trap's response slows 3× too), 1.4 in a hold
    assert hit.size >= 1 and jump < hit[0] <= jump + 3 * mon.drag_window, hit
