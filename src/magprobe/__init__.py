"""magprobe — multipole magnetic tweezers: models, allocation, a digital twin, control,
calibration and force sensing for the hexapole magnetic probe."""

from importlib.metadata import PackageNotFoundError, version

from .actuator import Actuator, measurement_rotation, nominal_flux_matrix, parametric_flux_matrix
from .bead import Bead
from .fluid import Fluid
from .force import ForceModel, ParameterVector

try:
    __version__ = version("magprobe")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

__all__ = [
    "Actuator", "Bead", "Fluid", "ForceModel", "ParameterVector",
    "measurement_rotation", "nominal_flux_matrix", "parametric_flux_matrix", "__version__",
]
