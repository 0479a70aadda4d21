"""Fixed-point run-log storage: exact integer codec, error far below each channel's noise
floor, PSD fits unchanged, the size it saves, old float64 logs still read."""

import json
import warnings

import h5py
import numpy as np
import pytest

from magprobe.calibration import fit_log_psd
from magprobe.io import RunLog, RunLogError, RunLogWarning
from magprobe.io import fixedpoint as fxp
from magprobe.schema import QUANTA, FieldSpec

RATE = 1606.0
#: Noise floor of each standard channel (the seed's camera noise 0.6 nm; the twin's Hall
#: noise 1 mV; the force 0.6 nm of camera noise commands at K_p ~ 1.2e-5 N/m; for the
#: currents, one LSB of a 16-bit converter over ±3 A) and the largest rms rounding error
#: the storage may add, as a fraction of it (docs/formats.md, "Storage").
FLOORS = {"position_measured": (0.6e-9, 0.01), "position_true": (0.6e-9, 0.01),
          "position_desired": (0.6e-9, 0.01), "force_desired": (7e-15, 0.01),
          "hall_voltage": (1e-3, 0.01), "current_commanded": (6 / 2 ** 16, 0.32),
          "current_actual": (6 / 2 ** 16, 0.32), "time": (1 / RATE, 1e-8)}


def test_codec_is_exact_and_keeps_nan_inf():
    per = fxp.codes_per_unit(1e-11)
    assert per == 10 ** 11
    x = np.array([0.0, 1e-9, -3.3333e-8, 2.5e-11, np.nan, np.inf, -np.inf, 1.0, -1.0])
    c = fxp.encode(x, per)
    assert c.dtype == np.int32
    back = fxp.decode(c, per)
    np.testing.assert_array_equal(back[:4], np.rint(x[:4] * per) / per)
    assert np.isnan(back[4]) and back[5] == np.inf and back[6] == -np.inf
    assert back[7] == np.inf and back[8] == -np.inf       # beyond ±21 mm: stored as ±inf
    big = fxp.encode(np.array([1e300, -1e300]), per, "int64")
    assert list(fxp.decode(big, per)) == [np.inf, -np.inf]
    # residual coding is one to one, also across reserved codes and integer wrap-around
    rng = np.random.default_rng(1)
    for dtype in ("int32", "int64"):
        info = np.iinfo(dtype)
        codes = rng.integers(info.min, info.max, size=(200, 3), dtype=dtype, endpoint=True)
        codes[5] = info.min
        ref = rng.integers(info.min, info.max, size=(200, 3), dtype=dtype, endpoint=True)
        zero = np.zeros(3, dtype)
        np.testing.assert_array_equal(fxp.unresidual(fxp.residual(codes, codes, zero)), codes)
        np.testing.assert_array_equal(
            fxp.unresidual(fxp.residual(codes, ref, zero), ref), codes)
    for bad in (3e-5, 0.0, -1e-3, np.nan, 1e-17):
        with pytest.raises(ValueError, match="quantum"):
            fxp.codes_per_unit(bad)
    with pytest.raises(TypeError, match="quantum"):
        fxp.codes_per_unit("1e-9")


def _noisy_columns(n, seed=0):
    """A trapped-bead-like log: 30 nm wander + the channels' own noise."""
    rng = np.random.default_rng(seed)
    wander = np.cumsum(rng.normal(size=(n, 3)), axis=0) * 1e-9
    wander -= wander.mean(axis=0)
    cur = rng.normal(size=(n, 6)) * 0.07
    return dict(time=np.arange(n) / RATE,
                position_measured=wander + rng.normal(size=(n, 3)) * 0.6e-9,
                position_true=wander, position_desired=np.zeros((n, 3)),
                force_desired=-1.2e-5 * wander,
                current_commanded=cur, current_actual=np.vstack([np.zeros((1, 6)), cur[:-1]]),
                hall_voltage=0.13 * cur + rng.normal(size=(n, 6)) * 1e-3,
                flags=np.zeros(n, np.int32))


def test_rounding_error_is_far_below_each_noise_floor(tmp_path):
    cols = _noisy_columns(8000)
    with RunLog.create(tmp_path / "q.h5", flush_every=0.3) as log:     # several writes
        for i in range(0, 8000, 1000):
            log.extend(**{k: v[i:i + 1000] for k, v in cols.items()})
    data = RunLog.load(tmp_path / "q.h5")
    assert set(FLOORS) <= set(QUANTA) | {"time"}
    for k, (floor, frac) in FLOORS.items():
        err = data[k] - cols[k]       # half a step, plus the float rounding of v / step
        assert np.all(np.abs(err) <= 0.5 * QUANTA[k] + 4 * np.spacing(np.abs(cols[k]))), k
        rms = float(np.sqrt(np.mean(err ** 2)))
        assert rms <= frac * floor, (k, rms / floor)
    np.testing.assert_array_equal(np.diff(data.time) > 0, True)
    rate = 1 / np.median(np.diff(data.time))
    assert abs(rate / RATE - 1) < 1e-8


