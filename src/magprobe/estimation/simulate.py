"""Synthetic data from the estimator's own discrete model (the seed's §5.3 simulations).

A bead trapped by P control with a loop delay of ``delay`` samples, per axis::

    x[k] = x[k−1] + τ_s (F_model[k−1−d] + F_ext[k−1]) / γ[k−1] + √(2k_BTτ_s/γ[k−1]) ξ[k]
    x_m[k] = x[k] + σ_v η[k],          F_model[k] = −K_p x_m[k]

with ξ, η standard normal.  There is no modelling error: the estimator sees exactly
the model force that moved the bead.  The twin (:mod:`magprobe.twin`) is the
realistic counterpart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_array, as_int, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE


@dataclass
class SyntheticRun:
    """Samples of :func:`simulate_trap` (SI; arrays (n, n_axes)).

    Attributes
    ----------
    t : (n,) s; position : measured, m; true_position : m; model_force : N;
    external_force : N; drag : N·s/m; rate : Hz; delay : samples.
    """

    t: np.ndarray
    position: np.ndarray
    true_position: np.ndarray
    model_force: np.ndarray
    external_force: np.ndarray
    drag: np.ndarray
    rate: float
    delay: int


def _columns(value, name, n, n_axes):
    v = as_array(value, name)
    try:
        return np.ascontiguousarray(np.broadcast_to(v, (n, n_axes)), dtype=float)
    except ValueError as exc:
        raise ValueError(f"{name}: expected a scalar, ({n_axes},) or ({n}, {n_axes}) array, "
                         f"got {v.shape}") from exc


def simulate_trap(duration, rate, drag, *, delay=3, stiffness=None, noise=0.0,
                  external_force=0.0, temperature=ROOM_TEMPERATURE, n_axes=3,
                  seed=0) -> SyntheticRun:
    """Simulate the discrete trap model of the module docstring.

    Parameters
    ----------
    duration : float, s
    rate : float, Hz
    drag : float, (n_axes,) or (n, n_axes), N·s/m — γ per sample (a schedule)
    delay : int, samples
    stiffness : float or (n_axes,), N/m — K_p; default 0.3 of the delayed-loop
        stability limit for the first drag, πγ/(2(d + 1/2)τ_s)
    noise : float or (n_axes,), m — rms measurement noise
    external_force : float, (n_axes,) or (n, n_axes), N
    temperature : float, K
    seed : int — seeds the thermal and the noise streams
    """
    rate = as_positive(rate, "rate")
    n = int(round(as_positive(duration, "duration") * rate))
    d = as_int(delay, "delay", minimum=0)
    tau = 1.0 / rate
    g = _columns(drag, "drag", n, n_axes)
    if np.any(g <= 0):
        raise ValueError("drag: expected positive values (N·s/m)")
    fe = _columns(external_force, "external_force", n, n_axes)
    sig = np.broadcast_to(as_array(noise, "noise"), (n_axes,)).astype(float)
    if stiffness is None:
        kp = 0.3 * np.pi * g[0] / (2 * (d + 0.5) * tau)
    else:
        kp = np.broadcast_to(as_array(stiffness, "stiffness"), (n_axes,)).astype(float)
    kt = BOLTZMANN * as_positive(temperature, "temperature")
    rng_th, rng_n = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    g_prev = np.vstack([g[:1], g[:-1]])          # the step into sample k uses γ[k−1]
    xi = rng_th.standard_normal((n, n_axes)) * np.sqrt(2 * kt * tau / g_prev)
    eta = rng_n.standard_normal((n, n_axes)) * sig
    x = np.zeros((n, n_axes))
    xm = np.zeros((n, n_axes))
    fm = np.zeros((n, n_axes))
    xm[0] = eta[0]
    fm[0] = -kp * xm[0]
    for k in range(1, n):
        j = k - 1 - d
        f = fe[k - 1] + (fm[j] if j >= 0 else 0.0)
        x[k] = x[k - 1] + tau * f / g[k - 1] + xi[k]
        xm[k] = x[k] + eta[k]
        fm[k] = -kp * xm[k]
    return SyntheticRun(t=np.arange(n) * tau, position=xm, true_position=x, model_force=fm,
                        external_force=fe, drag=g, rate=rate, delay=d)


__all__ = ["SyntheticRun", "simulate_trap"]
