"""Current allocation (inverse force models, docs/physics.md §6).

Every allocator answers ``solve(p, F_d) -> inputs (..., 6)`` (currents for a
current model, Hall set-points for a Hall model), with p (..., 3) in m and
F_d (..., 3) in N in the model's frame; ``solve(..., full_output=True)`` (or
``solve_detailed``) returns an :class:`AllocationResult`.
"""

from ._base import AllocationResult
from .compact import CompactAllocator
from .constant import CentreOptimum, ConstantConstraints, default_c0, optimal_at_centre
from .envelope import force_envelope, infinity_norm_envelope
from .figures import fig_currents_vs_orientation, fig_envelopes, fig_force_error_vs_radius
from .langevin import LangevinAllocator
from .optimal import AllocationTracker, OptimalAllocator, UnreachableForceError

__all__ = ["AllocationResult", "AllocationTracker", "CentreOptimum", "CompactAllocator",
           "ConstantConstraints", "LangevinAllocator", "OptimalAllocator", "default_c0",
           "fig_currents_vs_orientation", "fig_envelopes", "fig_force_error_vs_radius",
           "UnreachableForceError", "force_envelope", "infinity_norm_envelope",
           "optimal_at_centre"]
