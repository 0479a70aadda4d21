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
    assert bars.eta_check["fake"] == {"at_s": 60.0, "sim_s": 40.0, "eta_s": 90.0,
                                      "rate_eta_s": 90.0}   # no cost model: the rate
    clock["t"] += 120                           # it took 120 s more: ETA 25 % short
    bars.done("fake")
    assert bars.eta_check["fake"]["actual_s"] == 120.0
    assert bars.eta_check["fake"]["error"] == pytest.approx(-0.25)
    assert bars.bars == {}


def test_progress_sink_throttles_and_flushes(monkeypatch):
    from magprobe.experiments import pipeline
    clock = {"t": 0.0}
    monkeypatch.setattr(pipeline, "time", types.SimpleNamespace(perf_counter=lambda: clock["t"],
                                                                process_time=lambda: 0.0))
    sent = []
    sink = pipeline._progress_sink("s", sent.append)
    sink(1.0)
    clock["t"] = 1.0
    sink(2.0)
    sink(4.0)
    assert sent == [("s", 3.0, 0.0, 0.0)]
    sink.flush()
    assert sent[-1] == ("s", 7.0, 0.0, 0.0)


def test_stage_bars_use_the_stage_cost_model(monkeypatch):
    """With a cost model the ETA follows the CPU profile and the current wall/CPU ratio,
    not the rate of the first minute (which includes the start-up plateau)."""
    from magprobe.experiments import pipeline, stage_costs
    from magprobe.progress import StageCost
    clock = {"t": 0.0}
    monkeypatch.setattr(pipeline, "time", types.SimpleNamespace(perf_counter=lambda: clock["t"]))
    # reference: 20 CPU s of start-up, 1 CPU s per sim s for 40 sim s, 10 CPU s of fits
    monkeypatch.setitem(stage_costs.STAGE_COSTS, ("fake2", False),
                        StageCost([0, 0, 40, 40], [0, 20, 60, 70], "test"))
    monkeypatch.setitem(pipeline.STAGE_SIM_SECONDS, ("fake2", False), 40.0)
    bars = pipeline.StageBars(quick=False, enabled=False)
    # this run: 1.5× the reference's CPU, two jobs per core (wall = 2 × CPU)
    for w in range(0, 241):
        cpu = w / 2
        ref = cpu / 1.5
        sim = min(max(ref - 20.0, 0.0), 40.0)
        clock["t"] = float(w)
        bars.update("fake2", sim, cpu)
        if w == 60:
            break
    check = bars.eta_check["fake2"]
    # at 60 s: CPU 30 = reference 20 (end of start-up), sim 0 → k = 1 until 5 % is done:
    # 50 CPU s × 2; the rate estimate has nothing (sim 0)
    assert check["eta_s"] == pytest.approx(100.0)
    clock["t"] = 66.0
    bars.update("fake2", (33 / 1.5) - 20, 33.0)     # the first report with sim time
    clock["t"] = 90.0
    bars.update("fake2", (45 / 1.5) - 20, 45.0)     # sim 10, CPU 45: k = 1.5 since
    eta = bars.clocks["fake2"].update(90.0, 10.0, 45.0)
    assert eta == pytest.approx(2 * 1.5 * (70 - 30))    # exact: 120 s left
    clock["t"] = 210.0
    bars.done("fake2")
    assert check["actual_s"] == 150.0 and check["error"] == round(100 / 150 - 1, 3)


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


@pytest.mark.parametrize("total, sims", [(None, [0.5, 3.0]), (2.0, [1.0, 2.4, 5.0])])
def test_stage_bar_draws_without_a_total_and_past_it(total, sims):
    """A drawn bar (a terminal) must not fail when a stage has no simulated-second
    total, nor once the simulated seconds pass the total (tqdm then drops the total)."""
    import io

    from tqdm import tqdm

    from magprobe.experiments.pipeline import BAR_FORMAT
    out = io.StringIO()
    bar = tqdm(total=total, bar_format=BAR_FORMAT, file=out, disable=False, mininterval=0)
    for sim in sims:
        bar.update(sim - bar.n)
        bar.refresh()
    bar.close()
    assert "sim s" in out.getvalue()


def test_stage_cost_entries_end_at_the_stage_totals():
    """Each measured cost entry spans its stage's simulated-second total (a stale entry
    would give a zero ETA before the stage ends)."""
    from magprobe.experiments.pipeline import STAGE_SIM_SECONDS
    from magprobe.experiments.stage_costs import STAGE_COSTS
    for key, cost in STAGE_COSTS.items():
        if key in STAGE_SIM_SECONDS:
            assert cost.sim[-1] == pytest.approx(STAGE_SIM_SECONDS[key], abs=2e-3), key


