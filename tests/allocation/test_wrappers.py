"""Sign-branch continuity and the offset wrapper (magprobe.allocation.wrappers)."""

import numpy as np
import pytest

from magprobe.allocation import BranchTracker, OffsetAllocator, OptimalAllocator, solve_along
from magprobe.allocation.wrappers import align_sign


@pytest.fixture(scope="module")
def alloc(controller_force_model):
    return OptimalAllocator(controller_force_model)


def test_sweep_stays_on_one_branch(alloc):
    ang = np.radians(np.linspace(-180, 180, 37))
    f = 10e-12 * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    p = np.array([5e-6, -3e-6, 0.0])
    u = solve_along(alloc, p, f)
    free = alloc.solve(p, f)                    # each point on its own: branch by convention
    # the same solutions up to sign, producing the requested forces
    np.testing.assert_allclose(np.abs(np.einsum("ka,ka->k", u, free)),
                               np.einsum("ka,ka->k", free, free), rtol=1e-9)
    np.testing.assert_allclose(alloc.model.force(p, u), f, atol=1e-9 * 10e-12)
    assert np.all(np.einsum("ka,ka->k", u[1:], u[:-1]) > 0)     # no flip along the sweep
    # the per-point convention does flip somewhere on this sweep: the wrapper matters
    assert np.any(np.einsum("ka,ka->k", free[1:], free[:-1]) < 0)


def test_branch_tracker_and_align_sign(alloc):
    tr = BranchTracker(alloc)
    assert tr.model is alloc.model and tr.previous is None
    u0 = tr.solve(np.zeros(3), np.array([0, 0, 5e-12]))
    tr.solve(np.zeros(3), np.zeros(3))            # a zero force does not reset the branch
    np.testing.assert_array_equal(tr.previous, u0)
    v = np.array([1.0, -2.0, 0.5])
    np.testing.assert_array_equal(align_sign(v, -v), -v)
    np.testing.assert_array_equal(align_sign(v, None), v)
    with pytest.raises(TypeError, match="allocator"):
        BranchTracker(object())


def test_offset_allocator(alloc):
    off = np.linspace(-0.1, 0.1, 6)
    wrapped = OffsetAllocator(alloc.tracker(), off)
    assert wrapped.model is alloc.model
    f = np.array([3e-12, 0, 0])
    np.testing.assert_allclose(wrapped.solve(np.zeros(3), f) - off,
                               alloc.tracker().solve(np.zeros(3), f), rtol=1e-12)
    with pytest.raises(ValueError, match="offsets"):
        OffsetAllocator(alloc, np.zeros((2, 6)))
