"""Import weight of ``import magprobe``: time, heavy modules loaded, numba compiles.

Each measurement runs in a fresh subprocess (``python -c``), so nothing is cached in
the interpreter.  ``cold`` imports a copy of the source tree without any
``__pycache__`` (bytecode compiled on the fly, as on the first import after
installing); ``warm`` imports the tree in place, after a first import has written its
bytecode (median of ``--repeat`` processes).  Wall and CPU (``process_time``) seconds
are reported; on a loaded machine the CPU seconds are the steadier number.  The named
baseline is ``import numpy`` in the same kind of process (the floor every numpy
package pays); the ratios are magprobe / numpy.  Also reported: which heavy modules
the import loaded, and how many numba functions were compiled or loaded from cache
during the import (should be 0: they compile on first call).

Usage::

    python benchmarks/import_time.py [--src PATH] [--repeat N]

``--src`` is the folder that holds the ``magprobe`` package (default: this tree's src).
Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import emit  # noqa: E402

HEAVY = ("matplotlib", "h5py", "scipy.stats", "scipy.optimize", "scipy.signal",
         "scipy.integrate", "scipy.interpolate", "numba", "tqdm", "magpylib")

PROBE = r"""
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
import {module}
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
heavy = [m for m in {heavy!r} if m in sys.modules]
compiled = []
if "numba" in sys.modules and {module!r} == "magprobe":
    from numba.core.registry import CPUDispatcher
    for name, mod in list(sys.modules.items()):
        if name.startswith("magprobe"):
            for attr, obj in vars(mod).items():
                if isinstance(obj, CPUDispatcher) and obj.signatures:
                    compiled.append(f"{{name}}.{{attr}}")
print(json.dumps({{"seconds": dt, "cpu_seconds": cpu, "heavy": heavy,
                  "compiled": sorted(set(compiled)), "n_modules": len(sys.modules)}}))
"""


def probe(src: Path, module: str = "magprobe") -> dict:
    code = PROBE.format(module=module, heavy=HEAVY)
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", default=str(Path(__file__).resolve().parents[1] / "src"))
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    src = Path(args.src).resolve()
    if not (src / "magprobe" / "__init__.py").is_file():
        raise SystemExit(f"--src: expected a folder containing magprobe/, got {src}")
    with tempfile.TemporaryDirectory() as tmp:
        shutil.copytree(src / "magprobe", Path(tmp) / "magprobe",
                        ignore=shutil.ignore_patterns("__pycache__"))
        cold = probe(Path(tmp))
    probe(src)                                    # writes the bytecode if missing
    warm_runs = [probe(src) for _ in range(args.repeat)]
    numpy_runs = [probe(src, "numpy") for _ in range(args.repeat)]
    warm = statistics.median(r["seconds"] for r in warm_runs)
    warm_cpu = statistics.median(r["cpu_seconds"] for r in warm_runs)
    base = statistics.median(r["seconds"] for r in numpy_runs)
    base_cpu = statistics.median(r["cpu_seconds"] for r in numpy_runs)
    return emit("import_time", {
        "src": str(src),
        "cold_s": round(cold["seconds"], 4),
        "warm_s": round(warm, 4),
        "baseline": "import numpy (warm, median)",
        "baseline_s": round(base, 4),
        "warm_ratio_to_baseline": round(warm / base, 2),
        "cold_cpu_s": round(cold["cpu_seconds"], 4),
        "warm_cpu_s": round(warm_cpu, 4),
        "baseline_cpu_s": round(base_cpu, 4),
        "warm_cpu_ratio_to_baseline": round(warm_cpu / base_cpu, 2),
        "cold_ratio_to_baseline": round(cold["seconds"] / base, 2),
        "modules_loaded": warm_runs[-1]["heavy"],
        "numba_compiled_at_import": warm_runs[-1]["compiled"],
        "n_modules": warm_runs[-1]["n_modules"],
        "note": "wall times on a shared 2-core machine (other jobs running); the CPU times "
                "(process_time of the importing process) are less sensitive to that load",
    })


if __name__ == "__main__":
    main()
