"""Position controllers with feedback linearization (docs/physics.md §8; Long 2016, Fig. 3.7).

The controller turns the position error into a desired force F_d; an allocator
(any object with ``solve(p, F_d) -> inputs``) turns F_d into coil currents or Hall
set-points, which linearizes the quadratic actuator.  The closed loop is then

    γ Ṗ = K_p (P_d − P(t − τ_D)) + ΔF + F_T,

stable for K_p < πγ/(2τ_D) (:func:`stability_limit`).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, as_positive
from .theory import stability_limit  # noqa: F401  (re-exported: the loop's limit)


def _gain(value, name, allow_zero=False):
    g = as_array(value, name)
    if g.shape not in ((), (3,)):
        raise ValueError(f"{name}: expected a scalar or shape (3,), got shape {g.shape}")
    if np.any(g < 0) or (not allow_zero and np.any(g == 0)):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: expected gains {rel}, got {g}")
    return np.broadcast_to(g, (3,)).astype(float).copy()


class PController:
    """Proportional control F_d = K_p (P_d − P_m).

    Parameters
    ----------
    kp : float or array (3,), N/m
        Stiffness per axis (in the frame of the positions).
    force_limit : float, optional
        Clip |F_d| to this magnitude, N (direction kept).
    """

    def __init__(self, kp, force_limit=None):
        self.kp = _gain(kp, "kp")
        self.force_limit = None if force_limit is None else as_positive(force_limit,
                                                                        "force_limit")

    def reset(self):
        """Forget any internal state (none for P control)."""

    def _clip(self, f):
        if self.force_limit is None:
            return f, False
        n = np.linalg.norm(f)
        if n > self.force_limit:
            return f * (self.force_limit / n), True
        return f, False

    def update(self, error, dt):
        """Desired force (3,), N, for the position error P_d − P_m (3,), m; dt in s."""
        f, _ = self._clip(self.kp * error)
        return f

    def __repr__(self):
        return f"PController(kp={self.kp.tolist()} N/m)"


class PIController(PController):
    """PI control F_d = K_p e + K_i ∫e dt with conditional-integration anti-windup.

    The integrator is frozen (not updated) while the output is clipped by
    ``force_limit``, or while ``saturated`` is reported by the loop (the allocator hit
    its current limit), so that it does not wind up.

    Parameters
    ----------
    kp : float or array (3,), N/m
    ki : float or array (3,), N/(m·s)
    force_limit : float, optional, N
    """

    def __init__(self, kp, ki, force_limit=None):
        super().__init__(kp, force_limit)
        self.ki = _gain(ki, "ki", allow_zero=True)
        self.integral = np.zeros(3)
        self.saturated = False

    def reset(self):
        self.integral = np.zeros(3)
        self.saturated = False

    def update(self, error, dt):
        candidate = self.integral + error * dt
        f, clipped = self._clip(self.kp * error + self.ki * candidate)
        if not (clipped or self.saturated):
            self.integral = candidate
        else:
            f, _ = self._clip(self.kp * error + self.ki * self.integral)
        return f

    def __repr__(self):
        return f"PIController(kp={self.kp.tolist()} N/m, ki={self.ki.tolist()} N/(m·s))"
