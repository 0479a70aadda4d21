"""Camera / tracker model: frame rate, exposure averaging, noise, integer delay, drops.

Frame k integrates the true bead position over the last ``exposure`` fraction of
[kT, (k+1)T) (rounded to whole bead sub-steps), adds white Gaussian noise per
camera axis {m}, and is delivered ``camera_delay_samples`` frame periods after it
ends: at time nT a controller sees frame n − d − 1 (frames "before the start" show
the initial position).  A dropped frame (probability p per frame, its own random
stream) repeats the last delivered position and is flagged ``frame_ok=False``.
"""

from __future__ import annotations

import numba
import numpy as np


def exposure_blocks(exposure: float, blocks_per_frame: int) -> int:
    """Number of bead sub-steps at the end of a frame that the exposure covers (>= 1)."""
    return int(min(blocks_per_frame, max(1, round(exposure * blocks_per_frame))))


def ring_capacity(delay: int) -> int:
    """Frames the delivery ring must keep for a delay of ``delay`` frames."""
    return int(delay) + 2


@numba.njit(cache=True, inline="always")
def finish_frame(frame, exposure_sum, last, window_time, sigma, noise, row, drop_u, p_drop,
                 ring, ring_ok):
    """Close frame ``frame``: average, add noise, apply a drop, store in the ring.

    ``exposure_sum`` (3,) holds ∫p dt over the exposure window (m·s), ``sigma`` (3,)
    the noise σ (m), ``noise[row]`` three standard normals, ``drop_u`` a uniform in
    [0, 1); ``last`` (3,) holds the last delivered position (m) and is updated in place.
    """
    cap = ring.shape[0]
    slot = frame - (frame // cap) * cap if frame >= cap else frame
    ok = drop_u >= p_drop
    inv_w = 1.0 / window_time
    for a in range(3):
        if ok:
            v = exposure_sum[a] * inv_w + sigma[a] * noise[row, a]
        else:
            v = last[a]
        ring[slot, a] = v
        last[a] = v
    ring_ok[slot] = 1 if ok else 0


def delivered(frames_done: int, delay: int, ring: np.ndarray, ring_ok: np.ndarray,
              initial: np.ndarray):
    """(position (3,), frame_ok) seen by a controller after ``frames_done`` frames."""
    idx = frames_done - delay - 1
    if idx < 0:
        return initial.copy(), True
    slot = idx % ring.shape[0]
    return ring[slot].copy(), bool(ring_ok[slot])
