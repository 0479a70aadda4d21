"""The bead as a scanning probe: touchdown, force clamp, raster/adaptive topography."""

from .leveling import align_rows, plane_fit
from .output import write_gsf, write_scan_h5
from .probe import ForceClamp, ScanProbe, Touchdown, contact_height, twin_probe
from .raster import ScanResult, adaptive_scan, raster_scan, step_heights

__all__ = ["ForceClamp", "ScanProbe", "ScanResult", "Touchdown", "adaptive_scan",
           "align_rows", "contact_height", "plane_fit", "raster_scan",
           "step_heights", "twin_probe", "write_gsf", "write_scan_h5"]
