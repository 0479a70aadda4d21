"""RunLog: incremental SWMR HDF5 writing, loading, CSV import, crash safety."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import magprobe
from magprobe.io import DEFAULT_FIELDS, Flags, RunLog
from magprobe.schema import QUANTA


def stored(name, values):
    """What a log gives back for a standard field: the value rounded to its fixed-point
    step (``QUANTA``), exactly ``round(v / step) * step`` as the nearest float."""
    per = round(1 / QUANTA[name]) if name in QUANTA else None
    v = np.asarray(values, dtype=float)
    return v if per is None else np.rint(v * per) / per


def make_row(i, rate=1000.0):
    """Deterministic sample i of a synthetic run."""
    t = i / rate
    return dict(
        time=t,
        position_measured=np.array([1.0, 2.0, 3.0]) * 1e-9 * i,
        position_true=np.array([1.1, 2.1, 3.1]) * 1e-9 * i,
        position_desired=np.array([np.sin(t), np.cos(t), 0.0]) * 1e-6,
        force_desired=np.full(3, 1e-12 * i),
        current_commanded=np.arange(6) * 0.01 * np.cos(t),
        current_actual=np.arange(6) * 0.0099 * np.cos(t),
        hall_voltage=np.arange(6) * 1e-3 * np.sin(t),
        flags=int(Flags.SATURATED) if i % 7 == 0 else 0,
    )


def test_write_load_roundtrip(tmp_path):
    path = tmp_path / "run.h5"
    params = {"rate": 1606.0, "gains": np.array([1e-5, 1e-5, 2e-5]), "name": "trap",
              "nested": {"n": np.int64(3)}}
    rows = [make_row(i) for i in range(2500)]
    with RunLog.create(path, attrs=params, seed=42, flush_every=0.5,
                       extra_fields={"stiffness": ((), "N/m")}) as log:
        for r in rows:
            log.append(**r, stiffness=1e-5)
        assert log.rows_written >= 2000  # flushed every 0.5 s of logged time
    data = RunLog.load(path)
    assert len(data) == 2500 and data.complete
    for k in DEFAULT_FIELDS:
        exact = np.array([r[k] for r in rows])
        np.testing.assert_array_equal(data[k], stored(k, exact))
        if k in QUANTA:       # rounded to the step, never further
            assert np.max(np.abs(data[k] - exact)) <= 0.5 * QUANTA[k] * (1 + 1e-9)
    np.testing.assert_array_equal(data.stiffness, np.full(2500, 1e-5))
    assert data.units["time"] == "s" and data.units["position_measured"] == "m"
    assert data.units["current_actual"] == "A" and data.units["hall_voltage"] == "V"
    assert data.units["force_desired"] == "N" and data.units["stiffness"] == "N/m"
    assert data.parameters == {"rate": 1606.0, "gains": [1e-5, 1e-5, 2e-5], "name": "trap",
                               "nested": {"n": 3}}
    assert data.seed == 42 and data.version == magprobe.__version__
    assert data.flags.dtype == np.int32
    np.testing.assert_array_equal(data.flagged(Flags.SATURATED), np.arange(2500) % 7 == 0)
    assert data.attrs["flag_bits"]["ESCAPED"] == int(Flags.ESCAPED)
    with h5py.File(path, "r") as f:  # the on-disk layout: chunked, resizable, units
        ds = f["position_measured"]
        assert ds.chunks is not None and ds.maxshape == (None, 3)
        assert all("unit" in f[k].attrs for k in f)


def test_extend_and_subset_fields(tmp_path):
    path = tmp_path / "sub.h5"
    n = 100
    with RunLog.create(path, fields=["time", "position_measured", "flags"]) as log:
        log.extend(time=np.arange(n) / 10, position_measured=np.ones((n, 3)))
        log.append(time=10.0, position_measured=[0, 0, 0], flags=int(Flags.STOPPED))
    data = RunLog.load(path)
    assert data.fields == ("time", "position_measured", "flags")
    assert len(data) == n + 1 and data.flags[-1] == Flags.STOPPED and data.flags[0] == 0
    assert data.seed is None


def test_bad_input(tmp_path):
    with RunLog.create(tmp_path / "bad.h5") as log:
        good = make_row(0)
        with pytest.raises(ValueError, match="position_measured"):
            log.append(**(good | {"position_measured": [1.0, 2.0]}))
        with pytest.raises(ValueError, match="current_commanded"):
            log.append(**(good | {"current_commanded": np.zeros((6, 1))}))
        with pytest.raises(ValueError, match="time"):
            log.append(**(good | {"time": np.nan}))
        with pytest.raises(ValueError, match="missing"):
            log.append(time=0.0)
        with pytest.raises(ValueError, match="unknown"):
            log.append(**good, bogus=1.0)
        log.append(**make_row(5))
        with pytest.raises(ValueError, match="non-decreasing"):
            log.append(**make_row(3))
        with pytest.raises(ValueError, match="time"):
            log.extend(**{k: np.array([v]) for k, v in good.items()} | {"time": [np.inf]})
    assert len(RunLog.load(tmp_path / "bad.h5")) == 1
    with pytest.raises(TypeError, match="attrs"):
        RunLog.create(tmp_path / "x.h5", attrs={"f": object()})
    with pytest.raises(ValueError, match="flush_every"):
        RunLog.create(tmp_path / "y.h5", flush_every=0)
    with pytest.raises(FileNotFoundError):
        RunLog.load(tmp_path / "missing.h5")


WRITER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_runlog import make_row
    from magprobe.io import RunLog
    log = RunLog.create({path!r}, attrs={{"rate": 1000.0}}, seed=7, flush_every=0.05)
    i, last = 0, 0
    while True:
        log.append(**make_row(i))
        i += 1
        if log.rows_written != last:
            last = log.rows_written
            print(last, flush=True)
            time.sleep(0.01)
""")


