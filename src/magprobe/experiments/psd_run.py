"""PSD calibration of a trapped bead on the twin (Eq. 3.8, Fig. 3.15).

The bead is trapped at the centre with P control for ``duration`` s; the measured
positions are fitted with :func:`magprobe.calibration.fit_position_psd` and the
fitted K_p, γ and τ_D are set beside the twin's true values.

For the truth to be well defined the controller here uses the twin's own force
model, Langevin bead included (a calibrated controller), and the poles are run
without hysteresis: then the delivered stiffness equals the commanded K_p.  With the
nominal model, or with hysteresis (whose minor loops lower the incremental gain by a
few %), the delivered stiffness differs from the commanded one and the fit measures
that instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.controllers import PController, stability_limit
from ..control.loop import run_loop
from .common import config_attrs, maybe_log


@dataclass
class PSDRun:
    """Fit of one trapping run against the twin's truth (SI)."""

    fit: object                 # PSDFit
    true_stiffness: np.ndarray  # (3,) N/m
    true_drag: np.ndarray       # (3,) N·s/m
    true_delay: float           # s
    positions: np.ndarray       # (n, 3) m
    rate: float

    def relative_errors(self) -> dict:
        """fit/true − 1 per axis for stiffness, drag and delay."""
        fit = self.fit
        return {"stiffness": np.atleast_1d(fit.stiffness.value) / self.true_stiffness - 1,
                "drag": np.atleast_1d(fit.drag.value) / self.true_drag - 1,
                "delay": np.atleast_1d(fit.delay.value) / self.true_delay - 1}


def psd_calibration_run(config=None, duration=60.0, kp_fraction=0.45, seed=0,
                        calibrated_controller=True, log_dir=None, progress=False,
                        **fit_kwargs) -> PSDRun:
    """Trap, record ``duration`` s at the camera rate and fit the position PSD."""
    from ..allocation import LangevinAllocator, OptimalAllocator
    from ..allocation.wrappers import BranchTracker
    from ..calibration import fit_position_psd
    from ..force import ForceModel
    from ..twin import Twin, TwinConfig
    from .common import controller_model
    config = TwinConfig.seed_1606() if config is None else config
    if calibrated_controller:
        config = config.replace(hysteresis=False)
    plant = Twin(config, seed=seed)
    drag = np.asarray(config.true_drag, dtype=float)
    delay = float(plant.effective_loop_delay())
    kp = kp_fraction * stability_limit(drag, delay)
    if calibrated_controller:
        tm = plant.true_model
        model = ForceModel(tm.actuator, tm.bead, magnetization=config.magnetization,
                           frame="measurement")
    else:
        model = controller_model()
    alloc = OptimalAllocator(model).tracker() if model.linear else \
        BranchTracker(LangevinAllocator(model))
    attrs = config_attrs(config, experiment="psd_calibration", kp=kp)
    with maybe_log(log_dir, "psd_calibration", attrs, seed) as log:
        res = run_loop(plant, PController(kp), alloc, np.zeros(3), duration + 0.5, log=log,
                       progress=progress, desc="PSD trapping run",
                       max_input=model.input_limit)
    x = res.position[res.window(0.5)]
    fit = fit_position_psd(x, config.camera_rate, temperature=config.temperature,
                           exposure=plant.effective_exposure, **fit_kwargs)
    return PSDRun(fit=fit, true_stiffness=np.asarray(kp, float), true_drag=drag,
                  true_delay=delay, positions=x, rate=config.camera_rate)
