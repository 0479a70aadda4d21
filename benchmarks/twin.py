"""Benchmark of the digital twin: simulated seconds per wall-clock second.

(a) the camera-rate twin without hysteresis (mode="fast"), target >= 2000x real time;
(b) the full twin with the ~100 kHz magnetic inner loop and hysteresis, target >= 20x.

Each is compared with the same model run as plain Python in the same process
(``magprobe.twin.reference.ReferencePlant``: every compiled kernel replaced by its
interpreted source).  Also reported: the per-frame Python loop a controller runs
(``measure`` + ``apply`` + ``advance`` each camera period), and the same two twins
for the 8-pole octupole (``Actuator.octupole()``), as a ratio to the hexapole's
compiled rate measured in the same run.

Usage: python benchmarks/twin.py [--quick]   (prints JSON)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from magprobe.actuator import Actuator
from magprobe.twin import SpringForce, Twin, TwinConfig
from magprobe.twin.reference import ReferencePlant

U = np.array([0.10, -0.05, 0.08, -0.02, 0.06, -0.12])   # A, a typical trapping set


def _setup(cls, cfg):
    plant = cls(cfg, seed=1)
    plant.set_external_force(SpringForce(1e-6))           # keep the bead near the centre
    plant.apply(np.resize(U, plant.n_poles))
    return plant


def _rate(cls, cfg, sim_seconds, repeats=5):
    """(best, median) simulated-seconds per wall-second and the median per CPU-second
    (process time; robust to other jobs sharing the cores) over ``repeats`` runs of
    sim_seconds/repeats each (after a warm-up)."""
    plant = _setup(cls, cfg)
    plant.step()                                           # compile / warm up
    frames = max(1, int(round(sim_seconds * cfg.camera_rate / repeats)))
    rates, cpu_rates = [], []
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        plant.advance(frames * plant.camera_period)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        rates.append(frames * plant.camera_period / wall)
        cpu_rates.append(frames * plant.camera_period / max(cpu, 1e-9))
    return max(rates), float(np.median(rates)), float(np.median(cpu_rates))


def _loop_rate(cfg, frames):
    plant = _setup(Twin, cfg)
    plant.step()
    u = np.resize(U, plant.n_poles)
    t0 = time.perf_counter()
    for _ in range(frames):
        m = plant.measure()
        plant.apply(u + 0.0 * m.position[0])
        plant.advance(plant.camera_period)
    return frames * plant.camera_period / (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (CI smoke test)")
    args = ap.parse_args(argv)
    q = args.quick
    fast = TwinConfig.seed_1606(mode="fast")
    full = TwinConfig.seed_1606(mode="full", hysteresis=True)
    out = {"benchmark": "twin", "unit": "simulated s per wall s", "quick": q,
           "python": platform.python_version(), "machine": platform.machine()}
    cases = (("camera_rate_no_hysteresis", fast, 2000.0, 2.0 if q else 20.0, 0.01 if q else 0.05),
             ("full_inner_loop_hysteresis", full, 20.0, 0.1 if q else 1.0,
              0.0012 if q else 0.006))
    for name, cfg, target, sim_c, sim_ref in cases:
        compiled, compiled_median, compiled_cpu = _rate(Twin, cfg, sim_c)
        reference, _, reference_cpu = _rate(ReferencePlant, cfg, sim_ref, repeats=1)
        out[name] = {
            "mode": cfg.mode, "hysteresis": cfg.hysteresis, "camera_rate_hz": cfg.camera_rate,
            "inner_rate_hz": cfg.inner_rate, "simulated_s": sim_c,
            "compiled": compiled, "compiled_median": compiled_median,
            "compiled_per_cpu_s": compiled_cpu, "baseline_per_cpu_s": reference_cpu,
            "baseline": "plain-Python reference (ReferencePlant)",
            "baseline_value": reference, "ratio_vs_baseline": compiled / reference,
            "target": target, "meets_target": bool(compiled >= target),
        }
    for name, cfg, sim_c in (("octupole_camera_rate", fast, 2.0 if q else 20.0),
                             ("octupole_full_inner_loop", full, 0.1 if q else 1.0)):
        hexa = out["camera_rate_no_hysteresis" if cfg is fast else "full_inner_loop_hysteresis"]
        octo = cfg.replace(actuator=Actuator.octupole())
        _, _, cpu = _rate(Twin, octo, sim_c)
        out[name] = {"n_poles": 8, "mode": octo.mode, "hysteresis": octo.hysteresis,
                     "simulated_s": sim_c, "compiled_per_cpu_s": cpu,
                     "baseline": "the hexapole twin (compiled, same run, per CPU s)",
                     "baseline_value": hexa["compiled_per_cpu_s"],
                     "ratio_vs_baseline": cpu / hexa["compiled_per_cpu_s"]}
    out["controller_loop_per_frame"] = {
        "note": "measure()+apply()+advance(T) from Python each frame",
        "fast": _loop_rate(fast, 300 if q else 3000),
        "full": _loop_rate(full, 100 if q else 1000),
    }
    try:
        out["load_average_1min"] = os.getloadavg()[0]
    except OSError:  # pragma: no cover
        pass
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
