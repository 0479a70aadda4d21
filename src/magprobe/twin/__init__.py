"""The digital twin of the hexapole (PHYSICS.md §7–9): bead dynamics, pole magnetics,
amplifiers, Hall sensors, measurement coils, camera; one ``Plant`` with
``apply`` / ``advance`` / ``measure``."""

from .config import TwinConfig, default_inner_rate, default_true_actuator
from .dynamics import (
    ConstantForce,
    DragRamp,
    DragSteps,
    ExternalForce,
    ForceSum,
    SpringForce,
    StepForce,
    SurfaceContact,
)
from .magnetics import HysteresisParams, PoleMagnetics, degauss_waveform
from .plant import Measurement, Plant

__all__ = [
    "ConstantForce", "DragRamp", "DragSteps", "ExternalForce", "ForceSum", "HysteresisParams",
    "Measurement", "Plant", "PoleMagnetics", "SpringForce", "StepForce", "SurfaceContact",
    "TwinConfig", "default_inner_rate", "default_true_actuator", "degauss_waveform",
]
