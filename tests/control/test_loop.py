"""Controllers, safety monitor and the loop runner, on a minimal plant double
(the physics tests of the closed loop run on the digital twin in test_experiments.py)."""

from dataclasses import dataclass

import numpy as np
import pytest

from magprobe import progress
from magprobe.control.controllers import PController, PIController, stability_limit
from magprobe.control.loop import run_loop
from magprobe.control.safety import (
    FLAG_DIVERGED,
    FLAG_ESCAPED,
    FLAG_LOST,
    FLAG_SATURATED,
    FLAG_STOPPED,
    SafetyMonitor,
    describe_flags,
)


@dataclass
class _M:
    t: float
    position: np.ndarray
    true_position: np.ndarray
    frame_ok: bool
    currents: np.ndarray
    hall_voltages: np.ndarray


class DoublePlant:
    """γ ṗ = F (no noise, no delay): u[:3] are forces in pN."""

    def __init__(self, drag=1e-7, p0=(0, 0, 0), drop_from=None, push=None):
        self.camera_period = 1e-3
        self.t = 0.0
        self.p = np.array(p0, float)
        self.u = np.zeros(6)
        self.drag = drag
        self.drop_from = drop_from
        self.push = np.zeros(3) if push is None else np.asarray(push)
        self.zeroed = 0

    def measure(self):
        ok = self.drop_from is None or self.t < self.drop_from
        return _M(self.t, self.p.copy(), self.p.copy(), ok, self.u.copy(), self.u.copy())

    def apply(self, u):
        self.u = np.array(u, float)

    def zero_currents(self):
        self.u = np.zeros(6)
        self.zeroed += 1

    def advance(self, dt):
        self.p = self.p + dt * (self.u[:3] * 1e-12 + self.push) / self.drag
        self.t += dt


class ForceAllocator:
    class model:  # noqa: N801 - a namespace standing in for a ForceModel
        input_limit = 50.0

    def solve(self, p, f):
        return np.concatenate([np.asarray(f) * 1e12, np.zeros(3)])


def test_p_control_converges_to_setpoint():
    plant = DoublePlant(p0=(2e-6, -1e-6, 0.5e-6))
    res = run_loop(plant, PController(2e-5), ForceAllocator(), np.zeros(3), duration=0.2)
    assert not res.stopped
    assert np.all(np.abs(res.true_position[-1]) < 1e-9)
    assert res.t.size == 200 and res.rate == pytest.approx(1000.0)


def test_pi_removes_steady_error_from_constant_disturbance():
    push = np.array([2e-13, 0, -1e-13])           # 0.2 pN unmodelled force
    p_only = run_loop(DoublePlant(push=push), PController(1e-5), ForceAllocator(),
                      np.zeros(3), duration=0.5)
    pi = run_loop(DoublePlant(push=push), PIController(1e-5, 2e-3), ForceAllocator(),
                  np.zeros(3), duration=2.0)
    # P leaves ΔF/K_p; PI removes it
    np.testing.assert_allclose(p_only.true_position[-1], push / 1e-5, rtol=1e-3)
    assert np.all(np.abs(pi.true_position[-1]) < 1e-3 * np.abs(push / 1e-5).max())


def test_saturation_flag_and_antiwindup():
    ctl = PIController(1e-4, 1e-1)
    res = run_loop(DoublePlant(p0=(20e-6, 0, 0)), ctl, ForceAllocator(), np.zeros(3),
                   duration=0.01, max_input=1.0, safety=False)
    assert np.all(res.flags[:5] & FLAG_SATURATED)
    assert np.max(np.abs(res.inputs)) <= 1.0 + 1e-12
    # the first sample integrates (saturation is not known yet); then it is frozen
    np.testing.assert_allclose(ctl.integral, [-20e-6 * 1e-3, 0, 0], rtol=1e-9)


