"""Current allocation (inverse force models, docs/physics.md §6).

Every allocator answers ``solve(p, F_d) -> inputs (..., n_poles)`` (currents for a
current model, Hall set-points for a Hall model), with p (..., 3) in m and
F_d (..., 3) in N in the model's frame; ``solve(..., full_output=True)`` (or
``solve_detailed``) returns an :class:`AllocationResult`.

The figures of this part are in :mod:`magprobe.report.allocation_figures` (their old
names here still work, imported on first use).
"""

from ._base import AllocationResult
from .compact import CompactAllocator
from .constant import CentreOptimum, ConstantConstraints, default_c0, optimal_at_centre
from .envelope import force_envelope, infinity_norm_envelope
from .langevin import LangevinAllocator
from .optimal import AllocationTracker, OptimalAllocator, UnreachableForceError
from .wrappers import BranchTracker, OffsetAllocator, align_sign, solve_along

_FIGURES = ("fig_currents_vs_orientation", "fig_envelopes", "fig_force_error_vs_radius")


def __getattr__(name):
    # figures need matplotlib: import them only when asked for
    if name in _FIGURES:
        from ..report import allocation_figures
        return getattr(allocation_figures, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["AllocationResult", "AllocationTracker", "BranchTracker", "CentreOptimum",
           "CompactAllocator", "ConstantConstraints", "LangevinAllocator", "OffsetAllocator",
           "OptimalAllocator", "UnreachableForceError", "align_sign", "default_c0",
           "force_envelope", "infinity_norm_envelope", "optimal_at_centre", "solve_along"]
