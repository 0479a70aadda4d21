"""ETA replay: a recorded ``magprobe run`` trace through the ETA estimators, offline.

    PYTHONPATH=src python benchmarks/eta.py RUN.json [RUN.json ...] [--baseline-rev REV]

Each ``run.json``'s ``stage_trace`` (per stage ``[wall s, simulated s, CPU s(, numba
compile CPU s)]``, every progress message) is fed, in the run's time order, to the
pipeline's own :class:`~magprobe.experiments.pipeline.StageBars` on a fake clock — the
per-stage ETA (:class:`magprobe.progress.EtaClock`) and the run-wide one
(:func:`magprobe.progress.makespan`) exactly as ``magprobe run`` computes them — and
the ETA it shows one minute into each stage and into the run is compared with the time
that was really left.  Stage start times are the recorded ``stage_start_s`` (older runs:
list-scheduled from the stage durations, as the run scheduled them).

The baseline is the estimator of commit ``--baseline-rev`` (default 9191d34, the ETA
before this benchmark: the stage's speed on its whole CPU since the first simulated
second, compile included, and the wall/CPU ratio of the last 30 s), loaded from git
(``progress.py`` and ``StageBars``), replayed on the same trace in the same run.

Scenarios (the trace transformed, the cost table unchanged):

- ``recorded``: the trace as it was (the machine's real load, which changed several-fold
  during the runs of the shared machine: no estimator made one minute in can know it);
- ``steady``: the same CPU progress under a constant load: every stage's wall seconds
  are :data:`STEADY_WALL_PER_CPU` × its CPU seconds (the stages list-scheduled again on
  those durations), so the wall ETA's error is the CPU model's;
- ``load_2x``: ``steady``, and then the machine's load doubles 30 s into the stage (the
  run, for the run-wide ETA): wall seconds after it pass twice as fast against CPU
  seconds (one replay per stage, so that each stage's check is 30 s after its change);
- ``fast_2x``: ``steady`` with a loop twice as fast: the work CPU (CPU less compile
  CPU) halved, the compile CPU kept (a trace without compile CPU: all CPU halved), wall
  seconds again :data:`STEADY_WALL_PER_CPU` × CPU; the cost table is not halved (its
  absolute costs are stale, as after a speed-up).

Prints JSON: per trace, scenario and estimator the error ETA / actual − 1 one minute
into each stage (``stages``; ``cpu_error``: the CPU left it predicted against the CPU
the stage really used after the check, the load-independent part) and run-wide
(``run``), and the largest |error| over stages and run (``max_abs``).  Stages whose
check came less than 5 s before their end (nothing left to predict) are listed but not
in ``max_abs``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import emit  # noqa: E402

#: The check time, s into a stage (and into the run).
CHECK_S = 60.0
#: When the load doubles in ``load_2x``, s into the stage (the run).
LOAD_CHANGE_S = 30.0
#: Checks with less than this left (s) are reported but not scored.
MIN_LEFT_S = 5.0
#: Wall s per CPU s of the ``steady`` scenarios (two workers and as many other jobs on
#: two cores).
STEADY_WALL_PER_CPU = 2.0


def _rows(run):
    """{stage: [(wall, sim, cpu, jit), ...]} from a run.json (jit None when missing)."""
    out = {}
    for name, trace in run["stage_trace"].items():
        out[name] = [(float(r[0]), float(r[1]), None if r[2] is None else float(r[2]),
                      float(r[3]) if len(r) > 3 and r[3] is not None else None)
                     for r in trace]
    return out


def steady_rows(rows):
    """``rows`` with wall = :data:`STEADY_WALL_PER_CPU` × CPU (rows without CPU
    dropped)."""
    return {n: [(STEADY_WALL_PER_CPU * c, s, c, j) for w, s, c, j in rs if c is not None]
            for n, rs in rows.items()}


def fast_rows(rows):
    """``rows`` (steady) with the work CPU halved (see ``fast_2x``)."""
    out = {}
    for n, rs in rows.items():
        out[n] = []
        for _, s, c, j in rs:
            c2 = 0.5 * c if j is None else 0.5 * (c - j) + j
            out[n].append((STEADY_WALL_PER_CPU * c2, s, c2, j))
    return out


def stage_starts(run, rows, recorded=True):
    """Wall s into the run at which each stage's bar opened: ``stage_start_s`` when the
    run recorded it (and ``recorded``), else list scheduling of the stage durations in
    the run's order."""
    if recorded and run.get("stage_start_s"):
        return {n: float(t) for n, t in run["stage_start_s"].items()}
    from magprobe.experiments.pipeline import NEEDS, stage_order
    names = [n for n in run["stages"] if n in rows]
    dur = {n: rows[n][-1][0] for n in names}
    order = stage_order(names, run["quick"])
    free, end, start, left = [0.0] * int(run["workers"]), {}, {}, list(order)
    while left:
        t = min(free)
        ready = [n for n in left if all(d in end and end[d] <= t or d not in names
                                        for d in NEEDS.get(n, ()))]
        if not ready:       # wait for the next need to end
            t = min(end[d] for n in left for d in NEEDS.get(n, ()) if d in end
                    and end[d] > t)
            free[free.index(min(free))] = t
            continue
        n = ready[0]
        left.remove(n)
        start[n] = t
        end[n] = t + dur[n]
        free[free.index(min(free))] = end[n]
    return start


