"""Real-time pacing and round-trip latency to a twin served in another process.

    python benchmarks/realtime.py [--seconds 60] [--quick] [--mode fast|full]

Starts ``magprobe serve`` (a subprocess on 127.0.0.1, a free port) and prints JSON:

* round trip of one request (``measure``) and of one loop sample's plant calls
  (measure + apply + advance), median and p99, µs — against the same calls on an
  in-process twin (the named baseline, as a ratio);
* a paced run (``run_loop(..., realtime=True)``) at 1606 Hz against the served twin for
  ``--seconds`` (60; ``--quick``: 5): deadline misses (count, fraction), latency and
  start-lateness statistics — against the same paced run on an in-process twin.

Goals (issue 16, idle machine): p99 round trip <= 200 µs, deadline misses <= 0.1 %.
The numbers depend on the machine and its load; the JSON records the load average.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _util import emit

from magprobe.control.controllers import PController
from magprobe.control.loop import run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.experiments.settings import TrapSettings
from magprobe.plants import RemotePlant
from magprobe.twin import Twin, TwinConfig

SRC = Path(__file__).resolve().parents[1] / "src"


def start_server(mode):
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen([sys.executable, "-m", "magprobe", "serve", "--port", "0",
                             "--mode", mode], stdout=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    if "serving" not in line:
        proc.kill()
        raise RuntimeError(f"server did not start: {line!r}")
    return proc, line.split(" on ")[-1].strip()


def stats_us(v):
    v = np.asarray(v) * 1e6
    return {"median_us": float(np.median(v)), "p99_us": float(np.percentile(v, 99)),
            "max_us": float(np.max(v)), "n": int(v.size)}


def sample_times(plant, n):
    """Wall time of n loop samples' plant calls (measure + apply + advance), s."""
    u = np.zeros(plant.n_poles)
    dt = plant.camera_period
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        plant.measure()
        plant.apply(u)
        plant.advance(dt)
        out[i] = time.perf_counter() - t0
    return out


def paced(plant, cfg, seconds):
    model = controller_model()
    kp = TrapSettings.nominal(cfg.camera_rate).kp(0.48)   # priors, not the twin's truth
    alloc = make_allocator("optimal", model)
    run_loop(Twin(cfg), PController(kp), alloc, np.zeros(3), 0.05)     # compile / warm up
    res = run_loop(plant, PController(kp), make_allocator("optimal", model), np.zeros(3),
                   seconds, max_input=model.input_limit, realtime=True)
    t = res.timing()
    out = {"stopped": res.stopped, "stop_reason": res.stop_reason}
    out |= {k: (v * 1e6 if k.startswith(("latency", "lateness")) else v) for k, v in t.items()}
    return {(k.replace("_median", "_median_us").replace("_p99", "_p99_us")
             .replace("_max", "_max_us").replace("_std", "_std_us")
             if k.startswith(("latency", "lateness")) else k): v for k, v in out.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="paced run length, s (60)")
    ap.add_argument("--quick", action="store_true", help="5 s paced runs, fewer round trips")
    ap.add_argument("--mode", choices=("fast", "full"), default="fast", help="twin mode")
    args = ap.parse_args(argv)
    secs = 5.0 if args.quick else args.seconds
    n_rt = 2000 if args.quick else 20000
    cfg = TwinConfig.seed_1606().replace(mode=args.mode)
    proc, address = start_server(args.mode)
    try:
        with RemotePlant(address, timeout=1.0, record_round_trips=True) as remote:
            for _ in range(200):                                  # warm up
                remote.measure()
            remote.round_trips.clear()
            for _ in range(n_rt):
                remote.measure()
            one = stats_us(remote.round_trips)
            remote_sample = stats_us(sample_times(remote, n_rt))
            remote_paced = paced(remote, cfg, secs)
    finally:
        proc.kill()
        proc.wait(10)
    local = Twin(cfg, seed=0)
    sample_times(local, 200)
    local_sample = stats_us(sample_times(local, n_rt))
    local_paced = paced(Twin(cfg, seed=0), cfg, secs)
    emit("realtime", {
        "camera_rate_Hz": 1.0 / cfg.camera_period, "twin_mode": args.mode,
        "load_average_1min": os.getloadavg()[0], "cpu_count": os.cpu_count(),
        "baseline": "the same calls / paced run on an in-process twin",
        "round_trip_measure": one,
        "sample_plant_calls": {"remote": remote_sample, "local": local_sample,
                               "p99_ratio_remote_to_local":
                                   remote_sample["p99_us"] / local_sample["p99_us"]},
        "paced_seconds": secs,
        "paced_remote": remote_paced, "paced_local": local_paced,
        "goals": {"round_trip_p99_us": 200.0, "deadline_miss_fraction": 1e-3},
    })


if __name__ == "__main__":
    main()
