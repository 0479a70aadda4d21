"""The twin gives the same bytes as before its refactor (a stored golden file)."""

import numpy as np
import pytest
from twin_golden_scenario import FIELDS, GOLDEN, cases, run_case

CASES = cases()


@pytest.mark.parametrize("name,cfg,faults", CASES, ids=[c[0] for c in CASES])
def test_measurements_bit_identical_to_golden(name, cfg, faults):
    stored = np.load(GOLDEN)
    got = run_case(cfg, faults)
    for field in FIELDS:
        np.testing.assert_array_equal(got[field], stored[f"{name}/{field}"],
                                      err_msg=f"{name}: {field}")
