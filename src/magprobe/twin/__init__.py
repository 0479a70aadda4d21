"""The digital twin of a multipole magnetic tweezer (the seed's hexapole by default).

One :class:`Twin` implements the plant contract (:class:`magprobe.plant.Plant`)::

    plant = Twin(TwinConfig.seed_1606(), seed=0)     # or seed_200(), mode="fast"
    for k in range(n):
        m = plant.measure()            # camera position (delayed, noisy), Hall, currents, EMF
        plant.apply(u)                 # coil currents (A) or, after set_drive("hall"), V
        plant.advance(plant.camera_period)

Its truth differs from a controller's nominal model: measured K_I, a nonzero charge
bias, a Langevin bead, hysteretic poles with an eddy lag (full mode), amplifier lag and
saturation, Hall offsets and noise, a delayed exposure-averaged camera.  Any number
of poles: everything is sized by ``config.actuator.n_poles``.  Modules: ``config``
(TwinConfig and its sections, TOML), ``dynamics`` (exact OU bead steps, forces, drag
schedules), ``electronics`` (amplifier, Hall sensors, PI), ``camera``, ``magnetics``
(pole hysteresis), ``layout`` (the named state and parameter tables), ``kernel`` (the
compiled multi-rate loop), ``streams`` (the random streams), ``plant`` (the
:class:`Twin` wrapper), ``reference`` (the same model as plain Python).

"Long 2016" in the twin's docstrings is F. Long, *Three-Dimensional Motion Control
and Dynamic Force Sensing of a Magnetically Propelled Micro Particle Using a Hexapole
Magnetic Actuator*, PhD dissertation, The Ohio State University, 2016.
"""

from ..plant import Measurement
from .config import (
    AmplifierConfig,
    CameraConfig,
    FluidConfig,
    HallConfig,
    MagneticsConfig,
    SimulationConfig,
    SurfaceConfig,
    TwinConfig,
    default_inner_rate,
    default_true_actuator,
)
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
    "AmplifierConfig", "CameraConfig", "FluidConfig", "HallConfig", "MagneticsConfig",
    "SimulationConfig", "SurfaceConfig",
    "ConstantForce", "DragRamp", "DragSteps", "ExternalForce", "ForceSum", "HysteresisParams",
    "Measurement", "PoleMagnetics", "SpringForce", "StepForce", "SurfaceContact",
    "Twin", "TwinConfig", "default_inner_rate", "default_true_actuator", "degauss_waveform",
]
