"""Fault injection around the twin: each fault kind is detected by the safety monitor
within its documented number of samples, flagged in the log, and the run recovers
(frame loss, drag jump) or stops with the currents zeroed in the detection sample."""


import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from magprobe.allocation.wrappers import OffsetAllocator
from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import loop_fields, run_loop
from magprobe.control.safety import SafetyMonitor
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.experiments.hall import estimate_hall_offsets
from magprobe.experiments.settings import TrapSettings
from magprobe.io import RunLog
from magprobe.plant import Plant
from magprobe.schema import Flags
from magprobe.twin import Twin, TwinConfig
from magprobe.twin.faults import (
    KINDS,
    AmplifierSaturation,
    BeadEscape,
    DragJump,
    FaultSchedule,
    FaultyPlant,
    FrameLoss,
    HallDropout,
    HallStuck,
    OpenCoil,
    fault_from_dict,
)

CFG = TwinConfig.seed_1606()
ONSET = 0.3          # s: every fault starts here (drag: later, after the detector's reference)


class RecordingPlant(FaultyPlant):
    """Counts zero_currents calls (the safe state)."""

    zeroed = 0

    def zero_currents(self):
        self.zeroed += 1
        super().zero_currents()


def run(faults, duration=0.6, fraction=0.48, seed=3, log_path=None):
    twin = Twin(CFG, seed=seed)
    kp = fraction * stability_limit(CFG.true_drag, twin.effective_loop_delay())
    plant = RecordingPlant(twin, FaultSchedule(faults))
    model = controller_model()
    mon = SafetyMonitor()
    kw = dict(safety=mon, max_input=model.input_limit)
    if log_path is None:
        res = run_loop(plant, PController(kp), make_allocator("optimal", model), np.zeros(3),
                       duration, **kw)
    else:
        with RunLog.create(log_path, fields=loop_fields(6)) as log:
            res = run_loop(plant, PController(kp), make_allocator("optimal", model),
                           np.zeros(3), duration, log=log, **kw)
    onset = int(np.searchsorted(res.t, min(f.start for f in faults))) if faults else 0
    return res, mon, plant, onset


def first(res, flag):
    hit = np.flatnonzero(res.flags & int(flag))
    return int(hit[0]) if hit.size else None


def assert_stopped_safely(res, plant, flag, k):
    assert res.stopped and first(res, flag) == k == len(res) - 1
    assert res.flags[-1] & int(Flags.STOPPED)
    assert np.all(res.inputs[-1] == 0) and plant.zeroed == 1


def judged_detection(res, mon, k0, pole=None, threshold=None):
    """Sample at which the coil check must trip: the coil_samples-th sample after the
    onset whose previous command on the faulty coil(s) was at least coil_min (Hall
    drive: ``threshold`` = hall_min V)."""
    prev = np.abs(res.inputs[k0:-1]) if pole is None else np.abs(res.inputs[k0:-1, [pole]])
    judged = np.flatnonzero(np.any(prev >= (threshold or mon.coil_min), axis=1))
    return k0 + 1 + int(judged[mon.coil_samples - 1])


def test_wrapper_is_a_plant_and_validates():
    p = FaultSchedule([]).wrap(Twin(CFG, seed=0))
    assert isinstance(p, Plant) and p.n_poles == 6 and p.drive == "current"
    with pytest.raises(TypeError, match="plant"):
        FaultyPlant(object(), [])
    with pytest.raises(ValueError, match="pole"):
        FaultSchedule([OpenCoil(pole=7)]).wrap(Twin(CFG, seed=0))
    with pytest.raises(ValueError, match="kind"):
        FaultSchedule([{"kind": "meteor"}])
    with pytest.raises(ValueError, match="stop"):
        HallDropout(pole=0, start=1.0, stop=0.5)


def test_no_fault_no_flag():
    res, mon, plant, _ = run([])
    assert not res.stopped and mon.detected == {}
    assert not np.any(res.flags)