def scenario_events(rows, starts, scenario, change_at=None):
    """Time-ordered events ``(t, kind, name, sim, cpu, jit)`` (kind 0 update, 1 done)
    of the run under ``scenario``; ``change_at`` is the run time (s) of the load
    change for ``load_2x``."""
    def warp(t):
        if scenario == "load_2x" and t > change_at:
            return change_at + 2.0 * (t - change_at)
        return t
    ev = []
    for name, rs in rows.items():
        t0 = starts[name]
        for w, s, c, j in rs:
            ev.append((warp(t0 + w), 0, name, s, c, j))
        ev.append((warp(t0 + rs[-1][0]), 1, name, None, None, None))
    ev.sort(key=lambda e: (e[0], e[1]))
    return ev


def replay(run, events, bars_type, with_jit):
    """Feed ``events`` to a ``bars_type`` (a StageBars class) on a fake clock; returns
    (eta_check, run_check, the CPU left at each check, the CPU used after it)."""
    import magprobe.experiments.pipeline as pipeline
    clock = {"t": 0.0}
    fake = types.SimpleNamespace(perf_counter=lambda: clock["t"])
    mod = sys.modules[bars_type.__module__]
    old_time = mod.time
    mod.time = fake
    try:
        names = [n for n in run["stages"] if n in {e[2] for e in events}]
        bars = bars_type(bool(run["quick"]), enabled=False, names=names,
                         workers=int(run["workers"]) if len(names) > 1 else 1)
        cpu_left, cpu_at_check, last_cpu = {}, {}, {}
        for t, kind, name, sim, cpu, jit in events:
            clock["t"] = t
            if kind == 1:
                bars.done(name)
                continue
            had = name in bars.eta_check
            if with_jit:
                bars.update(name, sim, cpu, jit)
            else:
                bars.update(name, sim, cpu)
            last_cpu[name] = cpu
            if not had and name in bars.eta_check:
                c = bars.clocks[name]
                cpu_left[name] = c.remaining_cpu
                cpu_at_check[name] = cpu
        clock["t"] = max(e[0] for e in events)
        bars.finish()
    finally:
        mod.time = old_time
    used = {n: last_cpu[n] - cpu_at_check[n] for n in cpu_at_check
            if last_cpu.get(n) is not None and cpu_at_check[n] is not None}
    del pipeline
    return bars.eta_check, bars.run_check, cpu_left, used


