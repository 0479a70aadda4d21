"""Loop-side wrappers of allocators: sign-branch continuity and input offsets.

The force of a linear bead is quadratic in the inputs, so u and −u give the same force;
an allocator picks one of the two branches.  Along a trajectory or a sweep the choice
must not flip from one sample to the next (a flip reverses every coil current within
one sample).  One rule, used everywhere:

* :func:`align_sign` — ±u, whichever points along a reference (the previous solution);
* :class:`BranchTracker` — any allocator whose ``solve`` takes ``previous=``, made
  stateful for a loop (each solution is the reference of the next);
* :func:`solve_along` — a sweep of forces at one position, each on the previous branch.

:class:`OffsetAllocator` adds fixed offsets to an allocator's outputs (the Hall sensor
offsets at zero flux, for Hall-voltage set-points; minus the remanence as equivalent
currents, for current drive).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array


def align_sign(u, reference):
    """``u`` or ``−u``, whichever has a non-negative dot product with ``reference``.

    Parameters
    ----------
    u : ndarray (n_poles,), A or V
    reference : ndarray (n_poles,) or None
        The previous solution; ``None`` returns ``u`` unchanged.
    """
    if reference is not None and float(np.dot(u, reference)) < 0.0:
        return -u
    return u


class BranchTracker:
    """Keeps consecutive allocations on one ± branch (``previous=`` of the allocator).

    Parameters
    ----------
    allocator : object with ``solve(p, F_d, previous=...)`` and ``model``
        E.g. :class:`~magprobe.OptimalAllocator` or :class:`~magprobe.LangevinAllocator`.
    """

    def __init__(self, allocator):
        if not callable(getattr(allocator, "solve", None)):
            raise TypeError(f"allocator: expected an object with solve(p, F_d, previous=...), "
                            f"got {type(allocator).__name__}")
        self.allocator = allocator
        self.model = getattr(allocator, "model", None)
        self._prev = None

    def reset(self):
        """Forget the previous solution."""
        self._prev = None

    @property
    def previous(self):
        return None if self._prev is None else self._prev.copy()

    def solve(self, p, F_d):
        """Inputs (n_poles,) for one position (3,) m and force (3,) N, on the previous
        solution's branch (a zero solution does not become the reference)."""
        u = np.asarray(self.allocator.solve(p, F_d, previous=self._prev), dtype=float)
        if np.any(u):
            self._prev = u
        return u


def solve_along(allocator, p, forces) -> np.ndarray:
    """Solve ``forces`` (k, 3) N at one position ``p`` (3,) m, each on the branch of the
    previous one; returns inputs (k, n_poles)."""
    forces = as_array(forces, "forces", last_shape=(3,))
    tracker = BranchTracker(allocator)
    return np.array([tracker.solve(p, f) for f in forces.reshape(-1, 3)])


class OffsetAllocator:
    """Adds fixed ``offsets`` (n_poles,) to the outputs of an allocator.

    Used for Hall-voltage set-points: a Hall-based allocator gives the voltages of the
    flux it wants, the sensors read ``offsets`` (V) at zero flux; and for current drive
    with a remanence-aware model: the allocator gives the total equivalent currents
    u = I + I_r of the flux it wants, the coils get I = u − I_r (``offsets`` = −I_r, A).
    The loops (Python and compiled) add the offsets before the saturation and the
    trajectory's current sign, so a reversed-current pass reverses them too.
    """

    def __init__(self, inner, offsets):
        self.inner = inner
        self.offsets = as_array(offsets, "offsets")
        if self.offsets.ndim != 1:
            raise ValueError(f"offsets: expected shape (n_poles,), got {self.offsets.shape}")
        self.model = getattr(inner, "model", None)
        if self.model is None:            # a tracker keeps its model on the allocator
            self.model = getattr(getattr(inner, "allocator", None), "model", None)

    def solve(self, p, F_d):
        """The inner allocator's inputs plus the offsets, (n_poles,)."""
        return np.asarray(self.inner.solve(p, F_d)) + self.offsets


__all__ = ["BranchTracker", "OffsetAllocator", "align_sign", "solve_along"]
