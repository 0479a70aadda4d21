"""Current allocation (inverse force models, PHYSICS.md §6).

Every allocator answers ``solve(p, F_d) -> inputs (..., 6)`` (currents for a
current model, Hall set-points for a Hall model), with p (..., 3) in m and
F_d (..., 3) in N in the model's frame.
"""

from ._base import AllocationResult
from .constant import CentreOptimum, ConstantConstraints, default_c0, optimal_at_centre
from .optimal import AllocationTracker, OptimalAllocator

__all__ = ["AllocationResult", "AllocationTracker", "CentreOptimum", "ConstantConstraints",
           "OptimalAllocator", "default_c0", "optimal_at_centre"]
