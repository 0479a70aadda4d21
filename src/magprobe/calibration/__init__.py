"""Calibration: force models from steered motion, the calibration bundle, the flux
matrix, and the position-PSD fit of the trapped bead (with the delayed-loop theory)."""

from .bundle import Calibration
from .forcefit import (
    VARIANTS,
    ForceErrors,
    ForceModelFit,
    evaluate_force_model,
    fit_force_model,
)
from .psd import (
    PSDFit,
    Quantity,
    closed_loop_variance,
    fit_log_psd,
    fit_position_psd,
    optimal_trapping,
    psd_aliased,
    psd_continuous,
    psd_discrete,
    stability_limit,
)

__all__ = [
    "VARIANTS", "Calibration", "ForceErrors", "ForceModelFit", "evaluate_force_model",
    "fit_force_model",
    "PSDFit", "Quantity", "closed_loop_variance", "fit_log_psd", "fit_position_psd",
    "optimal_trapping", "psd_aliased", "psd_continuous", "psd_discrete", "stability_limit",
]