def test_stage_order_puts_the_calibration_first_then_the_longest():
    from magprobe.experiments import pipeline
    from magprobe.experiments.stage_costs import STAGE_COSTS
    names = ["models", "trapping", "stabilization", "calibration", "calibration_studies"]
    order = pipeline.stage_order(names, quick=False)
    assert order[0] == "calibration"
    rest = [STAGE_COSTS[(n, False)].total_cpu for n in order[1:]]
    assert rest == sorted(rest, reverse=True)
    # without the calibration in the run nothing waits
    assert pipeline.ready_stages(["trapping", "models"], set(), set()) == ["trapping", "models"]
    order = pipeline.stage_order(names, quick=False)
    ready = pipeline.ready_stages(order, set(), set())
    assert "trapping" not in ready and "stabilization" not in ready
    assert ready[0] == "calibration" and "models" in ready
    ready = pipeline.ready_stages(order, {"calibration"}, {"calibration", "models"})
    assert ready == [n for n in order if n not in ("calibration", "models")]


def _timed_stage(name, seconds):
    def stage(ctx):
        import time
        from pathlib import Path
        t0 = time.time()
        time.sleep(seconds)
        Path(ctx.out, f"{name}.times").write_text(f"{t0} {time.time()}")
        return {f"{name}.n": {"value": 1.0, "unit": "1"}}, {"title": name, "figures": []}
    return stage


def test_run_all_runs_independent_stages_beside_the_calibration(tmp_path, monkeypatch):
    """Two workers: a stage that needs no calibration starts while the calibration runs;
    a stage that needs it starts only after it."""
    from magprobe.experiments import pipeline
    for name, sec in (("calibration", 1.5), ("models", 0.2), ("trapping", 0.2)):
        monkeypatch.setitem(pipeline.STAGES, name, _timed_stage(name, sec))
    out = tmp_path / "r"
    pipeline.run_all(out, stages=["trapping", "models", "calibration"], workers=2,
                     progress=False)
    t = {n: [float(x) for x in (out / f"{n}.times").read_text().split()]
         for n in ("calibration", "models", "trapping")}
    assert t["models"][0] < t["calibration"][1]          # beside the calibration
    assert t["trapping"][0] >= t["calibration"][1]       # after it


def _fake_bars(monkeypatch, names):
    """StageBars over stages ``names`` of 10 reference CPU s and 10 simulated s each, two
    workers, on a fake wall clock (returned as a dict with key "t")."""
    from magprobe.experiments import pipeline, stage_costs
    from magprobe.progress import StageCost
    clock = {"t": 0.0}
    monkeypatch.setattr(pipeline, "time", types.SimpleNamespace(perf_counter=lambda: clock["t"]))
    for n in names:
        monkeypatch.setitem(stage_costs.STAGE_COSTS, (n, False),
                            StageCost([0, 10], [0, 10], "test"))
        monkeypatch.setitem(pipeline.STAGE_SIM_SECONDS, (n, False), 10.0)
    return pipeline.StageBars(quick=False, enabled=False, names=list(names), workers=2), clock


def test_the_run_eta_counts_the_stages_not_started(monkeypatch):
    """Three stages of 10 reference CPU s on two workers, the run 2× slower than the
    reference on idle cores: 10 s in, a and b are half done (10 s left each) and c,
    not started, costs 2 × 10 s after them: 30 s left, as the run then takes."""
    bars, clock = _fake_bars(monkeypatch, "abc")
    for w in range(0, 11):
        clock["t"] = float(w)
        for n in "ab":
            bars.update(n, w / 2, float(w))
    assert bars.run_eta() == pytest.approx(30.0)
    # at 20 s a and b end; c starts with the prior speed 2 (the finished stages')
    clock["t"] = 20.0
    for n in "ab":
        bars.update(n, 10.0, 20.0)
        bars.done(n)
    assert bars.run_eta() == pytest.approx(20.0)
    clock["t"] = 21.0
    bars.update("c", 0.0, 0.0)
    assert bars.clocks["c"].prior == pytest.approx(2.0)


def test_stage_bars_lend_the_load_ratio_to_a_stage_without_one(monkeypatch):
    """A stage whose only report is its opening has no wall/CPU ratio of its own: its
    ETA and the run's use the other running stages' (2 here), not 1; its trace rows
    carry the compile CPU and its start time is kept."""
    bars, clock = _fake_bars(monkeypatch, "ab")
    for w in range(0, 11):
        clock["t"] = float(w)
        bars.update("a", w / 2, w / 2, 0.0)       # 2 wall s per CPU s, k = 1
    bars.update("b", 0.0, 0.0, 0.0)
    assert bars.clocks["b"].load_ratio() is None
    assert bars.clocks["b"].wall_per_cpu() == pytest.approx(2.0)
    # a: 5 CPU s left, b: 10: the makespan on 2 workers is 10 CPU s, × 2
    assert bars.run_eta() == pytest.approx(20.0)
    assert bars.trace["a"][-1] == [10.0, 5.0, 5.0, 0.0]
    assert bars.stage_start == {"a": 0.0, "b": 10.0}