def test_hall_dropout_detected_in_its_sample(tmp_path):
    res, mon, plant, k0 = run([HallDropout(pole=2, start=ONSET)], log_path=tmp_path / "h.h5")
    assert_stopped_safely(res, plant, Flags.HALL_FAULT, k0)
    assert "Hall sensor(s) [2]" in res.stop_reason
    with pytest.warns(UserWarning, match="hall_voltage"):
        data = RunLog.load(tmp_path / "h.h5")
    assert data.flagged(Flags.HALL_FAULT).sum() == 1 and data.complete


def test_hall_stuck_detected_after_stuck_samples():
    res, mon, plant, k0 = run([HallStuck(pole=1, start=ONSET)])
    assert_stopped_safely(res, plant, Flags.HALL_FAULT, k0 + mon.stuck_samples)
    assert "stuck" in res.stop_reason


def test_short_frame_loss_recovers_long_one_stops():
    res, mon, plant, k0 = run([FrameLoss(start=ONSET, duration=5 * CFG.camera_period)])
    assert not res.stopped and first(res, Flags.FRAME_DROPPED) == k0
    assert res.flags[k0:k0 + 5].tolist() == [int(Flags.FRAME_DROPPED)] * 5
    assert not np.any(res.flags[k0 + 6:])
    assert np.all(np.std(res.true_position[-300:], axis=0) < 60e-9)   # still trapped
    res, mon, plant, k0 = run([FrameLoss(start=ONSET, duration=0.05)])
    assert_stopped_safely(res, plant, Flags.LOST, k0 + mon.max_lost_frames - 1)


def test_open_coil_detected_after_coil_samples():
    res, mon, plant, k0 = run([OpenCoil(pole=0, start=ONSET)])
    k = first(res, Flags.COIL_FAULT)
    assert k == judged_detection(res, mon, k0, pole=0)
    assert_stopped_safely(res, plant, Flags.COIL_FAULT, k)
    assert "coil(s) [0]" in res.stop_reason and "open" in res.stop_reason
    # A: the zeroed input waits out the command latency (0.37 ms), then the amplifier
    # lag decays (1.7e-8 A one frame after onset, 2e-25 A two frames after)
    assert np.all(np.abs(res.currents[k0 + 2:, 0]) < 1e-12)


def run_hall_drive(faults, duration, seed=3):
    """A Hall-driven trap (the seed's inner loop, nominal models, offsets measured first)."""
    twin = Twin(CFG, seed=seed)
    twin.degauss()
    offsets = estimate_hall_offsets(twin)
    twin.set_drive("hall")
    plant = RecordingPlant(twin, FaultSchedule(faults))
    settings = TrapSettings.nominal(CFG.camera_rate)
    alloc = OffsetAllocator(make_allocator("optimal", settings.hall_model), offsets)
    mon = SafetyMonitor()
    res = run_loop(plant, PController(settings.kp(0.48)), alloc, np.zeros(3), duration,
                   safety=mon, max_input=settings.hall_model.input_limit
                   + np.max(np.abs(offsets)))
    onset = int(np.searchsorted(res.t, min(f.start for f in faults))) if faults else 0
    return res, mon, plant, onset


def test_open_coil_detected_under_hall_drive():
    """In Hall drive the inputs are Hall set-points: an open coil's flux (its Hall
    voltage) does not follow its set-point; a healthy loop is never flagged."""
    res, *_ = run_hall_drive([], 0.6)
    assert not res.stopped and not np.any(res.flags & int(Flags.COIL_FAULT))
    res, mon, plant, k0 = run_hall_drive([OpenCoil(pole=1, start=ONSET)], 0.45)
    k = first(res, Flags.COIL_FAULT)
    # the CUSUM needs coil_samples capped samples after the first judged one; small
    # set-points take longer (4-11 samples over seeds 0-4 and every pole)
    assert k0 + mon.coil_samples < k <= k0 + HALL_OPEN_BOUND
    assert_stopped_safely(res, plant, Flags.COIL_FAULT, k)
    assert "coil(s) [1] give no flux" in res.stop_reason


#: Samples to detection of an open coil in Hall drive the tests allow (measured 4-11).
HALL_OPEN_BOUND = 12


