"""Shared helpers for the benchmark scripts (timing and JSON output)."""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np


def best_time(fun, repeat=5, number=1):
    """Best wall time (s) of ``number`` calls of ``fun`` over ``repeat`` trials."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fun()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def emit(name, results):
    """Print the benchmark's JSON (with machine info) to stdout."""
    out = {"benchmark": name, "python": sys.version.split()[0],
           "machine": platform.machine(), "numpy": np.__version__, **results}
    print(json.dumps(out, indent=2))
    return out
