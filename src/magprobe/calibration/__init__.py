"""Calibration: position-PSD fit of the trapped bead and the delayed-loop theory."""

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
    "PSDFit", "Quantity", "closed_loop_variance", "fit_log_psd", "fit_position_psd",
    "optimal_trapping", "psd_aliased", "psd_continuous", "psd_discrete", "stability_limit",
]
