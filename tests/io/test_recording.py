"""read_recording: run logs and CSV, validation with clear errors, the file untouched."""

import hashlib

import numpy as np
import pytest

import magprobe as mp
from magprobe.io.recording import csv_columns, write_recording_csv
from magprobe.schema import Flags


def _arrays(n=400, rate=200.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    p = 1e-6 * np.column_stack([np.sin(t), np.cos(t), 0.1 * t])
    cur = rng.uniform(-1, 1, (n, 6))
    hv = rng.uniform(-0.5, 0.5, (n, 6))
    temp = np.full(n, 295.0)
    return t, p, cur, hv, temp


def _write_csv(path, cols, table):
    with open(path, "w") as fh:
        fh.write("# a comment line\n")
        fh.write(",".join(cols) + "\n")
        for row in table:
            fh.write(",".join(repr(float(x)) for x in row) + "\n")
    return path


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_csv_round_trip_all_columns(tmp_path):
    t, p, cur, hv, temp = _arrays()
    rec = mp.Recording.from_arrays(t, p, cur, hv, temp)
    path = tmp_path / "run.csv"
    write_recording_csv(rec, path)
    before = _digest(path)
    back = mp.read_recording(path, n_poles=6)
    assert _digest(path) == before                      # never modifies the file
    np.testing.assert_array_equal(back.position, p)
    np.testing.assert_array_equal(back.currents, cur)
    np.testing.assert_array_equal(back.hall_voltages, hv)
    np.testing.assert_array_equal(back.temperature, temp)
    assert back.rate == pytest.approx(200.0)
    assert back.n_poles == 6 and back.nan_ranges == () and back.gaps == ()
    assert "400 samples" in back.summary()


def test_csv_minimal_columns_and_column_names(tmp_path):
    t, p, cur, *_ = _arrays()
    cols = csv_columns(6, hall=False)
    assert cols[:5] == ["time_s", "x_m", "y_m", "z_m", "I1_A"] and cols[-1] == "I6_A"
    path = _write_csv(tmp_path / "m.csv", cols, np.column_stack([t, p, cur]))
    rec = mp.read_recording(path)
    assert rec.hall_voltages is None and rec.temperature is None


@pytest.mark.parametrize("drop, match", [("y_m", "missing columns"), ("I3_A", "I1_A..I5_A"),
                                         ("VH2_V", "VH1_V..VH6_V")])
def test_missing_columns(tmp_path, drop, match):
    t, p, cur, hv, _ = _arrays()
    cols = csv_columns(6, hall=True)
    table = np.column_stack([t, p, cur, hv])
    keep = [i for i, c in enumerate(cols) if c != drop]
    path = _write_csv(tmp_path / "bad.csv", [cols[i] for i in keep], table[:, keep])
    with pytest.raises(ValueError, match=match):
        mp.read_recording(path)


def test_unknown_column_and_wrong_pole_count(tmp_path):
    t, p, cur, *_ = _arrays()
    path = _write_csv(tmp_path / "x.csv", csv_columns(6, hall=False) + ["x_um"],
                      np.column_stack([t, p, cur, p[:, 0]]))
    with pytest.raises(ValueError, match="unexpected columns"):
        mp.read_recording(path)
    path = _write_csv(tmp_path / "four.csv", csv_columns(4, hall=False),
                      np.column_stack([t, p, cur[:, :4]]))
    with pytest.raises(ValueError, match="expected 6 current columns"):
        mp.read_recording(path, n_poles=6)
    assert mp.read_recording(path).n_poles == 4


def test_non_monotonic_time_nan_burst_and_irregular_sampling():
    t, p, cur, *_ = _arrays()
    t2 = t.copy()
    t2[50] = t2[48]
    with pytest.raises(ValueError, match="strictly increasing"):
        mp.Recording.from_arrays(t2, p, cur)
    p2 = p.copy()
    p2[100:130] = np.nan
    with pytest.raises(ValueError, match=r"NaN burst of 30 samples at indices \[100, 130\)"):
        mp.Recording.from_arrays(t, p2, cur)
    t3 = t.copy()
    t3[200:] += 0.2 / 200.0
    with pytest.raises(ValueError, match="uniform sampling step"):
        mp.Recording.from_arrays(t3, p, cur)


def test_short_nan_runs_and_gaps_are_reported():
    t, p, cur, *_ = _arrays()
    p2 = p.copy()
    p2[10] = np.nan
    p2[20:23] = np.nan
    t2 = t.copy()
    t2[300:] += 1.0                       # one second without samples
    rec = mp.Recording.from_arrays(t2, p2, cur)
    assert rec.nan_ranges == ((10, 11), (20, 23))
    assert rec.nan_samples == 4
    assert rec.gaps[0][0] == 299 and rec.gaps[0][1] == pytest.approx(1.005)
    assert rec.nan_time_ranges()[1] == (pytest.approx(t[20]), pytest.approx(t[22]))


@pytest.mark.parametrize("scale, field, match", [(1e6, "position", "µm|wrong unit"),
                                                 (1e3, "currents", "wrong unit")])
def test_units_are_checked(scale, field, match):
    t, p, cur, *_ = _arrays()
    kw = {"position": p, "currents": cur}
    kw[field] = kw[field] * scale
    with pytest.raises(ValueError, match=match):
        mp.Recording.from_arrays(t, kw["position"], kw["currents"])
    with pytest.raises(ValueError, match="°C"):
        mp.Recording.from_arrays(t, p, cur, temperature=np.full(t.size, 22.0))


def test_run_log_hdf5_and_its_csv_form(tmp_path):
    t, p, cur, hv, _ = _arrays(n=50)
    flags = np.zeros(50, dtype=np.int32)
    flags[7] = int(Flags.FRAME_DROPPED)
    path = tmp_path / "log.h5"
    with mp.RunLog.create(path) as log:
        log.extend(time=t, position_measured=p, position_true=p, position_desired=p,
                   force_desired=0 * p, current_commanded=cur, current_actual=cur,
                   hall_voltage=hv, flags=flags)
    before = _digest(path)
    rec = mp.read_recording(path)
    assert _digest(path) == before
    assert rec.nan_ranges == ((7, 8),)            # the dropped frame's repeated position
    np.testing.assert_allclose(rec.currents, cur, rtol=0, atol=0.5e-4)  # 1e-4 A steps
    csv_path = tmp_path / "log.csv"
    mp.RunLog.load(path).to_csv(csv_path)
    rec2 = mp.read_recording(csv_path)
    np.testing.assert_array_equal(rec2.hall_voltages, mp.RunLog.load(path).hall_voltage)
    np.testing.assert_allclose(rec2.hall_voltages, hv, rtol=0, atol=1e-5)    # 2e-5 V steps
    assert rec2.attrs["format"] == "runlog"


def test_bad_sources(tmp_path):
    with pytest.raises(FileNotFoundError):
        mp.read_recording(tmp_path / "none.csv")
    with pytest.raises(TypeError, match="source"):
        mp.read_recording(3.0)


def test_all_nan_hall_channel_counts_as_absent():
    t, p, cur, hv, _ = _arrays()
    rec = mp.Recording.from_arrays(t, p, cur, np.full_like(hv, np.nan))
    assert rec.hall_voltages is None and rec.nan_ranges == ()