def test_storage_is_small_and_old_float64_logs_still_read(tmp_path):
    n = 8000
    cols = _noisy_columns(n, seed=2)
    sizes = {}
    for name, quantize in (("fixed", True), ("float64", False)):
        with RunLog.create(tmp_path / f"{name}.h5", quantize=quantize) as log:
            log.extend(**cols)
        sizes[name] = (tmp_path / f"{name}.h5").stat().st_size / n
    # float64 noise hardly compresses (~200 B/sample); fixed point: under 70 B/sample
    assert sizes["float64"] > 150 and sizes["fixed"] < 70, sizes
    with h5py.File(tmp_path / "fixed.h5") as f:
        assert f["hall_voltage"].dtype == np.int32 and f["time"].dtype == np.int64
        assert f["current_actual"].attrs["predictor"] == "current_commanded"
        assert f["position_measured"].attrs["quantum"] == QUANTA["position_measured"]
        assert f["flags"].dtype == np.int32 and "quantum" not in f["flags"].attrs
    # a version-1 log (float64 datasets, no fixed-point attributes) reads bit-exact
    with h5py.File(tmp_path / "float64.h5", "r+") as f:
        f.attrs["schema_version"] = 1
        assert "quantum" not in f["position_measured"].attrs
    old = RunLog.load(tmp_path / "float64.h5")
    for k, v in cols.items():
        np.testing.assert_array_equal(old[k], v)


def test_extra_fields_with_a_quantum_and_bad_specs(tmp_path):
    spec = FieldSpec((2,), "N/m", quantum=1e-9, description="stiffness")
    with RunLog.create(tmp_path / "x.h5", fields=["time", "flags"],
                       extra_fields={"k": spec, "raw": ((), "1")}) as log:
        log.extend(time=np.arange(5) / 10, k=np.full((5, 2), 1.23456789e-5),
                   raw=np.full(5, np.pi))
    d = RunLog.load(tmp_path / "x.h5")
    np.testing.assert_array_equal(d.k, np.full((5, 2), 1.2346e-5))
    assert d.raw[0] == np.pi                       # no quantum: float64, bit-exact
    for bad, match in ((FieldSpec((), "m", quantum=3e-5), "quantum"),
                       (FieldSpec((), "m", quantum=1e-9, stored_as="int8"), "stored_as"),
                       (FieldSpec((), "", "int32", quantum=1e-9), "float field")):
        with pytest.raises(ValueError, match=match):
            RunLog.create(tmp_path / "bad.h5", fields=["time"], extra_fields={"b": bad})


def _trapped(n, seed):
    """Positions of a discrete P loop at RATE (stiffness 1.2e-5 N/m, drag 4.2e-8 N s/m,
    3-sample delay) + 0.6 nm camera noise."""
    rng = np.random.default_rng(seed)
    dt, gamma, kp, delay = 1 / RATE, 4.2e-8, 1.2e-5, 3
    kick = np.sqrt(2 * 1.380649e-23 * 296.15 * dt / gamma)
    x = np.zeros((n + delay, 3))
    for k in range(delay, n + delay - 1):
        x[k + 1] = x[k] - kp * dt / gamma * x[k - delay] + kick * rng.normal(size=3)
    return x[delay:] + rng.normal(size=(n, 3)) * 0.6e-9


@pytest.mark.slow
def test_psd_fit_unchanged_by_fixed_point_storage(tmp_path):
    """The rounding adds white noise of variance q²/12 = 8e-24 m², 2.3e-5 of the camera
    noise variance (0.6 nm)²: fits may move by that fraction, and far less than their
    standard errors."""
    n = 8192
    x = _trapped(n, seed=3)[:, :1]
    fits = {}
    for name, quantize in (("fixed", True), ("float64", False)):
        with RunLog.create(tmp_path / f"{name}.h5", fields=["time", "position_measured"],
                           quantize=quantize) as log:
            log.extend(time=np.arange(n) / RATE, position_measured=np.repeat(x, 3, axis=1))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = RunLog.load(tmp_path / f"{name}.h5")
        fits[name] = fit_log_psd({"time": data.time, "position_measured":
                                  data.position_measured[:, :1]}, model="discrete",
                                 exposure=1.0)
    implied = QUANTA["position_measured"] ** 2 / 12 / 0.6e-9 ** 2
    a, b = fits["fixed"], fits["float64"]
    for attr in ("stiffness", "drag"):
        qa, qb = getattr(a, attr), getattr(b, attr)
        va, vb = float(np.ravel(qa.value)[0]), float(np.ravel(qb.value)[0])
        assert np.isfinite(vb) and va != vb          # the rounding is seen, ...
        assert abs(va / vb - 1) < implied, (attr, va / vb - 1)       # ... and is tiny
        assert abs(va - vb) < 1e-3 * float(np.ravel(qb.stderr)[0])


