"""Built-in studies for :func:`magprobe.sweep` and ``magprobe sweep SPEC.toml``.

Each study is a frozen dataclass whose instances are the sweep's ``fn(point, rng)``
(picklable, so they run on Dask workers); its fields are the study's options.

``stability_map``
    P control of the twin at K_p = ``kp_fraction`` × πγ̂/(2τ̂_D) (per axis, γ̂ and τ̂_D
    from a calibration on the twin's data, never its truth) for each ``delay_samples``
    (camera delay, frames) and ``camera_rate`` (Hz): trapping std, growth and
    stable/unstable against Eq. 3.8 and the continuous-loop limit πγ̂/(2τ̂_D), scored
    against the twin's own πγ/(2τ_D) (F. Long, PhD dissertation, The Ohio State
    University, 2016, ch. 3, Eq. 3.8).
``monte_carlo``
    Repeated PSD calibrations (:func:`magprobe.experiments.psd_run.psd_calibration_run`)
    over ``replica`` seeds: trapping std, the fit's relative errors of K_p, γ, τ_D and
    the calibration error (the largest of the three, per axis); :func:`spread` gives
    their mean and standard deviation over the replicas.
``force_envelope``
    Largest force per direction (minimum, mean, maximum over directions) against the
    ``current_limit`` (A) for the ``allocator`` ("optimal" or "constant").
"""

from __future__ import annotations

import functools
import os
from dataclasses import asdict, dataclass, fields

import numpy as np

from .._validation import as_choice, as_int, as_positive


def _twin_seed(rng) -> int:
    return int(rng.integers(0, 2**63 - 1))


#: The camera setup the map's controller settings are calibrated at (the seed's FPGA
#: tracker, :meth:`magprobe.twin.TwinConfig.seed_1606`): rate (Hz), delay frames after
#: the exposure, exposure (fraction of a frame).
SETTINGS_SETUP = (1606.0, 3, 1.0)


def frame_delay(rate, delay_samples, exposure=1.0) -> float:
    """The camera's documented share of the loop delay, s: ``delay_samples`` frames after
    the exposure, half the exposure (to its centroid) and half a frame of hold."""
    return (delay_samples + 0.5 * exposure + 0.5) / rate


@functools.lru_cache(maxsize=8)
def _psd_calibration(mode, duration, seed):
    """(drag (3,), delay, stiffness gain (3,)) from a PSD at a low K_p on the map's twin
    at :data:`SETTINGS_SETUP`, trapped with nominal priors (truth-blind; cached per
    process: the same bytes on every worker)."""
    from ..experiments.calibration_studies import psd_settings
    from ..twin import TwinConfig
    st, run = psd_settings(TwinConfig.seed_1606(mode=mode), seed=seed, duration=duration)
    return st, np.asarray(run.stiffness_ratio, float)