@pytest.mark.slow
@pytest.mark.parametrize("pole", range(6))
def test_open_coil_under_hall_drive_every_pole(pole):
    """Seed 1 left pole 1's set-points small: the former rule (|set-point| >= 0.04 V)
    took 182 samples there; the CUSUM finds every pole within HALL_OPEN_BOUND."""
    res, mon, plant, k0 = run_hall_drive([OpenCoil(pole=pole, start=ONSET)], 0.3, seed=1)
    k = first(res, Flags.COIL_FAULT)
    assert k is not None and k <= k0 + HALL_OPEN_BOUND
    assert_stopped_safely(res, plant, Flags.COIL_FAULT, k)
    assert f"coil(s) [{pole}] give no flux" in res.stop_reason


def test_amplifier_saturation_detected():
    res, mon, plant, k0 = run([AmplifierSaturation(start=ONSET, limit=0.02)])
    k = first(res, Flags.COIL_FAULT)
    assert k0 < k <= judged_detection(res, mon, k0)
    assert_stopped_safely(res, plant, Flags.COIL_FAULT, k)
    assert res.flags[k] & int(Flags.SATURATED) and "saturation" in res.stop_reason


def test_drag_jump_flagged_and_run_recovers():
    onset = 0.7
    res, mon, plant, k0 = run([DragJump(start=onset, factor=3.0)], duration=1.2)
    assert not res.stopped
    k = first(res, Flags.DRAG_JUMP)
    assert k is not None and k0 < k <= k0 + 2 * mon.drag_window
    assert np.count_nonzero(res.flags & int(Flags.DRAG_JUMP)) == 1
    assert np.all(np.std(res.true_position[k:], axis=0) < 60e-9)


def test_bead_escape_stops_within_camera_delay():
    res, mon, plant, k0 = run([BeadEscape(start=ONSET, force=[2e-9, 0, 0])])
    k = first(res, Flags.ESCAPED)
    assert k0 < k <= k0 + CFG.camera_delay_samples + 2
    assert_stopped_safely(res, plant, Flags.ESCAPED, k)


def test_oscillating_trap_is_flagged():
    res, mon, plant, _ = run([], duration=0.8, fraction=1.3)
    k = first(res, Flags.OSCILLATING)
    assert k is not None and not res.stopped
    assert np.max(np.std(res.position[k:], axis=0)) > mon.max_std


def test_toml_roundtrip(tmp_path):
    sched = FaultSchedule([HallDropout(pole=2, start=1.0, stop=1.5), FrameLoss(start=2.0),
                           AmplifierSaturation(start=0.5, limit=1.0),
                           BeadEscape(start=3.0, force=[0, 1e-9, 0]), DragJump(start=1.0)])
    path = tmp_path / "faults.toml"
    sched.save(path)
    back = FaultSchedule.load(path)
    assert back.to_dict() == sched.to_dict()
    (tmp_path / "bad.toml").write_text('[[faults]]\nkind = "open_coil"\npole = "x"\n')
    with pytest.raises((ValueError, TypeError), match="pole"):
        FaultSchedule.load(tmp_path / "bad.toml")


VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-3, 10),
                   st.none(), st.text(max_size=3), st.lists(st.floats(), max_size=4))


@given(kind=st.sampled_from(sorted(KINDS) + ["bogus"]),
       params=st.dictionaries(st.sampled_from(["start", "stop", "pole", "duration", "limit",
                                               "factor", "force", "extra"]), VALUES,
                              max_size=4))
def test_fault_tables_are_validated(kind, params):
    """Arbitrary [[faults]] tables: a fault with finite parameters, or a ValueError/TypeError
    naming the key."""
    try:
        f = fault_from_dict({"kind": kind, **params})
    except (ValueError, TypeError) as exc:
        assert any(k in str(exc) for k in ("kind", *params)), str(exc)
        return
    d = f.to_dict()
    assert d["kind"] == kind and np.isfinite(f.start) and f.start >= 0
    assert fault_from_dict(d).to_dict() == d
