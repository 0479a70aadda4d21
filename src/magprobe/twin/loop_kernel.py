"""Keeps the compiled loop's cached block kernel in step with the twin's kernels.

:func:`magprobe.control.fastloop.block_kernel` reaches the twin's stepping and camera
kernels (:func:`.kernel.advance_kernel`, :func:`.plant.measure_kernel`) through the
stubs that :func:`magprobe.control.fastloop.register_plant_kernels` overloads, so its
compiled code (callees included) is one library that numba caches on disk and loads in
every later process.  numba checks only fastloop.py's time stamp, not the sources the
cached code was compiled from, so importing this module (done by
:meth:`Twin.compiled_step`) keeps a digest of those sources beside the cache and
flushes the caches of the compiled loop's kernels when they change
(:func:`magprobe.twin.kernel._guard_stale_cache`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from numba.core.dispatcher import Dispatcher

from .. import field as _field
from .. import schema as _schema
from ..allocation import _kernels as _akern
from ..allocation import _linalg as _alinalg
from ..control import fastloop as _fastloop
from . import camera as _camera
from . import dynamics as _dynamics
from . import electronics as _electronics
from . import kernel as _kernel
from . import layout as _layout
from . import magnetics as _magnetics
from . import plant as _plant
from . import streams as _streams

#: The sources compiled into the block kernel with the twin's kernels (and this file).
SOURCES = (_field, _schema, _akern, _alinalg, _fastloop, _camera, _dynamics, _electronics,
           _kernel, _layout, _magnetics, _plant, _streams, sys.modules[__name__])

#: Every cached kernel of the compiled loop: not only the block kernel, whose callees in
#: fastloop.py (``_allocate`` calls the allocation kernels) are cached on their own and
#: would otherwise be linked into a fresh block kernel from an older compile.
KERNELS = tuple(v for v in vars(_fastloop).values() if isinstance(v, Dispatcher))

#: True when this process found the sources changed and flushed the caches.
FLUSHED = _kernel._guard_stale_cache(
    kernels=KERNELS, modules=SOURCES, stamp_name="twin_block_kernel.sha256",
    cache_dir=Path(_fastloop.block_kernel._cache._cache_path))
