"""The twin's truth, for SCORING only ("twin truth" columns, ``true`` metric fields).

Nothing here may set a gain, a K_p grid or a controller model: the experiments take
those from :class:`magprobe.experiments.settings.TrapSettings` (nominal priors or a
calibration from data).  A test scans ``experiments/`` and allows the twin's truth
(``config.true_drag``, ``effective_loop_delay``, ``true_model``) only in this module.
"""

from __future__ import annotations

import numpy as np


def twin_truth_drag(config) -> np.ndarray:
    """The twin's base drag (3,) in the camera frame, N·s/m (scores only)."""
    return np.asarray(config.true_drag, dtype=float)


def twin_truth_delay(plant) -> float:
    """The twin's effective loop delay τ_D, s (scores only)."""
    return float(plant.effective_loop_delay())


def twin_truth_model(plant):
    """The twin's own force model (true actuator and bead, camera frame; scores only)."""
    return plant.true_model


def twin_truth_settings(config, plant=None):
    """:class:`TrapSettings` holding the twin's true drag and delay and its own force
    model (the reference "perfectly calibrated" controller; tests and scores only)."""
    from ..force import ForceModel
    from ..twin import Twin
    from .settings import TrapSettings
    plant = Twin(config, seed=0) if plant is None else plant
    tm = twin_truth_model(plant)
    act = tm.actuator
    current = ForceModel(act, tm.bead, inputs="current", magnetization=tm.magnetization,
                         frame="measurement")
    hall = ForceModel(act, tm.bead, inputs="hall", magnetization=tm.magnetization,
                      frame="measurement")
    return TrapSettings(drag=twin_truth_drag(config), delay=twin_truth_delay(plant),
                        current_model=current, hall_model=hall, source="twin truth")
