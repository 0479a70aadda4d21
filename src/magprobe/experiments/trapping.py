"""Trapping: Brownian standard deviation against K_p at 200 Hz and 1606 Hz (Fig. 3.16–3.17).

A P controller with feedback linearization holds the bead at the centre; the
standard deviation of the measured position is recorded per axis for a sweep of
stiffnesses, expressed as fractions of the stability limit πγ̂/(2τ̂_D) for the drag and
loop delay of the controller's :class:`~magprobe.experiments.settings.TrapSettings` (a
calibration from data, or nominal priors).  The theory (Eq. 3.8) gives the optimum for
the twin's true drag and loop delay: it is the score, never a gain.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..control.controllers import PController, stability_limit
from ..control.safety import SafetyMonitor
from ..control.theory import optimal_trapping
from .common import config_attrs, make_allocator, maybe_log, run_standard_loop, spawn_seeds
from .settings import TrapSettings
from .twin_truth import twin_truth_delay, twin_truth_drag

#: The seed's minimum Brownian standard deviations (nm, x, y, z), §3.5.
SEED_STD_NM = {1606: (31.68, 30.65, 27.34), 200: (51.97, 51.55, 36.32)}
DEFAULT_FRACTIONS = (0.25, 0.35, 0.42, 0.48, 0.55, 0.65, 0.8, 1.3)


@dataclass
class TrappingSweep:
    """Result of :func:`trapping_sweep` (SI).

    Attributes
    ----------
    rate : float, Hz
    fractions : (k,) K_p as fractions of the controller's stability limit πγ̂/(2τ̂_D)
    kp : (k, 3) N/m
    std : (k, 3) m — measured-position std per axis (NaN where the run went unstable)
    stable : (k,) bool — False where the run escaped/diverged, or where on some axis
        the std exceeded three times the Eq. 3.8 value for that K_p (beyond the limit,
        where Eq. 3.8 has no stationary value: three times the optimum)
    drag : (3,) N·s/m; delay : s (the twin's true values: the theory's inputs, scores only)
    theory_std : (k, 3) m — Eq. 3.8 std for each K_p
    theory_min_std : (3,) m; theory_opt_kp : (3,) N/m
    """

    rate: float
    fractions: np.ndarray
    kp: np.ndarray
    std: np.ndarray
    stable: np.ndarray
    drag: np.ndarray
    delay: float
    theory_std: np.ndarray
    theory_min_std: np.ndarray
    theory_opt_kp: np.ndarray
    stop_reasons: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    #: (k,) bool — the safety monitor's oscillation detector fired in the run (replayed on
    #: the recorded error by :func:`oscillating_samples`: the compiled loop does not run it)
    oscillating: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def min_std(self) -> np.ndarray:
        """Minimum over the stable runs of the std, per axis, m."""
        return np.nanmin(np.where(self.stable[:, None], self.std, np.nan), axis=0)

    @property
    def limit_kp(self) -> np.ndarray:
        """The twin's true stability limit πγ/(2τ_D), N/m (scores only)."""
        return stability_limit(self.drag, self.delay)

    @property
    def true_fractions(self) -> np.ndarray:
        """(k, 3) K_p as fractions of the twin's true stability limit (scores only)."""
        return self.kp / self.limit_kp

    def to_dict(self) -> dict:
        return {"rate_Hz": self.rate, "fractions": self.fractions.tolist(),
                "kp_N_per_m": self.kp.tolist(), "std_m": self.std.tolist(),
                "stable": self.stable.tolist(), "drag_Ns_per_m": self.drag.tolist(),
                "delay_s": self.delay, "theory_std_m": self.theory_std.tolist(),
                "theory_min_std_m": self.theory_min_std.tolist(),
                "min_std_m": self.min_std.tolist(), "stop_reasons": self.stop_reasons,
                "oscillating": self.oscillating.tolist(), "settings": self.settings}


def oscillating_samples(error, osc_window=256, max_std=250e-9) -> np.ndarray:
    """Per sample, whether :class:`~magprobe.control.safety.SafetyMonitor`'s oscillation
    detector flags ``OSCILLATING`` for this error record (a fixed set-point).

    The detector's arithmetic, vectorized: the mean of the first ``osc_window`` samples
    of e and e², then EWMAs of weight 1/``osc_window``; flagged where the largest
    per-axis variance exceeds ``max_std``² (m).  For runs on the compiled loop, which
    does not run that detector.  Non-finite samples (lost frames) are skipped, as the
    monitor skips them, and are not flagged.

    Parameters
    ----------
    error : (n, 3) m — desired minus measured position per sample.
    osc_window : int, samples; max_std : float, m (the monitor's thresholds)
    """
    from scipy.signal import lfilter
    e = np.asarray(error, dtype=float)
    out = np.zeros(len(e), dtype=bool)
    ok = np.all(np.isfinite(e.reshape(len(e), -1)), axis=1)
    if not ok.all():            # the monitor skips a lost frame (flagged LOST, not this)
        out[ok] = oscillating_samples(e[ok], osc_window, max_std)
        return out
    w = int(osc_window)
    if len(e) < w:
        return out
    a = 1.0 / w
    moments = []
    for x in (e, e * e):
        m0 = x[:w].mean(axis=0)
        m = lfilter([a], [1.0, a - 1.0], x[w:], axis=0, zi=((1.0 - a) * m0)[None, :])[0]
        moments.append(np.vstack([m0[None, :], m]))
    var = np.max(moments[1] - moments[0] ** 2, axis=1)
    out[w - 1:] = var > float(max_std) ** 2
    return out