def test_pipeline_logs_leave_out_the_truth(tmp_path, fast_twin_config,
                                           controller_force_model):
    """Stages score the twin's truth in memory; their logs (maybe_log) do not store it,
    and the loop then writes every other field of a truth-reporting plant."""
    import magprobe as mp
    from magprobe.control.controllers import PController
    from magprobe.control.loop import run_loop
    from magprobe.experiments.common import maybe_log

    alloc = mp.OptimalAllocator(controller_force_model).tracker()
    with maybe_log(tmp_path, "trap", {"kp": 5e-6}, 0) as log:
        res = run_loop(mp.Twin(fast_twin_config, seed=0), PController(5e-6), alloc,
                       np.zeros(3), 0.05, log=log)
    data = RunLog.load(tmp_path / "trap.h5")
    assert res.has_truth and "position_true" not in data and len(data) == len(res)
    np.testing.assert_allclose(data.position_measured, res.position, rtol=0, atol=0.5e-11)
    np.testing.assert_allclose(data.current_commanded, res.inputs, rtol=0, atol=0.5e-4)


def _quantized(k, v):
    per = fxp.codes_per_unit(QUANTA[k])
    return fxp.decode(fxp.encode(v, per, "int64" if k == "time" else "int32"), per)


def _loop_like(n, seed=0):
    """_noisy_columns with a P controller's force (from the measured position) and a
    Hall voltage that follows the currents: what the linear predictors are for."""
    cols = _noisy_columns(n, seed)
    cols["position_desired"] = np.repeat([[12e-6, -3e-6, 0.0]], n, axis=0)
    cols["position_measured"] = cols["position_measured"] + cols["position_desired"]
    cols["force_desired"] = 1.2e-5 * (cols["position_desired"] - cols["position_measured"])
    return cols


def test_linear_predictors_decode_exactly_whatever_the_data(tmp_path):
    """Schema 3's linear predictors and zigzag residuals are exact: any values (NaN,
    ±inf, beyond the integer range, jumps) in the targets or their regressors, written
    in blocks of any size, read back as the values rounded to the step."""
    n = 3000
    cols = _loop_like(n, seed=4)
    rng = np.random.default_rng(5)
    for k in ("position_measured", "force_desired", "current_actual", "hall_voltage"):
        a = cols[k]
        idx = rng.integers(0, n, size=40)
        a[idx, rng.integers(0, a.shape[1], size=40)] = rng.choice(
            [np.nan, np.inf, -np.inf, 1e3, -1e3], size=40)
        a[1500:1510] += rng.normal(size=(10, a.shape[1])) * 1e-3 * np.abs(a).max()
    cols["position_measured"][2000:] += 5e-6                 # a jump of the regressor
    edges = [0, 1, 4, 41, 700, 1999, 2000, 2001, 2600, n]
    with RunLog.create(tmp_path / "lin.h5") as log:
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            log.extend(**{k: v[a:b] for k, v in cols.items()})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = RunLog.load(tmp_path / "lin.h5")
    assert data.attrs["schema_version"] == 3
    for k, v in cols.items():
        want = v if k == "flags" else _quantized(k, v)
        np.testing.assert_array_equal(data[k], want, err_msg=k)
    with h5py.File(tmp_path / "lin.h5") as f:
        assert json.loads(f["force_desired"].attrs["linear_predictor"])["regressors"] == [
            "position_measured", "position_desired"]
        assert f["hall_voltage"].attrs["zigzag"] and "predictor" not in f["hall_voltage"].attrs
        assert f[fxp.coef_name("hall_voltage")].shape == (len(edges) - 1, 2 + 7 * 6)


