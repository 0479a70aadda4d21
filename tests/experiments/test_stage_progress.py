"""The pipeline's per-stage bars: throttled worker messages, ETA recorded after the check
time and its error once the stage ends."""

from __future__ import annotations

import json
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


def _sim_stage(ctx):
    from magprobe import progress
    for _ in range(4):
        progress.advance(0.5)
    return {"fake.n": {"value": 1.0, "unit": ""}}, {"title": "fake", "figures": []}


def test_run_all_counts_simulated_seconds_through_the_worker_queue(tmp_path, monkeypatch):
    from magprobe.experiments import pipeline
    monkeypatch.setitem(pipeline.STAGES, "sim_a", _sim_stage)
    monkeypatch.setitem(pipeline.STAGES, "sim_b", _sim_stage)
    monkeypatch.setitem(pipeline.STAGE_SIM_SECONDS, ("sim_a", False), 2.0)
    out = tmp_path / "r"
    metrics = pipeline.run_all(out, stages=["sim_a", "sim_b"], workers=2, progress=True)
    run = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert run["stage_sim_seconds"] == {"sim_a": 2.0, "sim_b": 2.0}
    assert metrics["fake.n"]["unit"] == "1" and metrics["fake.n"]["seed_note"]
