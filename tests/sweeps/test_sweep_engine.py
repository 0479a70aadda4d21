"""mp.sweep: grids, per-point seeding, batching, stores, resume, serial vs Dask."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import pytest

import magprobe as mp
from magprobe.sweeps import make_grid, open_sweep, point_rng
from magprobe.sweeps.engine import batch_size
from magprobe.sweeps.store import fn_identity

GRID = {"a": [0.5, 1.0, 2.0], "b": [1, 2, 3, 4], "c": ["u", "v"]}


def noisy(point, rng):
    """Outputs that depend on the point and on its random stream."""
    x = rng.normal(size=4) * point["a"] + point["b"]
    return {"mean": float(np.mean(x)), "x": x, "count": int(rng.integers(0, 100)),
            "flag": point["c"] == "u" and bool(x[0] > point["b"])}


@dataclass(frozen=True)
class FailAt:
    """Raises at flat point index ``at`` (an interrupted run of ``noisy``)."""

    at: int

    def sweep_identity(self):              # the computation it stands for: noisy's
        return fn_identity(noisy)

    def __call__(self, point, rng):
        out = noisy(point, rng)
        if (GRID["a"].index(point["a"]) * 8 + GRID["b"].index(point["b"]) * 2
                + GRID["c"].index(point["c"])) == self.at:
            raise RuntimeError("interrupted")
        return out


def _bytes(result):
    return {k: v.tobytes() for k, v in result.outputs.items()}


def _store_bytes(path):
    ds = open_sweep(path)
    try:
        return {k: np.asarray(ds[k].values).tobytes() for k in ds.data_vars}, \
            {k: np.asarray(ds[k].values).tolist() for k in ds.coords}
    finally:
        ds.close()


def test_point_stream_is_the_spawned_child():
    children = np.random.SeedSequence(7).spawn(5)
    for i, ss in enumerate(children):
        assert point_rng(7, i).random(3).tobytes() == np.random.default_rng(ss).random(3).tobytes()
    assert point_rng(7, 1).random() != point_rng(7, 2).random()
    assert point_rng(7, 1).random() != point_rng(8, 1).random()


def test_grid_product_order_and_list_grid():
    g = make_grid(GRID)
    assert g.size == 24 and g.shape == (3, 4, 2) and g.dims == ("a", "b", "c")
    assert g.points[0] == {"a": 0.5, "b": 1, "c": "u"}
    assert g.points[1] == {"a": 0.5, "b": 1, "c": "v"}        # last key fastest
    assert g.index(9) == (1, 0, 1)
    lg = make_grid([{"k": 1.0, "m": "x"}, {"k": 2.0, "m": "y"}])
    assert lg.dims == ("point",) and lg.size == 2


@pytest.mark.parametrize("grid, exc, match", [
    ({}, ValueError, "empty"),
    ([], ValueError, "empty"),
    ({"a": []}, ValueError, "at least one value"),
    ({"a": 3}, TypeError, "list of values"),
    ({"a": "abc"}, TypeError, "list of values"),
    ({"a": [1, 1]}, ValueError, "distinct"),
    ({"a": [[1, 2]]}, TypeError, "numbers, bools or strings"),
    ({"a": [float("nan")]}, ValueError, "finite"),
    ({1: [1]}, TypeError, "identifiers"),
    ([{"a": 1}, {"b": 2}], ValueError, "expected the parameters"),
    ([1, 2], TypeError, "dict of parameters"),
    ("a", TypeError, "dict of value lists"),
])
def test_bad_grids(grid, exc, match):
    with pytest.raises(exc, match=match):
        mp.sweep(noisy, grid, backend="serial", progress=False)


def test_bad_arguments():
    with pytest.raises(TypeError, match="fn"):
        mp.sweep(3, GRID, backend="serial")
    with pytest.raises(ValueError, match="backend"):
        mp.sweep(noisy, GRID, backend="threads")
    with pytest.raises(TypeError, match="seed"):
        mp.sweep(noisy, GRID, backend="serial", seed=1.5)
    with pytest.raises(ValueError, match="workers"):
        mp.sweep(noisy, GRID, backend="serial", workers=2)
    with pytest.raises(ValueError, match="batch"):
        mp.sweep(noisy, GRID, backend="serial", batch=0)
    with pytest.raises(TypeError, match="dict of outputs"):
        mp.sweep(lambda p, r: 1.0, GRID, backend="serial", progress=False)
    with pytest.raises(ValueError, match="shape"):
        mp.sweep(lambda p, r: {"y": np.zeros(p["b"])}, GRID, backend="serial",
                 progress=False)


def test_records_in_grid_order_and_xarray():
    res = mp.sweep(noisy, GRID, backend="serial", seed=3, progress=False)
    recs = res.records
    assert [(r["a"], r["b"], r["c"]) for r in recs] == [
        (p["a"], p["b"], p["c"]) for p in make_grid(GRID).points]
    # each record is fn at that point with its own stream
    for i in (0, 7, 23):
        ref = noisy(make_grid(GRID).points[i], point_rng(3, i))
        assert recs[i]["x"].tobytes() == ref["x"].tobytes()
        assert recs[i]["count"] == ref["count"]
    ds = res.to_xarray()
    assert ds["x"].dims == ("a", "b", "c", "x_0")
    assert ds["mean"].sel(a=1.0, b=3, c="v").item() == recs[make_grid(GRID).points.index(
        {"a": 1.0, "b": 3, "c": "v"})]["mean"]
    assert ds["flag"].dtype == bool and ds["count"].dtype == np.int64


def test_batching_does_not_change_results():
    ref = _bytes(mp.sweep(noisy, GRID, backend="serial", seed=5, progress=False))
    for batch in (1, 5, 24):
        assert _bytes(mp.sweep(noisy, GRID, backend="serial", seed=5, batch=batch,
                               progress=False)) == ref
    other = _bytes(mp.sweep(noisy, GRID, backend="serial", seed=6, progress=False))
    assert other["x"] != ref["x"]


def test_batch_size_rule():
    assert batch_size(2.0, 100, 2) == 1                  # slow points: one per task
    assert batch_size(0.2, 100, 2) == 5                  # up to ~1 s per task
    assert batch_size(1e-3, 10_000, 2) == 1000           # capped at ~1 s per task
    assert batch_size(1e-3, 400, 2) == 100               # >= 0.1 s per task
    assert batch_size(1e-4, 400, 2) == 1000              # >= 0.1 s wins over balance


def test_store_is_xarray_readable_and_resumes(tmp_path):
    full = tmp_path / "full.h5"
    ref = mp.sweep(noisy, GRID, backend="serial", store=full, seed=2, progress=False)
    part = tmp_path / "part.h5"
    with pytest.raises(RuntimeError, match="interrupted"):
        mp.sweep(FailAt(13), GRID, backend="serial", store=part, seed=2, batch=1,
                 progress=False)
    ds = open_sweep(part)
    done = np.asarray(ds["_done"].values).reshape(-1)
    ds.close()
    assert done[:13].all() and not done[13:].any()        # finished points kept
    again = mp.sweep(noisy, GRID, backend="serial", store=part, seed=2, progress=False)
    assert again.timing["skipped"] == 13 and again.timing["computed"] == 11
    assert _store_bytes(part) == _store_bytes(full)
    assert _bytes(again) == _bytes(ref)
    # max_points stops early; the rest comes on the next call
    mp_store = tmp_path / "maxp.h5"
    first = mp.sweep(noisy, GRID, backend="serial", store=mp_store, seed=2, max_points=10,
                     progress=False)
    assert first.done.sum() == 10 and not first.complete and len(first.records) == 10
    mp.sweep(noisy, GRID, backend="serial", store=mp_store, seed=2, progress=False)
    assert _store_bytes(mp_store) == _store_bytes(full)


def test_store_of_another_sweep_is_refused(tmp_path):
    path = tmp_path / "s.h5"
    mp.sweep(noisy, GRID, backend="serial", store=path, seed=2, progress=False)
    with pytest.raises(ValueError, match="different sweep"):
        mp.sweep(noisy, GRID, backend="serial", store=path, seed=3, progress=False)
    with pytest.raises(ValueError, match="different sweep"):
        mp.sweep(noisy, {**GRID, "b": [1, 2]}, backend="serial", store=path, seed=2,
                 progress=False)
    with pytest.raises(ValueError, match=r"different sweep \(study .*noisy there"):
        mp.sweep(lambda p, r: noisy(p, r), GRID, backend="serial", store=path, seed=2,
                 progress=False)
    with pytest.raises(ValueError, match=r"different sweep \(study .*noisy there"):
        mp.sweep(Scaled(1.0), GRID, backend="serial", store=path, seed=2, progress=False)


@dataclass(frozen=True)
class Scaled:
    """``noisy`` with its mean scaled (a study with an option)."""

    k: float
    label: str = "a"

    def __call__(self, point, rng):
        out = noisy(point, rng)
        return {**out, "mean": out["mean"] * self.k}


def test_store_of_other_study_options_is_refused(tmp_path):
    """A store records the study's options: resuming with others is refused (it would
    mix two computations); an equal instance resumes, and a changed calibration file
    (an option naming a file) counts as another option."""
    path = tmp_path / "s.h5"
    mp.sweep(Scaled(2.0), GRID, backend="serial", store=path, seed=2, max_points=5,
             progress=False)
    with pytest.raises(ValueError, match=r"study options k \(2.0 there, 3.0 here\)"):
        mp.sweep(Scaled(3.0), GRID, backend="serial", store=path, seed=2, progress=False)
    again = mp.sweep(Scaled(2.0), GRID, backend="serial", store=path, seed=2,
                     progress=False)
    assert again.timing["skipped"] == 5 and again.complete
    cal = tmp_path / "cal.json"
    cal.write_text("{}")
    fpath = tmp_path / "f.h5"
    mp.sweep(Scaled(1.0, label=str(cal)), GRID, backend="serial", store=fpath, seed=2,
             max_points=3, progress=False)
    cal.write_text('{"changed": 1}')
    with pytest.raises(ValueError, match="study options label"):
        mp.sweep(Scaled(1.0, label=str(cal)), GRID, backend="serial", store=fpath, seed=2,
                 progress=False)


def test_stability_map_store_remembers_its_settings(tmp_path):
    """The defect: a settings="nominal" store resumed with "psd" mixed the two."""
    from magprobe.sweeps.studies import StabilityMap
    grid = {"kp_fraction": [0.5], "delay_samples": [1], "camera_rate": [400.0]}
    path = tmp_path / "map.h5"
    with pytest.raises(ValueError, match="no point computed"):   # creates the store only
        mp.sweep(StabilityMap(settings="nominal"), grid, backend="serial", store=path,
                 max_points=0, progress=False)
    with pytest.raises(ValueError, match=r"study options settings \(\"nominal\" there, "
                                         r"\"psd\" here\)"):
        mp.sweep(StabilityMap(settings="psd"), grid, backend="serial", store=path,
                 max_points=0, progress=False)


def test_list_grid_store(tmp_path):
    grid = [{"a": 1.0, "b": 2, "c": "u"}, {"a": 0.5, "b": 4, "c": "v"}]
    res = mp.sweep(noisy, grid, backend="serial", store=tmp_path / "l.h5", progress=False)
    ds = open_sweep(tmp_path / "l.h5")
    assert ds["x"].dims == ("point", "x_0") and ds["c"].values.tolist() == ["u", "v"]
    assert np.asarray(ds["x"].values).tobytes() == res.outputs["x"].tobytes()
    ds.close()


def test_two_worker_local_cluster_gives_the_serial_bytes(tmp_path, capsys):
    """Default suite: a 2-worker in-process LocalCluster reached by address= (cheap to
    start); the process-based cluster that ``workers=`` builds is the slow test below."""
    from dask.distributed import LocalCluster
    ser = mp.sweep(noisy, GRID, backend="serial", store=tmp_path / "ser.h5", seed=11,
                   progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        par = mp.sweep(noisy, GRID, address=cluster.scheduler_address, batch=3,
                       store=tmp_path / "par.h5", seed=11, progress=False)
    assert par.timing["workers"] == 2 and par.timing["tasks"] == 1 + 8
    assert _bytes(par) == _bytes(ser)
    assert _store_bytes(tmp_path / "par.h5") == _store_bytes(tmp_path / "ser.h5")
    assert "dask dashboard: http" in capsys.readouterr().err


@pytest.mark.slow
def test_two_worker_process_cluster_gives_the_serial_bytes(tmp_path):
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # workers can't import tests
    ser = mp.sweep(noisy, GRID, backend="serial", store=tmp_path / "ser.h5", seed=11,
                   progress=False)
    par = mp.sweep(noisy, GRID, backend="dask", workers=2, store=tmp_path / "par.h5",
                   seed=11, progress=False)
    assert par.timing["workers"] == 2
    assert _bytes(par) == _bytes(ser)
    assert _store_bytes(tmp_path / "par.h5") == _store_bytes(tmp_path / "ser.h5")


def _clash(point, rng):
    return {"a": 1.0}


def test_output_named_like_a_grid_key_is_refused(tmp_path):
    with pytest.raises(ValueError, match="apart from the grid keys"):
        mp.sweep(_clash, {"a": [1, 2]}, backend="serial", store=tmp_path / "c.h5",
                 progress=False)


def test_store_flush_is_throttled_and_close_writes_everything(tmp_path, monkeypatch):
    from magprobe.sweeps import store
    monkeypatch.setattr(store, "FLUSH_SECONDS", 1e9)          # no flush but the last
    path = tmp_path / "t.h5"
    res = mp.sweep(noisy, GRID, backend="serial", store=path, seed=2, batch=1,
                   progress=False)
    ds = open_sweep(path)
    assert np.asarray(ds["_done"].values).all()
    np.testing.assert_array_equal(np.asarray(ds["x"].values).reshape(res.outputs["x"].shape),
                                  res.outputs["x"])
    ds.close()


def test_identity_of_partials_and_objects_without_json():
    """A functools.partial is its function plus what is bound (two partials that bind
    different values are two studies); an option without a JSON form enters by its
    repr without the memory address (the same in another process)."""
    import functools
    a, b = functools.partial(noisy, scale=1.0), functools.partial(noisy, scale=2.0)
    assert fn_identity(a) != fn_identity(b)
    assert fn_identity(a) == fn_identity(functools.partial(noisy, scale=1.0))
    assert fn_identity(a)["fn"] == fn_identity(noisy)

    class Opaque:
        pass

    @dataclass
    class Study:
        thing: object

        def __call__(self, point, rng):
            return {}

    ident = fn_identity(Study(Opaque()))
    assert "0x" not in str(ident) and ident == fn_identity(Study(Opaque()))
