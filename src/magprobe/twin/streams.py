"""The twin's random streams: four generators spawned from one seed, read in buffered rows.

``RandomStreams(seed, n_poles)`` spawns, from ``numpy.random.SeedSequence(seed)``, in
this order: the thermal force (two standard normals per axis and bead step: the exact
OU position and step average), the camera noise (three normals per frame), the Hall
noise (one normal per pole and ADC sample) and the frame drops (one uniform per frame,
drawn only when drops can occur).  Each stream is drawn in chunks and read by row; the
compiled kernel advances the read positions, so the values a run consumes do not
depend on the chunking or on how ``advance`` calls are split.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _fill_normal(rng, out):
    """Standard normals from ``rng`` (the same values as ``rng.standard_normal``)."""
    for i in range(out.shape[0]):
        out[i] = rng.standard_normal()


@numba.njit(cache=True)
def _fill_uniform(rng, out):
    """Uniforms in [0, 1) from ``rng`` (the same values as ``rng.random``)."""
    for i in range(out.shape[0]):
        out[i] = rng.random()


class Stream:
    """A buffered stream of draws from one Generator, read row by row.

    Parameters
    ----------
    rng : numpy.random.Generator
    cols : int
        Values per row (0: a 1-D stream of scalars).
    kind : {"normal", "uniform"}
    chunk : int
        Rows drawn at least per refill.
    """

    def __init__(self, rng, cols, kind, chunk=4096):
        self.rng = rng
        self.cols = cols
        self.kind = kind
        self.chunk = chunk
        self.buf = np.zeros((0, cols)) if cols else np.zeros(0)
        self.ptr = 0
        self.size = 0

    def _draw(self, n):
        out = np.empty(n * max(self.cols, 1))
        if self.kind == "normal":
            _fill_normal(self.rng, out)
        else:
            _fill_uniform(self.rng, out)
        return out.reshape((n, self.cols) if self.cols else (n,))

    def ensure(self, n):
        """Make at least n unread rows available from ``self.ptr``."""
        have = self.buf.shape[0] - self.ptr
        if have < n:
            self.buf = np.concatenate([self.buf[self.ptr:], self._draw(max(n - have,
                                                                            self.chunk))])
            self.ptr = 0
            self.size = self.buf.shape[0]


class RandomStreams:
    """The four streams of one twin (see the module docstring).

    Parameters
    ----------
    seed : int or numpy.random.SeedSequence
    n_poles : int
        Columns of the Hall-noise stream.
    """

    def __init__(self, seed, n_poles: int):
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        r_th, r_cam, r_hall, r_drop = (np.random.default_rng(c) for c in ss.spawn(4))
        self.thermal = Stream(r_th, 6, "normal")
        self.camera = Stream(r_cam, 3, "normal", chunk=1024)
        self.hall = Stream(r_hall, int(n_poles), "normal")
        self.drops = Stream(r_drop, 0, "uniform", chunk=1024)

    def reserve(self, thermal: int, hall: int, camera: int, drops: int) -> None:
        """Make the given numbers of unread rows available in each stream."""
        th, hl, cm, dr = self.thermal, self.hall, self.camera, self.drops
        if th.ptr + thermal > th.size:
            th.ensure(thermal)
        if hl.ptr + hall > hl.size:
            hl.ensure(hall)
        if cm.ptr + camera > cm.size:
            cm.ensure(camera)
        if dr.ptr + drops > dr.size:
            dr.ensure(drops)
