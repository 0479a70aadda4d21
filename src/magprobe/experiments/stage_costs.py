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
SOURCE_FULL = ("magprobe run, seed 0, 2026-12-22, x86_64 with 2 cores (load average 4, the "
               "slow tests beside it), 2 workers, numba cache warm, the tree with the "
               "primed tracker, the compiled estimation and stability-map loops and the "
               "delivered stage; 691 CPU s for the whole process; work CPU (compile "
               "excluded)")

#: Where the full scanning entry was measured: the scanning stage alone on the same tree
#: and seed, with the scan probe's per-sample progress (the run's scan reported none).
SOURCE_SCAN = ("the scanning stage alone, seed 0, 2026-12-22, x86_64 with 2 cores (load "
               "average 3, the slow tests beside it), numba cache warm, work CPU")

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
        [0.0, 31.775, 121.5, 131.74, 193.477, 218.981, 245.761, 272.541, 298.444, 325.224,
         350.728, 368.98],
        [0.0, 4.9, 9.32, 16.23, 20.77, 25.28, 29.97, 34.6, 39.25, 43.84, 48.43, 70.31], SOURCE_FULL),
    ('calibration_studies', False): StageCost(
        [0.0, 30.702, 102.114, 169.667, 224.598, 283.002, 334.011, 387.57, 439.854, 447.681],
        [0.0, 5.02, 9.8, 29.55, 34.31, 50.11, 55.03, 60.08, 65.14, 75.95], SOURCE_FULL),
    ('stabilization', False): StageCost(
        [0.0, 86.715, 168.329, 239.741, 307.327, 391.492, 479.482, 570.022, 641.435,
         729.425, 811.039, 895.203, 1032.683, 1317.057, 1601.43, 1863.882],
        [0.0, 11.06, 21.92, 33.08, 44.03, 54.98, 66.11, 76.98, 87.9, 98.89, 109.79, 120.73,
         131.61, 142.67, 153.63, 173.58], SOURCE_FULL),
    ('scanning', False): StageCost(
        [0.0, 11.855, 27.49, 43.983, 60.425, 77.169, 93.763, 110.81, 127.656, 143.593,
         160.086, 177.234, 194.231, 211.379, 227.771, 243.356, 249.761],
        [0.0, 5.49, 10.54, 15.59, 20.61, 25.65, 30.68, 35.74, 40.76, 45.79, 50.82, 55.84,
         60.88, 65.9, 70.94, 75.98, 78.46], SOURCE_SCAN),
    ('estimation', False): StageCost(
        [0.0, 11.775, 31.775, 61.775, 91.775, 121.775, 125.601, 128.5],
        [0.0, 1.88, 3.76, 6.41, 9.11, 12.31, 13.68, 18.73], SOURCE_FULL),
    ('tracking', False): StageCost(
        [0.0, 12.752, 25.504, 38.257, 51.009, 63.761, 76.513, 89.265, 103.293, 117.32,
         131.347, 145.375, 159.402, 220.612, 322.629, 331.554],
        [0.0, 4.0, 8.11, 12.05, 15.89, 19.69, 23.69, 27.64, 31.75, 35.77, 39.83, 43.84,
         47.86, 51.91, 55.84, 60.13], SOURCE_FULL),
    ('stability_map', False): StageCost(
        [0.0, 9.25, 16.751, 24.252, 31.752, 39.253, 46.753, 53.004, 56.754, 61.755, 69.255,
         76.756, 84.257, 91.757, 95.507],
        [0.0, 1.96, 4.08, 6.27, 8.6, 10.89, 13.33, 15.58, 17.66, 20.23, 22.44, 24.49, 26.58,
         28.59, 30.74], SOURCE_FULL),
    ('hall', False): StageCost(
        [0.0, 1.913, 4.144, 6.376, 8.767, 10.594, 12.347, 13.782, 15.536, 17.608, 19.275,
         21.507, 23.42, 25.811, 27.0],
        [0.0, 1.53, 3.14, 4.7, 6.32, 7.82, 9.41, 10.87, 12.39, 13.98, 15.31, 16.91, 18.26,
         19.83, 21.18], SOURCE_FULL),
    ('trapping', False): StageCost(
        [0.0, 8.927, 24.326, 39.628, 55.027, 70.427, 85.826, 101.128, 116.527, 131.927,
         146.05, 174.24, 215.24, 256.24, 297.24, 328.0],
        [0.0, 1.13, 2.26, 3.34, 4.48, 5.61, 6.74, 7.85, 9.05, 10.2, 11.29, 12.69, 13.93,
         15.16, 16.41, 17.15], SOURCE_FULL),
    ('models', False): StageCost(
        [0.0, 0.0],
        [0.0, 7.13], SOURCE_FULL),
    ('psd', False): StageCost(
        [0.0, 7.651, 15.303, 22.954, 30.605, 38.257, 45.908, 53.559, 60.5],
        [0.0, 0.58, 1.13, 1.67, 2.22, 2.77, 3.31, 3.85, 5.97], SOURCE_FULL),
    ('delivered', False): StageCost(
        [0.0, 19.275, 42.376, 67.775, 98.275, 126.33, 136.275, 154.275, 177.527, 195.275,
         222.055, 225.775, 250.004, 255.0],
        [0.0, 2.14, 4.05, 6.48, 11.96, 14.16, 16.12, 18.18, 20.03, 21.9, 23.82, 25.91,
         27.86, 29.41], SOURCE_FULL),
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
