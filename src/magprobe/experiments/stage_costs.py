"""CPU cost of each ``magprobe run`` stage against its simulated seconds (ETA model).

:data:`STAGE_COSTS` maps ``(stage, quick)`` to a :class:`magprobe.progress.StageCost`
whose knots (simulated s, CPU s of the stage's process) were measured from the
``stage_trace`` of one run's ``run.json`` (see each entry's ``source``).  CPU seconds,
unlike wall seconds, hardly depend on how many jobs share the cores; the ETA scales
them by the run's own speed and by the current wall/CPU ratio
(:class:`magprobe.progress.EtaClock`).  A stage without an entry gets the plain rate
estimate.  Re-measure after changing what a stage simulates:
``python -m magprobe.experiments.stage_costs OUT/run.json`` prints the entries.
"""

from __future__ import annotations

import functools
import json
import sys
import textwrap

from ..progress import StageCost

#: Where the quick entries were measured.
SOURCE = ("magprobe run --quick, seed 0, 2026-12-15, x86_64 with 2 cores shared by ~8 "
          "jobs (load average 7-20), numba cache cold at the start")

#: Where the estimation entry was re-measured, after that stage gained its glycerol PSD
#: run and stuck-bead runs (28 simulated s quick).
SOURCE_ESTIMATION = ("magprobe run --quick, seed 0, 2026-12-15, x86_64 with 2 idle cores, "
                     "2 workers")

#: (stage, quick) -> StageCost: quick entries measured (``SOURCE``); full entries are
#: the quick ones stretched to the full run's simulated totals (an estimate, not
#: measured: see :meth:`magprobe.progress.StageCost.stretched`).
STAGE_COSTS: dict = {
    ('calibration', True): StageCost(
        [0.0, 0.159, 8.927, 41.956, 48.97, 55.665, 62.998, 70.583, 78.394, 86.683, 95.291,
         99.689, 109.093, 117.84, 120.529],
        [0.0, 36.74, 49.58, 62.54, 75.54, 88.41, 101.69, 114.56, 127.49, 140.83, 154.06,
         172.62, 185.45, 198.51, 203.68], SOURCE),
    ('stabilization', True): StageCost(
        [0.0, 3.029, 6.057, 9.564, 12.593, 15.621, 18.65, 21.519, 24.707, 27.736, 30.605,
         33.634, 38.823, 48.547, 58.111, 67.516, 70.314],
        [0.0, 4.68, 9.39, 14.72, 19.65, 24.51, 29.38, 34.14, 39.25, 44.04, 48.89, 53.84,
         58.58, 63.3, 68.03, 72.76, 74.87], SOURCE),
    ('calibration_studies', True): StageCost(
        [0.0, 11.688, 21.89, 32.729, 42.453, 48.811, 58.587, 67.513, 76.758, 85.844, 95.09,
         99.197, 107.965, 116.413, 125.18, 134.585, 139.931],
        [0.0, 17.16, 34.46, 51.78, 69.18, 86.5, 103.6, 120.75, 137.98, 155.35, 172.54,
         189.66, 207.02, 224.36, 241.73, 259.1, 273.59], SOURCE),
    ('tracking', True): StageCost(
        [0.0, 4.782, 9.723, 14.665, 19.607, 24.229, 29.011, 33.793, 38.735, 43.517, 48.299,
         53.081, 58.022, 74.388, 91.444, 108.022, 116.258],
        [0.0, 8.73, 17.59, 26.43, 35.36, 44.11, 52.79, 61.44, 70.33, 79.17, 88.02, 96.75,
         105.64, 114.36, 123.03, 131.7, 138.3], SOURCE),
    ('trapping', True): StageCost(
        [0.0, 1.913, 3.826, 5.579, 7.456, 9.369, 10.963, 12.876, 14.913, 16.826, 18.898,
         20.775, 22.688, 24.76, 31.12, 44.12, 52.0],
        [0.0, 3.2, 6.28, 9.37, 12.44, 15.76, 18.81, 22.08, 25.34, 28.5, 31.74, 34.9, 38.1,
         41.37, 44.59, 47.7, 48.35], SOURCE),
    ('scanning', True): StageCost(
        [0.0, 0.0],
        [0.0, 58.47], SOURCE),
    ('estimation', True): StageCost(
        [0.0, 2.55, 5.26, 7.572, 10.123, 12.456, 15.007, 16.797, 18.71, 20.659, 23.05,
         25.159, 27.232, 28.0],
        [0.0, 2.15, 4.32, 6.72, 9.08, 11.45, 13.8, 16.16, 18.02, 20.5, 22.73, 25.25, 27.34,
         29.58], SOURCE_ESTIMATION),
    ('psd', True): StageCost(
        [0.0, 1.275, 2.55, 3.985, 5.42, 6.854, 8.289, 9.723, 11.158, 12.593, 14.027, 15.462,
         16.897, 18.331, 19.766, 20.5],
        [0.0, 2.1, 4.25, 6.54, 8.79, 10.99, 13.26, 15.49, 17.62, 19.8, 21.94, 24.04, 26.17,
         28.36, 30.51, 32.78], SOURCE),
    ('hall', True): StageCost(
        [0.0, 1.116, 2.391, 3.507, 4.782, 6.0, 7.275, 8.55, 9.826, 11.101, 12.319, 13.594,
         14.869, 15.985, 17.101, 18.0],
        [0.0, 1.98, 4.08, 5.98, 8.09, 10.03, 12.06, 14.0, 16.06, 18.18, 20.19, 22.28, 24.41,
         26.35, 28.26, 30.25], SOURCE),
    ('models', True): StageCost(
        [0.0, 0.0],
        [0.0, 12.61], SOURCE),
}


