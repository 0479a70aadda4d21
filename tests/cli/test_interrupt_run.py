"""SIGINT/SIGTERM stop `run_all` quickly — queued stages cancelled, running ones unwound
in their worker processes — flush the logs (marked ``interrupted``) and leave a partial
metrics.json and report that say which stages finished.  Same seed, any worker count:
byte-identical metrics.json and identical log datasets."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from magprobe.experiments import pipeline
from magprobe.io import RunLog, RunLogWarning

SRC = str(Path(__file__).parents[2] / "src")

STAGES_SRC = '''
import os, sys, time
from pathlib import Path
import numpy as np
from magprobe.experiments import pipeline
from magprobe.io import RunLog

def quick(ctx):
    return {"quick.x": {"value": 1, "unit": ""}}, {"title": "quick", "text": ""}

def slow(name):
    def stage(ctx):
        Path(ctx.log_dir).mkdir(parents=True, exist_ok=True)
        with RunLog.create(Path(ctx.log_dir) / f"{name}.h5", flush_every=0.01,
                           fields=["time", "position_measured"]) as log:
            for i in range(10**8):
                log.append(time=i * 1e-3, position_measured=np.full(3, i * 1e-9))
                if i % 20 == 0:
                    time.sleep(0.002)
        return {}, {"title": name, "text": ""}
    return stage

pipeline.STAGES.update(quick=quick, slow_a=slow("slow_a"), slow_b=slow("slow_b"),
                       slow_c=slow("slow_c"))
'''

RUNNER = STAGES_SRC + '''
out, workers, stages = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(",")
try:
    pipeline.run_all(out, stages=stages, workers=workers, progress=False)
except pipeline.RunInterrupted as exc:
    print(exc, file=sys.stderr)
    sys.exit(128 + exc.signum)
'''


def wait_for(paths, proc, timeout=120):
    t0 = time.time()
    while not all(p.exists() and p.stat().st_size > 4096 for p in paths):
        if proc.poll() is not None:
            raise AssertionError("runner died: " + proc.stderr.read())
        if time.time() - t0 > timeout:
            raise AssertionError("runner did not start its stages")
        time.sleep(0.05)
    time.sleep(0.3)


@pytest.mark.parametrize("workers, sig", [
    (2, signal.SIGINT), pytest.param(1, signal.SIGTERM, marks=pytest.mark.slow)])
def test_signal_stops_run_and_writes_partial_report(tmp_path, workers, sig):
    out = tmp_path / "rep"
    stages = ["quick", "slow_a", "slow_b", "slow_c"]
    running = ["slow_a", "slow_b"][:workers]
    proc = subprocess.Popen([sys.executable, "-c", RUNNER, str(out), str(workers),
                             ",".join(stages)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={"PYTHONPATH": SRC, "PATH": ""})
    try:
        wait_for([out / "logs" / f"{n}.h5" for n in running], proc)
        t0 = time.perf_counter()
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
        stop_time = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read()
    print(f"stop time after {sig.name} with {workers} worker(s): {stop_time:.2f} s")
    assert proc.returncode == 128 + sig, err
    assert stop_time < 10.0           # a hang guard; the 2 s target is benchmarks/interrupt.py
    m = json.loads((out / "metrics.json").read_text())
    assert m["run.status"]["value"] == "interrupted"
    assert m["run.stages_finished"]["value"] == ["quick"] and m["quick.x"]["value"] == 1
    assert m["run.stages_interrupted"]["value"] == running
    assert m["run.stages_not_run"]["value"] == [s for s in stages[1:] if s not in running]
    assert "INTERRUPTED" in (out / "index.html").read_text()
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    for n in running:
        with pytest.warns(RunLogWarning, match="interrupted at t = "):
            data = RunLog.load(out / "logs" / f"{n}.h5")
        assert data.attrs["status"] == "interrupted" and len(data) > 50
        assert data.attrs["last_time"] == data.time[-1]
        np.testing.assert_allclose(data["position_measured"][:, 0], np.arange(len(data)) * 1e-9,
                                   rtol=0, atol=0.5e-11)        # fixed point, 1e-11 m steps
    assert not (out / "logs" / "slow_c.h5").exists()


def seeded(name):
    def stage(ctx):
        from magprobe.experiments.common import maybe_log
        rng = np.random.default_rng([ctx.seed, len(name)])
        x = rng.normal(size=(500, 3))
        with maybe_log(ctx.log_dir, name, {"stage": name}, ctx.seed) as log:
            for i in range(500):
                log.append(**{k: np.full(s.shape, x[i, 0]) for k, s in
                              log._specs.items() if k != "time"} | {"time": i * 1e-3})
        return ({f"{name}.mean": {"value": float(x.mean()), "unit": "m"},
                 f"{name}.std": {"value": x.std(axis=0).tolist(), "unit": "m"}},
                {"title": name, "text": ""})
    return stage


def test_metrics_and_logs_do_not_depend_on_workers(tmp_path, monkeypatch):
    for n in ("seed_a", "seed_bb", "seed_ccc"):
        monkeypatch.setitem(pipeline.STAGES, n, seeded(n))
    names = ["seed_a", "seed_bb", "seed_ccc"]
    outs = {}
    for w in (1, 2, 3):
        outs[w] = tmp_path / f"w{w}"
        pipeline.run_all(outs[w], seed=4, stages=names, workers=w, progress=False)
    ref = (outs[1] / "metrics.json").read_bytes()
    for w in (2, 3):
        assert (outs[w] / "metrics.json").read_bytes() == ref
        for n in names:
            a, b = RunLog.load(outs[1] / "logs" / f"{n}.h5"), RunLog.load(
                outs[w] / "logs" / f"{n}.h5")
            assert a.fields == b.fields and a.attrs == b.attrs
            for k in a.fields:
                np.testing.assert_array_equal(a[k], b[k])
    other = tmp_path / "seed5"
    pipeline.run_all(other, seed=5, stages=names, workers=2, progress=False)
    assert (other / "metrics.json").read_bytes() != ref


@pytest.mark.slow
def test_real_stages_reproducible_across_workers(tmp_path):
    outs = {}
    for w in (1, 2):
        outs[w] = tmp_path / f"w{w}"
        pipeline.run_all(outs[w], seed=0, quick=True, stages=["models", "psd"], workers=w,
                         progress=False)
    assert (outs[1] / "metrics.json").read_bytes() == (outs[2] / "metrics.json").read_bytes()
    for p in sorted((outs[1] / "logs").glob("*.h5")):
        a, b = RunLog.load(p), RunLog.load(outs[2] / "logs" / p.name)
        for k in a.fields:
            np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.slow
def test_ctrl_c_stops_the_real_run(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.Popen([sys.executable, "-m", "magprobe", "run", "--quick", "--stages",
                             "trapping,psd,hall", "--workers", "2", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={"PYTHONPATH": SRC, "PATH": ""})
    try:
        t0 = time.time()
        while not list((out / "logs").glob("*.h5")) if (out / "logs").exists() else True:
            assert proc.poll() is None and time.time() - t0 < 600
            time.sleep(0.2)
        time.sleep(1.0)
        t1 = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        stop = time.perf_counter() - t1
    finally:
        if proc.poll() is None:
            proc.kill()
    text = proc.stderr.read()
    err = text.strip().splitlines()
    print(f"real run stop time: {stop:.2f} s")
    assert proc.returncode == 130, text[-3000:]
    assert err[-1].startswith("magprobe: error: interrupted by SIGINT")
    m = json.loads((out / "metrics.json").read_text())
    assert m["run.status"]["value"] == "interrupted"
    for p in (out / "logs").glob("*.h5"):
        with pytest.warns(RunLogWarning):
            data = RunLog.load(p)
        assert not data.complete
