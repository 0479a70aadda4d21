"""The twin gives the same bytes as before its refactor (a stored golden file)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "twin_golden_scenario", Path(__file__).with_name("twin_golden_scenario.py"))
_scenario = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_scenario)
FIELDS, GOLDEN, cases, run_case = (_scenario.FIELDS, _scenario.GOLDEN, _scenario.cases,
                                   _scenario.run_case)

CASES = cases()


@pytest.mark.parametrize("name,cfg,faults", CASES, ids=[c[0] for c in CASES])
def test_measurements_bit_identical_to_golden(name, cfg, faults):
    stored = np.load(GOLDEN)
    got = run_case(cfg, faults)
    for field in FIELDS:
        np.testing.assert_array_equal(got[field], stored[f"{name}/{field}"],
                                      err_msg=f"{name}: {field}")