def knots_from_trace(trace, n=16):
    """Reduce a stage's ``[[wall, sim, cpu], ...]`` trace to about ``n`` knots (sim, cpu),
    keeping plateaus (work without simulated time) as repeated simulated seconds."""
    pts = [(0.0, 0.0)] + [(float(s), float(c)) for _, s, c in trace if c is not None]
    total = max(c for _, c in pts)
    step = total / n if total > 0 else 1.0
    keep = [pts[0]]
    for k, (s, c) in enumerate(pts[1:], start=1):
        last = keep[-1]
        nxt = pts[k + 1] if k + 1 < len(pts) else None
        plateau_end = nxt is not None and nxt[0] > s and s == last[0] and c > last[1]
        if c - last[1] >= step or plateau_end or nxt is None:
            keep.append((max(s, last[0]), max(c, last[1])))
    return [round(s, 3) for s, _ in keep], [round(c, 2) for _, c in keep]


def main(argv=None):
    """Print STAGE_COSTS entries from a run.json's stage_trace."""
    argv = sys.argv[1:] if argv is None else argv
    run = json.loads(open(argv[0], encoding="utf-8").read())
    for name, trace in run.get("stage_trace", {}).items():
        if not any(c for _, _, c in trace):
            continue
        sim, cpu = knots_from_trace(trace)
        wrap = functools.partial(textwrap.fill, width=92, initial_indent=" " * 8,
                                 subsequent_indent=" " * 9)
        print(f"    ({name!r}, {bool(run['quick'])}): StageCost(\n{wrap(str(sim))},\n"
              f"{wrap(str(cpu))}, SOURCE),")


def _full_estimates():
    from .pipeline import STAGE_SIM_SECONDS
    for (name, quick), total in STAGE_SIM_SECONDS.items():
        if not quick and (name, True) in STAGE_COSTS and (name, False) not in STAGE_COSTS:
            STAGE_COSTS[(name, False)] = STAGE_COSTS[(name, True)].stretched(
                total, source="estimate: the quick entry stretched to the full run's "
                              "simulated seconds (not measured)")


_full_estimates()


if __name__ == "__main__":
    main()
