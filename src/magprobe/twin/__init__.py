"""The digital twin of the hexapole (PHYSICS.md §7–9).

One :class:`Twin` implements the plant contract (:class:`magprobe.plant.Plant`)::

    plant = Twin(TwinConfig.seed_1606(), seed=0)     # or seed_200(), mode="fast"
    for k in range(n):
        m = plant.measure()            # camera position (delayed, noisy), Hall, currents, EMF
        plant.apply(u)                 # coil currents (A) or, after set_drive("hall"), V
        plant.advance(plant.camera_period)

Its truth differs from a controller's nominal model: measured K_I, a nonzero charge
bias, a Langevin bead, hysteretic poles with an eddy lag (full mode), amplifier lag and
saturation, Hall offsets and noise, a delayed exposure-averaged camera.  Modules:
``config`` (TwinConfig), ``dynamics`` (exact OU bead steps, forces, drag schedules),
``electronics`` (amplifier, Hall sensors, PI), ``camera``, ``magnetics`` (pole
hysteresis), ``plant`` (the compiled multi-rate loop), ``reference`` (the same model
as plain Python).
"""

from ..plant import Measurement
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
from .plant import Twin

__all__ = [
    "ConstantForce", "DragRamp", "DragSteps", "ExternalForce", "ForceSum", "HysteresisParams",
    "Measurement", "PoleMagnetics", "SpringForce", "StepForce", "SurfaceContact",
    "Twin", "TwinConfig", "default_inner_rate", "default_true_actuator", "degauss_waveform",
]
