"""Allocation benchmark: exact allocator vs scipy SLSQP, warm-started loop latency,
compact model throughput (Python/numba and generated C).  Prints JSON.

    PYTHONPATH=src python benchmarks/allocation.py [--quick] [--cases N] [--table T.npz]
                                                   [--actuator hexapole|octupole]

Baselines (same cases, same run): ``scipy.optimize.minimize(method="SLSQP")`` from one
random start (what a user would reach for) and from 8 random starts (what it takes
to find the global minimum).  "global" = the case's norm is within 1e-6 relative of
the best norm any method found.

``global_vs_64_starts``: the exact allocator against the compiled 64-start KKT
reference per loop model (nominal and measured K_I, camera frame; 4×10⁴ cases, 2000 in
--quick).  ``trackers``: latency (median, p99), global rate against the full search at
every sample, and the "fast" tracker's counts (fallbacks, rechecks, switches) along a
trapping hold and a tracking tour (6000 samples each, ``--tracker-steps``), for the
"fast", "warm" and "global" modes (the "global" mode is the baseline of
``median_speedup_vs_global``).  Latencies per call from Python: wall clock and the
thread's CPU time (on a shared machine the wall clock adds preemption), over all
samples and after the first 1000 (the fast tracker's memory fills there).  With the
hexapole a third path, ``loop_trapping``, replays the requests of the compiled trapping
loop itself (3 × ``--tracker-steps`` samples: a held bead's feedback force turns at
random, so the memory fills over the first seconds); ``*_last_third`` are the
latencies and full searches over the last third of each path.
``in_kernel_cpu_us_per_call``: the fast tracker's mean CPU per call when compiled code
calls it along the path (no Python per call: what the compiled loop pays).
``full_search_cpu_us``: the full search (the fast tracker's fallback) per call in
compiled code, and its parts (dual Newton; + the starts in its top eigenspace; + the
sheet search), at held-bead positions.
``in_kernel``: the fast tracker's per-call CPU time (thread clock, read in compiled
code around each call, as the compiled loop calls it) along the same paths, for today's
tracker (``baseline``: scheduled full searches, no priming, the same run) and the
rolling one (primed at the trapping paths' set points; also unprimed), with the ratios,
the counts and the non-global samples against the least of the full search and a
64-start reference (see :func:`in_kernel_runs`).
``--trackers-only`` runs these sections alone; ``--in-kernel-only`` just ``in_kernel``.

``compact``: the default ``CompactAllocator.fit(model)`` (also in --quick; or --table):
raw evaluations/s of the compiled kernel and of ``solve()`` with the flagged
switch-region cases handed to the exact solver (baseline: the exact allocator's batch
rate, same run), and the force errors at 10 pN over the ±45 µm cube (20k cases, seed 1,
independent of the fit's validation cases): ``worst``/``p99`` of ``solve()``,
``worst_unflagged`` of the cases the table answers itself, ``flagged_fraction``.
``--compact-only`` runs just this part.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from scipy.optimize import minimize

import magprobe as mp
from magprobe.allocation import CompactAllocator, OptimalAllocator
from magprobe.allocation import _kernels as _kern

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "mpc.h"
int main(int argc, char **argv) {
    int n = atoi(argv[1]), reps = atoi(argv[2]), k, r, bad = 0;
    double *p = malloc(sizeof(double) * 3 * n), *f = malloc(sizeof(double) * 3 * n);
    double *u = malloc(sizeof(double) * MPC_N_INPUTS * n), acc = 0.0;
    struct timespec t0, t1, c0, c1;
    srand(1);
    for (k = 0; k < 3 * n; ++k) {
        p[k] = 40e-6 * (2.0 * rand() / RAND_MAX - 1.0);
        f[k] = 1e-11 * (2.0 * rand() / RAND_MAX - 1.0);
    }
    clock_gettime(CLOCK_MONOTONIC, &t0);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c0);
    for (r = 0; r < reps; ++r) {
        bad += mpc_solve_batch(n, p, f, u, NULL);
        acc += u[r % (MPC_N_INPUTS * n)];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
    printf("%.6f %d %g %.6f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec))
           / ((double)n * reps), bad, acc,
           ((c1.tv_sec - c0.tv_sec) * 1e9 + (c1.tv_nsec - c0.tv_nsec)) / ((double)n * reps));
    return 0;
}
"""


