"""`import magprobe` stays light: no matplotlib, h5py or scipy.stats, and no numba
function compiled (or loaded from its cache) at import.  A module-set check in a fresh
interpreter, not a timing (benchmarks/import_time.py measures the time)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import magprobe

SRC = str(Path(magprobe.__file__).resolve().parents[1])
PROBE = """
import json, sys
import magprobe
from numba.core.registry import CPUDispatcher
compiled = sorted({f"{n}.{a}" for n, m in list(sys.modules.items()) if n.startswith("magprobe")
                   for a, o in vars(m).items() if isinstance(o, CPUDispatcher) and o.signatures})
print(json.dumps({"modules": sorted(sys.modules), "compiled": compiled}))
"""


def _probe(code):
    env = dict(os.environ, PYTHONPATH=SRC)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_magprobe_loads_no_heavy_module_and_compiles_nothing():
    res = _probe(PROBE)
    mods = set(res["modules"])
    assert "magprobe.twin" in mods and "magprobe.allocation" in mods   # the probe is real
    heavy = sorted(m for m in mods if m.split(".")[0] in ("matplotlib", "h5py")
                   or m == "scipy.stats" or m.startswith("scipy.stats."))
    assert heavy == [], f"import magprobe loaded {heavy}"
    assert res["compiled"] == []


def test_the_probe_sees_a_heavy_import():
    # the same check flags a module that does load them
    res = _probe(PROBE.replace("import magprobe\n", "import magprobe\nimport h5py\n", 1))
    assert "h5py" in res["modules"]
