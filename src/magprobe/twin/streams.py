"""The twin's random streams: four generators spawned from one seed, read in buffered rows.

``RandomStreams(seed, n_poles)`` spawns, from ``numpy.random.SeedSequence(seed)``, in
this order: the thermal force (two standard normals per axis and bead step: the exact
OU position and step average), the camera noise (three normals per frame), the Hall
noise and the frame drops (one uniform per frame, drawn only when drops can occur).
Each stream is drawn in chunks and read by row; the compiled kernel advances the read
positions, so the values a run consumes do not depend on the chunking or on how
``advance`` calls are split at frame (fast mode: bead-step) boundaries; a split inside
a bead step moves the step boundaries and so the trajectory.

The Hall noise (white, one normal per pole and ADC sample) comes from two sources:

* in Hall drive the PI reads every ADC sample, so the Hall stream's table holds one
  row per pole and ADC sample (full mode; one per bead step in fast mode);
* in current drive only the samples that are read carry noise (the last ADC sample of
  an ``advance``, which the camera-rate loop reads; the samples between are
  overwritten unread): :func:`hall_normals` gives sample N's normals as a pure function
  of (``hall_key``, N), counter-based splitmix64 with Box–Muller, so no table is drawn
  and the values do not depend on how a run is split (also inside a frame).
"""

from __future__ import annotations

import math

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
        children = ss.spawn(4)
        r_th, r_cam, r_hall, r_drop = (np.random.default_rng(c) for c in children)
        self.hall_key = hall_key(children[2])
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


# ---------------------------------------------------------------- counter-based Hall noise
_GAMMA = 0x9E3779B97F4A7C15     # splitmix64 (Steele, Lea & Flood 2014; Vigna's splitmix64.c)
_MIX1 = 0xBF58476D1CE4E5B9
_MIX2 = 0x94D049BB133111EB
_MASK = 0xFFFFFFFFFFFFFFFF
_INV53 = 1.0 / 9007199254740992.0     # 2**-53
_TWO_PI = 6.283185307179586


@numba.njit(cache=True, inline="always")
def splitmix64(key, counter):
    """Output number ``counter`` (0, 1, ...) of the splitmix64 generator seeded with
    ``key`` (both uint64): a random-access stream (the output depends on the counter
    only, not on earlier draws)."""
    z = key + (counter + np.uint64(1)) * np.uint64(_GAMMA)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_MIX1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_MIX2)
    return z ^ (z >> np.uint64(31))


def _splitmix64_py(key, counter):
    """:func:`splitmix64` in Python integers (the interpreted reference plant's version:
    numpy's uint64 scalars warn on the intended wrap-around)."""
    z = (int(key) + (int(counter) + 1) * _GAMMA) & _MASK
    z = ((z ^ (z >> 30)) * _MIX1) & _MASK
    z = ((z ^ (z >> 27)) * _MIX2) & _MASK
    return z ^ (z >> 31)


splitmix64.py_reference = _splitmix64_py


@numba.njit(cache=True, inline="always")
def hall_normals(key, sample, out):
    """Standard normals of ADC sample ``sample`` (int >= 0), one per pole, into ``out``.

    A pure function of (``key``, ``sample``): Box–Muller on pairs of splitmix64 outputs
    (53-bit uniforms; u₁ in (0, 1) so that its log is finite), counters
    ``2 (sample·⌈n/2⌉ + q)`` and ``+1`` for pair q.  The twin draws the Hall noise of a
    sample only when the sample is read (current drive: the last sample of an advance),
    so the values do not depend on how a run is split into advance calls.
    """
    n = out.shape[0]
    pairs = (n + 1) // 2
    base = np.uint64(sample) * np.uint64(pairs)
    k = np.uint64(key)
    for q in range(pairs):
        c = np.uint64(2) * (base + np.uint64(q))
        z1 = splitmix64(k, c)
        z2 = splitmix64(k, c + np.uint64(1))
        u1 = (float(z1 >> np.uint64(11)) + 0.5) * _INV53
        u2 = float(z2 >> np.uint64(11)) * _INV53
        r = math.sqrt(-2.0 * math.log(u1))
        out[2 * q] = r * math.cos(_TWO_PI * u2)
        if 2 * q + 1 < n:
            out[2 * q + 1] = r * math.sin(_TWO_PI * u2)


def hall_key(seed_sequence) -> int:
    """The Hall-noise key (a non-negative int64) of a stream's SeedSequence: the first
    word of a child spawned from it (so the key is independent of the generator made
    from the same sequence)."""
    child = seed_sequence.spawn(1)[0]
    return int(child.generate_state(1, np.uint64)[0]) >> 1