#: tracker samples before the "after warm-up" percentiles (the memory fills there)
WARMUP = 1000


def slsqp(m, f, x0):
    fs = np.linalg.norm(f)
    r = minimize(lambda u: (u @ u, 2 * u), x0, jac=True, method="SLSQP",
                 constraints=[{"type": "eq",
                               "fun": lambda u: (np.einsum("a,kab,b->k", u, m, u) - f) / fs,
                               "jac": lambda u: 2 * np.einsum("kab,b->ka", m, u) / fs}],
                 options={"ftol": 1e-14, "maxiter": 500})
    return r.x


def loop_models(actuator):
    """The models a loop allocates with: the seed's hexapole with the nominal and the
    measured flux matrix (camera frame), or the octupole's nominal one."""
    if actuator != "hexapole":
        return {"nominal/measurement": mp.ForceModel(mp.Actuator.preset(actuator),
                                                     mp.Bead.m450(), frame="measurement")}
    return {f"{k}/measurement": mp.ForceModel(mp.Actuator.hexapole(k), mp.Bead.m450(),
                                              frame="measurement")
            for k in ("nominal", "measured")}


def global_rates(args, rng):
    """Exact allocator against the compiled 64-start KKT reference, per model."""
    from magprobe.allocation import _kernels as kern
    from magprobe.allocation._base import prepare
    n = 2000 if args.quick else 40_000
    out = {}
    for name, model in loop_models(args.actuator).items():
        p = rng.uniform(-45e-6, 45e-6, (n, 3))
        d = rng.normal(size=(n, 3))
        f = 10e-12 * d / np.linalg.norm(d, axis=1, keepdims=True)
        alloc = OptimalAllocator(model)
        alloc.solve(p[:2], f[:2])
        t0 = time.perf_counter()
        res = alloc.solve_detailed(p, f)
        t_ex = time.perf_counter() - t0
        _, pa, ff, _ = prepare(model, p, f)
        t0 = time.perf_counter()
        best, _, _ = kern.multistart_batch(pa, ff, alloc._charges, alloc._t, alloc._alpha,
                                           alloc._w, 64, 30, args.seed)
        t_ref = time.perf_counter() - t0
        ne = np.sum(res.inputs**2, axis=1)
        excess = ne / np.minimum(best, ne) - 1.0
        out[name] = {"cases": n, "global_rate": float(np.mean(excess <= 1e-6)),
                     "not_global": int(np.sum(excess > 1e-6)),
                     "worst_excess": float(excess.max()),
                     "reference_worse": int(np.sum(best > ne * (1 + 1e-6))),
                     "certified_fraction": float(np.mean(res.certified)),
                     "worst_force_error": float(res.force_error.max()),
                     "us_per_case": 1e6 * t_ex / n, "reference_us_per_case": 1e6 * t_ref / n}
    return out


def experiment_paths(steps):
    """A trapping hold (the bead within ±0.3 µm of a set point, PI-like forces of a few
    pN) and a tracking tour (a 20 µm circle at 0.5 Hz, a rotating 10 pN force)."""
    t = np.arange(steps) / 1606.0
    rng = np.random.default_rng(4)
    walk = np.cumsum(rng.normal(scale=0.02e-6, size=(steps, 3)), axis=0)
    walk -= walk.mean(axis=0)
    walk *= 0.3e-6 / max(np.max(np.abs(walk)), 1e-12)
    ftrap = -2e-12 * walk / 0.3e-6 + 1e-12 * rng.normal(size=(steps, 3)) * 0.2
    trap = (np.array([5e-6, -3e-6, 2e-6]) + walk, ftrap)
    tour = (np.stack([20e-6 * np.cos(2 * np.pi * 0.5 * t), 20e-6 * np.sin(2 * np.pi * 0.5 * t),
                      2e-6 * np.sin(2 * np.pi * t)], 1),
            10e-12 * np.stack([np.cos(3 * t), np.sin(3 * t), 0.5 + 0 * t], 1))
    return {"trapping": trap, "tracking": tour}


