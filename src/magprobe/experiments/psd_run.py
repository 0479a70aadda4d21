"""PSD calibration of a trapped bead on the twin (Eq. 3.8, Fig. 3.15).

The bead is trapped at the centre with P control for ``duration`` s; the measured
positions are fitted with :func:`magprobe.calibration.fit_position_psd`.  K_p is a
fraction of the controller's stability limit πγ̂/(2τ̂_D) and the controller model is
that of the :class:`~magprobe.experiments.settings.TrapSettings` (nominal priors, or a
calibration from data): nothing is taken from the twin's truth.

The fit measures the *delivered* stiffness, which equals the commanded K_p only when
the controller model is right (the calibrated model comes close; with the nominal model
or with hysteresis, whose minor loops lower the incremental gain by a few %, it
differs), and the physical drag and loop delay, which are compared with the twin's
truth as scores.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_choice
from ..control.controllers import PController
from .common import config_attrs, make_allocator, maybe_log, run_standard_loop
from .settings import TrapSettings
from .twin_truth import twin_truth_delay, twin_truth_drag


@dataclass
class PSDRun:
    """Fit of one trapping run, with the commanded K_p and the twin's truth (SI)."""

    fit: object                 # PSDFit
    commanded_stiffness: np.ndarray   # (3,) N/m, the K_p the controller commanded
    twin_drag: np.ndarray       # (3,) N·s/m (twin truth, score)
    twin_delay: float           # s (twin truth, score)
    positions: np.ndarray       # (n, 3) m
    rate: float

    @property
    def stiffness_ratio(self) -> np.ndarray:
        """Fitted (delivered) over commanded stiffness per axis."""
        return np.atleast_1d(self.fit.stiffness.value) / self.commanded_stiffness

    def relative_errors(self) -> dict:
        """fit/reference − 1 per axis: stiffness against the commanded K_p, drag and delay
        against the twin's truth."""
        fit = self.fit
        return {"stiffness": self.stiffness_ratio - 1,
                "drag": np.atleast_1d(fit.drag.value) / self.twin_drag - 1,
                "delay": np.atleast_1d(fit.delay.value) / self.twin_delay - 1}


def psd_calibration_run(config=None, duration=60.0, kp_fraction=0.45, seed=0,
                        settings: TrapSettings | None = None, kp=None, log_dir=None,
                        progress=False, log_name="psd_calibration", degauss=False,
                        drive="current", **fit_kwargs) -> PSDRun:
    """Trap, record ``duration`` s at the camera rate and fit the position PSD.

    Parameters
    ----------
    config : TwinConfig, optional
    duration : float, s
    kp_fraction : float
        K_p as a fraction of ``settings.stability_limit`` (ignored when ``kp`` is given).
    settings : TrapSettings, optional
        Default: nominal priors at the camera rate.
    kp : array (3,), N/m, optional
        Commanded stiffness.
    degauss : bool
        Start from the twin's default (incomplete) degauss, as the lab and the steering
        runs do, instead of its never-magnetised poles (default False).
    drive : {"current", "hall"}
        ``"hall"``: the settings' Hall model on the twin's Hall inner loop (its configured
        PI gains), set-points offset by the Hall sensor offsets from two opposite
        degausses (:func:`~magprobe.experiments.hall.symmetric_hall_offsets`, which ends
        in the default degauss: ``degauss`` is implied).
    fit_kwargs
        Passed to :func:`~magprobe.calibration.fit_position_psd`.
    """
    from ..calibration import fit_position_psd
    from ..twin import Twin, TwinConfig
    config = TwinConfig.seed_1606() if config is None else config
    if settings is None:
        settings = TrapSettings.nominal(config.camera_rate)
    drive = as_choice(drive, "drive", ("current", "hall"))
    plant = Twin(config, seed=seed)
    kp = settings.kp(kp_fraction) if kp is None else np.broadcast_to(
        np.asarray(kp, float), (3,)).copy()
    model = settings.model(drive)
    limit = model.input_limit
    if drive == "hall":                  # Hall set-points offset by the sensor offsets
        from .hall import symmetric_hall_offsets
        hall_offsets = symmetric_hall_offsets(plant)          # ends degaussed
        plant.set_drive("hall")
        alloc = make_allocator("optimal", model, offset=hall_offsets)
        limit = limit + float(np.max(np.abs(hall_offsets)))
    else:
        alloc = make_allocator("optimal", model, offset=settings.input_offset())
        if degauss:
            plant.degauss()
    attrs = config_attrs(config, experiment="psd_calibration", kp=kp,
                         settings=settings.source, drive=drive,
                         degaussed=bool(degauss or drive == "hall"))
    with maybe_log(log_dir, log_name, attrs, seed) as log:
        res = run_standard_loop(plant, PController(kp), alloc, np.zeros(3), duration + 0.5, log=log,
                       progress=progress, desc="PSD trapping run",
                       max_input=limit)
    if res.stopped:
        raise RuntimeError(f"PSD trapping run stopped: {res.stop_reason}")
    x = res.position[res.window(0.5)]
    fit = fit_position_psd(x, config.camera_rate, temperature=config.temperature,
                           exposure=plant.effective_exposure, **fit_kwargs)
    return PSDRun(fit=fit, commanded_stiffness=np.asarray(kp, float),
                  twin_drag=twin_truth_drag(config), twin_delay=twin_truth_delay(plant),
                  positions=x, rate=config.camera_rate)
