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

#: Where the full entries were measured (the default run, seed's durations, on the tree
#: with the water circles on the compiled loop and the scan's near-wall drag).
SOURCE_FULL = ("magprobe run, seed 0, 2026-12-22, x86_64 with 2 cores shared by ~4 helpers' "
               "jobs (load average 9-15), 2 workers, numba cache warm; 891 CPU s in the "
               "stages")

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
        [0.0, 40.74, 92.275, 113.954, 135.633, 159.862, 182.816, 201.068, 221.471, 243.15,
         267.379, 279.255, 336.535, 338.98],
        [0.0, 6.61, 17.91, 24.55, 31.13, 37.88, 44.61, 51.3, 58.07, 64.75, 71.42, 94.18,
         100.77, 103.67], SOURCE_FULL),
    ('calibration_studies', False): StageCost(
        [0.0, 24.326, 76.61, 135.27, 169.667, 223.323, 279.433, 283.002, 332.735, 382.469,
         430.927, 447.681],
        [0.0, 5.8, 11.49, 17.28, 37.25, 43.01, 48.91, 62.07, 67.87, 73.63, 79.34, 90.92], SOURCE_FULL),
    ('stability_map', False): StageCost(
        [0.0, 9.25, 15.979, 21.751, 27.389, 33.642, 38.64, 44.893, 49.891, 56.754, 61.461,
         68.643, 75.665, 80.372, 87.713, 95.054, 95.507],
        [0.0, 3.58, 7.28, 10.89, 14.66, 18.43, 22.18, 25.95, 29.56, 33.14, 36.89, 40.54,
         44.17, 47.74, 51.41, 55.02, 57.12], SOURCE_FULL),
    ('stabilization', False): StageCost(
        [0.0, 93.091, 182.356, 275.447, 350.685, 432.299, 515.188, 590.426, 656.737,
         731.975, 812.314, 902.854, 1063.288, 1329.809, 1582.302, 1846.272, 1863.882],
        [0.0, 14.2, 28.45, 42.96, 57.16, 71.31, 85.94, 100.08, 114.35, 128.66, 142.92,
         157.2, 171.35, 185.68, 199.88, 214.04, 226.06], SOURCE_FULL),
    ('scanning', False): StageCost(
        [0.0, 5.5],
        [0.0, 177.86], SOURCE_FULL),
    ('tracking', False): StageCost(
        [0.0, 12.752, 26.78, 39.532, 53.559, 66.311, 79.064, 91.816, 105.843, 119.871,
         133.898, 147.925, 160.678, 212.96, 297.125, 331.554],
        [0.0, 4.42, 9.08, 13.74, 18.47, 22.96, 27.44, 31.86, 36.38, 41.08, 45.63, 50.29,
         54.95, 59.33, 63.7, 69.68], SOURCE_FULL),
    ('estimation', False): StageCost(
        [0.0, 16.717, 25.165, 32.094, 41.18, 50.106, 59.511, 66.717, 76.121, 84.41, 91.775,
         101.339, 110.585, 119.671, 123.847, 128.5],
        [0.0, 5.97, 11.89, 17.82, 23.74, 29.62, 35.61, 41.52, 47.45, 53.33, 59.35, 65.34,
         71.34, 77.26, 83.16, 93.24], SOURCE_FULL),
    ('trapping', False): StageCost(
        [0.0, 15.303, 29.427, 42.275, 56.303, 72.977, 88.376, 103.775, 121.628, 137.027,
         153.702, 184.48, 215.24, 256.24, 297.24, 328.0],
        [0.0, 1.73, 3.39, 5.09, 6.77, 8.61, 10.39, 12.05, 13.81, 15.53, 17.23, 19.26, 21.02,
         23.07, 25.1, 26.42], SOURCE_FULL),
    ('models', False): StageCost(
        [0.0, 0.0],
        [0.0, 9.59], SOURCE_FULL),
    ('hall', False): StageCost(
        [0.0, 1.594, 3.029, 4.782, 6.695, 8.289, 9.478, 11.232, 12.985, 14.898, 16.651,
         19.116, 21.507, 23.898, 26.289, 27.0],
        [0.0, 1.71, 3.55, 5.3, 7.15, 9.01, 10.79, 12.52, 14.28, 16.1, 17.99, 20.05, 22.0,
         23.94, 25.82, 27.35], SOURCE_FULL),
    ('psd', False): StageCost(
        [0.0, 3.826, 10.202, 17.853, 22.954, 30.605, 38.257, 45.908, 53.559, 60.5, 60.5],
        [0.0, 0.59, 1.36, 2.13, 2.72, 3.49, 4.29, 5.1, 5.86, 6.56, 8.8], SOURCE_FULL),
}


def knots_from_trace(trace, n=16):
    """Reduce a stage's ``[[wall, sim, cpu(, compile cpu)], ...]`` trace to about ``n``
    knots (sim, work CPU: CPU less the compile CPU where the trace has it), keeping
    plateaus (work without simulated time) as repeated simulated seconds."""
    pts = [(0.0, 0.0)] + [(float(r[1]), float(r[2]) - (float(r[3]) if len(r) > 3 and
                                                          r[3] is not None else 0.0))
                          for r in trace if r[2] is not None]
    for i in range(1, len(pts)):              # work CPU never falls (rounding of the two)
        pts[i] = (pts[i][0], max(pts[i][1], pts[i - 1][1]))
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
        if not any(r[2] for r in trace):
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
