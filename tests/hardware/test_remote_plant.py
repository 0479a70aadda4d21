"""RemotePlant against a real `magprobe serve` process on 127.0.0.1: the served twin
matches the in-process twin, and a stalled or killed server stops the loop cleanly."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.plant import Plant
from magprobe.plants import PlantConnectionLost, PlantTimeout, RemotePlant
from magprobe.schema import Flags
from magprobe.twin import Twin, TwinConfig

SRC = Path(__file__).resolve().parents[2] / "src"
CFG = TwinConfig.seed_1606(mode="fast")
SEED = 11
STOP = int(Flags.STOPPED | Flags.PLANT_TIMEOUT)


class Server:
    """A `magprobe serve` subprocess on a free port (restarted when it died)."""

    def __init__(self):
        self.proc = None

    def start(self):
        env = dict(os.environ, PYTHONPATH=str(SRC))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "magprobe", "serve", "--port", "0", "--mode", "fast",
             "--seed", str(SEED)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=env)
        line = self.proc.stdout.readline()        # "serving twin (...) on HOST:PORT"
        if "serving" not in line:
            self.proc.kill()
            raise RuntimeError(f"server did not start: {line!r} {self.proc.stderr.read()}")
        self.address = line.split(" on ")[-1].strip()

    def ensure(self, fresh=False):
        if self.proc is None or self.proc.poll() is not None or fresh:
            self.stop()
            self.start()
        return self.address

    def stop(self):
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture(scope="module")
def server():
    s = Server()
    yield s
    s.stop()


def _loop(plant, duration, **kw):
    model = controller_model()
    kp = 0.48 * stability_limit(CFG.true_drag, Twin(CFG).effective_loop_delay())
    return run_loop(plant, PController(kp), make_allocator("optimal", model), np.zeros(3),
                    duration, max_input=model.input_limit, **kw)


def test_served_twin_runs_the_trap_like_the_local_twin(server):
    with RemotePlant(server.ensure(fresh=True), timeout=5.0) as plant:
        assert isinstance(plant, Plant)
        assert plant.n_poles == 6 and plant.camera_period == CFG.camera_period
        remote = _loop(plant, 0.3, realtime=True)
    local = _loop(Twin(CFG, seed=SEED), 0.3)
    assert not remote.stopped and remote.has_truth
    # the wire carries float64: the served run is the local run, bit for bit
    assert np.array_equal(remote.position, local.position)
    assert np.array_equal(remote.inputs, local.inputs)
    assert np.array_equal(remote.true_position, local.true_position)
    stats = remote.timing()
    assert stats["samples"] == len(remote) and np.isfinite(remote.latency).all()
    assert stats["deadline_misses"] == np.count_nonzero(remote.flags
                                                        & int(Flags.DEADLINE_MISSED))


def test_a_server_that_stops_answering_times_out_to_a_clean_stop(server):
    # warm the server first with a patient client: with xdist this test may meet a fresh
    # server whose first steps load the twin's kernels, which can take > 1 s under load
    with RemotePlant(server.ensure(), timeout=60.0) as warm:
        assert not _loop(warm, 0.02).stopped
    plant = RemotePlant(server.ensure(), timeout=1.0)     # generous: a loaded machine
    assert not _loop(plant, 0.02).stopped
    os.kill(server.proc.pid, signal.SIGSTOP)          # alive, connected, silent
    try:
        res = _loop(plant, 0.05)
    finally:
        os.kill(server.proc.pid, signal.SIGCONT)
    assert res.stopped and len(res) == 1
    assert "no reply to measure within 1.0 s" in res.stop_reason
    assert "zero_currents failed too" in res.stop_reason   # the link is gone: said so
    assert res.flags[-1] & STOP == STOP
    with pytest.raises(PlantConnectionLost, match="earlier failure"):
        plant.measure()
    # the server survives, zeroed the currents when the client went, serves the next one
    with RemotePlant(server.address, timeout=5.0) as again:
        assert np.abs(again.measure().currents).max() > 1e-3       # the trap was on
        again.advance(50 * again.camera_period)                    # amplifier settles
        assert np.abs(again.measure().currents).max() < 1e-9


def test_a_killed_server_stops_the_loop_within_one_sample(server):
    plant = RemotePlant(server.ensure(), timeout=2.0)
    plant.apply(np.full(6, 0.1))
    server.proc.kill()
    server.proc.wait(10)
    res = _loop(plant, 0.05)
    assert res.stopped and len(res) == 1 and res.flags[0] & STOP == STOP
    assert "connection lost during measure" in res.stop_reason
    assert not res.inputs.any()
    with pytest.raises(PlantConnectionLost):
        RemotePlant(server.address, timeout=0.2)


def test_timeout_type_and_address_checks():
    assert issubclass(PlantTimeout, TimeoutError)
    with pytest.raises(ValueError, match="address: expected 'host:port'"):
        RemotePlant("localhost")
    with pytest.raises(ValueError, match="timeout"):
        RemotePlant("127.0.0.1:1", timeout=0)
    t0 = time.perf_counter()
    with pytest.raises(PlantConnectionLost, match="cannot connect"):
        RemotePlant("127.0.0.1:1", timeout=0.1)       # nothing listens on port 1
    assert time.perf_counter() - t0 < 30


def _served_in_thread(watchdog):
    import threading

    from magprobe.plants import serve
    twin = Twin(CFG, seed=1)
    box = {}
    ready = threading.Event()

    def on_ready(host, port):
        box["address"] = f"{host}:{port}"
        ready.set()
    th = threading.Thread(target=serve, args=(twin, "127.0.0.1", 0),
                          kwargs={"watchdog": watchdog, "once": True, "ready": on_ready},
                          daemon=True)
    th.start()
    assert ready.wait(30)
    return box["address"], th


#: The watchdog of the in-thread server, s: a loaded machine can stall the client
#: thread between two requests for tens of ms (0.05 s zeroed the currents early).
WATCHDOG = 0.5


def test_server_watchdog_zeroes_a_silent_clients_currents():
    address, th = _served_in_thread(watchdog=WATCHDOG)
    with RemotePlant(address, timeout=5.0) as plant:
        plant.apply(np.full(6, 0.2))
        plant.advance(50 * plant.camera_period)
        assert np.abs(plant.measure().currents).min() > 0.1          # on
        time.sleep(3 * WATCHDOG)                                      # silent > watchdog
        plant.advance(50 * plant.camera_period)
        assert np.abs(plant.measure().currents).max() < 1e-9          # zeroed by the server
        plant.apply(np.full(6, 0.2))                                  # still served
        with pytest.raises(RuntimeError, match="remote plant: ValueError: .*dt"):
            plant.advance(0.3 * plant.camera_period)                  # an error reply
        plant.advance(50 * plant.camera_period)
        assert np.abs(plant.measure().currents).max() < 1e-9          # zeroed on the error
    th.join(10)
    assert not th.is_alive()                                          # once: returned