@dataclass(frozen=True)
class StabilityMap:
    """Stability of the delayed P loop on the twin at one (K_p fraction, delay, rate).

    Truth-blind: the controller's drag γ̂, loop delay τ̂_D and force model come from
    ``settings``, never from the twin; the twin's truth (πγ/(2τ_D) with its own drag and
    effective delay) is recorded beside them only to score the boundary.

    Parameters
    ----------
    duration : float, s
        Recorded time per point after ``settle``.
    settle : float, s
    mode : {"fast", "full"}
        Twin mode (fast: closed-form electronics, no hysteresis).
    settings : {"psd", "nominal"}, str path, or TrapSettings
        The controller's knowledge, valid at :data:`SETTINGS_SETUP` (1606 Hz, 3 frames):
        "psd" (default): a PSD calibration on the twin's data (``calibration_duration``
        s at a low K_p with nominal priors: γ̂ per axis, τ̂_D, and the delivered/commanded
        stiffness per axis, which the map divides out of its K_p); "nominal": nominal
        priors (the nominal model delivers ≈ 0.5–0.7 of its commanded stiffness, so the
        boundary moves up to ≈ 1.3–1.5); a path: a calibration file
        (``magprobe calibrate`` / ``magprobe run``'s ``calibration.toml``); or a
        :class:`~magprobe.experiments.settings.TrapSettings`.  At each point
        τ̂_D = :func:`frame_delay` (rate, frames) + the settings' latency beyond the camera
        (τ̂ − :func:`frame_delay` at the settings' setup, ≥ 0).
    calibration_duration : float, s
        Record of the "psd" calibration.
    calibration_seed : int
        Seed of the "psd" calibration's twin.
    growth : float
        A run counts as unstable when it stopped (escaped/diverged), when on some axis
        the std of the second half of the record exceeds ``growth`` × that of the first,
        or when on some axis the std exceeds ``amplitude`` × the Eq. 3.8 optimum (a
        limit cycle held by the current limit).
    amplitude : float

    Point keys: ``kp_fraction`` (of πγ̂/(2τ̂_D)), ``delay_samples`` (int, frames),
    ``camera_rate`` (Hz).
    """

    duration: float = 1.0
    settle: float = 0.25
    mode: str = "fast"
    settings: object = "psd"
    calibration_duration: float = 5.0
    calibration_seed: int = 0
    growth: float = 2.0
    amplitude: float = 10.0

    keys = ("kp_fraction", "delay_samples", "camera_rate")

    def __post_init__(self):
        from ..experiments.settings import TrapSettings
        as_positive(self.duration, "duration")
        as_positive(self.settle, "settle", allow_zero=True)
        as_choice(self.mode, "mode", {"fast", "full"})
        as_positive(self.calibration_duration, "calibration_duration")
        as_int(self.calibration_seed, "calibration_seed", minimum=0)
        s = self.settings
        if not isinstance(s, (str, os.PathLike, TrapSettings)):
            raise TypeError(f"settings: expected 'psd', 'nominal', a calibration file path "
                            f"or TrapSettings, got {type(s).__name__}")
        if isinstance(s, (str, os.PathLike)) and str(s) not in ("psd", "nominal") \
                and not os.path.isfile(s):
            raise ValueError(f"settings: expected 'psd', 'nominal' or an existing "
                             f"calibration file, got {str(s)!r}")
        if as_positive(self.growth, "growth") <= 1.0:
            raise ValueError(f"growth: expected a ratio > 1, got {self.growth}")
        if as_positive(self.amplitude, "amplitude") <= 1.0:
            raise ValueError(f"amplitude: expected a ratio > 1, got {self.amplitude}")

    def config(self, camera_rate, delay_samples):
        """The twin configuration of one point (the seed's 1606 Hz twin, full-frame
        exposure, at ``camera_rate`` with ``delay_samples`` frames of camera delay)."""
        from ..twin import TwinConfig
        return TwinConfig.seed_1606(mode=self.mode, camera_rate=float(camera_rate),
                                    camera_delay_samples=int(delay_samples))

    def controller_settings(self):
        """(TrapSettings, stiffness gain (3,)): what the controller knows at
        :data:`SETTINGS_SETUP`; the gain is delivered/commanded K_p (1 unless "psd")."""
        from ..calibration import Calibration
        from ..experiments.settings import TrapSettings
        s, one = self.settings, np.ones(3)
        if isinstance(s, TrapSettings):
            return s, one
        if str(s) == "nominal":
            rate, frames, _ = SETTINGS_SETUP
            return TrapSettings.nominal(rate, delay_samples=frames), one
        if str(s) == "psd":
            return _psd_calibration(self.mode, float(self.calibration_duration),
                                    int(self.calibration_seed))
        return TrapSettings.from_calibration(Calibration.load(s)), one

    def __call__(self, point, rng) -> dict:
        from ..allocation import OptimalAllocator
        from ..calibration.psd import closed_loop_variance, optimal_trapping, stability_limit
        from ..control.controllers import PController
        from ..control.safety import SafetyMonitor
        from ..experiments.common import run_standard_loop
        from ..twin import Twin
        frac = as_positive(point["kp_fraction"], "kp_fraction")
        rate = as_positive(point["camera_rate"], "camera_rate")
        frames = as_int(point["delay_samples"], "delay_samples", minimum=0)
        settings, gain = self.controller_settings()
        latency = max(settings.delay - frame_delay(*SETTINGS_SETUP), 0.0)
        delay_hat = frame_delay(rate, frames) + latency
        drag_hat = np.asarray(settings.drag, dtype=float)
        limit_hat = np.asarray(stability_limit(drag_hat, delay_hat), dtype=float)
        kp = frac * limit_hat                       # the stiffness the map means to deliver
        model = settings.current_model
        cfg = self.config(rate, frames)
        plant = Twin(cfg, seed=_twin_seed(rng))
        # the compiled loop (experiments.common.loop_engine): same safety trips
        res = run_standard_loop(plant, PController(kp / gain),
                                OptimalAllocator(model).tracker(), np.zeros(3),
                                self.settle + self.duration,
                                safety=SafetyMonitor(max_radius=20e-6, max_error=3e-6,
                                                     error_samples=50),
                                max_input=model.input_limit)
        nan3 = np.full(3, np.nan)
        if res.stopped:
            std, growth = nan3, nan3
        else:
            x = res.position[res.window(self.settle)]
            half = len(x) // 2
            std = np.std(x, axis=0)
            growth = np.std(x[half:], axis=0) / np.std(x[:half], axis=0)
        _, std_min = optimal_trapping(drag_hat, delay_hat, cfg.temperature)
        stable = bool(not res.stopped and np.all(growth < self.growth)
                      and np.all(std < self.amplitude * std_min))
        theory = (np.sqrt(closed_loop_variance(kp, drag_hat, delay_hat, cfg.temperature))
                  if frac < 1.0 else nan3)
        # scores only: the twin's own limit πγ/(2τ_D)
        true_delay = float(plant.effective_loop_delay())
        true_limit = np.asarray(stability_limit(np.asarray(cfg.true_drag, float), true_delay))
        return {"delay": delay_hat, "kp": kp, "limit_kp": limit_hat, "std": std,
                "growth": growth, "theory_std": theory, "theory_min_std": std_min,
                "stable": stable, "theory_stable": bool(frac < 1.0),
                "stopped": bool(res.stopped), "true_delay": true_delay,
                "true_limit_kp": true_limit}


