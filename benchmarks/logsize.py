"""Run-log size: the schema-3 layout against schema 2, float64 (lossless) and raw, on one
run's logs.

    PYTHONPATH=src python benchmarks/logsize.py [--run-dir DIR [--full-run]] [--full-mb 493]

Without ``--run-dir`` it runs ``magprobe run --quick`` into a temporary folder first.
Every log of the run is read back and rewritten by :class:`RunLog` itself, in the blocks
its loop wrote (the compiled loop's 2048 rows, or the Python loop's 1 s of logged time:
per log, the block mode whose rewrite in the file's own layout comes closest to the
file's size, reported as ``blocks`` with ``as_run_B_per_sample``), these ways:
``pipeline`` (the default layout, schema 3: fixed-point steps of ``schema.QUANTA``,
linear and previous-row predictors, zigzag residuals, shuffle + gzip in 512-row chunks,
without ``position_true``, which ``magprobe run``'s logs do not store: every stage scores
the truth in memory), ``pipeline_v2`` (the same fields in the schema-2 layout:
previous-row predictors for three fields only, no zigzag, 128-row chunks: what the
pipeline wrote before), ``fixed`` (schema 3 with every field of the log),
``float64`` (``quantize=False``: the lossless float64 layout of schema version 1) and
``raw`` (float64, no filter: the layout the issue's 493 MB was measured in).  The
baseline is ``raw`` of the same run; ratios are to it, and ``pipeline`` is also given
against ``pipeline_v2``.  Prints JSON: sizes, bytes per
sample and field, the projected full-run size two ways (the issue's 493 MB times the
ratio; the samples of each log scaled by the full/quick simulated seconds of its stage,
``pipeline.STAGE_SIM_SECONDS``, or for the calibration stages' logs by the full/quick
durations of their PSD runs and paths), and the flags seen per log.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import h5py
import numpy as np

from magprobe.experiments.pipeline import STAGE_SIM_SECONDS
from magprobe.io import DEFAULT_FIELDS, RunLog
from magprobe.schema import describe_flags

#: Log-name prefix → pipeline stage (the first match wins).
STAGE_OF = (("calibration_psd", "calibration"), ("trapping", "trapping"),
            ("psd_calibration", "psd"), ("tracking", "tracking"),
            ("stabilization", "stabilization"), ("hall", "hall"), ("", "calibration_studies"))


def study_ratios():
    """Full/quick duration of each log of the calibration stages (no planned seconds
    there): the PSD runs' durations and the quick/full paths of the studies' code."""
    from magprobe.control import trajectories as tj
    from magprobe.experiments.calibration_studies import prediction_path

    def tour(speed, d, small):
        return tj.tracking_tour(speed=speed, diameter=d, **small).duration

    centre = {"small_centers": [(0, 0, 0)]}
    return {"calibration_psd_1606Hz": 30 / 10, "calibration_psd_200Hz": 60 / 30,
            "psd_delivered_nominal": 30 / 10, "psd_delivered_calibrated": 30 / 10,
            "psd_glycerol_lines": 20 / 8, "psd_large_force": 20 / 8, "psd_water": 30 / 10,
            "glycerol_lines": (tj.star_lines(length=40e-6, speed=6.5e-6, n_lines=12).duration
                               / tj.star_lines(length=20e-6, speed=6.5e-6, n_lines=6).duration),
            "water_circles_0": tour(10e-6, 50e-6, {}) / tour(10e-6, 20e-6, centre),
            "water_circles_1": tour(10e-6, 50e-6, {}) / tour(10e-6, 20e-6, centre),
            "large_force": tour(6.5e-6, 50e-6, centre) / tour(6.5e-6, 20e-6, centre),
            "prediction": prediction_path(False).duration / prediction_path(True).duration}


def stage_of(name):
    return next(stage for prefix, stage in STAGE_OF if name.startswith(prefix))


#: Block modes of the rewrite: the compiled loop's rows per block, the Python loop's 1 s.
BLOCKS = {"2048 rows": 2048, "1 s": None}


def rewrite(data, path, drop=(), blocks=None, **kw):
    """Write RunData ``data`` (without the fields ``drop``) with RunLog.create(path, **kw)
    in blocks of ``blocks`` rows (None: 1 s of logged time) → (file bytes, {field:
    stored bytes})."""
    names = [k for k in data.fields if k not in drop]
    fields = [k for k in names if k in DEFAULT_FIELDS]
    extra = {k: (data[k].shape[1:], data.units.get(k, "")) for k in names
             if k not in DEFAULT_FIELDS}
    t = data.time
    with RunLog.create(path, fields=fields, extra_fields=extra, **kw) as log:
        if blocks is None:
            edges = np.searchsorted(t, np.arange(t[0], t[-1] + 1.0, 1.0)[1:]) if t.size else []
        else:
            edges = np.arange(blocks, t.size, blocks)
        for a, b in zip(np.r_[0, edges], np.r_[edges, t.size], strict=True):
            if b > a:
                log.extend(**{k: data[k][a:b] for k in names})
    sizes = {}
    with h5py.File(path) as f:
        for k in f:
            sizes[k] = f[k].id.get_storage_size()
    return Path(path).stat().st_size, sizes


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir")
    ap.add_argument("--full-mb", type=float, default=493.0)
    ap.add_argument("--full-run", action="store_true",
                    help="--run-dir holds a full run (or full-length stages): no scaling")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    run_dir = Path(args.run_dir) if args.run_dir else Path(tmp.name) / "rep"
    if not args.run_dir:
        subprocess.run([sys.executable, "-m", "magprobe", "run", "--quick", "--out",
                        str(run_dir)], check=True, stdout=subprocess.DEVNULL)
    logs = sorted((run_dir / "logs").glob("*.h5"))
    kinds = {"pipeline": {"drop": ("position_true",)},
             "pipeline_v2": {"drop": ("position_true",), "layout": 2, "chunk_rows": 128},
             "fixed": {}, "float64": {"quantize": False},
             "raw": {"quantize": False, "compression": None}}
    as_run = 0
    total, cpu = dict.fromkeys(kinds, 0), dict.fromkeys(kinds, 0.0)
    field_bytes: dict[str, dict[str, float]] = {k: {} for k in kinds}
    samples, full_samples, full_bytes = 0, 0.0, dict.fromkeys(kinds, 0.0)
    ratios = study_ratios()
    flags, per_log = {}, {}
    for p in logs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = RunLog.load(p)
        n = len(data)
        samples += n
        stage = stage_of(p.stem)
        quick, full = (STAGE_SIM_SECONDS.get((stage, q)) for q in (True, False))
        scale = full / quick if quick and full else ratios.get(p.stem, max(ratios.values()))
        scale = 1.0 if args.full_run else scale
        full_samples += n * scale
        row = {"samples": n, "stage": stage, "full_scale": round(scale, 3)}
        own = {"layout": 2, "chunk_rows": 128} if int(data.attrs.get(
            "schema_version", 3)) == 2 else {}
        size = p.stat().st_size
        as_run += size
        mode = min(BLOCKS, key=lambda m: abs(rewrite(
            data, Path(tmp.name) / f"mode_{p.name}", blocks=BLOCKS[m], **own)[0] - size))
        row.update(blocks=mode, as_run_B_per_sample=round(size / n, 2))
        for kind, kw in kinds.items():
            t0 = time.process_time()
            size, sizes = rewrite(data, Path(tmp.name) / f"{kind}_{p.name}",
                                  blocks=BLOCKS[mode], **kw)
            cpu[kind] += time.process_time() - t0
            total[kind] += size
            full_bytes[kind] += size * scale
            row[f"{kind}_B_per_sample"] = round(size / n, 2)
            for k, v in sizes.items():
                field_bytes[kind][k] = field_bytes[kind].get(k, 0) + v
        per_log[p.stem] = row
        flags[p.stem] = sorted({name for v in np.unique(data.flags)
                                for name in describe_flags(v)})
    raw = total["raw"]
    out = {"benchmark": "logsize", "run_dir": str(run_dir) if args.run_dir else "quick run",
           "logs": len(logs), "samples": samples,
           "baseline": "raw: the same logs rewritten as float64 without a filter",
           "MB": {k: v / 1e6 for k, v in total.items()}, "as_run_MB": as_run / 1e6,
           "ratio_to_raw": {k: v / raw for k, v in total.items()},
           "pipeline_to_pipeline_v2": total["pipeline"] / total["pipeline_v2"],
           "write_and_measure_cpu_s": {k: round(v, 2) for k, v in cpu.items()},
           "bytes_per_sample": {k: v / samples for k, v in total.items()},
           "field_bytes_per_sample": {kind: {k: round(v / samples, 3) for k, v in
                                             sorted(fb.items())}
                                      for kind, fb in field_bytes.items()},
           "projected_full_run_MB": {
               "issue_raw_times_ratio": {k: args.full_mb * v / raw for k, v in total.items()},
               "stage_seconds_scaled": {k: v / 1e6 for k, v in full_bytes.items()},
               "full_run_samples_scaled": int(full_samples)},
           "target_MB": 150.0, "per_log": per_log, "flags_seen": flags}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
