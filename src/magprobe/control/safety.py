"""Run-time safety: detect an escaping or lost bead and stop (issue 5, item 7).

The monitor looks at every camera sample.  It trips on

* a measured position outside the valid region (``max_radius``),
* a tracking error above ``max_error`` for ``error_samples`` consecutive samples
  (a diverging loop),
* ``max_lost_frames`` consecutive dropped frames (the bead is lost),
* non-finite measurements.

The loop then zeroes the currents within the same sample and flags the log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_int, as_positive
from ..schema import Flags, describe_flags  # noqa: F401

# Bits of the per-sample ``flags`` field (one definition: :class:`magprobe.schema.Flags`).
FLAG_FRAME_DROPPED = int(Flags.FRAME_DROPPED)
FLAG_SATURATED = int(Flags.SATURATED)
FLAG_ESCAPED = int(Flags.ESCAPED)
FLAG_LOST = int(Flags.LOST)
FLAG_DIVERGED = int(Flags.DIVERGED)
FLAG_STOPPED = int(Flags.STOPPED)
FLAG_INFEASIBLE = int(Flags.INFEASIBLE)


@dataclass
class SafetyMonitor:
    """Trip conditions for a running loop.

    Parameters
    ----------
    max_radius : float, m
        Largest allowed |P_m| (default 60 µm; the experiments stay within ~50 µm).
    max_error : float, m
        Tracking-error magnitude regarded as divergence (default 5 µm).
    error_samples : int
        Consecutive samples above ``max_error`` before tripping.
    max_lost_frames : int
        Consecutive dropped frames before the bead counts as lost.
    """

    max_radius: float = 60e-6
    max_error: float = 5e-6
    error_samples: int = 20
    max_lost_frames: int = 10

    def __post_init__(self):
        self.max_radius = as_positive(self.max_radius, "max_radius")
        self.max_error = as_positive(self.max_error, "max_error")
        self.error_samples = as_int(self.error_samples, "error_samples", minimum=1)
        self.max_lost_frames = as_int(self.max_lost_frames, "max_lost_frames", minimum=1)
        self.reset()

    def reset(self):
        self._err_count = 0
        self._lost_count = 0
        self.tripped = 0
        self.reason = ""

    def check(self, position, error, frame_ok=True) -> int:
        """Return the trip flags (0 when all is well) for one sample."""
        flags = 0
        if not frame_ok:
            self._lost_count += 1
            if self._lost_count >= self.max_lost_frames:
                flags |= FLAG_LOST
        else:
            self._lost_count = 0
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(error))):
            flags |= FLAG_LOST
        elif np.linalg.norm(position) > self.max_radius:
            flags |= FLAG_ESCAPED
        if np.linalg.norm(error) > self.max_error:
            self._err_count += 1
            if self._err_count >= self.error_samples:
                flags |= FLAG_DIVERGED
        else:
            self._err_count = 0
        if flags and not self.tripped:
            self.tripped = flags
            self.reason = ", ".join(describe_flags(flags))
        return flags