@dataclass(frozen=True)
class MonteCarlo:
    """One PSD calibration run of the trapped bead per ``replica`` (a seed).

    Parameters
    ----------
    duration : float, s
        Trapping record per replica.
    kp_fraction : float
        K_p as a fraction of πγ/(2τ_D).
    camera_rate : {1606, 200}
        The seed setup (TwinConfig.seed_1606 or seed_200).
    mode : {"fast", "full"}

    Point keys: ``replica`` (any value; only its index seeds the run); optional
    ``kp_fraction`` and ``camera_rate`` override the options.
    """

    duration: float = 10.0
    kp_fraction: float = 0.45
    camera_rate: float = 1606.0
    mode: str = "fast"

    keys = ("replica",)
    optional_keys = ("kp_fraction", "camera_rate")

    def __post_init__(self):
        as_positive(self.duration, "duration")
        as_positive(self.kp_fraction, "kp_fraction")
        as_choice(self.mode, "mode", {"fast", "full"})
        if float(self.camera_rate) not in (1606.0, 200.0):
            raise ValueError(f"camera_rate: expected 1606 or 200 (the seed setups), "
                             f"got {self.camera_rate}")

    def __call__(self, point, rng) -> dict:
        from ..experiments.psd_run import psd_calibration_run
        from ..twin import TwinConfig
        rate = float(point.get("camera_rate", self.camera_rate))
        make = TwinConfig.seed_1606 if rate == 1606.0 else TwinConfig.seed_200
        run = psd_calibration_run(make(mode=self.mode), duration=self.duration,
                                  kp_fraction=float(point.get("kp_fraction",
                                                              self.kp_fraction)),
                                  seed=_twin_seed(rng))
        err = run.relative_errors()
        worst = np.max(np.abs(np.stack([err["stiffness"], err["drag"],
                                        np.broadcast_to(err["delay"], (3,))])), axis=0)
        return {"std": np.std(run.positions, axis=0), "stiffness_error": err["stiffness"],
                "drag_error": err["drag"], "delay_error": err["delay"],
                "calibration_error": worst,
                "commanded_stiffness": run.commanded_stiffness, "twin_delay": run.twin_delay}


