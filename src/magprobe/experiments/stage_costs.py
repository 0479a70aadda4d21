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

#: Where the quick entries were measured (the stages on the compiled loop).
SOURCE = ("magprobe run --quick, seed 0, 2026-12-15, x86_64 with 2 cores shared by ~10 "
          "jobs (load average 10-15), 2 workers, numba cache warm except the compiled "
          "loop kernel (it compiles in every process)")

#: Where the full entries were measured (the default run, seed's durations).
SOURCE_FULL = ("magprobe run, seed 0, 2026-12-15, x86_64 with 2 cores shared by ~10 jobs "
               "(load average 10-15), 2 workers; 886 CPU s in all")

#: Where the full calibration entry was measured (its water circles on the compiled loop).
SOURCE_CAL = ("magprobe run --stages calibration, seed 0, 2026-12-22, x86_64 with 2 cores "
              "shared by ~4 jobs (load average 3-6), numba cache cold in its first loop "
              "block; 168 CPU s")

#: (stage, quick) -> StageCost, measured on the runs of ``SOURCE`` and ``SOURCE_FULL``;
#: a full entry missing here is the quick one stretched to the full run's simulated
#: totals (an estimate: see :meth:`magprobe.progress.StageCost.stretched`).
STAGE_COSTS: dict = {
    ('calibration', True): StageCost(
        [0.0, 1.275, 41.159, 48.173, 55.187, 61.404, 67.939, 73.931, 79.669, 85.408, 91.306,
         97.841, 100.805, 120.529],
        [0.0, 11.95, 17.95, 23.67, 29.48, 35.24, 40.98, 46.86, 52.71, 58.54, 64.29, 70.09,
         86.78, 91.3], SOURCE),
    ('stabilization', True): StageCost(
        [0.0, 3.826, 7.651, 11.477, 14.027, 17.853, 21.679, 25.504, 29.33, 31.88, 34.431,
         45.359, 60.661, 70.314],
        [0.0, 0.93, 1.73, 2.53, 3.23, 4.05, 4.86, 5.65, 6.46, 7.21, 7.96, 8.67, 9.41, 10.5],
        SOURCE),
    ('calibration_studies', True): StageCost(
        [0.0, 17.427, 46.898, 69.426, 100.313, 125.818, 139.931],
        [0.0, 2.11, 10.13, 12.32, 23.43, 25.59, 32.65], SOURCE),
    ('tracking', True): StageCost(
        [0.0, 5.101, 10.202, 15.303, 20.404, 25.504, 30.605, 35.706, 40.807, 45.908, 51.009,
         56.11, 73.431, 100.211, 116.258],
        [0.0, 1.51, 2.96, 4.38, 5.82, 7.27, 8.69, 10.12, 11.73, 13.16, 14.57, 16.11, 17.52,
         18.92, 21.89], SOURCE),
    ('trapping', True): StageCost(
        [0.0, 2.55, 6.376, 9.05, 12.876, 15.55, 19.376, 22.05, 25.876, 32.5, 39.0, 45.5,
         52.0],
        [0.0, 0.38, 0.72, 1.09, 1.43, 1.92, 2.29, 2.68, 3.04, 3.66, 4.07, 4.51, 4.95], SOURCE),
    ('scanning', True): StageCost(
        [0.0, 0.0],
        [0.0, 22.51], SOURCE),
    ('estimation', True): StageCost(
        [0.0, 5.659, 8.369, 11.079, 11.659, 14.369, 16.159, 19.347, 20.659, 23.369, 25.159,
         26.753, 27.869, 28.0],
        [0.0, 1.27, 2.53, 3.77, 5.05, 6.22, 7.8, 9.0, 10.24, 11.4, 13.14, 14.41, 15.61,
         18.51], SOURCE),
    ('psd', True): StageCost(
        [0.0, 1.275, 3.826, 6.376, 8.927, 12.752, 15.303, 17.853, 20.404, 20.5],
        [0.0, 0.3, 0.56, 0.79, 1.02, 1.37, 1.62, 1.86, 2.1, 3.66], SOURCE),
    ('stability_map', True): StageCost(
        [0.0, 5.101, 6.14, 7.39, 8.64, 9.89, 11.14, 12.39, 14.25, 15.5, 16.75, 20.5],
        [0.0, 0.37, 1.14, 1.56, 1.97, 2.35, 2.71, 3.07, 3.63, 4.03, 4.41, 5.67], SOURCE),
    ('hall', True): StageCost(
        [0.0, 0.797, 2.072, 3.507, 4.941, 6.159, 7.435, 8.869, 10.145, 11.579, 12.956,
         14.072, 15.347, 16.463, 17.898, 18.0],
        [0.0, 0.83, 1.71, 2.47, 3.4, 4.18, 4.94, 5.75, 6.59, 7.37, 8.21, 9.04, 9.8, 10.56,
         11.37, 12.11], SOURCE),
    ('models', True): StageCost(
        [0.0, 0.0],
        [0.0, 12.45], SOURCE),
    ('calibration', False): StageCost(
        [0.0, 1.275, 92.275, 126.706, 166.238, 203.618, 238.049, 276.306, 279.255, 338.98],
        [0.0, 49.61, 64.77, 75.28, 86.01, 96.67, 107.38, 118.31, 158.95, 168.11],
        SOURCE_CAL),
    ('stabilization', False): StageCost(
        [0.0, 84.164, 174.705, 265.245, 344.309, 431.024, 515.188, 601.903, 677.141,
         763.856, 850.57, 930.909, 1148.728, 1368.065, 1600.155, 1830.969, 1863.882],
        [0.0, 12.28, 24.49, 36.71, 48.98, 61.43, 73.67, 85.95, 98.25, 110.46, 122.7, 135.07,
         147.28, 159.58, 171.86, 184.22, 195.33], SOURCE_FULL),
    ('calibration_studies', False): StageCost(
        [0.0, 52.38, 122.517, 169.667, 230.975, 283.002, 330.185, 378.643, 424.551, 447.681],
        [0.0, 5.21, 10.45, 33.85, 39.19, 57.09, 62.37, 67.59, 72.76, 82.65], SOURCE_FULL),
    ('tracking', False): StageCost(
        [0.0, 12.752, 25.504, 39.532, 53.559, 66.311, 79.064, 93.091, 107.118, 121.146,
         135.173, 149.201, 161.953, 218.061, 298.4, 331.554],
        [0.0, 4.34, 8.45, 12.65, 17.05, 21.32, 25.6, 29.8, 33.98, 38.42, 42.71, 46.86, 50.9,
         54.96, 59.03, 64.46], SOURCE_FULL),
    ('trapping', False): StageCost(
        [0.0, 17.853, 34.527, 52.477, 66.601, 83.275, 99.853, 116.527, 134.477, 152.427,
         174.24, 204.98, 235.74, 266.48, 297.24, 328.0],
        [0.0, 1.83, 3.62, 5.52, 7.32, 9.23, 11.02, 12.87, 14.71, 16.56, 18.54, 20.59, 22.79,
         24.83, 27.08, 28.58], SOURCE_FULL),
    ('scanning', False): StageCost(
        [0.0, 0.0],
        [0.0, 69.64], SOURCE_FULL),
    ('estimation', False): StageCost(
        [0.0, 15.123, 24.687, 30.659, 40.064, 50.106, 59.352, 65.601, 74.687, 85.048,
         91.138, 101.339, 113.135, 120.659, 125.92, 128.5],
        [0.0, 3.39, 6.78, 10.26, 13.6, 16.97, 20.4, 23.8, 27.15, 30.55, 33.94, 37.48, 40.97,
         44.52, 47.9, 53.14], SOURCE_FULL),
    ('psd', False): StageCost(
        [0.0, 6.376, 12.752, 20.404, 28.055, 34.431, 39.532, 44.633, 52.284, 58.66, 60.5],
        [0.0, 0.7, 1.24, 1.9, 2.54, 3.18, 3.76, 4.26, 4.88, 5.53, 6.86], SOURCE_FULL),
    ('stability_map', False): StageCost(
        [0.0, 6.75, 14.891, 23.639, 31.458, 41.753, 50.21, 60.504, 69.121, 80.053, 91.144,
         95.507],
        [0.0, 22.04, 25.9, 29.96, 33.89, 37.92, 42.02, 45.84, 49.67, 53.51, 57.59, 60.65],
        SOURCE_FULL),
    ('hall', False): StageCost(
        [0.0, 1.913, 4.304, 6.057, 7.811, 9.319, 11.55, 13.463, 15.854, 18.159, 20.71,
         22.782, 25.014, 27.0],
        [0.0, 1.2, 2.34, 3.39, 4.34, 5.27, 6.36, 7.4, 8.56, 9.65, 10.96, 12.0, 13.21, 14.74],
        SOURCE_FULL),
    ('models', False): StageCost(
        [0.0, 0.0],
        [0.0, 17.61], SOURCE_FULL),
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