def test_survives_kill_9(tmp_path):
    """A writer killed with SIGKILL leaves a readable file with every flushed row."""
    path = tmp_path / "killed.h5"
    src = WRITER.format(tests=str(Path(__file__).parent), path=str(path))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[2] / "src"),
                                         env.get("PYTHONPATH", "")])
    proc = subprocess.Popen([sys.executable, "-c", src], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    flushed = []
    try:
        while len(flushed) < 5:
            line = proc.stdout.readline()
            if not line:
                raise AssertionError("writer died: " + proc.stderr.read())
            flushed.append(int(line))
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    data = RunLog.load(path)
    assert not data.complete
    n = len(data)
    assert n >= flushed[-1]
    # flushes came at least every 0.05 s of logged time (51 samples at 1 kHz)
    assert np.all(np.diff([0] + flushed) <= 51)
    for k in DEFAULT_FIELDS:
        np.testing.assert_array_equal(data[k], stored(k, [make_row(i)[k] for i in range(n)]))
    assert data.parameters == {"rate": 1000.0} and data.seed == 7
    assert data.units["position_true"] == "m"


def test_csv_roundtrip_and_import(tmp_path):
    path = tmp_path / "run.h5"
    with RunLog.create(path, attrs={"rate": 200.0}, seed=3) as log:
        for i in range(50):
            log.append(**make_row(i))
    data = RunLog.load(path)
    data.to_csv(tmp_path / "run.csv")
    back = RunLog.load(tmp_path / "run.csv")
    assert back.fields == data.fields
    for k in data.fields:
        np.testing.assert_array_equal(back[k], data[k])
    assert back.units == data.units and back.parameters == {"rate": 200.0}
    # a bare recorded CSV: standard names, no metadata
    (tmp_path / "rec.csv").write_text(
        "time,position_measured_0,position_measured_1,position_measured_2,temp\n"
        "0.0,1e-6,2e-6,3e-6,295\n0.005,1.1e-6,2e-6,nan,295\n")
    rec = RunLog.load(tmp_path / "rec.csv")
    assert rec.position_measured.shape == (2, 3) and np.isnan(rec.position_measured[1, 2])
    assert rec.units["position_measured"] == "m" and rec.units["temp"] == ""
    assert np.all(rec.flags == 0)
    (tmp_path / "nan.csv").write_text("time,x\n0.0,1\nnan,2\n")
    with pytest.raises(ValueError, match="time"):
        RunLog.load(tmp_path / "nan.csv")
    (tmp_path / "short.csv").write_text("time,x\n0.0,1\n1.0\n")
    with pytest.raises(ValueError, match="columns"):
        RunLog.load(tmp_path / "short.csv")


def test_parameters_are_json(tmp_path):
    path = tmp_path / "p.h5"
    with RunLog.create(path, attrs={"a": 1}, seed=1):
        pass
    with h5py.File(path, "r") as f:
        assert json.loads(f.attrs["parameters"]) == {"a": 1}
        assert f.attrs["magprobe_version"] == magprobe.__version__
    assert len(RunLog.load(path)) == 0


@pytest.mark.parametrize("stage", ["flush", "resize"])
def test_a_write_cut_short_is_rolled_back_not_repeated(tmp_path, monkeypatch, stage):
    """An exception part way through writing a block (here at the file flush that ends
    it, or at the resize of a later field) leaves the file as before that block: the
    close that follows writes the block once, and the residual-coded fields decode."""
    path = tmp_path / "cut.h5"
    calls = {"n": 0}
    real = getattr(h5py.File if stage == "flush" else h5py.Dataset, stage)

    def failing(self, *a, **k):
        calls["n"] += 1
        # the second block's write (a block resizes every dataset: fields, side tables)
        if calls["n"] == (3 if stage == "flush" else calls["per_block"] + 3):
            raise KeyboardInterrupt
        return real(self, *a, **k)

    with pytest.raises(KeyboardInterrupt):
        with RunLog.create(path, attrs={"rate": 1000.0}, flush_every=0.01) as log:
            with h5py.File(path, "r", libver="latest", swmr=True) as f:
                calls["per_block"] = len(f)
            monkeypatch.setattr(h5py.File if stage == "flush" else h5py.Dataset, stage,
                                failing)
            for i in range(100):
                log.append(**make_row(i))
    monkeypatch.undo()
    with pytest.warns(magprobe.io.RunLogWarning, match="interrupted at t = "):
        data = RunLog.load(path)
    n = len(data)
    assert n > 11 and data.attrs["last_time"] == data.time[-1]
    for k in DEFAULT_FIELDS:
        want = stored(k, [make_row(i)[k] for i in range(n)])
        if k == "flags":
            want = want.astype(np.int64)
            want[-1] |= int(Flags.INTERRUPTED)
        np.testing.assert_array_equal(data[k], want, err_msg=k)


STRESS = textwrap.dedent('''
    import signal, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_runlog import make_row
    from magprobe.io import RunLog

    class Stop(BaseException):
        pass

    hit = [False]

    def raise_stop(signum, frame):
        hit[0] = True
        raise Stop

    signal.signal(signal.SIGALRM, raise_stop)
    rng = np.random.default_rng(3)
    for trial in range({trials}):
        hit[0] = False
        try:
            with RunLog.create({folder!r} + f"/t{{trial}}.h5", flush_every=0.002,
                               buffer_rows=4) as log:
                delay = rng.uniform(0.002, 0.03)
                for i in range(10**6):
                    if hit[0]:      # the raise was swallowed (e.g. in a weakref callback)
                        raise Stop
                    log.append(**make_row(i))
                    if i == 0:      # armed once a row exists (a loaded machine is slow)
                        log.flush()
                        signal.setitimer(signal.ITIMER_REAL, delay)
        except Stop:
            pass
''')


def test_stop_signals_at_random_moments_never_corrupt_a_log(tmp_path):
    """SIGALRM whose handler raises, at a random moment of a writer that flushes every
    few rows (most of its time is spent writing blocks): every log reads back as
    interrupted, its rows exactly the samples 0..n-1 (before the fix ~1 in 10 logs
    repeated a block and read as non-monotonic time)."""
    trials = 60
    src = STRESS.format(tests=str(Path(__file__).parent), folder=str(tmp_path), trials=trials)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[2] / "src"),
                                         env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for trial in range(trials):
        with pytest.warns(magprobe.io.RunLogWarning, match="interrupted at t = "):
            data = RunLog.load(tmp_path / f"t{trial}.h5")
        n = len(data)
        np.testing.assert_array_equal(data.time, stored("time", np.arange(n) / 1000.0))
        np.testing.assert_array_equal(data["position_measured"],
                                      stored("position_measured",
                                             [make_row(i)["position_measured"]
                                              for i in range(n)]))
        assert data.attrs["last_time"] == data.time[-1]
