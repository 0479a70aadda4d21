"""`magprobe run --quick` gives the same headline numbers as before issue 8 (seed 0).

``tests/data/metrics_quick_seed0_before_issue8.json`` is the ``metrics.json`` of
``magprobe run --quick`` (seed 0) on main before the issue-8 redesign.  The redesign
moves code, so the same seed must give the same numbers: values are compared with a
relative tolerance of 1e-9 (identical is expected; the tolerance only forgives the
last bits of a reordered floating-point sum), booleans and strings exactly.

The stage-level part of this check (the trapping, psd and hall stages at quick size
against the same file) passed when the redesign was merged (merge commit 473a9d2 of branch
``arch``).  Issue 10 then changed those numbers on purpose: the main job became
truth-blind (gains and models from the calibration stage instead of the twin's
configuration) and the twin's true Hall gains became the seed's recalibrated ones, so
the stored stage numbers no longer describe today's default run.  What stays pinned:
the model/allocation keys here, and the twin's measurements byte for byte
(``tests/twin/test_twin_golden.py``).

Issue 12 (item 7) then set the nominal bead's Langevin slope to the value the
dissertation prints, a = 227.8125 1/T instead of the rounded 227.8 the stored file was
made with.  The linear bead's force is F = (m_s a / 3) ∇|B|²/2, so the stored model
forces scale by exactly 227.8125/227.8 and the minimum-norm inputs (u ∝ √(F/(m_s a)))
by √(227.8/227.8125); the comparison applies these factors (``SCALE``) and keeps the
1e-9 tolerance.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from magprobe.experiments.pipeline import RunContext, model_metrics

BEFORE = json.loads((Path(__file__).parent / "data" / "metrics_quick_seed0_before_issue8.json")
                    .read_text(encoding="utf-8"))
RTOL = 1e-9
#: The units that replaced an empty unit (issue 13).
UNIT_FOR_EMPTY = ("1", "bool", "text")
#: Langevin slope of the nominal bead when the stored file was made, and now (1/T).
A_STORED, A_NOW = 227.8, 227.8125
#: Exact factor by which the slope change moves a stored value (linear bead).
SCALE = {"model.Fx_pN_coil1_1A": A_NOW / A_STORED,
         "allocation.norm_A_10pN_x": math.sqrt(A_STORED / A_NOW),
         "allocation.norm_A_10pN_111": math.sqrt(A_STORED / A_NOW)}


def assert_same(key, got, want):
    """Compare nested values of a metric: numbers to RTOL, the rest exactly."""
    if isinstance(want, (list, tuple)):
        assert isinstance(got, (list, tuple)) and len(got) == len(want), (key, got, want)
        for g, w in zip(got, want, strict=True):
            assert_same(key, g, w)
    elif isinstance(want, bool) or want is None or isinstance(want, str):
        assert got == want, (key, got, want)
    else:
        assert isinstance(got, (int, float, np.number)), (key, got)
        assert math.isclose(float(got), float(want), rel_tol=RTOL, abs_tol=0.0), \
            f"{key}: {got!r} != {want!r} (rel. tol. {RTOL})"


def compare(metrics, keys):
    for key in keys:
        assert key in BEFORE, f"{key} is not in the stored metrics"
        assert key in metrics, f"{key} is no longer reported"
        for part in ("value", "true", "unit"):
            if part in BEFORE[key]:
                want = BEFORE[key][part]
                if part == "unit" and want == "":
                    # issue 13: every metric carries a unit ("1" dimensionless, "bool")
                    assert metrics[key][part] in UNIT_FOR_EMPTY, (key, metrics[key][part])
                    continue
                if part == "value" and key in SCALE:
                    want = want * SCALE[key]
                assert_same(f"{key}.{part}", metrics[key][part], want)


def test_compare_helper_detects_a_change():
    with pytest.raises(AssertionError):
        assert_same("k", [1.0, 2.0 * (1 + 1e-8)], [1.0, 2.0])
    with pytest.raises(AssertionError):
        assert_same("k", True, None)
    assert_same("k", [1.0, 2.0 * (1 + 1e-12)], [1.0, 2.0])


def test_scale_uses_the_beads_slope():
    from magprobe.bead import Bead
    assert Bead.m450().langevin_a == A_NOW != A_STORED


def test_model_and_allocation_numbers_unchanged(tmp_path):
    metrics, _ = model_metrics(RunContext(out=str(tmp_path), quick=True, seed=0,
                                          progress=False))
    compare(metrics, ["model.absB_G_coil1_1A", "model.Fx_pN_coil1_1A",
                      "allocation.norm_A_10pN_x", "allocation.norm_A_10pN_111"])
