"""Calibration: force models from steered motion, the calibration bundle, the flux
matrix, the position-PSD fit of the trapped bead, the field-map fit.

The delayed-loop theory (:func:`closed_loop_variance`, :func:`stability_limit`,
:func:`optimal_trapping`) lives in :mod:`magprobe.control.theory` and is re-exported here.
"""

from ..control.theory import closed_loop_variance, optimal_trapping, stability_limit
from ..results import Quantity
from .bundle import Calibration
from .fluxmatrix import FluxMatrixFit, fit_flux_matrix, identify_flux_matrix
from .forcefit import (
    VARIANTS,
    ForceErrors,
    ForceModelFit,
    evaluate_force_model,
    fit_force_model,
)
from .psd_fit import fit_log_psd, fit_position_psd
from .psd_models import psd_aliased, psd_continuous, psd_discrete
from .psd_result import PSDFit

__all__ = [
    "VARIANTS", "Calibration", "FluxMatrixFit", "ForceErrors", "ForceModelFit",
    "evaluate_force_model", "fit_flux_matrix", "fit_force_model", "identify_flux_matrix",
    "PSDFit", "Quantity", "closed_loop_variance", "fit_log_psd", "fit_position_psd",
    "optimal_trapping", "psd_aliased", "psd_continuous", "psd_discrete", "stability_limit",
]
