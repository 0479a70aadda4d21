"""Run-log size: the compressed logs of a run against the same data stored raw.

    PYTHONPATH=src python benchmarks/logsize.py [--run-dir DIR] [--full-mb 493]

Without ``--run-dir`` it runs ``magprobe run --quick`` into a temporary folder first.
Baseline (same run): every log rewritten with ``compression=None`` (the pre-issue-9
layout: chunked, no filter).  Prints JSON: sizes, the ratio, the projected size of the
full ``magprobe run`` (``--full-mb``: its raw size, 493 MB as measured for issue 9), the
flags seen per log, and the bytes per sample of each field.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import h5py
import numpy as np

from magprobe.io import RunLog
from magprobe.schema import describe_flags


def raw_copy(src, dst):
    with h5py.File(src, "r") as f, h5py.File(dst, "w", libver="latest") as g:
        for k, v in f.attrs.items():
            g.attrs[k] = v
        for k in f:
            ds = f[k]
            g.create_dataset(k, data=ds[()], chunks=ds.chunks, maxshape=ds.maxshape,
                             track_times=False)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir")
    ap.add_argument("--full-mb", type=float, default=493.0)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    run_dir = Path(args.run_dir) if args.run_dir else Path(tmp.name) / "rep"
    if not args.run_dir:
        subprocess.run([sys.executable, "-m", "magprobe", "run", "--quick", "--out",
                        str(run_dir)], check=True, stdout=subprocess.DEVNULL)
    logs = sorted((run_dir / "logs").glob("*.h5"))
    comp = raw = samples = 0
    field_bytes: dict[str, float] = {}
    flags = {}
    for p in logs:
        r = Path(tmp.name) / ("raw_" + p.name)
        raw_copy(p, r)
        comp += p.stat().st_size
        raw += r.stat().st_size
        with h5py.File(p) as f:
            n = f["time"].shape[0]
            samples += n
            for k in f:
                field_bytes[k] = field_bytes.get(k, 0) + f[k].id.get_storage_size()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fl = RunLog.load(p).flags
        flags[p.stem] = sorted({name for v in np.unique(fl) for name in describe_flags(v)})
    ratio = comp / raw
    out = {"benchmark": "logsize", "run_dir": str(run_dir) if args.run_dir else "quick run",
           "logs": len(logs), "samples": samples,
           "baseline": "the same logs rewritten raw (chunked, no filter)",
           "raw_MB": raw / 1e6, "compressed_MB": comp / 1e6,
           "ratio_compressed_to_raw": ratio,
           "bytes_per_sample": {"raw": raw / samples, "compressed": comp / samples},
           "field_bytes_per_sample": {k: v / samples for k, v in sorted(field_bytes.items())},
           "projected_full_run_MB": args.full_mb * ratio, "target_MB": 150.0,
           "flags_seen": flags}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
