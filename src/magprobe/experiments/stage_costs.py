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

import json
import sys

from ..progress import StageCost

#: (stage, quick) -> StageCost.
STAGE_COSTS: dict = {}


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
        print(f"    ({name!r}, {bool(run['quick'])}): StageCost(\n        {sim},\n"
              f"        {cpu}, SOURCE),")


if __name__ == "__main__":
    main()
