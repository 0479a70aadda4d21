"""The compiled loop's block kernel from numba's cache in a new process; the command ring."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from magprobe.control import fastloop
from magprobe.control.fastloop import queue_capacity
from magprobe.twin import Twin, TwinConfig

SRC = Path(fastloop.__file__).resolve().parents[2]

_CHILD = """
import json, time
import numpy as np
from magprobe.allocation import OptimalAllocator
from magprobe.control.controllers import PController
from magprobe.control.fastloop import block_kernel, run_loop_compiled
from magprobe.experiments.common import controller_model
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import Twin, TwinConfig
cfg = TwinConfig.seed_1606().replace(mode="fast")
c0 = time.process_time()
res = run_loop_compiled(Twin(cfg, seed=0), PController(TrapSettings.nominal(1606.0).kp(0.47)),
                        OptimalAllocator(controller_model()).tracker("fast"), np.zeros(3), 0.005)
print(json.dumps({"hits": sum(block_kernel.stats.cache_hits.values()),
                  "misses": sum(block_kernel.stats.cache_misses.values()),
                  "cpu_s": time.process_time() - c0, "steps": len(res)}))
"""


def _child():
    env = dict(os.environ, PYTHONPATH=str(SRC))
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                         env=env, check=True, timeout=1800)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow          # the first process may compile the block kernel (20-90 s)
def test_block_kernel_loads_from_numba_cache_in_a_new_process():
    first = _child()
    second = _child()
    assert first["steps"] == second["steps"] > 0
    # before: numba typed the plant kernels passed as arguments by their dispatcher
    # objects, so every process missed the cache and compiled (about 20 s)
    assert second["hits"] >= 1 and second["misses"] == 0, second


def _latency_twin():
    return Twin(TwinConfig.seed_1606().replace(mode="fast", processing_latency=1.5e-3), seed=0)


def test_register_plant_kernels_once_per_kernel_pair_and_type():
    hook = _latency_twin().compiled_step()
    adv = hook.prepare(1)
    fastloop.register_plant_kernels(hook.advance, hook.measure, adv, hook.measure_args)
    assert not fastloop.register_plant_kernels(hook.advance, hook.measure, adv,
                                               hook.measure_args)
    hook.finish()
    with pytest.raises(TypeError, match="compiled code"):
        fastloop.plant_advance(1, adv)


def test_queue_capacity_counts_the_commands_a_latency_keeps_waiting():
    # one command per frame of m inner steps, each waiting `latency` steps: ceil(L/m)
    # wait at a push (the new one included), plus one spare slot and the handed-over ones
    assert queue_capacity(0, 62) == 1
    assert queue_capacity(30, 62) == 2
    assert queue_capacity(62, 62) == 2
    assert queue_capacity(150, 62) == 4
    assert queue_capacity(150, 62, pending=2) == 6
    with pytest.raises(ValueError, match="latency"):
        queue_capacity(-1, 62)
    with pytest.raises(ValueError, match="frame_steps"):
        queue_capacity(10, 0)


def test_a_latency_longer_than_the_ring_raises_naming_latency():
    plant = _latency_twin()
    plant.apply(np.zeros(plant.n_poles))             # one command queued on the twin
    hook = plant.compiled_step()
    assert hook.latency > 2 * hook.frame_steps
    need = queue_capacity(hook.latency, hook.frame_steps, pending=1)
    queue, qi = fastloop._take_queue(hook, plant.n_poles)
    assert queue[0].shape == (need,) and qi[1] == 1
    fastloop._give_queue(hook, queue, qi)
    with pytest.raises(ValueError, match="latency") as err:
        fastloop._take_queue(hook, plant.n_poles, capacity=need - 1)
    assert str(need) in str(err.value)
    assert len(plant._pending) == 1                  # the twin keeps its queue


@pytest.mark.slow          # runs the compiled kernel (loaded from cache after the first run)
def test_a_full_ring_stops_instead_of_overwriting(monkeypatch):
    """A ring smaller than the latency needs: before, the kernel wrote over commands
    still waiting (silently wrong set-points); now the run raises ValueError."""
    from magprobe.allocation import OptimalAllocator
    from magprobe.control.controllers import PController
    from magprobe.experiments.common import controller_model
    from magprobe.experiments.settings import TrapSettings

    take = fastloop._take_queue

    def small_ring(hook, npl, capacity=None):
        (due, qu, qf, hf), qi = take(hook, npl)
        return (due[:1], qu[:1], qf[:1], hf[:1]), qi

    monkeypatch.setattr(fastloop, "_take_queue", small_ring)
    plant = _latency_twin()
    with pytest.raises(ValueError, match="latency"):
        fastloop.run_loop_compiled(plant, PController(TrapSettings.nominal(1606.0).kp(0.47)),
                                   OptimalAllocator(controller_model()).tracker("fast"),
                                   np.zeros(3), 0.01, safety=False)
    np.testing.assert_array_equal(plant._st.setpoint, 0.0)      # stopped: currents zeroed
    assert plant.inner_steps < 0.01 / plant.inner_period      # stopped early


def test_twin_keeps_the_cached_block_kernel_in_step_with_its_sources(tmp_path):
    from types import SimpleNamespace

    from magprobe.allocation import _kernels
    from magprobe.twin import kernel, loop_kernel, plant
    assert {fastloop, _kernels, kernel, plant, loop_kernel} <= set(loop_kernel.SOURCES)
    # every cached kernel of fastloop is flushed, not only the block kernel: _allocate
    # (cached on its own) calls the tracker kernel; a stale one was linked into a fresh
    # block kernel after a change to allocation/_kernels.py
    assert {fastloop.block_kernel, fastloop._allocate, fastloop._safety} <= set(
        loop_kernel.KERNELS)
    stamp = Path(fastloop.block_kernel._cache._cache_path) / "twin_block_kernel.sha256"
    assert stamp.is_file()
    # a changed source flushes the kernels' cache (numba itself checks only their file)
    src = tmp_path / "mod.py"
    src.write_text("x = 1\n")
    mod = SimpleNamespace(__file__=str(src))
    flushed = []
    k = SimpleNamespace(_cache=SimpleNamespace(flush=lambda: flushed.append(1)))
    args = dict(kernels=(k,), modules=(mod,), cache_dir=tmp_path / "c", stamp_name="s")
    assert kernel._guard_stale_cache(**args) and flushed == [1]
    assert not kernel._guard_stale_cache(**args) and flushed == [1]
    src.write_text("x = 2\n")
    assert kernel._guard_stale_cache(**args) and flushed == [1, 1]
