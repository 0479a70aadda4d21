"""Numbers formatted for people in the report and the CLI; every metric with a unit and a
seed value or a reason."""

from __future__ import annotations

import numpy as np
import pytest

from magprobe.experiments.pipeline import NOT_IN_SEED, _fill_units_and_seed_notes, _m
from magprobe.report.html import format_number, format_quantity, write_report


@pytest.mark.parametrize("value, text", [
    (0.013177140979232727, "0.0132"), (3.71e-8, "3.71×10⁻⁸"), (57.82, "57.8"),
    (1606, "1606"), (12.0, "12"), (0.0, "0"), (True, "yes"), (None, "—"),
    ([33.0, 32.94, 25.2], "(33, 32.9, 25.2)"), (np.float64(2.5e5), "2.5×10⁵"),
    ({"kalman": 0.12345}, "kalman: 0.123"), (float("nan"), "NaN"), (-1.5e-4, "-1.5×10⁻⁴"),
])
def test_format_number(value, text):
    assert format_number(value) == text


def test_format_quantity_appends_the_unit_but_not_for_dimensionless():
    assert format_quantity(2.9e-3, "s") == "0.0029 s"
    assert format_quantity(0.5, "1") == "0.5"
    assert format_quantity(None, "nm") == "—"


def test_fill_gives_every_metric_a_unit_and_a_seed_or_a_reason():
    m = _fill_units_and_seed_notes({"a": _m(1.0, ""), "b": _m(2.0, "nm", seed=3.0),
                                    "c": _m(1.0, "A", seed_note="twin-only")})
    assert m["a"] == {"value": 1.0, "unit": "1", "seed_note": NOT_IN_SEED}
    assert "seed_note" not in m["b"] and m["c"]["seed_note"] == "twin-only"


def test_report_table_shows_formatted_numbers_and_the_seed_note(tmp_path):
    metrics = {"psd.max_relative_error": _m(0.013177140979232727, "1", seed_note="twin-only"),
               "x.std": _m([33.012, 1.0], "nm", seed=[57.82, 43.81], stderr=[0.5, 0.25])}
    text = write_report(tmp_path, "t", metrics, [], definitions={"std": "defined"}) \
        .read_text(encoding="utf-8")
    assert "0.0132" in text and "0.013177" not in text
    assert "<i>twin-only</i>" in text and "(33, 1) ± (0.5, 0.25)" in text
    assert "(57.8, 43.8)" in text and "<dt>std</dt><dd>defined</dd>" in text
