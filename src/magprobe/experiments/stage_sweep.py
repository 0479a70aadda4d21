"""The ``stability_map`` stage of ``magprobe run``: a small stability map on the twin.

P control at K_p = fraction × πγ̂/(2τ̂_D) (γ̂, τ̂_D and the delivered/commanded
stiffness from a PSD calibration of the map's own twin setup, truth-blind) for a few
loop delays (camera delay frames) and camera rates, run through :func:`magprobe.sweep`
(serial: the pipeline already runs two stages at once) into a resumable store under
``OUT/sweeps``; the figure sets the measured stable and unstable points against
K_p/γ̂ = π/(2τ̂_D) (Eq. 3.8's limit) and marks the twin's own limit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Grids of the stage (quick: one rate, a few points; full: three rates).
QUICK_GRID = {"kp_fraction": [0.6, 0.9, 1.1, 1.4], "delay_samples": [1, 2, 4],
              "camera_rate": [400.0]}
FULL_GRID = {"kp_fraction": [0.5, 0.75, 0.9, 1.1, 1.25, 1.5], "delay_samples": [1, 2, 3, 5],
             "camera_rate": [200.0, 400.0, 1606.0]}


def stability_map_run(out, seed=0, quick=False, progress=False, settings="psd"):
    """Run (or resume) the stage's sweep; returns (SweepResult, StabilityMapResult).

    ``settings``: the controller's knowledge (see
    :class:`~magprobe.sweeps.studies.StabilityMap`; default a PSD calibration on the
    twin's data)."""
    from ..sweeps import sweep
    from ..sweeps.stability import stability_summary
    from ..sweeps.studies import StabilityMap
    grid = QUICK_GRID if quick else FULL_GRID
    store = Path(out) / "sweeps" / f"stability_map{'_quick' if quick else ''}.h5"
    res = sweep(StabilityMap(duration=1.0, settle=0.25, settings=settings), grid,
                backend="serial", store=store,
                seed=seed, progress=progress)
    return res, stability_summary(res)


def stage_stability_map(ctx):
    """``magprobe run`` stage: metrics and the map figure."""
    # The map's twin is the fast one (no hysteresis): the calibration stage's force model,
    # fitted on the hysteretic twin, delivers ≈ 0.8 of its commanded stiffness there (the
    # boundary measured at 1.1-1.4 of the twin's limit), so the map calibrates its own
    # setup by PSD (drag, delay and delivered/commanded stiffness), truth-blind.
    settings = "psd"
    res, summ = stability_map_run(ctx.out, seed=ctx.seed + 14, quick=ctx.quick,
                                  settings=settings)
    source = settings if isinstance(settings, str) else settings.source
    bracket = np.stack([summ.lower, summ.upper], axis=-1)
    true_bracket = summ.true_bracket
    metrics = {
        "stability_map.agrees_with_theory": {
            "value": summ.agrees, "unit": "",
            "note": "the calibrated limit πγ̂/(2τ̂_D) lies inside every measured "
                    "stable/unstable bracket and no cell disagrees with Eq. 3.8"},
        "stability_map.mismatched_cells": {"value": summ.mismatches, "unit": "",
                                           "note": f"of {summ.stable.size} points"},
        "stability_map.measured_bracket_fraction": {
            "value": np.round(bracket, 3).tolist(), "unit": "of πγ̂/(2τ̂_D)", "true": 1.0,
            "note": "[largest stable, first unstable] K_p fraction per (delay frames, "
                    f"camera rate); grid resolution {summ.resolution:.3g}"},
        "stability_map.true_bracket_fraction": {
            "value": np.round(true_bracket, 3).tolist(), "unit": "of the twin's πγ/(2τ_D)",
            "true": 1.0,
            "note": "the same brackets scored against the twin's own drag and loop delay "
                    f"(the controller's come from {source})"},
        "stability_map.agrees_with_twin_limit": {
            "value": summ.agrees_with_truth, "unit": "",
            "note": "the twin's πγ/(2τ_D) lies inside every measured bracket"},
        "stability_map.points": {"value": int(res.grid.size), "unit": "",
                                 "note": f"{res.timing['wall_s']:.1f} s"},
    }
    fig = summ.plot()
    text = (f"P control (controller model, γ̂ and τ̂_D from the {source}; optimal "
            "allocator) at K_p = fraction × πγ̂/(2τ̂_D), τ̂_D = the camera's frames + the "
            f"calibrated latency beyond them, for fractions {summ.fractions.tolist()}, "
            f"camera delays {list(map(int, summ.delay_samples))} frames and rates "
            f"{summ.camera_rate.tolist()} Hz, {res.timing['wall_s']:.0f} s through "
            "mp.sweep. A point is unstable when the run escaped or diverged, its spread "
            "grew between the two halves of the record, or it exceeded 10× the Eq. 3.8 "
            "optimum.<pre>" + summ.report() + "</pre>")
    return metrics, {"title": "Stability map: K_p × loop delay × camera rate",
                     "figures": [(fig, "Measured stable (o) and unstable (x) points against "
                                       "the continuous-loop limit K_p/γ = π/(2τ_D)")],
                     "text": text}