def test_layout_3_is_smaller_than_2_and_both_read(tmp_path):
    """The linear predictors shrink the fields they predict; a schema-2 log (written by
    the layout it had) still reads, to the same values."""
    n = 8000
    cols = _loop_like(n, seed=6)
    sizes, data = {}, {}
    for layout in (2, 3):
        p = tmp_path / f"v{layout}.h5"
        with RunLog.create(p, layout=layout) as log:
            for a in range(0, n, 2048):
                log.extend(**{k: v[a:a + 2048] for k, v in cols.items()})
        with h5py.File(p) as f:
            assert f.attrs["schema_version"] == layout
            sizes[layout] = {k: f[k].id.get_storage_size() / n for k in f}
            assert (fxp.coef_name("force_desired") in f) == (layout == 3)
        data[layout] = RunLog.load(p)
    for k in cols:
        np.testing.assert_array_equal(data[2][k], data[3][k], err_msg=k)
    v2, v3 = sizes[2], sizes[3]
    assert v3["force_desired"] < 0.25 * v2["force_desired"], (v2, v3)
    assert v3["hall_voltage"] < 0.8 * v2["hall_voltage"], (v2, v3)
    assert sum(v3.values()) < 0.8 * sum(v2.values()), (v2, v3)
    for bad in (1, 4, True, "3"):
        with pytest.raises(ValueError, match="layout"):
            RunLog.create(tmp_path / "bad.h5", layout=bad)


def test_a_side_table_cut_short_trims_the_rows_it_no_longer_covers(tmp_path):
    """A kill between writing a block's side-table row and its fields, or a damaged
    table: the reader keeps the rows the tables cover, or names the broken table."""
    n = 5000
    cols = _loop_like(n, seed=7)
    p = tmp_path / "t.h5"
    with RunLog.create(p) as log:
        for a in range(0, n, 2048):
            log.extend(**{k: v[a:a + 2048] for k, v in cols.items()})
    name = fxp.coef_name("hall_voltage")
    with h5py.File(p, "r+") as f:
        f[name].resize(2, axis=0)                        # the last block's row is gone
    data = RunLog.load(p)
    assert len(data) == 4096
    np.testing.assert_array_equal(data.hall_voltage, _quantized("hall_voltage",
                                                                cols["hall_voltage"][:4096]))
    with h5py.File(p, "r+") as f:
        f[name][0, 0] += 1                 # the first block no longer starts at row 0
    with pytest.raises(RunLogError, match="do not follow.*row 0 of 2"):
        RunLog.load(p)
    with h5py.File(p, "r+") as f:
        del f[name]
    with pytest.raises(RunLogError, match="missing or malformed"):
        RunLog.load(p)


def test_an_unfinished_last_side_table_row_drops_only_that_block(tmp_path):
    """The writer resizes a side table, writes its row, then the block's fields: a kill
    right after the resize leaves the table's last row zero.  Made here by hand after
    three complete blocks (600 rows): the reader keeps those 600 rows, exact, and warns;
    the same zero row before the table's last one is corruption and raises."""
    n, block = 600, 200
    cols = _loop_like(n, seed=3)
    p = tmp_path / "killed.h5"
    with RunLog.create(p) as log:
        for a in range(0, n, block):
            log.extend(**{k: v[a:a + block] for k, v in cols.items()})
    name = fxp.coef_name("hall_voltage")
    with h5py.File(p, "r+") as f:
        f.attrs["status"], f.attrs["complete"] = "running", False
        f[name].resize(4, axis=0)                        # resized, its row not written
        assert not f[name][3].any()
        # the table written before it got its row, and the kill came before the fields:
        # a block the fields do not hold, dropped the same way
        fd = f[fxp.coef_name("force_desired")]
        fd.resize(4, axis=0)
        fd[3] = np.r_[n, block, np.ones(fd.shape[1] - 2, np.int64)]
    with pytest.warns(RunLogWarning) as rec:
        data = RunLog.load(p)
    text = " | ".join(str(w.message) for w in rec)
    assert "'hall_voltage'" in text and "'force_desired'" in text, text
    assert "unfinished" in text and "read up to row 600" in text, text
    assert len(data) == n
    for k, v in cols.items():
        np.testing.assert_array_equal(data[k], v if k == "flags" else _quantized(k, v),
                                      err_msg=k)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                   # warn=False: silent, same rows
        assert len(RunLog.load(p, warn=False)) == n
    with h5py.File(p, "r+") as f:                        # a zero row in the middle
        f[name][1] = 0
    with pytest.raises(RunLogError, match="do not follow.*row 1 of 4"):
        RunLog.load(p, warn=False)


def test_a_log_written_by_schema_2_still_reads():
    """tests/data/runlog_schema2.h5 was written by the schema-2 writer (magprobe at
    4f98108) from _noisy_columns(240, seed=11), flags 3 every 50th row, in two blocks."""
    from pathlib import Path
    p = Path(__file__).parents[1] / "data" / "runlog_schema2.h5"
    cols = _noisy_columns(240, seed=11)
    cols["flags"][::50] = 3
    data = RunLog.load(p)
    assert data.attrs["schema_version"] == 2 and data.seed == 11 and data.complete
    for k, v in cols.items():
        np.testing.assert_array_equal(data[k], v if k == "flags" else _quantized(k, v),
                                      err_msg=k)
