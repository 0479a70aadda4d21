"""run_loop(realtime=True) bookkeeping and the clean stop on plant errors; the wire
codec of a Measurement (no timing asserts: timings belong to benchmarks/realtime.py)."""

import numpy as np
import pytest

from magprobe.control.controllers import PController
from magprobe.control.loop import LATENCY_FIELD, loop_fields, run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.io import RunLog
from magprobe.plant import Measurement, Truth
from magprobe.plants import ReplayPlant
from magprobe.plants.wire import pack_measurement, unpack_measurement
from magprobe.schema import Flags

N = 40
DT = 1 / 1606.0
STOP = int(Flags.STOPPED)
TIMEOUT = int(Flags.PLANT_TIMEOUT)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A small synthetic run log: a bead jittering about the centre (no twin needed)."""
    path = tmp_path_factory.mktemp("rt") / "rec.h5"
    rng = np.random.default_rng(4)
    with RunLog.create(path, fields=loop_fields(6, truth=False), attrs={}, seed=4) as log:
        for k in range(N):
            log.append(time=k * DT, position_measured=rng.normal(0, 30e-9, 3),
                       position_desired=np.zeros(3), force_desired=np.zeros(3),
                       current_commanded=np.zeros(6), current_actual=np.zeros(6),
                       hall_voltage=np.zeros(6))
    return path


def _run(plant, duration=N * DT, **kw):
    model = controller_model()
    return run_loop(plant, PController(1e-6), make_allocator("constant", model), np.zeros(3),
                    duration, max_input=model.input_limit, **kw)


def test_realtime_records_latency_flags_and_statistics(recording, tmp_path):
    plant = ReplayPlant(recording, camera_period=DT)
    path = tmp_path / "paced.h5"
    with RunLog.create(path, fields=loop_fields(6, truth=False, realtime=True)) as log:
        res = _run(plant, log=log, realtime=True)
    assert len(res) == N and not res.stopped
    assert np.isfinite(res.latency).all() and (res.latency > 0).all()
    assert (res.lateness >= 0).all() and (res.latency >= res.lateness).all()
    missed = (res.flags & int(Flags.DEADLINE_MISSED)) != 0
    assert np.array_equal(missed, res.latency > DT)
    st = res.timing()
    assert st["samples"] == N and st["deadline_misses"] == int(missed.sum())
    assert st["latency_median"] <= st["latency_p99"] <= st["latency_max"]
    logged = RunLog.load(path)
    assert np.array_equal(logged[LATENCY_FIELD], res.latency)
    assert logged.units[LATENCY_FIELD] == "s"
    unpaced = _run(ReplayPlant(recording, camera_period=DT))
    assert unpaced.latency is None and unpaced.timing() == {}
    # pacing changes when samples run, not what they compute
    assert np.array_equal(unpaced.inputs, res.inputs)


class Failing(ReplayPlant):
    """A replay whose `op` raises `exc` at sample `at` (zero_currents optionally too)."""

    def __init__(self, path, op, at, exc, zero_fails=False):
        super().__init__(path, camera_period=DT)
        self.op, self.at, self.exc, self.zero_fails = op, at, exc, zero_fails

    def _maybe(self, op):
        if op == self.op and self.index == self.at:
            raise self.exc

    def measure(self):
        self._maybe("measure")
        return super().measure()

    def apply(self, inputs):
        self._maybe("apply")
        super().apply(inputs)

    def advance(self, dt):
        self._maybe("advance")
        super().advance(dt)

    def zero_currents(self):
        if self.zero_fails:
            raise ConnectionError("link down")
        super().zero_currents()


@pytest.mark.parametrize("op", ["measure", "apply", "advance"])
def test_a_plant_timeout_stops_in_that_sample_with_zero_currents(recording, tmp_path, op):
    plant = Failing(recording, op, 5, TimeoutError("no reply"))
    path = tmp_path / f"{op}.h5"
    with RunLog.create(path, fields=loop_fields(6, truth=False)) as log:
        res = _run(plant, log=log)
    assert res.stopped and f"plant {op} failed: TimeoutError: no reply" in res.stop_reason
    assert plant.zeroed == [5] and res.flags[-1] & (STOP | TIMEOUT) == STOP | TIMEOUT
    expect_rows = {"measure": 6, "apply": 6, "advance": 7}[op]
    assert len(res) == expect_rows and not res.inputs[-1].any()
    logged = RunLog.load(path)
    assert len(logged) == expect_rows and logged.flags[-1] == res.flags[-1]
    if op != "apply":                                    # the stop row: no measurement
        assert np.isnan(res.position[-1]).all()
        assert res.t[-1] == pytest.approx(res.t[-2] + DT)


def test_runtime_error_stops_without_timeout_flag_and_zero_failure_is_reported(recording):
    res = _run(Failing(recording, "apply", 3, RuntimeError("amplifier fault")))
    assert res.stopped and res.flags[-1] & STOP and not res.flags[-1] & TIMEOUT
    res = _run(Failing(recording, "measure", 3, ConnectionError("reset"), zero_fails=True))
    assert "zero_currents failed too: ConnectionError: link down" in res.stop_reason


def test_measurement_wire_round_trip():
    rng = np.random.default_rng(0)
    m = Measurement(t=0.125, position=rng.normal(size=3), hall_voltages=rng.normal(size=6),
                    currents=rng.normal(size=6), flags=int(Flags.FRAME_DROPPED),
                    frame_index=77, emf=rng.normal(size=6),
                    truth=Truth(rng.normal(size=3), rng.normal(size=6), rng.normal(size=3)))
    back = unpack_measurement(pack_measurement(m), 6)
    assert back.t == m.t and back.flags == m.flags and back.frame_index == 77
    for name in ("position", "hall_voltages", "currents", "emf"):
        assert np.array_equal(getattr(back, name), getattr(m, name))
    for name in ("position", "flux", "force"):
        assert np.array_equal(getattr(back.truth, name), getattr(m.truth, name))
    bare = Measurement(t=1.0, position=np.zeros(3), hall_voltages=np.full(6, np.nan),
                       currents=np.zeros(6))
    back = unpack_measurement(pack_measurement(bare), 6)
    assert back.emf is None and back.truth is None and np.isnan(back.hall_voltages).all()
    with pytest.raises(ConnectionError, match="expected 15 values for 6 poles, got 14"):
        unpack_measurement(pack_measurement(bare)[:-8], 6)