@contextlib.contextmanager
def baseline_estimator(rev):
    """The StageBars class of commit ``rev``, with that commit's EtaClock and makespan
    in place of the tree's while the context is open."""
    import magprobe.progress as progress
    root = Path(__file__).resolve().parents[1]

    def load(path, modname, package):
        src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:{path}"], check=True,
                             capture_output=True, text=True).stdout
        mod = types.ModuleType(modname)
        mod.__package__ = package
        mod.__file__ = f"{rev}:{path}"
        sys.modules[modname] = mod
        exec(compile(src, mod.__file__, "exec"), mod.__dict__)
        return mod
    old_prog = load("src/magprobe/progress.py", "magprobe._baseline_progress", "magprobe")
    old_pipe = load("src/magprobe/experiments/pipeline.py",
                    "magprobe.experiments._baseline_pipeline", "magprobe.experiments")
    from magprobe.experiments import stage_costs
    saved = {k: getattr(progress, k) for k in ("EtaClock", "makespan")}
    table = dict(stage_costs.STAGE_COSTS)
    try:
        progress.EtaClock, progress.makespan = old_prog.EtaClock, old_prog.makespan
        stage_costs.STAGE_COSTS.update({k: old_prog.StageCost(c.sim, c.cpu, c.source)
                                        for k, c in table.items()})
        yield old_pipe.StageBars
    finally:
        for k, v in saved.items():
            setattr(progress, k, v)
        stage_costs.STAGE_COSTS.update(table)


def score(run, rows, starts, scenario, bars_type, with_jit):
    """Errors one minute into each stage and run-wide under ``scenario``."""
    if scenario == "load_2x":
        per = {}
        for n in rows:
            ev = scenario_events(rows, starts, scenario, starts[n] + LOAD_CHANGE_S)
            ev = ev[:[e[1] == 1 and e[2] == n for e in ev].index(True) + 1]  # to n's end
            check, _, left, used = replay(run, ev, bars_type, with_jit)
            per[n] = (check.get(n), left.get(n), used.get(n))
        ev = scenario_events(rows, starts, scenario, LOAD_CHANGE_S)
        _, run_check, _, _ = replay(run, ev, bars_type, with_jit)
    else:
        ev = scenario_events(rows, starts, scenario)
        check, run_check, left, used = replay(run, ev, bars_type, with_jit)
        per = {n: (check.get(n), left.get(n), used.get(n)) for n in rows}
    stages, scored = {}, []
    for n, (c, left, used) in per.items():
        if not c or "error" not in c:
            stages[n] = {"check": "none (no ETA one minute in)"} if not c else \
                {"at_s": c["at_s"], "left_s": c.get("actual_s"), "check": "nothing left"}
            continue
        e = {"at_s": c["at_s"], "eta_s": c["eta_s"], "left_s": c["actual_s"],
             "error": c["error"]}
        if left is not None and used:
            e["cpu_error"] = round(left / used - 1, 3)
        stages[n] = e
        if c["actual_s"] >= MIN_LEFT_S:
            scored.append(abs(c["error"]))
    out = {"stages": stages, "run": run_check}
    if "error" in run_check:
        scored.append(abs(run_check["error"]))
    out["max_abs"] = round(max(scored), 3) if scored else None
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="run.json files of full or quick runs")
    ap.add_argument("--baseline-rev", default="9191d34")
    ap.add_argument("--scenarios", default="recorded,steady,load_2x,fast_2x")
    ap.add_argument("--no-baseline", action="store_true", help="replay the tree's only")
    args = ap.parse_args(argv)
    from magprobe.experiments.pipeline import StageBars
    results = {"check_s": CHECK_S, "load_change_s": LOAD_CHANGE_S,
               "baseline": f"EtaClock and StageBars of commit {args.baseline_rev}",
               "traces": {}}
    for path in args.runs:
        run = json.loads(Path(path).read_text(encoding="utf-8"))
        rows = _rows(run)
        starts = stage_starts(run, rows)
        steady = steady_rows(rows)
        fast = fast_rows(steady)
        variants = {"recorded": (rows, starts),
                    "steady": (steady, stage_starts(run, steady, recorded=False)),
                    "fast_2x": (fast, stage_starts(run, fast, recorded=False))}
        variants["load_2x"] = variants["steady"]
        res = {"quick": run["quick"], "workers": run["workers"], "seconds": run["seconds"],
               "has_compile_cpu": any(r[3] is not None for rs in rows.values() for r in rs)}
        for sc in args.scenarios.split(","):
            r, st = variants[sc]
            res[sc] = {"current": score(run, r, st, sc, StageBars, True)}
            if not args.no_baseline:
                with baseline_estimator(args.baseline_rev) as old_bars:
                    res[sc]["baseline"] = score(run, r, st, sc, old_bars, False)
        results["traces"][str(path)] = res
    emit("eta", results)


if __name__ == "__main__":
    main()
