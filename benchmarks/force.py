"""Force-model throughput: vectorized NumPy and compiled kernels against a per-point
NumPy loop of the same formula, in one run.

    python benchmarks/force.py [--n 100000] [--quick]

Prints JSON: evaluations per second for each path and the ratios to the loop baseline.
Target (issue 2): >= 1e6 evaluations/s vectorized on one core.
"""

from __future__ import annotations

import argparse

import numpy as np
from _util import best_time, emit

import magprobe as mp
from magprobe import field as fk


def per_point_loop(p, u, charges, t, alpha):
    """Baseline: the same formula evaluated one point at a time with NumPy."""
    out = np.empty_like(p)
    for k in range(p.shape[0]):
        phi = t @ u[k]
        r = p[k] - charges
        d = np.sqrt(np.sum(r * r, axis=1))
        b = (phi / d**3) @ r / (4 * np.pi)
        jac = np.zeros((3, 3))
        for i in range(6):
            jac += phi[i] / (4 * np.pi) * (np.eye(3) / d[i] ** 3
                                           - 3 * np.outer(r[i], r[i]) / d[i] ** 5)
        out[k] = alpha * jac @ b
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--quick", action="store_true", help="small n for CI smoke runs")
    args = ap.parse_args(argv)
    n = 5_000 if args.quick else args.n
    rng = np.random.default_rng(0)
    p = rng.uniform(-45e-6, 45e-6, size=(n, 3))
    u = rng.normal(size=(n, 6))
    model = mp.ForceModel(mp.Actuator.hexapole(), mp.Bead.m450())
    act = model.actuator
    alpha = model.bead.susceptibility
    t = model.input_to_flux
    n_loop = min(n, 2000)

    f_vec = model.force(p, u)
    phi = u @ t.T
    fk.force_batch_compiled(p[:10], act.charges, phi[:10], alpha, 0.0, 0.0, False)  # compile
    f_nb = fk.force_batch_compiled(p, act.charges, phi, alpha, 0.0, 0.0, False)
    f_loop = per_point_loop(p[:n_loop], u[:n_loop], act.charges, t, alpha)
    agree = float(np.max(np.abs(f_loop - f_vec[:n_loop])) / np.max(np.abs(f_vec)))
    agree_nb = float(np.max(np.abs(f_nb - f_vec)) / np.max(np.abs(f_vec)))

    t_vec = best_time(lambda: model.force(p, u), repeat=3)
    t_kernel = best_time(lambda: fk.force_from_flux(p, act.charges, u @ t.T, alpha), repeat=3)
    t_nb = best_time(lambda: fk.force_batch_compiled(p, act.charges, u @ t.T, alpha,
                                                     0.0, 0.0, False), repeat=3)
    t_loop = best_time(lambda: per_point_loop(p[:n_loop], u[:n_loop], act.charges, t, alpha),
                       repeat=1) * n / n_loop
    timings = (("validated_vectorized", t_vec), ("numpy_kernel_vectorized", t_kernel),
               ("compiled_numba", t_nb), ("per_point_numpy_loop", t_loop))
    rate = {k: n / v for k, v in timings}
    emit("force", {
        "n_evaluations": n,
        "evaluations_per_second": rate,
        "baseline": "per_point_numpy_loop",
        "ratio_to_baseline": {k: v / rate["per_point_numpy_loop"] for k, v in rate.items()},
        "target_evaluations_per_second": 1e6,
        "target_met_vectorized": rate["validated_vectorized"] >= 1e6,
        "max_relative_disagreement_loop_vs_vectorized": agree,
        "max_relative_disagreement_numba_vs_vectorized": agree_nb,
    })


if __name__ == "__main__":
    main()
