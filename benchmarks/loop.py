"""Closed-loop throughput: controller + allocator + camera-rate twin, against real time.

    python benchmarks/loop.py [--seconds 5] [--quick]

Prints JSON: loop steps per second and the ratio to real time at 1606 Hz, for the full
twin (100 kHz magnetic inner loop with hysteresis) and the fast camera-rate twin, both
the default 1606 Hz preset (its command latency included: processing + magnetization
lag), with a PI controller on feedback linearization (the exact allocator inverts the
force model):

* ``python_*``: the Python ``run_loop`` with the optimal allocator's global tracker (a
  full search every sample: the loop of the issue, the named baseline), with its fast
  tracker, and with the constant-constraint baseline;
* ``compiled_*``: :func:`magprobe.control.fastloop.run_loop_compiled` (the same PI
  controller, exact allocator and twin in one numba kernel per block): ``fast`` (the
  fast tracker's compiled decision, the same as the Python fast tracker's), ``certified``
  (certified warm starts, the global search as fallback) and ``global`` (the global
  search every sample) and ``affine`` (the constant-constraint baseline's affine map:
  the same loop without the exact allocation's cost), with the allocation counts;
* ``plant_only_*``: the twin's stepping kernel alone per frame (the ceiling), from
  Python and in compiled code (``kernel_*``), and its random draws per frame;
* ``profile_*``: a compiled fast-tracker sample's CPU split into plant kernel, random
  draws, the rest of the loop, allocation, and the full searches' share of it, against
  the 20.8 µs a sample may take at the target;
* ``segments_*``: the compiled loop with the fast tracker run on for ``--segments``
  successive 5 s segments with one twin and one tracker: steps/s and full searches per
  segment (the tracker's memory of full searches fills in the first segment: a held
  bead's feedback force turns at random, one full search per new direction);
* ``startup_new_process``: two fresh Python processes in turn each run a short compiled
  loop: CPU and wall time of that first run and numba's cache hits and misses of the
  block kernel (the first process may compile; the second loads it from the cache).

* ``baseline_*`` (``--baseline REV``, default 9191d34, the commit before the read-only Hall noise):
  today's loop measured in the same run — this script run in a child process on that
  commit's ``src`` (``git archive`` into ``~/.cache/magprobe-bench/<rev>``, numba cache
  kept there), the same ``profile`` parts and compiled fast/affine loops, and the ratio
  of this tree's steps per CPU second to it (``vs_baseline_cpu``);  ``--baseline none``
  skips it.  ``--profile-only`` prints just those parts (what the child runs).

Every compiled case reports ``vs_python`` (its steps/s over the Python loop's with the
global tracker on the same twin mode, measured in this run), ``vs_python_fast`` (over
the Python loop with the same fast tracker) and ``real_time_ratio`` (simulated / wall
time), and the same per CPU second of this process (``*_cpu``: the time the loop had a
core, which is what "on one core" means on a shared machine); the target is
``target_steps_per_second`` (48k steps/s = 30× real time) on one core, judged on the
CPU-time rate.  ``load_average`` says how busy the machine was.
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np
from _util import emit

from magprobe.allocation import OptimalAllocator
from magprobe.control.controllers import PIController
from magprobe.control.fastloop import run_loop_compiled
from magprobe.control.loop import run_loop
from magprobe.experiments.common import controller_model, make_allocator
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import Twin, TwinConfig

TARGET = 48_000.0
#: The controllers' model: "nominal" (K_I of Eq. 2.8) or "measured" (Eq. 2.19), --model.
MODEL = {"kind": "nominal"}


def _model():
    from magprobe.actuator import Actuator
    return controller_model(Actuator.hexapole(flux_matrix=MODEL["kind"]))


def one(mode, allocator, seconds, engine="python", allocation=None):
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    model = _model()

    def run(duration):
        plant = Twin(cfg, seed=0)
        kp = TrapSettings.nominal(cfg.camera_rate).kp(0.47)   # priors, not the twin's truth
        ctrl = PIController(kp, 0.2 * kp / 0.05)
        if allocator == "fast":
            alloc = OptimalAllocator(model).tracker("fast")
        else:
            alloc = make_allocator(allocator, model)
        if engine == "python":
            return run_loop(plant, ctrl, alloc, np.zeros(3), duration), alloc
        return run_loop_compiled(plant, ctrl, alloc, np.zeros(3), duration,
                                 allocation=allocation), alloc

    run(0.05)                                                   # compile / warm up
    t0, c0 = time.perf_counter(), time.process_time()
    res, alloc = run(seconds)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"steps": len(res), "wall_s": wall, "cpu_s": cpu, "stopped": bool(res.stopped),
           "steps_per_second": len(res) / wall, "real_time_ratio": seconds / wall,
           "steps_per_cpu_second": len(res) / cpu, "real_time_ratio_cpu": seconds / cpu}
    if engine == "compiled":
        out |= {k: int(v) for k, v in res.extras.items()}
    if allocator == "fast":
        out["tracker_counts"] = alloc.counts
    return out


@numba.njit
def _frames(advance, n_frames, m, split, args):
    """n_frames camera frames of m inner steps in compiled code, each split in two
    advance calls at ``split`` (0: one call), as a command latency splits them."""
    for _ in range(n_frames):
        if split > 0:
            advance(split, *args)
            advance(m - split, *args)
        else:
            advance(m, *args)


def plant_only(mode, frames=2000):
    """The twin's stepping kernel alone (CPU s per frame): the ceiling of any loop on this
    twin mode.  ``cpu_s_per_frame``: one Python call per frame (~1 µs of call overhead
    included); ``kernel_cpu_s_per_frame``: frames stepped in a compiled loop, each split
    where the preset's command latency splits it in the closed loop, with the coils held
    at a set-point; ``draw_cpu_s_per_frame``: drawing the frame's random tables
    (``prepare``: thermal and camera normals; before 2026-12-22 (9191d34) also one Hall-noise normal
    per pole and inner step, which current drive now draws in the kernel only for the
    sample that is read), which the closed loop pays too, outside the kernel."""
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    twin = Twin(cfg, seed=0)
    hook = twin.compiled_step()
    args = hook.prepare(frames + 1)
    hook.advance(hook.frame_steps, *args)
    c0 = time.process_time()
    for _ in range(frames):
        hook.advance(hook.frame_steps, *args)
    per = (time.process_time() - c0) / frames
    hook.finish()
    twin = Twin(cfg, seed=0)
    twin.apply(np.array([0.5, -0.3, 0.2, 0.1, -0.4, 0.3])[:twin.n_poles])
    hook = twin.compiled_step()
    m = int(hook.frame_steps)
    split = int(getattr(hook, "latency", 0)) % m
    c0 = time.process_time()
    args = hook.prepare(frames + 2)
    draw = (time.process_time() - c0) / (frames + 2)
    _frames(hook.advance, 1, m, split, args)
    c0 = time.process_time()
    _frames(hook.advance, frames, m, split, args)
    kper = (time.process_time() - c0) / frames
    hook.finish()
    return {"cpu_s_per_frame": per, "steps_per_cpu_second": 1.0 / per,
            "kernel_cpu_s_per_frame": kper, "kernel_steps_per_cpu_second": 1.0 / kper,
            "draw_cpu_s_per_frame": draw, "split_at_inner_step": split}


def segments(mode, n_segments, seconds=5.0):
    """Successive compiled runs on one twin and one fast tracker (memory kept)."""
    cfg = TwinConfig.seed_1606().replace(mode=mode)
    kp = TrapSettings.nominal(cfg.camera_rate).kp(0.47)
    plant, ctrl = Twin(cfg, seed=0), PIController(kp, 0.2 * kp / 0.05)
    trk = OptimalAllocator(_model()).tracker("fast")
    out, full = [], 0
    for _ in range(n_segments):
        c0, t0 = time.process_time(), time.perf_counter()
        res = run_loop_compiled(plant, ctrl, trk, np.zeros(3), seconds)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        out.append({"steps": len(res), "steps_per_cpu_second": len(res) / cpu,
                    "steps_per_second": len(res) / wall,
                    "full_searches": trk.counts["full"] - full})
        full = trk.counts["full"]
    return out


def profile(cases, mode, secs, repeats=3):
    """Where a compiled fast-tracker sample's CPU goes (µs per sample, this run; the
    plant kernel, its draws and the affine loop are re-measured ``repeats`` times in
    turn and the least of each is kept, since on a shared machine contention inflates
    CPU time too):
    ``plant_kernel`` (the stepping kernel in compiled code, split as the latency splits
    the frame), ``random_draws`` (its random tables), ``loop_rest`` (camera read-out,
    safety, controller, command queue, output arrays, the per-block Python: the affine
    loop minus the two), ``allocation`` (the fast tracker: the fast loop minus the affine
    loop, whose allocation is a 6 × 7 affine map) and ``full_searches`` (the fast loop's
    full searches at the full search's cost, ``full_search_us``, measured here in
    compiled code at the loop's first positions)."""
    fast = cases[f"compiled_{mode}_fast"]
    us = lambda c: 1e6 / c["steps_per_cpu_second"]   # noqa: E731
    plant, draws, affine = [], [], []
    for _ in range(repeats):
        pl = plant_only(mode)
        plant.append(1e6 * pl["kernel_cpu_s_per_frame"])
        draws.append(1e6 * pl["draw_cpu_s_per_frame"])
        affine.append(us(one(mode, "constant", secs, "compiled", "affine")))
    plant, draws, aff_us = min(plant), min(draws), min(affine)
    full_us = _full_search_us()
    full = fast["allocation_searches"] * full_us / fast["steps"]
    return {"total_fast": us(fast), "total_affine": aff_us, "plant_kernel": plant,
            "random_draws": draws, "loop_rest": aff_us - plant - draws,
            "allocation": us(fast) - aff_us, "full_searches": full,
            "full_search_us": full_us,
            "budget_at_target": 1e6 / TARGET}


def _full_search_us(n=100):
    """CPU µs of one full search (the tracker's fallback) in compiled code, at held-bead
    positions near the centre with random force directions (seeded)."""
    from magprobe.allocation import _kernels as kern
    alloc = OptimalAllocator(_model())
    rng = np.random.default_rng(0)
    pa = rng.normal(scale=50e-9, size=(n, 3))
    f = rng.normal(size=(n, 3)) * 3e-12
    args = (alloc._charges, alloc._t, alloc._alpha, alloc._w, int(alloc.n_starts),
            int(alloc._maxit), int(alloc.dual_iterations), int(alloc.sheet_rings),
            int(alloc.sheet_phi), 4)
    kern.solve_candidates_point(pa[0], f[0], *args)
    c0 = time.process_time()
    for i in range(n):
        kern.solve_candidates_point(pa[i], f[i], *args)
    return 1e6 * (time.process_time() - c0) / n


_CHILD = """
import json, time
c0, t0 = time.process_time(), time.perf_counter()
import numpy as np
from magprobe.allocation import OptimalAllocator
from magprobe.control.controllers import PController
from magprobe.control.fastloop import block_kernel, run_loop_compiled
from magprobe.experiments.common import controller_model
from magprobe.experiments.settings import TrapSettings
from magprobe.twin import Twin, TwinConfig
c1, t1 = time.process_time(), time.perf_counter()
run_loop_compiled(Twin(TwinConfig.seed_1606(), seed=0),
                  PController(TrapSettings.nominal(1606.0).kp(0.47)),
                  OptimalAllocator(controller_model()).tracker("fast"), np.zeros(3), 0.01)
print(json.dumps({"import_cpu_s": c1 - c0, "first_run_cpu_s": time.process_time() - c1,
                  "first_run_wall_s": time.perf_counter() - t1,
                  "cache_hits": sum(block_kernel.stats.cache_hits.values()),
                  "cache_misses": sum(block_kernel.stats.cache_misses.values())}))
"""


def startup_new_process():
    import json
    import subprocess
    import sys
    from pathlib import Path
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = dict(os.environ, PYTHONPATH=src)
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                             env=env, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {"first_process": runs[0], "second_process": runs[1]}


#: The loop before the read-only Hall noise (Hall noise drawn for every ADC sample).
BASELINE_REV = "9191d34"


def profile_only(mode, secs, repeats=3):
    """The profile parts of one twin mode (plant kernel, draws, affine loop, fast loop;
    CPU µs per sample, least of ``repeats``) without the Python-loop cases."""
    fast = one(mode, "fast", secs, "compiled")
    prof = profile({f"compiled_{mode}_fast": fast}, mode, secs, repeats)
    return {"compiled_fast_steps_per_cpu_second": fast["steps_per_cpu_second"],
            "compiled_affine_steps_per_cpu_second": 1e6 / prof["total_affine"],
            "profile": prof}


def baseline(rev, mode, secs):
    """:func:`profile_only` on commit ``rev``'s tree, in a child process (see the module
    docstring), or None when ``rev`` is "none"."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    if rev == "none":
        return None
    root = Path(__file__).resolve().parents[1]
    sha = subprocess.run(["git", "rev-parse", "--short=12", rev], cwd=root, check=True,
                         capture_output=True, text=True).stdout.strip()
    dest = Path.home() / ".cache" / "magprobe-bench" / sha
    if not (dest / "src" / "magprobe").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        arch = subprocess.run(["git", "archive", sha, "src"], cwd=root, check=True,
                              capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=arch, check=True)
    env = dict(os.environ, PYTHONPATH=str(dest / "src"))
    out = subprocess.run([sys.executable, __file__, "--profile-only", "--mode", mode,
                          "--seconds", str(secs), "--model", MODEL["kind"]], capture_output=True, text=True, env=env,
                         check=True)
    res = json.loads(out.stdout)
    res["rev"] = sha
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--segments", type=int, default=4,
                    help="successive 5 s compiled segments per twin mode (segments_*)")
    ap.add_argument("--baseline", default=BASELINE_REV,
                    help="git revision of today's loop, measured in the same run "
                         "(baseline_*), or 'none'")
    ap.add_argument("--profile-only", action="store_true",
                    help="print only the profile parts of --mode (the baseline child)")
    ap.add_argument("--mode", default="full", choices=("full", "fast"))
    ap.add_argument("--model", default="nominal", choices=("nominal", "measured"),
                    help="the controllers' flux matrix (the twin's truth is unchanged)")
    args = ap.parse_args(argv)
    MODEL["kind"] = args.model
    secs = 1.0 if args.quick else args.seconds
    if args.profile_only:
        import json
        print(json.dumps(profile_only(args.mode, secs)))
        return
    load0 = os.getloadavg()[0]
    cases = {"startup_new_process": startup_new_process()}
    for mode in ("full", "fast"):
        for alloc in ("optimal", "fast", "constant"):
            cases[f"python_{mode}_{alloc}"] = one(mode, alloc, secs)
        cases[f"plant_only_{mode}"] = plant_only(mode)
        base = cases[f"python_{mode}_optimal"]
        base_fast = cases[f"python_{mode}_fast"]
        for allocation in ("fast", "certified", "global", "affine"):
            alloc = {"fast": "fast", "affine": "constant"}.get(allocation, "optimal")
            c = one(mode, alloc, secs, "compiled", allocation)
            c["vs_python"] = c["steps_per_second"] / base["steps_per_second"]
            c["vs_python_cpu"] = c["steps_per_cpu_second"] / base["steps_per_cpu_second"]
            c["vs_python_fast_cpu"] = (c["steps_per_cpu_second"]
                                       / base_fast["steps_per_cpu_second"])
            c["meets_target"] = c["steps_per_cpu_second"] >= TARGET
            cases[f"compiled_{mode}_{allocation}"] = c
        cases[f"profile_{mode}"] = profile(cases, mode, secs)
        seg = segments(mode, 1 if args.quick else args.segments)
        for r in seg:
            r["meets_target"] = r["steps_per_cpu_second"] >= TARGET
        cases[f"segments_{mode}"] = seg
        base_run = baseline(args.baseline, mode, secs)
        if base_run is not None:
            here = cases[f"compiled_{mode}_fast"]["steps_per_cpu_second"]
            here_aff = cases[f"compiled_{mode}_affine"]["steps_per_cpu_second"]
            base_run["vs_baseline_cpu"] = (
                here / base_run["compiled_fast_steps_per_cpu_second"])
            base_run["affine_vs_baseline_cpu"] = (
                here_aff / base_run["compiled_affine_steps_per_cpu_second"])
            cases[f"baseline_{mode}"] = base_run
    emit("loop", {"camera_rate_Hz": 1606.0,
                  "twin": "TwinConfig.seed_1606() (command latency included), seed 0",
                  "controller": "PIController on the exact allocator (feedback linearization)",
                  "controller_model": MODEL["kind"],
                  "baseline": "python run_loop with the optimal allocator's global tracker "
                              "(same twin mode)",
                  "target_steps_per_second": TARGET, "simulated_seconds": secs,
                  "load_average": [load0, os.getloadavg()[0]], "cpus": os.cpu_count(),
                  "cases": cases})


if __name__ == "__main__":
    main()