def loop_trapping_path(steps):
    """The allocation requests of the trapping experiment itself: (camera position,
    desired force) of the compiled closed loop holding the bead at the centre
    (TwinConfig.seed_1606() fast twin, seed 0, PI on the nominal model's exact
    allocation; truth-blind gains): the feedback force of a held bead turns at random."""
    from magprobe.control.controllers import PIController
    from magprobe.control.fastloop import run_loop_compiled
    from magprobe.experiments.common import controller_model
    from magprobe.experiments.settings import TrapSettings
    from magprobe.twin import Twin, TwinConfig
    cfg = TwinConfig.seed_1606().replace(mode="fast")
    kp = TrapSettings.nominal(cfg.camera_rate).kp(0.47)
    res = run_loop_compiled(Twin(cfg, seed=0), PIController(kp, 0.2 * kp / 0.05),
                            OptimalAllocator(controller_model()).tracker("fast"), np.zeros(3),
                            steps / cfg.camera_rate)
    return res.position[:steps].copy(), res.desired_force[:steps].copy()


def tracker_runs(args, rng):
    """Latency and global rate of the trackers along the experiment paths.

    Per call: wall-clock latency from Python (``*_latency_us``) and the CPU time of this
    thread (``*_cpu_us``: what the call costs on a core; on a shared machine the wall
    clock adds preemption).  ``p99_after_warmup_*``: the same over the samples after the
    first ``WARMUP`` (the fast tracker's memory of full searches fills there).  The
    global rate is against the full search (the "global" tracker) at every sample.
    """
    steps = 300 if args.quick else args.tracker_steps
    warm = min(WARMUP, steps // 3)
    out = {}
    paths = experiment_paths(steps)
    if args.actuator == "hexapole":
        paths["loop_trapping"] = loop_trapping_path(3 * steps)
    for name, model in loop_models(args.actuator).items():
        alloc = OptimalAllocator(model)
        for path, (pt, ft) in paths.items():
            steps = len(pt)
            ref = alloc.tracker("global")
            ug = np.array([ref.solve(pt[i], ft[i]) for i in range(steps)])
            for mode in ("fast", "warm", "global"):
                trk = alloc.tracker(mode)
                trk.solve(pt[0], ft[0])
                trk.solve(pt[1], ft[1])
                trk.reset()
                ls, cs, us = [], [], []
                full_at = np.zeros(steps, dtype=bool)
                for i in range(steps):
                    n_full = trk.counts["full"] if mode == "fast" else 0
                    t0, c0 = time.perf_counter(), time.thread_time()
                    us.append(trk.solve(pt[i], ft[i]))
                    cs.append(time.thread_time() - c0)
                    ls.append(time.perf_counter() - t0)
                    full_at[i] = mode == "fast" and trk.counts["full"] > n_full
                us = np.array(us)
                ls, cs = 1e6 * np.array(ls[1:]), 1e6 * np.array(cs[1:])
                nu, ng = np.sum(us**2, axis=1), np.sum(ug**2, axis=1)
                held = ng > 0                            # zero force: zero inputs
                last = slice(2 * steps // 3, None)
                row = {
                    "samples": steps,
                    "median_latency_us": float(np.median(ls)),
                    "p99_latency_us": float(np.quantile(ls, 0.99)),
                    "median_cpu_us": float(np.median(cs)),
                    "p99_cpu_us": float(np.quantile(cs, 0.99)),
                    "p99_after_warmup_latency_us": float(np.quantile(ls[warm:], 0.99)),
                    "p99_after_warmup_cpu_us": float(np.quantile(cs[warm:], 0.99)),
                    "warmup_samples": warm,
                    "global_rate": float(np.mean(nu <= ng * (1 + 1e-6))),
                    "not_global": int(np.sum(nu > ng * (1 + 1e-6))),
                    "worst_excess": float(np.max(nu[held] / ng[held]) - 1.0),
                    "median_cpu_last_third_us": float(np.median(cs[last])),
                    "p99_cpu_last_third_us": float(np.quantile(cs[last], 0.99)),
                    "sign_flips": int(np.sum(np.sum(us[1:] * us[:-1], axis=1) < 0)),
                    "worst_force_error": float(np.max(np.linalg.norm(
                        model.force(pt, us) - ft, axis=1) / np.linalg.norm(ft, axis=1)))}
                if mode == "fast":
                    row["in_kernel_cpu_us_per_call"] = _in_kernel_us(alloc, pt, ft)
                    row["counts"] = dict(trk.counts)
                    row["full_search_fraction"] = trk.counts["full"] / steps
                    row["full_searches_last_third"] = int(np.sum(full_at[last]))
                out[f"{name}/{path}/{mode}"] = row
                if mode == "global":
                    fast = out[f"{name}/{path}/fast"]
                    fast["median_speedup_vs_global"] = (row["median_latency_us"]
                                                        / fast["median_latency_us"])
                    fast["median_cpu_speedup_vs_global"] = (row["median_cpu_us"]
                                                            / fast["median_cpu_us"])
    return out


@numba.njit
def _replay(p, f, charges, t, alpha, w, arot, st, out):
    """The fast tracker's compiled decision over a path, in compiled code (as the
    compiled loop calls it: no Python per sample).  Returns the failed calls."""
    bad = 0
    for i in range(p.shape[0]):
        if _kern.tracker_solve(p[i], f[i], charges, t, alpha, w, arot, *st, out) != 0:
            bad += 1
    return bad


def _in_kernel_us(alloc, pt, ft):
    """Mean CPU µs per call of the fast tracker's decision called from compiled code
    along the path (a fresh tracker; what the compiled loop pays per sample)."""
    trk = alloc.tracker("fast")
    pt, ft = np.ascontiguousarray(pt), np.ascontiguousarray(ft)
    a = alloc
    _replay(pt[:2], ft[:2], a._charges, a._t, a._alpha, a._w, trk._arot, trk.fast_state(),
            trk._out)
    trk.reset()
    c0 = time.process_time()
    bad = _replay(pt, ft, a._charges, a._t, a._alpha, a._w, trk._arot, trk.fast_state(),
                  trk._out)
    cpu = time.process_time() - c0
    if bad:
        raise RuntimeError(f"fast tracker replay: {bad} calls failed")
    return 1e6 * cpu / len(pt)


def full_search_parts(model, n=200, seed=0):
    """CPU µs per call of the full search (the fast tracker's fallback) and its parts, in
    compiled code, at held-bead positions (±50 nm) with random directions (seeded):
    ``dual`` (the dual Newton: λ_max minimization), ``dual_and_angle_starts`` (+ KKT
    Newton from the starts in the dual's top eigenspace), ``full`` (+ the sheet search,
    the rest)."""
    alloc = OptimalAllocator(model)
    rng = np.random.default_rng(seed)
    pa = rng.normal(scale=50e-9, size=(n, 3)) @ np.asarray(
        model._rot if model.frame == "measurement" else np.eye(3))
    f = rng.normal(size=(n, 3)) * 3e-12
    a = alloc
    out = {}
    for name, rings in (("dual", -1), ("dual_and_angle_starts", 0),
                        ("full", int(a.sheet_rings))):
        _parts(pa[:2], f[:2], a._charges, a._t, a._alpha, a._w, int(a.n_starts),
               int(a._maxit), int(a.dual_iterations), rings, int(a.sheet_phi))
        c0 = time.process_time()
        _parts(pa, f, a._charges, a._t, a._alpha, a._w, int(a.n_starts), int(a._maxit),
               int(a.dual_iterations), rings, int(a.sheet_phi))
        out[name] = 1e6 * (time.process_time() - c0) / n
    return out


@numba.njit
def _parts(pa, f, charges, t, alpha, w, n_starts, maxit, dual_maxit, rings, phi):
    acc = 0.0
    for i in range(pa.shape[0]):
        ms, sc, d, fac = _kern.scaled_point_form(pa[i], f[i], charges, t, alpha, w)
        if rings < 0:
            mu, ww, v, g, e1, e2 = _kern.dual_newton(ms, d, dual_maxit)
            acc += g
        else:
            cu, cl, cn, cr, c, b = _kern.solve_unit_candidates(ms, d, n_starts, maxit,
                                                                dual_maxit, rings, phi, 4)
            acc += cn[0]
    return acc


_libc = ctypes.CDLL(None)
_clock_gettime = _libc.clock_gettime
_clock_gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
_clock_gettime.restype = ctypes.c_int
_THREAD_CPU = time.CLOCK_THREAD_CPUTIME_ID


@numba.njit
def _thread_ns(buf):
    """This thread's CPU time in ns (clock_gettime; callable from compiled code)."""
    _clock_gettime(_THREAD_CPU, buf.ctypes)
    return buf[0] * 1e9 + buf[1]


#: the outcome of a call (AllocationTracker.COUNT_NAMES slots), for the cost breakdown
OUTCOMES = {"certified": _kern.C_CERTIFIED, "continued": _kern.C_CONTINUED,
            "remembered": _kern.C_REMEMBERED, "full": _kern.C_FULL}


@numba.njit
def _replay_timed(p, f, charges, t, alpha, w, arot, st, out, us, ns, delta):
    """The fast tracker's decision over a path in compiled code, each call timed in
    thread CPU ns (``ns``; the clock's own cost, ≈ 1 µs, included), inputs into ``us``,
    each call's change of the counters into ``delta`` (n, counts)."""
    buf = np.zeros(2, dtype=np.int64)
    counts = st[-1]
    bad = 0
    for i in range(p.shape[0]):
        before = counts.copy()
        t0 = _thread_ns(buf)
        if _kern.tracker_solve(p[i], f[i], charges, t, alpha, w, arot, *st, out) != 0:
            bad += 1
        ns[i] = _thread_ns(buf) - t0
        us[i] = out
        delta[i] = counts - before
    return bad


def _breakdown(tus, delta):
    """Per-outcome share, median and p99 of the per-call CPU µs ``tus``; the rolling
    search's slices (on continued calls) separately."""
    out = {}
    sl = delta[:, _kern.C_SLICES] > 0
    for name, k in OUTCOMES.items():
        hit = delta[:, k] > 0
        for tag, sel in ((name, hit & ~sl), (name + "+slice", hit & sl)):
            if np.any(sel):
                out[tag] = {"calls": int(sel.sum()), "median_us": float(np.median(tus[sel])),
                            "p99_us": float(np.quantile(tus[sel], 0.99))}
    return out


#: the set points the trapping paths hold (experiment_paths, loop_trapping_path)
SET_POINTS = {"trapping": (5e-6, -3e-6, 2e-6), "loop_trapping": (0.0, 0.0, 0.0)}
#: force directions stored by AllocationTracker.prime at a trap's set point
PRIME_DIRECTIONS = 1000
#: today's tracker's lazy factor (before the rolling search: AllocationTracker.LAZY 0.25)
BASELINE_LAZY = 0.25


def in_kernel_runs(args):
    """Per-call CPU time of the fast tracker's compiled decision as the compiled loop
    calls it (no Python per call), per model and path, for today's tracker
    (``baseline``: scheduled full searches, ``ROLL_RAYS = 0``, ``LAZY = 0.25``, no
    priming) and the new
    one (``rolling``: the rolling sheet search; on the trapping paths primed with
    ``PRIME_DIRECTIONS`` stored searches at the set point before the loop, and also
    ``rolling_unprimed``).  Each variant is replayed ``--repeats`` times on a fresh
    tracker (the decisions are deterministic); ``*_us`` are over the per-call minimum
    of the repeats (the machine's interference removed), ``*_us_single`` over the first
    replay.  ``not_global``: samples whose |u|² exceeds, by more than 1e-6 relative, the
    least of the full search at that sample and a 64-start KKT Newton reference
    (``multistart_batch``, seed ``--seed``)."""
    from magprobe.allocation._base import prepare
    steps = 300 if args.quick else args.tracker_steps
    paths = experiment_paths(steps)
    if args.actuator == "hexapole":
        paths["loop_trapping"] = loop_trapping_path(3 * steps)
    out = {}
    for name, model in loop_models(args.actuator).items():
        a = OptimalAllocator(model)
        for path, (pt, ft) in paths.items():
            pt, ft = np.ascontiguousarray(pt), np.ascontiguousarray(ft)
            n = len(pt)
            _, pa, ff, _ = prepare(model, pt, ft)
            ug, _, _, _ = a._run(pa, ff, None)
            best, _, _ = _kern.multistart_batch(pa, ff, a._charges, a._t, a._alpha, a._w,
                                                64, 30, args.seed)
            ref = np.minimum(np.sum(ug**2, axis=1), best)
            variants = {"baseline": (0, False), "rolling": (None, path in SET_POINTS)}
            if path in SET_POINTS:
                variants["rolling_unprimed"] = (None, False)
            for var, (rays, primed) in variants.items():
                times, row = [], {}
                for rep in range(max(1, args.repeats)):
                    trk = a.tracker("fast")
                    if rays is not None:                  # today's tracker (baseline)
                        trk._tp[_kern.TP_ROLL_RAYS] = rays
                        trk._tp[_kern.TP_LAZY] = BASELINE_LAZY
                    prime_cpu = 0.0
                    if primed:
                        c0 = time.process_time()
                        trk.prime(np.array(SET_POINTS[path]), PRIME_DIRECTIONS)
                        prime_cpu = time.process_time() - c0
                    us, ns = np.zeros((n, a.model.n_poles)), np.zeros(n)
                    delta = np.zeros((n, len(trk.COUNT_NAMES)), dtype=np.int64)
                    if _replay_timed(pt, ft, a._charges, a._t, a._alpha, a._w, trk._arot,
                                     trk.fast_state(), trk._out, us, ns, delta):
                        raise RuntimeError(f"{name}/{path}/{var}: tracker calls failed")
                    times.append(ns / 1e3)
                    if rep == 0:
                        nu = np.sum(us**2, axis=1)
                        held = ref > 0
                        row = {"samples": n, "counts": trk.counts,
                               "not_global": int(np.sum(nu > ref * (1 + 1e-6))),
                               "worst_excess": float(np.max(nu[held] / ref[held]) - 1.0),
                               "reference_below_full_search": int(np.sum(
                                   best < np.sum(ug**2, axis=1) * (1 - 1e-6))),
                               "prime_cpu_s": prime_cpu}
                tmin = np.min(times, axis=0)
                cnt = row["counts"]
                row.update({
                    "median_us": float(np.median(tmin)),
                    "p99_us": float(np.quantile(tmin, 0.99)),
                    "max_us": float(np.max(tmin)),
                    "median_us_single": float(np.median(times[0])),
                    "p99_us_single": float(np.quantile(times[0], 0.99)),
                    "full_searches": cnt["full"], "fallbacks": cnt["fallbacks"],
                    "full_search_fraction": cnt["full"] / n,
                    "breakdown": _breakdown(tmin, delta)})
                out[f"{name}/{path}/{var}"] = row
            for var in list(variants)[1:]:
                r, b = out[f"{name}/{path}/{var}"], out[f"{name}/{path}/baseline"]
                r["median_ratio_vs_baseline"] = r["median_us"] / b["median_us"]
                r["p99_ratio_vs_baseline"] = r["p99_us"] / b["p99_us"]
    return out


def in_kernel_targets(runs):
    """Issue 12's tracker targets on the in-kernel CPU times (worst path, new tracker)."""
    new = [v for k, v in runs.items() if k.endswith("/rolling")]
    return {"in_kernel_median_cpu_us<=20": max(r["median_us"] for r in new) <= 20,
            "in_kernel_p99_cpu_us<=60": max(r["p99_us"] for r in new) <= 60,
            "in_kernel_not_global==0": sum(r["not_global"] for r in new) == 0}


def _tracker_targets(trackers):
    """Issue 12's tracker targets (median ≤ 20 µs, p99 ≤ 60 µs, global), worst path."""
    fast = [v for k, v in trackers.items() if k.endswith("/fast")]
    return {
        "fast_tracker_median_us<=20": max(r["median_latency_us"] for r in fast) <= 20,
        "fast_tracker_median_cpu_us<=20": max(r["median_cpu_us"] for r in fast) <= 20,
        "fast_tracker_p99_us<=60": max(r["p99_latency_us"] for r in fast) <= 60,
        "fast_tracker_p99_cpu_us<=60": max(r["p99_cpu_us"] for r in fast) <= 60,
        "fast_tracker_p99_after_warmup_cpu_us<=60": max(
            r["p99_after_warmup_cpu_us"] for r in fast) <= 60,
        "fast_tracker_p99_last_third_cpu_us<=60": max(
            r["p99_cpu_last_third_us"] for r in fast) <= 60,
        "fast_tracker_global": min(r["global_rate"] for r in fast) == 1.0,
    }


def compact_run(args, model, rng, exact_rate=None):
    """The compact section (see the module docstring)."""
    out = {}
    if args.table:
        comp = CompactAllocator.load(args.table, model=model)
    else:
        t0 = time.perf_counter()
        comp = CompactAllocator.fit(model)
        out["compact_fit_s"] = time.perf_counter() - t0
    nn = 200_000 if args.quick else 2_000_000
    pc = np.ascontiguousarray(rng.uniform(-40e-6, 40e-6, (nn, 3)))
    fc = np.ascontiguousarray(rng.normal(size=(nn, 3)) * 1e-11)
    comp.evaluate(pc[:10], fc[:10])
    t0, c0 = time.perf_counter(), time.process_time()
    comp.evaluate(pc, fc)
    t_c, c_c = time.perf_counter() - t0, time.process_time() - c0
    ns = 20_000 if args.quick else 200_000
    t0 = time.perf_counter()
    comp.solve(pc[:ns], fc[:ns])
    t_s = time.perf_counter() - t0
    stats, _ = comp.force_errors(n=20000, seed=1)
    out["compact"] = {"table": repr(comp), "evaluations_per_s": nn / t_c,
                      "evaluations_per_cpu_s": nn / c_c,
                      "solves_per_s_with_handoff": ns / t_s,
                      "fit_flagged_fraction": comp.flagged_fraction,
                      "flag_tolerance": comp.meta.get("flag_tolerance"),
                      "force_error": stats}
    if exact_rate:
        out["compact"]["handoff_speedup_vs_exact_batch"] = ns / t_s / exact_rate
    if shutil.which("cc"):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            comp.to_c(tmp, name="mpc")
            (tmp / "driver.c").write_text(DRIVER)
            subprocess.run(["cc", "-std=c99", "-O2", "-o", str(tmp / "bench"),
                            str(tmp / "driver.c"), str(tmp / "mpc.c"), "-lm"], check=True)
            line = subprocess.run([str(tmp / "bench"), "10000", "100" if not args.quick else "10"],
                                  check=True, capture_output=True, text=True).stdout.split()
            out["compact_c"] = {"ns_per_evaluation": float(line[0]),
                                "cpu_ns_per_evaluation": float(line[3]), "compiler": "cc -O2",
                                "flagged_or_outside": int(line[1])}
    return out


def compact_targets(out):
    return {"compact_worst_force_error<=0.01": out["compact"]["force_error"]["worst"] <= 0.01,
            "compact_evals_per_s>=1e6": out["compact"]["evaluations_per_s"] >= 1e6,
            "compact_evals_per_cpu_s>=1e6": out["compact"]["evaluations_per_cpu_s"] >= 1e6}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="small run (100 cases; the compact table is still the default fit)")
    ap.add_argument("--cases", type=int, default=None, help="cases (default 1000; quick 100)")
    ap.add_argument("--table", default=None, help="a saved CompactAllocator table (.npz)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--actuator", choices=("hexapole", "octupole"), default="hexapole",
                    help="actuator preset (default the seed's hexapole)")
    ap.add_argument("--tracker-steps", type=int, default=6000,
                    help="samples per tracker path (default 6000; quick 300)")
    ap.add_argument("--trackers-only", action="store_true",
                    help="run only the in-loop tracker section")
    ap.add_argument("--in-kernel-only", action="store_true",
                    help="run only the in-kernel tracker timing (baseline vs rolling)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="replays per in-kernel variant (per-call minimum; default 3)")
    ap.add_argument("--compact-only", action="store_true", help="only the compact section")
    args = ap.parse_args(argv)
    if args.in_kernel_only:
        out = {"in_kernel": in_kernel_runs(args)}
        out["targets"] = in_kernel_targets(out["in_kernel"])
        print(json.dumps(out, indent=2))
        return out
    if args.trackers_only:
        out = {"in_kernel": in_kernel_runs(args), "trackers": tracker_runs(args, None),
               "targets": {},
               "full_search_cpu_us": {k: full_search_parts(m) for k, m in
                                      loop_models(args.actuator).items()}}
        out["targets"] = {**_tracker_targets(out["trackers"]),
                          **in_kernel_targets(out["in_kernel"])}
        print(json.dumps(out, indent=2))
        return out
    n = args.cases or (100 if args.quick else 1000)
    rng = np.random.default_rng(args.seed)
    model = mp.ForceModel(mp.Actuator.preset(args.actuator), mp.Bead.m450())
    k = model.n_poles
    p = rng.uniform(-45e-6, 45e-6, (n, 3))
    d = rng.normal(size=(n, 3))
    f = 10e-12 * d / np.linalg.norm(d, axis=1, keepdims=True)
    m = model.quadratic_form(p)
    out = {"cases": n, "seed": args.seed, "actuator": args.actuator, "n_poles": k}
    if args.compact_only:
        out.update(compact_run(args, model, rng))
        out["targets"] = compact_targets(out)
        print(json.dumps(out, indent=2))
        return out

    # ---------------------------------------------------------------- exact allocator
    alloc = OptimalAllocator(model)
    alloc.solve(p[:2], f[:2])                                      # compile / load cache
    t0 = time.perf_counter()
    res = alloc.solve_detailed(p, f)
    t_detail = time.perf_counter() - t0
    t0 = time.perf_counter()
    u_ex = alloc.solve(p, f)
    t_batch = time.perf_counter() - t0
    lat = []
    for i in range(n):
        t0 = time.perf_counter()
        alloc.solve(p[i], f[i])
        lat.append(time.perf_counter() - t0)
    ferr_ex = np.linalg.norm(model.force(p, u_ex) - f, axis=1) / 10e-12

    # ---------------------------------------------------------------- SLSQP
    u1 = np.empty((n, k))
    lat_s = []
    for i in range(n):
        x0 = rng.normal(size=k)
        t0 = time.perf_counter()
        u1[i] = slsqp(m[i], f[i], x0)
        lat_s.append(time.perf_counter() - t0)
    ferr_s = np.linalg.norm(model.force(p, u1) - f, axis=1) / 10e-12
    n_multi = min(n, 200 if not args.quick else 50)
    t0 = time.perf_counter()
    best_multi = np.full(n, np.inf)
    for i in range(n_multi):
        for _ in range(8):
            x = slsqp(m[i], f[i], rng.normal(size=k))
            e = np.linalg.norm(np.einsum("a,kab,b->k", x, m[i], x) - f[i]) / 10e-12
            if e < 1e-7:
                best_multi[i] = min(best_multi[i], x @ x)
    t_multi = (time.perf_counter() - t0) / n_multi
    n_ex = np.sum(u_ex**2, axis=1)
    n_s = np.where(ferr_s < 1e-6, np.sum(u1**2, axis=1), np.inf)
    best = np.minimum(np.minimum(n_ex, n_s), best_multi)
    glob_ex = np.abs(n_ex - best) <= 1e-6 * best
    glob_s = np.abs(n_s - best) <= 1e-6 * best
    out["exact"] = {
        "solves_per_s_batch": n / t_batch, "solves_per_s_detailed": n / t_detail,
        "median_latency_us_single_call": 1e6 * float(np.median(lat)),
        "worst_force_error": float(ferr_ex.max()),
        "worst_kkt_residual": float(res.kkt_residual.max()),
        "certified_fraction": float(np.mean(res.certified)),
        "global_minimum_rate": float(np.mean(glob_ex)),
    }
    out["slsqp_single_start"] = {
        "solves_per_s": n / float(np.sum(lat_s)),
        "median_latency_us": 1e6 * float(np.median(lat_s)),
        "worst_force_error": float(ferr_s.max()),
        "converged_rate": float(np.mean(ferr_s < 1e-6)),
        "global_minimum_rate": float(np.mean(glob_s)),
    }
    out["slsqp_8_starts"] = {"cases": n_multi, "median_latency_us_per_case": 1e6 * t_multi,
                             "global_minimum_rate": float(np.mean(
                                 np.abs(best_multi[:n_multi] - best[:n_multi])
                                 <= 1e-6 * best[:n_multi]))}
    out["speedup_vs_slsqp_single_batch"] = out["exact"]["solves_per_s_batch"] / \
        out["slsqp_single_start"]["solves_per_s"]
    out["speedup_vs_slsqp_single_single_call"] = out["slsqp_single_start"][
        "median_latency_us"] / out["exact"]["median_latency_us_single_call"]
    out["speedup_vs_slsqp_8_starts_batch"] = (1e6 * t_multi) / (1e6 * t_batch / n)

    # ---------------------------------------------------------------- global, every model
    out["global_vs_64_starts"] = global_rates(args, rng)

    # ---------------------------------------------------------------- in-loop trackers
    out["trackers"] = tracker_runs(args, rng)
    out["full_search_cpu_us"] = {k: full_search_parts(m)
                                 for k, m in loop_models(args.actuator).items()}

    # ---------------------------------------------------------------- compact
    out.update(compact_run(args, model, rng, exact_rate=out["exact"]["solves_per_s_batch"]))
    out["targets"] = {
        "speedup_vs_slsqp>=1000": out["speedup_vs_slsqp_single_batch"] >= 1000,
        **_tracker_targets(out["trackers"]),
        "exact_global_rate>=0.9999": min(r["global_rate"] for r in
                                         out["global_vs_64_starts"].values()) >= 0.9999,
        **compact_targets(out),
    }
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
