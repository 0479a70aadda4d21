"""Plain-Python reference of the twin: the same model with every compiled kernel replaced
by its interpreted source (``Dispatcher.py_func``), for tests and benchmarks.

``ReferencePlant`` behaves exactly like :class:`~magprobe.twin.plant.Twin` (same
state layout, same random streams) but runs the stepping loop, the bead steps, the
electronics, the camera, the force kernel and the pole magnetics as interpreted
Python.  Results agree with the compiled plant to rounding (see the tests).
"""

from __future__ import annotations

import types

import numba
from numba.core.registry import CPUDispatcher

from .kernel import advance_kernel
from .plant import Twin

_MEMO: dict = {}


def pure_python(func):
    """The interpreted version of a numba dispatcher, with the dispatchers it calls
    (directly or through imported modules) replaced recursively."""
    key = id(func)
    if key in _MEMO:
        return _MEMO[key]
    f = func.py_func if isinstance(func, CPUDispatcher) else func
    f = getattr(func, "py_reference", f)     # a Python version given by the module
    glb = dict(f.__globals__)
    new = types.FunctionType(f.__code__, glb, f.__name__, f.__defaults__, f.__closure__)
    _MEMO[key] = new
    for name in f.__code__.co_names:
        val = glb.get(name)
        if isinstance(val, CPUDispatcher):
            glb[name] = pure_python(val)
        elif isinstance(val, types.ModuleType) and val.__name__.startswith("magprobe"):
            ns = types.SimpleNamespace(**{k: v for k, v in vars(val).items()})
            for k, v in vars(val).items():
                if isinstance(v, CPUDispatcher):
                    setattr(ns, k, pure_python(v))
            glb[name] = ns
    return new


class ReferencePlant(Twin):
    """:class:`Twin` stepped by the interpreted model (slow; same results)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._kernel = pure_python(advance_kernel)
        # interpreted code reads row 0 of the tables by attribute: pass the named views
        self._state_arg = self._st
        self._params_arg = self._par


__all__ = ["ReferencePlant", "pure_python", "numba"]
