"""RunLog write throughput: per-row ``append`` and block ``extend`` against a baseline of
copying the same rows into preallocated NumPy arrays (no file), in one run.

    python benchmarks/runlog.py [--rows 20000]

Prints JSON: rows per second for each path, the ratios to the baseline, and the share of
the 1606 Hz sample period (623 µs) that one ``append`` takes.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from magprobe.io import DEFAULT_FIELDS, RunLog


def rows(n, rng):
    out = []
    for i in range(n):
        r = {k: rng.standard_normal(s.shape) for k, s in DEFAULT_FIELDS.items()
             if k not in ("time", "flags")}
        out.append(r | {"time": i / 1606.0, "flags": 0})
    return out


def baseline(data):
    """Copy every row into preallocated arrays: the least a per-row logger must do."""
    n = len(data)
    buf = {k: np.empty((n, *s.shape), s.dtype) for k, s in DEFAULT_FIELDS.items()}
    for i, r in enumerate(data):
        for k, v in r.items():
            buf[k][i] = v
    return buf


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=20000)
    args = ap.parse_args()
    data = rows(args.rows, np.random.default_rng(0))
    cols = {k: np.array([r[k] for r in data]) for k in DEFAULT_FIELDS}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        baseline(data)
        t_base = time.perf_counter() - t0
        t0 = time.perf_counter()
        with RunLog.create(Path(tmp) / "a.h5") as log:
            for r in data:
                log.append(**r)
        t_append = time.perf_counter() - t0
        t0 = time.perf_counter()
        with RunLog.create(Path(tmp) / "b.h5") as log:
            log.extend(**cols)
        t_extend = time.perf_counter() - t0
    n = args.rows
    out = {
        "benchmark": "runlog", "python": sys.version.split()[0],
        "machine": platform.machine(), "numpy": np.__version__, "rows": n,
        "baseline": "numpy_buffer (per-row copy into preallocated arrays, no file)",
        "rows_per_s": {"numpy_buffer": n / t_base, "append": n / t_append,
                       "extend": n / t_extend},
        "ratio_to_baseline": {"append": t_base / t_append, "extend": t_base / t_extend},
        "append_share_of_1606hz_period": (t_append / n) * 1606.0,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
