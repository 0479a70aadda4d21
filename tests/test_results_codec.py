"""The one JSON codec and the result base shared by fits and allocation results."""

import json
import math

import numpy as np
import pytest

from magprobe.allocation import AllocationResult
from magprobe.calibration import PSDFit
from magprobe.calibration.fieldmap import FieldMapFit
from magprobe.report.html import write_metrics
from magprobe.results import FitResult, Quantity, to_jsonable


def test_to_jsonable_numpy_nested_and_nonfinite():
    obj = {"a": np.float64(1.5), "b": np.arange(3), "c": [np.nan, np.float32(np.inf)],
           "q": Quantity(np.array([1.0, 2.0]), np.array([0.1, 0.2]), "N/m")}
    out = to_jsonable(obj)
    assert out["a"] == 1.5 and out["b"] == [0, 1, 2] and math.isnan(out["c"][0])
    assert out["q"] == {"value": [1.0, 2.0], "stderr": [0.1, 0.2], "unit": "N/m"}
    strict = to_jsonable(obj, nan_as_none=True)
    assert strict["c"] == [None, None]
    json.loads(json.dumps(strict, allow_nan=False))      # strict JSON
    with pytest.raises(TypeError, match=r"value\['x'\]"):
        to_jsonable({"x": object()})


def test_metrics_json_writes_null_for_nan(tmp_path):
    path = write_metrics(tmp_path, {"k": {"value": [1.0, np.float64(np.nan)], "unit": "m"}})
    assert json.loads(path.read_text()) == {"k": {"unit": "m", "value": [1.0, None]}}


@pytest.mark.parametrize("cls", [PSDFit, FieldMapFit, AllocationResult])
def test_results_share_the_base(cls):
    assert issubclass(cls, FitResult)
    for name in ("report", "to_dict", "to_json", "plot"):
        assert callable(getattr(cls, name))


def test_allocation_result_json_roundtrip(tmp_path):
    from magprobe.allocation import OptimalAllocator
    from magprobe.experiments.common import controller_model
    res = OptimalAllocator(controller_model()).solve(np.zeros((2, 3)), [[1e-12, 0, 0],
                                                                         [0, 0, 2e-12]],
                                                     full_output=True)
    text = res.to_json(tmp_path / "alloc.json")
    back = json.loads((tmp_path / "alloc.json").read_text())
    assert back == json.loads(text) == res.summary()
    assert back["n"] == 2 and back["max_force_error"] < 1e-9