def test_escape_stops_and_zeroes_within_one_sample():
    plant = DoublePlant(push=np.array([5e-10, 0, 0]))   # a strong push drags the bead away
    res = run_loop(plant, PController(1e-6), ForceAllocator(), np.zeros(3), duration=1.0,
                   safety=SafetyMonitor(max_radius=10e-6, max_error=1.0))
    assert res.stopped and "escaped" in res.stop_reason
    last = res.flags[-1]
    assert last & FLAG_ESCAPED and last & FLAG_STOPPED
    assert np.all(res.inputs[-1] == 0) and plant.zeroed == 1 and np.all(plant.u == 0)
    # every earlier sample was inside the region
    assert np.all(np.linalg.norm(res.position[:-1], axis=1) <= 10e-6)


def test_lost_frames_and_divergence_trip():
    plant = DoublePlant(drop_from=0.05)
    res = run_loop(plant, PController(1e-5), ForceAllocator(), np.zeros(3), duration=1.0,
                   safety=SafetyMonitor(max_lost_frames=5))
    assert res.stopped and res.flags[-1] & FLAG_LOST
    assert res.t[-1] == pytest.approx(0.05 + 4e-3)
    mon = SafetyMonitor(max_error=1e-6, error_samples=3)
    flags = [mon.check(np.zeros(3), np.array([2e-6, 0, 0])) for _ in range(3)]
    assert flags[:2] == [0, 0] and flags[2] & FLAG_DIVERGED
    assert describe_flags(FLAG_DIVERGED | FLAG_STOPPED) == ["stopped", "diverged"]


def test_nan_measurement_trips():
    mon = SafetyMonitor()
    assert mon.check(np.array([np.nan, 0, 0]), np.zeros(3)) & FLAG_LOST


def test_stability_limit_and_bad_gains():
    assert stability_limit(3.71e-8, 2.9e-3) == pytest.approx(np.pi * 3.71e-8 / 5.8e-3)
    with pytest.raises(ValueError, match="kp"):
        PController(-1.0)
    with pytest.raises(ValueError, match="kp"):
        PController([1.0, 2.0])
    with pytest.raises(ValueError, match="drag"):
        stability_limit(-1.0, 1e-3)
    with pytest.raises(ValueError, match="trajectory"):
        run_loop(DoublePlant(), PController(1e-6), ForceAllocator(), [0, 0], duration=0.01)
    with pytest.raises(ValueError, match="duration"):
        run_loop(DoublePlant(), PController(1e-6), ForceAllocator(), np.zeros(3), duration=-1)


def test_reverse_negates_inputs():
    a = run_loop(DoublePlant(p0=(1e-6, 0, 0)), PController(1e-5), ForceAllocator(),
                 np.zeros(3), duration=0.003, reverse=False)
    assert a.inputs[0, 0] < 0
    b = run_loop(DoublePlant(p0=(1e-6, 0, 0)), PController(1e-5), ForceAllocator(),
                 np.zeros(3), duration=0.003, reverse=True)
    np.testing.assert_allclose(b.inputs[0], -a.inputs[0])


# ------------------------------------------------ simulated-time progress (issue 13)

@pytest.fixture
def sink():
    got = []
    old = progress.set_sink(got.append)
    yield got
    progress.set_sink(old)


def test_run_loop_reports_its_duration_in_chunks(sink):
    run_loop(DoublePlant(), PController(2e-5), ForceAllocator(), np.zeros(3), duration=0.6)
    assert sum(sink) == pytest.approx(0.6)
    assert sink[:2] == pytest.approx([0.256, 0.256]) and len(sink) == 3


def test_a_stopped_run_still_counts_its_planned_duration(sink):
    plant = DoublePlant(push=np.array([5e-5, 0, 0]))            # runs away
    res = run_loop(plant, PController(1e-9), ForceAllocator(), np.zeros(3), duration=1.0,
                   safety=SafetyMonitor(max_radius=1e-6))
    assert res.stopped and res.t.size < 1000
    assert sum(sink) == pytest.approx(1.0)


def test_no_sink_is_a_no_op_and_a_bad_sink_is_refused():
    assert not progress.active()
    progress.advance(1.0)
    with pytest.raises(TypeError, match="sink"):
        progress.set_sink(3)
