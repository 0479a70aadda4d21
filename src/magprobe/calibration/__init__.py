"""Calibration: position-PSD fit of the trapped bead, field-map fit.

The delayed-loop theory (:func:`closed_loop_variance`, :func:`stability_limit`,
:func:`optimal_trapping`) lives in :mod:`magprobe.control.theory` and is re-exported here.
"""

from ..control.theory import closed_loop_variance, optimal_trapping, stability_limit
from ..results import Quantity
from .psd_fit import fit_log_psd, fit_position_psd
from .psd_models import psd_aliased, psd_continuous, psd_discrete
from .psd_result import PSDFit

__all__ = [
    "PSDFit", "Quantity", "closed_loop_variance", "fit_log_psd", "fit_position_psd",
    "optimal_trapping", "psd_aliased", "psd_continuous", "psd_discrete", "stability_limit",
]
