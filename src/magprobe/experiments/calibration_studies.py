"""The seed's force-calibration studies on the twin (seed Ch. 2.5, 4.4.2, 4.6.3–4.6.4).

Every study steers the bead with P control and feedback linearization (the controller
knows only a :class:`~magprobe.experiments.settings.TrapSettings`), records the motion
and the inputs, and fits force models to the steered motion with
:func:`magprobe.calibration.fit_force_model` (F = γ̂ v, both sides low-passed, Eq. 4.9).
The drag given to the fits is the one a PSD fit of a trapped bead in the same fluid
measured (:func:`psd_settings`), never the twin's.

* :func:`glycerol_lines_study` — (i) 12 lines at 6.5 µm/s in the glycerol calibration
  liquid: nominal → measured → scaled K̂_I (seed 12.42 → 10.04 → 8.25 pN per point);
* :func:`water_circles_study` — (ii) water, circles at 10 µm/s, hysteresis on, two runs
  with all currents reversed: Hall-based against current-based models (seed 0.087 vs
  0.179 pN), the Hall residuals close to Gaussian;
* :func:`large_force_study` — (iii) glycerol, fields to ~260 G: Langevin-Hall against
  linear-Hall (seed 1.58 vs 2.83 pN);
* :func:`prediction_study` — (iv) the calibrated models on held-out runs (25 µm circles;
  lines 0→1→2→3→4→0 with 2 s dwell).

Each returns a :class:`CalibrationStudy` (fits by model name, thresholds, figures).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..control.controllers import PController
from ..control.loop import run_loop
from ..control.safety import SafetyMonitor
from ..fluid import Fluid
from .common import config_attrs, make_allocator, maybe_log, spawn_seeds
from .settings import TrapSettings

#: The seed's errors per point (pN), PHYSICS.md §10.
SEED_ERROR_PN = {"current-nominal": 12.42, "current-measured": 10.04, "current-scaled": 8.25,
                 "hall": 0.087, "current": 0.179, "hall-linear-large": 2.83,
                 "hall-langevin-large": 1.58}

#: The viscous calibration liquid: Stokes drag 8.5e-6 N·s/m for the 2.25 µm bead, as the
#: seed's "glycerol" (a glycerol–water mixture, η ≈ 0.20 Pa·s).
CALIBRATION_LIQUID = Fluid(viscosity=8.5e-6 / (6 * np.pi * 2.25e-6), name="glycerol (seed)")

#: Low-pass time constant of the force fits, s (Eq. 4.9).
TAU = 0.05


def liquid_config(config=None, fluid=CALIBRATION_LIQUID, **changes):
    """The twin of ``config`` (default seed 1606 Hz) filled with ``fluid`` (bulk drag)."""
    from ..twin import TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    return config.replace(drag=None, fluid=fluid, height=None, **changes)


def psd_settings(config, seed=0, duration=10.0, kp_fraction=0.3, prior=None,
                 log_dir=None, log_name="psd_low_kp"):
    """Drag per axis and loop delay from the PSD of a bead trapped at a low K_p.

    The trap uses the ``prior`` settings (default: nominal priors for the camera rate
    and the twin's fluid as a user would state it) at ``kp_fraction`` of the prior's
    stability limit; :func:`~magprobe.calibration.fit_position_psd` then gives γ̂ per
    axis and τ̂_D (the stderr-weighted mean over the axes).

    Returns
    -------
    (TrapSettings, PSDRun)
        Settings with the fitted drag and delay and the prior's controller models.
    """
    from .psd_run import psd_calibration_run
    if prior is None:
        prior = TrapSettings.nominal(config.camera_rate, fluid=config.fluid)
    run = psd_calibration_run(config, duration=duration, kp_fraction=kp_fraction, seed=seed,
                              settings=prior, log_dir=log_dir, log_name=log_name)
    fit = run.fit
    drag = np.atleast_1d(fit.drag.value).astype(float)
    d, e = np.atleast_1d(fit.delay.value), np.atleast_1d(fit.delay.stderr)
    w = 1.0 / np.where(np.isfinite(e) & (e > 0), e, np.inf) ** 2
    delay = float(np.sum(w * d) / np.sum(w)) if np.sum(w) > 0 else float(np.mean(d))
    st = TrapSettings(drag=drag, delay=delay, current_model=prior.current_model,
                      hall_model=prior.hall_model, source="PSD fit")
    return st, run


def steer(config, path, settings, seed=0, kp_fraction=0.48, name="steer", log_dir=None,
          drive="current", settle=0.2):
    """Degauss, hold ``settle`` s at the path's start, steer along ``path`` with P control.

    Returns ``(LoopResult, t0)``: the run (plant clock: the degauss takes time) and the
    time the path starts.  ``path.reversed_currents`` passes negate every input.
    ``drive="hall"`` uses the Hall model and the twin's Hall inner loop.
    """
    from ..control import trajectories as tj
    from ..twin import Twin
    plant = Twin(config, seed=seed, initial_position=np.asarray(path(0.0), float))
    plant.degauss()
    t0 = plant.t + settle
    full = tj.concatenate(tj.Hold(path.start, t0), path)
    model = settings.model(drive)
    if drive == "hall":
        plant.set_drive("hall")
    kp = settings.kp(kp_fraction)
    attrs = config_attrs(config, experiment=name, kp=kp, settings=settings.source,
                         drive=drive)
    with maybe_log(log_dir, name, attrs, seed) as log:
        res = run_loop(plant, PController(kp), make_allocator("optimal", model), full,
                       path.duration + settle, log=log,
                       safety=SafetyMonitor(max_radius=80e-6), max_input=model.input_limit)
    if res.stopped:
        raise RuntimeError(f"{name}: the steered run stopped: {res.stop_reason}")
    return res, t0


@dataclass
class CalibrationStudy:
    """Fits of one study: model name -> ForceModelFit, plus held-out predictions.

    Attributes
    ----------
    name : str
    fits : dict name -> ForceModelFit
    predictions : dict name -> prediction result (held-out data), optional
    drag : (3,) N·s/m given to the fits (from the PSD fit)
    checks : dict name -> (passed: bool, text)
    info : dict of plain data (speeds, field range, durations, …)
    """

    name: str
    fits: dict = field(default_factory=dict)
    predictions: dict = field(default_factory=dict)
    drag: np.ndarray | None = None
    checks: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def error_pN(self, name) -> float:
        """Error per point of the fit ``name``, pN."""
        return float(self.fits[name].error_per_point * 1e12)

    def prediction_pN(self, name) -> float:
        return float(self.predictions[name].error_per_point * 1e12)

    def report(self) -> str:
        lines = [f"{self.name}: drag given to the fits {np.round(self.drag, 12).tolist()} "
                 "N·s/m (PSD fit)"]
        for k in self.fits:
            seed = SEED_ERROR_PN.get(k)
            lines.append(f"  {k:24s} error per point {self.error_pN(k):8.4f} pN"
                         + (f"   (seed {seed} pN)" if seed is not None else ""))
        for k in self.predictions:
            lines.append(f"  prediction {k:13s} error per point {self.prediction_pN(k):8.4f} pN")
        for k, (ok, text) in self.checks.items():
            lines.append(f"  [{'pass' if ok else 'FAIL'}] {k}: {text}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"name": self.name, "drag_Ns_per_m": None if self.drag is None else
                np.asarray(self.drag).tolist(),
                "error_per_point_N": {k: float(f.error_per_point) for k, f in self.fits.items()},
                "prediction_error_per_point_N": {k: float(p.error_per_point)
                                                 for k, p in self.predictions.items()},
                "checks": {k: [bool(ok), t] for k, (ok, t) in self.checks.items()},
                "info": self.info}

    def figures(self) -> list:
        """(Figure, caption) pairs: fits against the measured force, residual histograms."""
        from ..report.calibration_figures import study_fit_figure, study_histogram_figure
        figs = [(study_fit_figure(self), f"{self.name}: measured (low-passed γ̂v) and "
                                         "modelled force")]
        figs.append((study_histogram_figure(self), f"{self.name}: residual histograms "
                                                   "with Gaussian curves"))
        return figs
