"""Force-model calibration: fit time with the analytic Jacobian against scipy's
finite-difference Jacobian (the named baseline), on the same synthetic recording.

    python benchmarks/forcefit.py [--seconds 20] [--rate 200] [--quick]

Prints JSON: the wall time of each fit, their ratio, the number of evaluations, and
the agreement of the two solutions.  No target is set by the issue; the ratio shows
what the analytic Jacobians buy (the finite-difference fit needs P extra model
evaluations per Jacobian).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _util import emit

import magprobe as mp
from magprobe.calibration.synthetic import sinusoid_inputs, synthetic_recording
from magprobe.twin.config import DEFAULT_TRUE_BIAS


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--quick", action="store_true", help="short data for CI smoke runs")
    args = ap.parse_args(argv)
    seconds = 5.0 if args.quick else args.seconds
    n = int(seconds * args.rate)
    hall = np.array([1.3e-7, 1.5e-7, 1.4e-7, 1.6e-7, 1.45e-7, 1.35e-7])
    act = mp.Actuator.hexapole(hall_gains=hall, bias=DEFAULT_TRUE_BIAS)
    true = mp.ForceModel(act, mp.Bead.m450_recalibrated(), inputs="hall",
                         magnetization="langevin", frame="measurement")
    rec = synthetic_recording(true, sinusoid_inputs(n, args.rate, 1.0, seed=1), 8.5e-6,
                              args.rate, thermal=295.0, seed=2)
    out = {"samples": n, "rate_hz": args.rate, "model": "hall-langevin"}
    fits = {}
    for jac in ("analytic", "2-point"):
        t0 = time.perf_counter()
        fits[jac] = mp.fit_force_model(rec, "hall-langevin", drag=8.5e-6, jac=jac)
        out[f"time_s_{jac}"] = time.perf_counter() - t0
        out[f"nfev_{jac}"] = fits[jac].nfev
        out[f"error_pN_{jac}"] = fits[jac].error_per_point * 1e12
    out["speedup_vs_2point"] = out["time_s_2-point"] / out["time_s_analytic"]
    a, b = fits["analytic"], fits["2-point"]
    out["max_param_diff_in_stderr"] = float(np.max(np.abs(a.values() - b.values())
                                                   / a.stderrs()))
    out["note"] = "wall times on a shared machine; compare the ratio, not the seconds"
    return emit("forcefit", out)


if __name__ == "__main__":
    main()
