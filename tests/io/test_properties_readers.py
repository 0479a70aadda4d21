"""Property-based tests of the readers (hypothesis): damaged HDF5 logs and arbitrary CSV
text give a RunData with finite, non-decreasing time, or a ValueError (RunLogError)
naming the file — never another exception, never a hang."""

import os
import warnings

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from magprobe.io import RunLog, load_csv


def _log_bytes(tmp_path_factory=None):
    import tempfile
    d = tempfile.mkdtemp()
    path = os.path.join(d, "base.h5")
    n = 2000
    rng = np.random.default_rng(1)
    with RunLog.create(path, attrs={"rate": 1606.0}, seed=2, chunk_rows=256) as log:
        log.extend(time=np.arange(n) / 1606.0, position_measured=rng.normal(size=(n, 3)),
                   position_true=rng.normal(size=(n, 3)), position_desired=np.zeros((n, 3)),
                   force_desired=np.zeros((n, 3)), current_commanded=np.zeros((n, 6)),
                   current_actual=np.zeros((n, 6)), hall_voltage=np.zeros((n, 6)))
    with open(path, "rb") as fh:
        return fh.read()


BASE = _log_bytes()


def load_or_reject(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            data = RunLog.load(path)
        except ValueError as exc:          # RunLogError included
            assert os.fspath(path) in str(exc) or "path" in str(exc), str(exc)
            return None
    t = np.asarray(data["time"], dtype=float)
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0)
    return data


@given(cut=st.integers(0, len(BASE)),
       edits=st.lists(st.tuples(st.integers(0, len(BASE) - 1), st.binary(min_size=1,
                                                                          max_size=512)),
                      max_size=3))
def test_damaged_hdf5(tmp_path_factory, cut, edits):
    raw = bytearray(BASE)
    for off, blob in edits:
        raw[off:off + len(blob)] = blob
    raw = bytes(raw[:len(BASE)])[:cut] if cut < len(BASE) else bytes(raw[:len(BASE)])
    path = tmp_path_factory.mktemp("h5") / "x.h5"
    path.write_bytes(raw)
    load_or_reject(path)


CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                  st.integers(-10, 10).map(str), st.text(max_size=4), st.just(""))


@given(header=st.lists(st.sampled_from(["time", "flags", "position_measured_0",
                                        "position_measured_1", "x", "x_0", "x_2", ""]),
                       min_size=0, max_size=4),
       rows=st.lists(st.lists(CELLS, min_size=0, max_size=5), max_size=6),
       comment=st.sampled_from(["", "# units: {}\n", "# attrs: {bad json\n",
                                "# units: {\"time\": \"s\"}\n"]))
def test_arbitrary_csv(tmp_path_factory, header, rows, comment):
    path = tmp_path_factory.mktemp("csv") / "x.csv"
    path.write_text(comment + ",".join(header) + "\n" + "\n".join(",".join(r) for r in rows))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            data = load_csv(path)
        except ValueError as exc:
            assert str(path) in str(exc), str(exc)
            return
    t = data["time"]
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) >= 0)
