"""The twin gives the same bytes as before its refactor (a stored golden file).

Bit for bit, except where a value passes through LAPACK: the Hall drive's currents in
fast mode go through T_I⁻¹ (``numpy.linalg.inv``), whose last bits depend on the BLAS /
LAPACK build numpy ships with (a numpy 2.4.6 wheel moved 6–31 of 450 current samples by
1–4 ulp; nothing else).  Those are compared in units in the last place (≤ 8 ulp); that
the twin itself is deterministic — the same seed gives the same bytes in one environment —
is checked separately by running a case twice.
"""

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

#: Fields computed through a LAPACK factorization (see the module docstring) → the
#: largest difference from the golden file accepted, in units in the last place; only
#: in the fast-mode cases and from the first Hall-drive row on (the scenario drives
#: currents for its first HALL_START rows); everything else is compared bit for bit.
LAPACK_ULP = {"currents": 8}
HALL_START = 40


@pytest.mark.parametrize("name,cfg,faults", CASES, ids=[c[0] for c in CASES])
def test_measurements_match_golden(name, cfg, faults):
    stored = np.load(GOLDEN)
    got = run_case(cfg, faults)
    for field in FIELDS:
        want = stored[f"{name}/{field}"]
        if field in LAPACK_ULP and cfg.mode == "fast":
            g, w = np.asarray(got[field]), want
            np.testing.assert_array_equal(g[:HALL_START], w[:HALL_START],
                                          err_msg=f"{name}: {field} (current drive)")
            # Hall drive: same NaN pattern, then at most LAPACK_ULP ulp apart
            g, w = g[HALL_START:], w[HALL_START:]
            np.testing.assert_array_equal(np.isnan(g), np.isnan(w),
                                          err_msg=f"{name}: {field} (NaN pattern)")
            ok = ~np.isnan(w)
            np.testing.assert_array_max_ulp(g[ok], w[ok], maxulp=LAPACK_ULP[field])
        else:
            np.testing.assert_array_equal(got[field], want, err_msg=f"{name}: {field}")


@pytest.mark.parametrize("index", [0, 3])
def test_same_seed_same_bytes(index):
    name, cfg, faults = CASES[index]
    a, b = run_case(cfg, faults), run_case(cfg, faults)
    for field in FIELDS:
        assert np.asarray(a[field]).tobytes() == np.asarray(b[field]).tobytes(), \
            f"{name}: {field} differs between two runs with the same seed"