def fibonacci_directions(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (Fibonacci sphere), shape (n, 3)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5**0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@dataclass(frozen=True)
class ForceEnvelope:
    """Largest force per direction at the centre for one current limit and allocator.

    Parameters
    ----------
    n_directions : int
        Directions on a Fibonacci sphere.

    Point keys: ``current_limit`` (A), optional ``allocator`` ("optimal"/"constant").
    """

    n_directions: int = 64

    keys = ("current_limit",)
    optional_keys = ("allocator",)

    def __post_init__(self):
        as_int(self.n_directions, "n_directions", minimum=1)

    def __call__(self, point, rng) -> dict:
        from ..allocation import ConstantConstraints, OptimalAllocator, force_envelope
        from ..experiments.common import controller_model
        limit = as_positive(point["current_limit"], "current_limit")
        kind = as_choice(point.get("allocator", "optimal"), "allocator",
                         {"optimal", "constant"})
        model = controller_model()
        alloc = OptimalAllocator(model) if kind == "optimal" else ConstantConstraints(model)
        f = np.asarray(force_envelope(alloc, np.zeros(3),
                                      fibonacci_directions(self.n_directions), limit))
        return {"force_min": float(np.min(f)), "force_mean": float(np.mean(f)),
                "force_max": float(np.max(f))}


def spread(result, dim="replica") -> dict:
    """Mean and standard deviation (ddof=1) of every output over ``dim``.

    Returns ``{output: (mean, std)}`` with numpy arrays (the other grid dimensions and the
    output's own axes kept).
    """
    ds = result.to_xarray()
    if dim not in ds.dims:
        raise ValueError(f"dim: expected one of the grid dimensions {list(ds.dims)}, "
                         f"got {dim!r}")
    if ds.sizes[dim] < 2:
        raise ValueError(f"dim: a spread needs at least 2 values along {dim!r}, "
                         f"got {ds.sizes[dim]}")
    out = {}
    for name in result.outputs:
        v = ds[name]
        if v.dtype.kind in "fi":
            out[name] = (np.asarray(v.mean(dim).values), np.asarray(v.std(dim, ddof=1).values))
    return out


STUDIES = {"stability_map": StabilityMap, "monte_carlo": MonteCarlo,
           "force_envelope": ForceEnvelope}


def make_study(name, options=None):
    """The study ``name`` with ``options`` (dict of its fields)."""
    if not isinstance(name, str):
        raise TypeError(f"study: expected a name (str), got {type(name).__name__}")
    if name not in STUDIES:
        raise ValueError(f"study: expected one of {sorted(STUDIES)}, got {name!r}")
    cls = STUDIES[name]
    options = {} if options is None else options
    if not isinstance(options, dict):
        raise TypeError(f"options: expected a table, got {type(options).__name__}")
    allowed = {f.name for f in fields(cls)}
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(f"options: study {name!r} takes {sorted(allowed)}, "
                         f"got unknown {sorted(unknown)}")
    return cls(**options)


def check_study_grid(study, grid) -> None:
    """Every required point key present, none unknown (``grid`` from :func:`make_grid`)."""
    cls = type(study)
    names = set(grid.names)
    missing = set(cls.keys) - names
    unknown = names - set(cls.keys) - set(getattr(cls, "optional_keys", ()))
    name = next(k for k, v in STUDIES.items() if v is cls)
    if missing:
        raise ValueError(f"grid: study {name!r} needs the keys {list(cls.keys)}, "
                         f"missing {sorted(missing)}")
    if unknown:
        raise ValueError(f"grid: study {name!r} takes the keys "
                         f"{list(cls.keys) + list(getattr(cls, 'optional_keys', ()))}, "
                         f"got unknown {sorted(unknown)}")


def study_options(study) -> dict:
    return asdict(study)
