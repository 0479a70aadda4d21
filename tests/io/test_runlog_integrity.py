"""Run logs: readers never hang and name what is wrong; status says how the run ended;
compression is lossless."""

import warnings

import h5py
import numpy as np
import pytest

from magprobe.io import RunLog, RunLogError, RunLogWarning, load_csv, nan_runs
from magprobe.io import fixedpoint as fxp
from magprobe.schema import QUANTA, Flags

N = 3000


def columns(n=N, seed=0):
    rng = np.random.default_rng(seed)
    return dict(time=np.arange(n) / 1606.0, position_measured=rng.normal(size=(n, 3)) * 3e-8,
                position_true=rng.normal(size=(n, 3)) * 3e-8,
                position_desired=np.zeros((n, 3)), force_desired=rng.normal(size=(n, 3)) * 1e-13,
                current_commanded=rng.normal(size=(n, 6)) * 0.1,
                current_actual=rng.normal(size=(n, 6)) * 0.1,
                hall_voltage=rng.normal(size=(n, 6)) * 0.05,
                flags=np.zeros(n, dtype=np.int32))


def write(path, **kw):
    with RunLog.create(path, attrs={"rate": 1606.0}, seed=1, **kw) as log:
        log.extend(**columns())
    return path


def test_compressed_checksummed_lossless(tmp_path):
    path = write(tmp_path / "a.h5")
    raw = write(tmp_path / "raw.h5", compression=None)
    with h5py.File(path) as f:
        ds = f["position_desired"]
        assert ds.compression == "gzip" and ds.shuffle and ds.fletcher32
        assert f.attrs["status"] == "complete" and f.attrs["complete"]
        assert f.attrs["last_time"] == pytest.approx((N - 1) / 1606.0)
    exact = write(tmp_path / "exact.h5", quantize=False)
    a, b, c = RunLog.load(path), RunLog.load(raw), RunLog.load(exact)
    for k, v in columns().items():
        np.testing.assert_array_equal(a[k], b[k])       # the compression is lossless
        np.testing.assert_array_equal(c[k], v)          # quantize=False: bit-exact float64
        if k in QUANTA:                                 # fixed point: within half a step
            assert np.max(np.abs(a[k] - v)) <= 0.5 * QUANTA[k] * (1 + 1e-9)
        else:
            np.testing.assert_array_equal(a[k], v)
    assert path.stat().st_size < raw.stat().st_size
    with pytest.raises(ValueError, match="compression"):
        RunLog.create(tmp_path / "c.h5", compression="zip")


