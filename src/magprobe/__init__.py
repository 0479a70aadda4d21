"""magprobe — multipole magnetic tweezers: models, allocation, a digital twin, control,
calibration and force sensing for the hexapole magnetic probe.

Public names (see docs/architecture.md)::

    Actuator, Bead, Fluid, ForceModel                      descriptions and force models
    OptimalAllocator, ConstantConstraints, CompactAllocator,
    LangevinAllocator, force_envelope                       current allocation
    Plant, Measurement, Observer                            the plant contract
    Twin, TwinConfig                                        the digital twin
    ReplayPlant, RemotePlant                                replay, a plant in another process
    PController, PIController, run_loop                     closed-loop control
    fit_position_psd, fit_field_map, fit_force_model,
    Calibration                                             calibration
    JointEstimator, estimate_force_and_drag                 force sensing (Kalman)
    RunLog, Recording, read_recording                       run logs (HDF5), recordings
    sweep                                                   sweeps / Monte Carlo (Dask)
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("magprobe")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

from .actuator import (  # noqa: E402
    Actuator,
    measurement_rotation,
    nominal_flux_matrix,
    parametric_flux_matrix,
)
from .allocation import (  # noqa: E402
    CompactAllocator,
    ConstantConstraints,
    LangevinAllocator,
    OptimalAllocator,
    force_envelope,
)
from .bead import Bead  # noqa: E402
from .calibration import Calibration, fit_force_model, fit_position_psd  # noqa: E402
from .calibration.fieldmap import fit_field_map  # noqa: E402
from .control.controllers import PController, PIController  # noqa: E402
from .control.loop import loop_fields, run_loop  # noqa: E402
from .estimation import JointEstimator, estimate_force_and_drag  # noqa: E402
from .fluid import Fluid  # noqa: E402
from .force import ForceModel, ParameterVector  # noqa: E402
from .io import Recording, RunLog, read_recording  # noqa: E402
from .plant import Measurement, Observer, Plant  # noqa: E402
from .plants import RemotePlant, ReplayPlant  # noqa: E402
from .sweeps import sweep  # noqa: E402
from .twin import Twin, TwinConfig  # noqa: E402

__all__ = [
    "Actuator", "Bead", "Calibration", "CompactAllocator", "ConstantConstraints", "Fluid",
    "ForceModel", "JointEstimator", "LangevinAllocator", "Measurement", "Observer",
    "OptimalAllocator", "PController", "PIController", "ParameterVector", "Plant", "Recording",
    "RemotePlant", "ReplayPlant", "RunLog", "Twin", "TwinConfig", "__version__",
    "estimate_force_and_drag", "fit_field_map", "fit_force_model", "fit_position_psd",
    "force_envelope", "loop_fields",
    "measurement_rotation", "nominal_flux_matrix", "parametric_flux_matrix", "read_recording",
    "run_loop", "sweep",
]
