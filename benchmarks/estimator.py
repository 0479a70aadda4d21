"""Benchmark of the joint Kalman estimator against filterpy's KalmanFilter (same run).

The same 3-state model (state [Δx_E[k], Δx_E[k−1], 1/γ], time-varying H and R, Joseph
form) is stepped by

* filterpy ``KalmanFilter`` (predict + update with H and R set per step) — the baseline;
* :class:`magprobe.estimation.JointEstimator` online, one ``update`` per sample — 1 axis
  and 3 axes per call (the loop's use: one call per camera frame);
* the compiled batch path :func:`magprobe.estimation.estimate_force_and_drag`.

Targets: batch ≥ 50× filterpy per axis-step; online update ≤ 5 µs (1606 Hz loop).
Timings are best of several repeats (other jobs may share the cores); the online
update is also given in process CPU time, which other jobs disturb less.

Usage: python benchmarks/estimator.py [--quick]   (prints JSON)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _util import best_time, emit

from magprobe.estimation import JointEstimator, estimate_force_and_drag, simulate_trap
from magprobe.estimation import _kernel as kn
from magprobe.estimation.joint import filter_setup

RATE, D, G = 1606.0, 3, 3.71e-8


def filterpy_steps(x, f, n):
    """Seconds per step of filterpy on the first n samples (one axis)."""
    from filterpy.kalman import KalmanFilter
    _, X, P, par, aux, st = filter_setup(RATE, D, G, n_axes=1, noise=0.6e-9)
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.x, kf.P = X[0].copy(), P[0].copy()
    kf.F = np.array([[1.0, 0, 0], [1, 0, 0], [0, 0, 1]])
    kf.Q = np.diag([st["q_E"][0], 0.0, st["q_theta"][0]])
    tau, kt2, rn, floor = 1 / RATE, par[0, kn.P_KT2], par[0, kn.P_RN], par[0, kn.P_THFLOOR]
    H = np.zeros((1, 3))
    H[0, 0] = 1.0
    R = np.zeros((1, 1))
    z = np.zeros(1)
    t0 = time.perf_counter()
    for k in range(D + 1, n):
        kf.predict()
        H[0, 2] = tau * f[k - 1 - D]
        R[0, 0] = kt2 * max(kf.x[2], floor) + rn
        z[0] = x[k] - x[k - 1]
        kf.update(z, R=R, H=H)
    return (time.perf_counter() - t0) / (n - D - 1)


def online_steps(x, f, n, n_axes):
    est = JointEstimator(RATE, D, G, n_axes=n_axes, noise=0.6e-9)
    xs = np.ascontiguousarray(np.repeat(x[:n, None], n_axes, axis=1))
    fs = np.ascontiguousarray(np.repeat(f[:n, None], n_axes, axis=1))
    est.update(xs[0], fs[0])                       # compile / warm up
    best = best_cpu = np.inf
    for _ in range(3):
        est.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(n):
            est.update(xs[k], fs[k])
        best = min(best, (time.perf_counter() - t0) / n)
        best_cpu = min(best_cpu, (time.process_time() - c0) / n)
    return best, best_cpu


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n_fp = 3000 if args.quick else 20000
    n_batch = 100_000 if args.quick else 1_000_000
    run = simulate_trap(n_batch / RATE, RATE, G, delay=D, noise=0.6e-9, n_axes=1, seed=1)
    x, f = run.position[:, 0], run.model_force[:, 0]
    t_fp = min(filterpy_steps(x, f, n_fp) for _ in range(2))
    t_on1, c_on1 = online_steps(x, f, n_fp, 1)
    t_on3, c_on3 = online_steps(x, f, n_fp, 3)
    estimate_force_and_drag(x[:100], f[:100], RATE, D, drag=G)          # compile
    t_b = best_time(lambda: estimate_force_and_drag(x, f, RATE, D, drag=G, noise=0.6e-9),
                    repeat=3) / x.size
    x3 = np.ascontiguousarray(np.repeat(x[:, None], 3, axis=1))
    f3 = np.ascontiguousarray(np.repeat(f[:, None], 3, axis=1))
    t_b3 = best_time(lambda: estimate_force_and_drag(x3, f3, RATE, D, drag=G),
                     repeat=3) / x3.size
    res = {
        "baseline": "filterpy.kalman.KalmanFilter (predict + update, H and R per step)",
        "condition": "2 shared cores, other jobs running; best of repeats",
        "filterpy_us_per_step": t_fp * 1e6,
        "online_us_per_update_1_axis": t_on1 * 1e6,
        "online_us_per_update_3_axes": t_on3 * 1e6,
        "online_cpu_us_per_update_1_axis": c_on1 * 1e6,
        "online_cpu_us_per_update_3_axes": c_on3 * 1e6,
        "batch_us_per_axis_step": t_b * 1e6,
        "batch_us_per_axis_step_3_axes": t_b3 * 1e6,
        "updates_per_second": {"filterpy": 1 / t_fp, "online_1_axis": 1 / t_on1,
                               "online_3_axes_calls": 1 / t_on3, "batch": 1 / t_b,
                               "batch_3_axes_axis_steps": 1 / t_b3},
        "ratio_batch_vs_filterpy": t_fp / t_b,
        "ratio_online_vs_filterpy": t_fp / t_on1,
        "target_batch_ratio": 50.0,
        "target_online_us": 5.0,
        "batch_target_met": bool(t_fp / t_b >= 50.0),
        "online_target_met": bool(t_on3 * 1e6 <= 5.0),
        "online_target_met_cpu_time": bool(c_on3 * 1e6 <= 5.0),
    }
    emit("estimator", res)


if __name__ == "__main__":
    main()
