"""The safety monitor's detectors on synthetic samples (no plant): each fires after its
documented number of samples, and ordinary Brownian samples, smooth paths and set-point
jumps fire none."""

import numpy as np
import pytest

from magprobe.control.safety import (
    DEFAULT_STOP_FLAGS,
    FLAG_COIL_FAULT,
    FLAG_DRAG_JUMP,
    FLAG_ESCAPED,
    FLAG_HALL_FAULT,
    FLAG_OSCILLATING,
    FLAG_SATURATED,
    SafetyMonitor,
)

RNG = np.random.default_rng(0)


def brownian(n, sigma=12e-9, a=0.9):
    """AR(1) errors like a trapped bead's (m)."""
    e = np.zeros((n, 3))
    for k in range(1, n):
        e[k] = a * e[k - 1] + sigma * RNG.normal(size=3)
    return e


def feed(mon, errors, targets=None, **kw):
    targets = np.zeros_like(errors) if targets is None else targets
    return np.array([mon.check(t - e, e, **{k: v[i] for k, v in kw.items()})
                     for i, (e, t) in enumerate(zip(errors, targets, strict=True))])


def test_quiet_on_brownian_noise_smooth_paths_and_setpoint_jumps():
    mon = SafetyMonitor()
    n = 4000
    path = np.zeros((n, 3))
    path[:, 0] = np.arange(n) * 3e-9                       # 5 µm/s at 1606 Hz
    path[2000:, 1] += 10e-6                                 # a 10 µm set-point jump
    err = brownian(n)
    err[2000:2010, 1] += 10e-6 * 0.6 ** np.arange(10)       # the approach transient
    flags = feed(mon, err, path)
    assert not np.any(flags), np.unique(flags)


def test_oscillation_flagged_within_osc_window():
    mon = SafetyMonitor()
    n = 1200
    k = np.arange(n)
    err = brownian(n)
    err[600:, 0] += 600e-9 * np.sin(2 * np.pi * k[600:] / 19)   # a limit cycle
    flags = feed(mon, err)
    hit = np.flatnonzero(flags & FLAG_OSCILLATING)
    assert hit.size and 600 < hit[0] <= 600 + mon.osc_window
    assert not np.any(flags & DEFAULT_STOP_FLAGS)


def test_drag_jump_flagged_once_and_rearmed():
    mon = SafetyMonitor()
    e1 = brownian(1500, sigma=12e-9)
    e2 = brownian(1500, sigma=12e-9 / np.sqrt(3))           # drag × 3: smaller kicks
    flags = feed(mon, np.vstack([e1, e2]))
    hit = np.flatnonzero(flags & FLAG_DRAG_JUMP)
    assert hit.size == 1 and 1500 < hit[0] <= 1500 + 2 * mon.drag_window


def test_hall_dropout_and_stuck():
    mon = SafetyMonitor(stuck_samples=5)
    hall = RNG.normal(size=(40, 6))
    hall[20:, 3] = hall[20, 3]
    flags = feed(mon, brownian(40), hall_voltages=hall)
    assert np.flatnonzero(flags & FLAG_HALL_FAULT)[0] == 25
    assert "stuck" in mon.reason and "[3]" in mon.reason
    mon = SafetyMonitor()
    h = np.ones(6)
    h[1] = np.nan
    assert mon.check(np.zeros(3), np.zeros(3), hall_voltages=h) & FLAG_HALL_FAULT
    # a plant without Hall sensors (constant zeros) is never judged stuck
    mon = SafetyMonitor(stuck_samples=3)
    assert not np.any(feed(mon, brownian(50), hall_voltages=np.zeros((50, 6))))


@pytest.mark.parametrize("measured, flag, words", [
    (0.0, FLAG_COIL_FAULT, "open"),
    (0.05, FLAG_COIL_FAULT | FLAG_SATURATED, "saturation"),
])
def test_coil_faults(measured, flag, words):
    mon = SafetyMonitor()
    n = 20
    cmd = np.full((n, 6), 0.2)
    cur = cmd.copy()
    cur[10:, 2] = measured
    flags = feed(mon, brownian(n), currents=cur, commanded=cmd)
    hit = np.flatnonzero(flags & FLAG_COIL_FAULT)
    assert hit[0] == 10 + mon.coil_samples - 1 and flags[hit[0]] & flag == flag
    assert words in mon.reason and "[2]" in mon.reason


def test_coil_check_skips_small_commands_and_deaf_plants():
    mon = SafetyMonitor()
    n = 20
    flags = feed(mon, brownian(n), currents=np.zeros((n, 6)), commanded=np.full((n, 6), 0.5))
    assert not np.any(flags)                      # currents never followed: not measured
    mon = SafetyMonitor()
    cmd = np.full((n, 6), 0.2)
    cmd[5:, 0] = 0.001                            # below coil_min: not judged
    cur = cmd.copy()
    cur[5:, 0] = 0.0
    assert not np.any(feed(mon, brownian(n), currents=cur, commanded=cmd))


def test_escape_by_motion_away_from_target():
    mon = SafetyMonitor()
    p = np.zeros((10, 3))
    p[6:, 0] = np.arange(1, 5) * 2e-6
    flags = np.array([mon.check(q, -q) for q in p])
    assert np.flatnonzero(flags & FLAG_ESCAPED)[0] == 6 and "away from its target" in mon.reason


def test_bad_parameters_name_the_argument():
    for kw, name in [({"coil_tolerance": 1.5}, "coil_tolerance"), ({"drag_ratio": 0.5},
                     "drag_ratio"), ({"osc_window": 0}, "osc_window"),
                     ({"max_step": float("nan")}, "max_step")]:
        with pytest.raises(ValueError, match=name):
            SafetyMonitor(**kw)
