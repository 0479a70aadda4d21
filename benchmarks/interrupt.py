"""Ctrl-C / SIGTERM stop time of ``magprobe run`` (two worker processes).

    PYTHONPATH=src python benchmarks/interrupt.py [--trials 3]

Each trial starts ``magprobe run --quick --stages trapping,psd,hall --workers 2``, waits
until the stages have started writing logs, sends the signal to the parent process and
times how long the whole process tree takes to exit (partial metrics and report written).
Prints JSON: stop times per signal, and their ratio to the issue's 2 s target (the named
baseline; main took 70–94 s per the issue, not re-measured here).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def trial(sig, out):
    proc = subprocess.Popen([sys.executable, "-m", "magprobe", "run", "--quick", "--stages",
                             "trapping,psd,hall", "--workers", "2", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while not (out / "logs").is_dir() or not list((out / "logs").glob("*.h5")):
            if proc.poll() is not None or time.time() - t0 > 600:
                raise RuntimeError("the run did not start: " + proc.stderr.read()[-500:])
            time.sleep(0.1)
        time.sleep(1.0)
        t1 = time.perf_counter()
        proc.send_signal(sig)
        proc.wait(timeout=120)
        stop = time.perf_counter() - t1
    finally:
        if proc.poll() is None:
            proc.kill()
    status = json.loads((out / "metrics.json").read_text())["run.status"]["value"]
    return {"seconds": stop, "exit_code": proc.returncode, "status": status}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    args = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for sig in (signal.SIGINT, signal.SIGTERM):
            res[sig.name] = [trial(sig, Path(tmp) / f"{sig.name}{i}")
                             for i in range(args.trials)]
    worst = max(t["seconds"] for v in res.values() for t in v)
    print(json.dumps({"benchmark": "interrupt", "baseline": "target_2s", "trials": res,
                      "worst_seconds": worst, "ratio_worst_to_target": worst / 2.0,
                      "note": "2 cores shared with other jobs: timings under contention"},
                     indent=2))


if __name__ == "__main__":
    main()
