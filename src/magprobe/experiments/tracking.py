"""3-D tracking along circles: optimal inverse vs constant constraints (Fig. 3.12–3.14),
and the stabilization grid (Fig. 3.8–3.9).

Tracking: the bead follows 40 µm circles in three xy planes 5 µm apart, then 10 µm
circles in the yz and xz planes at the centre and at four points around it, at
5 µm/s.  The same path is run with each allocator; the tracking-error standard
deviation per axis and the mean current norm are compared.

Stabilization: the bead is held for ``dwell`` s at each point of three 5×5 layers
10 µm apart (zig-zag, 5 µm/s moves); the Brownian std per point and the current norms
are compared between allocators.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..control.controllers import PController
from ..control.safety import SafetyMonitor
from .common import config_attrs, make_allocator, maybe_log, run_standard_loop, spawn_seeds
from .settings import TrapSettings

#: The seed's tracking-error std (nm, x, y, z), §3.4.
SEED_TRACKING_STD_NM = {"optimal": (57.82, 43.81, 42.01), "constant": (123.10, 63.08, 109.83)}


#: Default K_p as a fraction of the controller's stability limit πγ̂/(2τ̂_D).
DEFAULT_KP_FRACTION = 0.48


@dataclass
class AllocatorComparison:
    """Per-allocator results of one path (SI)."""

    name: str
    error_std: dict            # allocator -> (3,) m
    error_mean: dict           # allocator -> (3,) m
    current_norm: dict         # allocator -> mean |I|, A
    peak_current: dict         # allocator -> max |I_i|, A
    results: dict = field(default_factory=dict, repr=False)   # allocator -> LoopResult
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name,
                "error_std_m": {k: np.asarray(v).tolist() for k, v in self.error_std.items()},
                "error_mean_m": {k: np.asarray(v).tolist() for k, v in self.error_mean.items()},
                "current_norm_A": dict(self.current_norm),
                "peak_current_A": dict(self.peak_current),
                **{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                   for k, v in self.extra.items()}}


def compare_allocators(path, config=None, allocators=("optimal", "constant"), kp=None,
                       seed=0, settle=0.5, name="tracking", log_dir=None,
                       progress=False, settings: TrapSettings | None = None
                       ) -> AllocatorComparison:
    """Run ``path`` once per allocator on identically seeded twins and compare them.

    ``settings`` (default: nominal priors) supply the controller model and, unless
    ``kp`` (N/m) is given, K_p = 0.48 πγ̂/(2τ̂_D).
    """
    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    if settings is None:
        settings = TrapSettings.nominal(config.camera_rate)
    model = settings.current_model
    seeds = spawn_seeds(seed, 1) * len(allocators)        # same noise for both
    out = AllocatorComparison(name, {}, {}, {}, {})
    duration = float(path.duration)
    start = np.asarray(path(0.0), dtype=float)
    for alloc_name, s in zip(allocators, seeds, strict=True):
        plant = Twin(config, seed=s, initial_position=start)
        k = settings.kp(DEFAULT_KP_FRACTION) if kp is None else kp
        alloc = make_allocator(alloc_name, model, offset=settings.input_offset())
        attrs = config_attrs(config, experiment=name, allocator=alloc_name, kp=k)
        with maybe_log(log_dir, f"{name}_{alloc_name}", attrs, s) as log:
            res = run_standard_loop(plant, PController(k), alloc, path, duration, log=log,
                           safety=SafetyMonitor(max_radius=80e-6), progress=progress,
                           desc=f"{name} ({alloc_name})", max_input=model.input_limit)
        out.results[alloc_name] = res
        out.error_std[alloc_name] = res.error_std(settle)
        out.error_mean[alloc_name] = res.error_mean(settle)
        out.current_norm[alloc_name] = res.current_norm(settle)
        out.peak_current[alloc_name] = float(np.max(np.abs(res.currents)))
        if res.stopped:
            out.extra[f"stopped_{alloc_name}"] = res.stop_reason
    return out


def tracking_experiment(config=None, speed=5e-6, seed=0, quick=False, log_dir=None,
                        progress=False, settings: TrapSettings | None = None
                        ) -> AllocatorComparison:
    """The seed's 3-D circle tracking, optimal vs constant constraints (Fig. 3.12–3.14).

    ``quick``: 20 µm xy circles and the 10 µm yz/xz circles at the centre only.
    """
    from ..control import trajectories as tj
    if quick:
        path = tj.tracking_tour(speed=speed, diameter=20e-6, small_centers=[(0, 0, 0)])
    else:
        path = tj.tracking_tour(speed=speed)
    return compare_allocators(path, config, seed=seed, name="tracking", log_dir=log_dir,
                              progress=progress, settings=settings)


def stabilization_experiment(config=None, dwell=10.0, analysed=7.0, spacing=10e-6,
                             speed=5e-6, layers=3, side=5, seed=0, log_dir=None,
                             progress=False, settings: TrapSettings | None = None
                             ) -> AllocatorComparison:
    """Stabilization grid (Fig. 3.8): Brownian std per point, optimal vs constant.

    The last ``analysed`` seconds of each ``dwell`` are used per point.
    """
    from ..control import trajectories as tj
    grid = tj.stabilization_grid(spacing=spacing, shape=(side, side, layers), dwell=dwell,
                                 speed=speed)
    comp = compare_allocators(grid, config, seed=seed, name="stabilization", log_dir=log_dir,
                              progress=progress, settings=settings)
    holds = grid.holds()
    per_point = {}
    for alloc_name, res in comp.results.items():
        stds = []
        for (t0, t1, _p, _label) in holds:
            m = res.window(max(t0, t1 - analysed), t1)
            stds.append(np.std(res.position[m], axis=0) if np.any(m) else np.full(3, np.nan))
        per_point[alloc_name] = np.array(stds)
        comp.error_std[alloc_name] = np.nanmean(per_point[alloc_name], axis=0)
    comp.extra["points"] = np.array([h[2] for h in holds])
    comp.extra["point_std_m"] = {k: v.tolist() for k, v in per_point.items()}
    return comp
