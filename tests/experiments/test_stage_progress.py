"""The pipeline's per-stage bars: throttled worker messages, ETA recorded after the check
time and its error once the stage ends."""

from __future__ import annotations

import types

import pytest


def test_stage_bars_record_the_eta_and_its_error(monkeypatch):
    from magprobe.experiments import pipeline
    clock = {"t": 100.0}
    monkeypatch.setattr(pipeline, "time", types.SimpleNamespace(perf_counter=lambda: clock["t"]))
    monkeypatch.setitem(pipeline.STAGE_SIM_SECONDS, ("fake", False), 100.0)
    bars = pipeline.StageBars(quick=False, enabled=False)
    bars.update("fake", 0.0)
    clock["t"] += 30
    bars.update("fake", 20.0)                   # before the check time: nothing yet
    assert bars.eta_check == {}
    clock["t"] += 30
    bars.update("fake", 40.0)                   # 60 s, 40 %: ETA 90 s
    assert bars.eta_check["fake"] == {"at_s": 60.0, "sim_s": 40.0, "eta_s": 90.0}
    clock["t"] += 120                           # it took 120 s more: ETA 25 % short
    bars.done("fake")
    assert bars.eta_check["fake"]["actual_s"] == 120.0
    assert bars.eta_check["fake"]["error"] == pytest.approx(-0.25)
    assert bars.bars == {}


def test_progress_sink_throttles_and_flushes(monkeypatch):
    from magprobe.experiments import pipeline
    clock = {"t": 0.0}
    monkeypatch.setattr(pipeline, "time", types.SimpleNamespace(perf_counter=lambda: clock["t"]))
    sent = []
    sink = pipeline._progress_sink("s", sent.append)
    sink(1.0)
    clock["t"] = 1.0
    sink(2.0)
    sink(4.0)
    assert sent == [("s", 3.0)]
    sink.flush()
    assert sent[-1] == ("s", 7.0)