def test_truncated_and_corrupt_files_are_named(tmp_path):
    raw = write(tmp_path / "a.h5").read_bytes()
    for frac in (0.1, 0.5, 0.9):
        p = tmp_path / f"cut{frac}.h5"
        p.write_bytes(raw[:int(len(raw) * frac)])
        with pytest.raises(RunLogError, match="truncated"):
            RunLog.load(p)
    (tmp_path / "tiny.h5").write_bytes(raw[:20])
    with pytest.raises(RunLogError):
        RunLog.load(tmp_path / "tiny.h5")
    hits = 0
    for off in range(4096, len(raw) - 4096, len(raw) // 7):
        bad = bytearray(raw)
        bad[off:off + 4096] = bytes(4096)
        p = tmp_path / f"zero{off}.h5"
        p.write_bytes(bytes(bad))
        with pytest.raises(RunLogError, match="corrupt") as exc:
            RunLog.load(p)
        hits += "field" in str(exc.value)
    assert hits >= 3


def test_missing_field_and_bad_time(tmp_path):
    p = write(tmp_path / "fx.h5")       # fixed point: time stored as residual counts
    with h5py.File(p, "r+") as f:
        f["time"][100] = fxp.zigzag(np.array([-10 ** 12]))[0]     # a step of -1 s
    with pytest.raises(RunLogError, match="non-monotonic time: sample 100"):
        RunLog.load(p)
    p = write(tmp_path / "a.h5", quantize=False)
    with h5py.File(p, "r+") as f:
        del f["time"]
    with pytest.raises(RunLogError, match="missing field 'time'"):
        RunLog.load(p)
    p = write(tmp_path / "b.h5", quantize=False)
    with h5py.File(p, "r+") as f:
        f["time"][100] = 5.0
    with pytest.raises(RunLogError, match="non-monotonic time: sample 101"):
        RunLog.load(p)
    p = write(tmp_path / "c.h5", quantize=False)
    with h5py.File(p, "r+") as f:
        f["time"][7] = np.nan
    with pytest.raises(RunLogError, match="time: NaN/inf in samples 7"):
        RunLog.load(p)


def test_newer_schema_and_unknown_coding_are_refused(tmp_path):
    """A reader refuses what it would misread: a newer schema_version, a dataset
    attribute it does not know (a coding it would ignore), a dataset that is neither a
    field nor a side table; the file and the numbers are named."""
    from magprobe.io.runlog import SCHEMA_VERSION

    p = write(tmp_path / "a.h5")
    assert len(RunLog.load(p)) == N
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(RunLogError, match=f"{p}: schema_version {SCHEMA_VERSION + 1} is "
                                          f"newer .*up to {SCHEMA_VERSION}"):
        RunLog.load(p)
    for bad in (True, "3", 0, None):
        with h5py.File(p, "r+") as f:
            if bad is None:
                del f.attrs["schema_version"]
            else:
                f.attrs["schema_version"] = bad
        with pytest.raises(RunLogError, match="schema_version"):
            RunLog.load(p)
    for name, attr in (("hall_voltage", "delta_of_delta"), ("flags", "zigzag"),
                       ("flags", "offset"), (fxp.coef_name("hall_voltage"), "scale")):
        p = write(tmp_path / f"{name}-{attr}.h5")
        with h5py.File(p, "r+") as f:
            f[name].attrs[attr] = True
        with pytest.raises(RunLogError, match=f"{name}.*{attr}"):
            RunLog.load(p)
    p = write(tmp_path / "extra.h5")
    with h5py.File(p, "r+") as f:
        f.create_dataset("_index", data=np.arange(3))
    with pytest.raises(RunLogError, match="unknown dataset '_index'"):
        RunLog.load(p)


def test_nan_bursts_warn_with_ranges(tmp_path):
    cols = columns()
    cols["hall_voltage"][10:20, 2] = np.nan
    cols["hall_voltage"][500, 0] = np.inf
    with RunLog.create(tmp_path / "n.h5") as log:
        log.extend(**cols)
    with pytest.warns(RunLogWarning, match=r"hall_voltage: NaN/inf in 11 samples "
                                           r"\(samples 10–19, 500\)"):
        RunLog.load(tmp_path / "n.h5")
    assert nan_runs(np.array([0, np.nan, np.nan, 1, np.nan])) == [(1, 3), (4, 5)]
    assert nan_runs(np.zeros((0, 3))) == [] and nan_runs(np.arange(4)) == []


def test_interrupted_and_failed_runs_say_so(tmp_path):
    """Defect: logs cut short by Ctrl-C were marked complete=True."""
    p = tmp_path / "i.h5"
    with pytest.raises(KeyboardInterrupt):
        with RunLog.create(p, flush_every=0.1) as log:
            cols = columns(500)
            for i in range(500):
                log.append(**{k: v[i] for k, v in cols.items()})
            raise KeyboardInterrupt
    with pytest.warns(RunLogWarning, match=r"interrupted at t = 0.3107"):
        data = RunLog.load(p)
    assert not data.complete and data.attrs["status"] == "interrupted" and len(data) == 500
    assert data.flags[-1] & Flags.INTERRUPTED and not np.any(data.flags[:-1])
    p = tmp_path / "f.h5"
    with pytest.raises(ZeroDivisionError):
        with RunLog.create(p) as log:
            log.extend(**columns(10))
            1 / 0  # noqa: B018
    with pytest.warns(RunLogWarning, match="failed"):
        assert RunLog.load(p).attrs["status"] == "failed"
    # an interruption raised inside compiled code comes back as a chained SystemError
    p = tmp_path / "s.h5"
    with pytest.raises(SystemError):
        with RunLog.create(p) as log:
            log.extend(**columns(10))
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as exc:
                raise SystemError("returned a result with an exception set") from exc
    with pytest.warns(RunLogWarning, match="interrupted"):
        assert RunLog.load(p).attrs["status"] == "interrupted"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert RunLog.load(write(tmp_path / "ok.h5")).complete     # no warning


def test_csv_problems_are_named(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("time,x_0\n0,1\n1,2\n2\n")
    with pytest.raises(RunLogError, match="truncated: the last row"):
        load_csv(p)
    p.write_text("time,x_0\n0,1\n1,abc\n2,3\n")
    with pytest.raises(RunLogError, match="data row 2 is not numeric"):
        load_csv(p)
    p.write_text("")
    with pytest.raises(RunLogError, match="no header"):
        load_csv(p)
    p.write_text("time,flags\n0,1\n1,nan\n")
    with pytest.raises(RunLogError, match="flags"):
        load_csv(p)