def trapping_sweep(config=None, fractions=DEFAULT_FRACTIONS, duration=20.0, settle=0.5,
                   seed=0, allocator="optimal", log_dir=None, progress=False,
                   settings: TrapSettings | None = None, degauss=False) -> TrappingSweep:
    """Sweep K_p (fractions of πγ/(2τ_D)) and record the Brownian std at the centre.

    Parameters
    ----------
    config : TwinConfig, optional
        Default ``TwinConfig.seed_1606()``.
    fractions : sequence of float
        K_p per axis as fractions of the stability limit πγ̂/(2τ̂_D) of ``settings``.
    duration : float, s
        Recorded time per K_p (after ``settle`` s).
    seed : int
    allocator : {"optimal", "constant"}
    log_dir : path, optional
        Write one HDF5 run log per K_p there.
    settings : TrapSettings, optional
        Drag, delay and controller model (default: nominal priors at the camera rate).
    degauss : bool
        Start every K_p from the twin's default (incomplete) degauss, as the lab and the
        steering runs do, instead of its never-magnetised poles (default False).
    """
    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    fractions = np.asarray(fractions, dtype=float)
    seeds = spawn_seeds(seed, fractions.size)
    if settings is None:
        settings = TrapSettings.nominal(config.camera_rate)
    probe = Twin(config, seed=seeds[0])
    drag, delay = twin_truth_drag(config), twin_truth_delay(probe)     # the theory's inputs
    temp = config.temperature
    kp = fractions[:, None] * settings.stability_limit[None, :]
    model = settings.current_model
    std = np.full((fractions.size, 3), np.nan)
    stable = np.zeros(fractions.size, dtype=bool)
    theory = np.full((fractions.size, 3), np.nan)
    from ..control.theory import closed_loop_variance
    kopt, smin = optimal_trapping(drag, delay, temp)
    reasons = []
    oscillating = np.zeros(fractions.size, dtype=bool)
    it = range(fractions.size)
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(it, desc=f"trapping {config.camera_rate:.0f} Hz", unit="Kp", leave=False)
    for i in it:
        plant = Twin(config, seed=seeds[i])
        if degauss:
            plant.degauss()
        ctl = PController(kp[i])
        alloc = make_allocator(allocator, model, offset=settings.input_offset())
        # the file name carries K_p's value: mean over the axes, pN/µm, and the fraction
        name = (f"trapping_{config.camera_rate:.0f}Hz_kp{np.mean(kp[i]) * 1e6:.3g}pN_um"
                f"_f{fractions[i]:.2f}")
        attrs = config_attrs(config, experiment="trapping", kp=kp[i], fraction=fractions[i],
                             allocator=allocator)
        monitor = SafetyMonitor(max_radius=20e-6, max_error=3e-6, error_samples=50)
        with maybe_log(log_dir, name, attrs, seeds[i]) as log:
            res = run_standard_loop(plant, ctl, alloc, np.zeros(3), settle + duration,
                                    log=log, safety=monitor, max_input=model.input_limit)
        oscillating[i] = bool(np.any(oscillating_samples(
            res.desired_position - res.position, monitor.osc_window, monitor.max_std)))
        var = closed_loop_variance(kp[i], drag, delay, temp)     # inf beyond the true limit
        theory[i] = np.where(np.isfinite(var), np.sqrt(var), np.nan)
        reasons.append(res.stop_reason)
        if res.stopped:
            continue
        s = np.std(res.position[res.window(settle)], axis=0)
        std[i] = s
        ref = np.where(np.isfinite(theory[i]), theory[i], smin)
        stable[i] = bool(np.all(s < 3 * ref))
    return TrappingSweep(rate=config.camera_rate, fractions=fractions, kp=kp, std=std,
                         stable=stable, drag=drag, delay=delay, theory_std=theory,
                         theory_min_std=np.asarray(smin, float),
                         theory_opt_kp=np.asarray(kopt, float), stop_reasons=reasons,
                         oscillating=oscillating,
                         settings=settings.to_dict())
