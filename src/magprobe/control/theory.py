"""Theory of the delayed proportional trap (Eq. 3.8, Fig. 3.15–3.17 of Long 2016, Ch. 3).

The closed loop of a feedback-linearized P controller with loop delay τ_D is

    γ ẋ(t) = −K_p x(t − τ_D) + F_T(t),

with F_T the thermal force (one-sided PSD 4 k_B T γ).  Küchler & Mensch (1992) give its
stationary variance in closed form,

    Var = (k_B T / K_p) (1 + sin aτ) / cos aτ,   a = K_p/γ,

finite only for K_p < πγ/(2τ_D) (:func:`stability_limit`); its minimum over K_p lies at
u = K_pτ/γ = u* with u* = cos u* (the Dottie number, :data:`U_OPTIMAL`).

Sources: F. Long, "Three-Dimensional Motion Control and Dynamic Force Sensing of a
Magnetically Propelled Micro Particle Using a Hexapole Magnetic Actuator", PhD
dissertation, The Ohio State University, 2016,
Chapter 3 (Eq. 3.8); U. Küchler and B. Mensch, "Langevin's stochastic differential
equation extended by a time-delayed term", Stochastics and Stochastic Reports 40 (1992).

This is the loop's own theory, so it lives in ``control``; the PSD calibration
(:mod:`magprobe.calibration.psd`) imports it from here.
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import as_array, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE


def _dottie_number() -> float:
    """Root of u = cos u by Newton's method from u = 0.7 (converges in < 6 steps)."""
    u = 0.7
    for _ in range(50):
        step = (u - math.cos(u)) / (1.0 + math.sin(u))
        u -= step
        if abs(step) < 1e-16:
            break
    return u


#: The optimum of (1 + sin u)/(u cos u): the root of u = cos u (the Dottie number).
U_OPTIMAL = _dottie_number()


def _positive_array(value, name, unit):
    a = as_array(value, name)
    if np.any(a <= 0):
        raise ValueError(f"{name}: expected values > 0 {unit}, got {a}")
    return a


def closed_loop_variance(stiffness, drag, delay, temperature=ROOM_TEMPERATURE):
    """Stationary position variance of γẋ = −K_p x(t − τ) + F_T (Küchler & Mensch 1992).

    Var = (k_BT/K_p)(1 + sin aτ)/cos aτ, a = K_p/γ; equal to ∫₀^∞ S_P(f) df of Eq. 3.8.

    Parameters
    ----------
    stiffness : array_like, N/m
        Feedback gain K_p (> 0).
    drag : array_like, N·s/m
        Drag coefficient γ (> 0).
    delay : array_like, s
        Loop delay τ_D (>= 0).
    temperature : float, K

    Returns
    -------
    ndarray or float, m²
        The variance per axis; ``inf`` where the loop is unstable (K_p ≥ πγ/(2τ)).
    """
    k = as_array(stiffness, "stiffness")
    g = as_array(drag, "drag")
    tau = as_array(delay, "delay")
    temp = as_positive(temperature, "temperature")
    if np.any(k <= 0):
        raise ValueError(f"stiffness: expected values > 0 N/m, got {k}")
    if np.any(g <= 0):
        raise ValueError(f"drag: expected values > 0 N*s/m, got {g}")
    if np.any(tau < 0):
        raise ValueError(f"delay: expected values >= 0 s, got {tau}")
    u = k * tau / g
    kt = BOLTZMANN * temp
    with np.errstate(divide="ignore", invalid="ignore"):
        var = np.where(u < 0.5 * np.pi, kt / k * (1.0 + np.sin(u)) / np.cos(u), np.inf)
    return var[()] if var.ndim == 0 else var


def stability_limit(drag, delay):
    """Largest stable gain of the continuous delayed loop, K_p,max = πγ/(2τ_D), N/m.

    ``drag`` (N·s/m) may be a scalar or an array (e.g. one per axis); ``delay`` in s.
    """
    g = _positive_array(drag, "drag", "N*s/m")
    tau = as_positive(delay, "delay")
    out = 0.5 * np.pi * g / tau
    return out[()] if out.ndim == 0 else out


def optimal_trapping(drag, delay, temperature=ROOM_TEMPERATURE):
    """Gain that minimizes the Brownian spread of the delayed loop, and that spread.

    Var(K_p) = (k_BT τ/γ)(1 + sin u)/(u cos u) with u = K_pτ/γ; d/du = 0 gives u = cos u,
    u* = 0.739085…, so K_opt = u*γ/τ and std_min = √(k_BT τ (1 + sin u*)/(γ u*²)).

    Parameters
    ----------
    drag : float or array, N·s/m (e.g. one per axis)
    delay : float, s
    temperature : float, K

    Returns
    -------
    (float or array, float or array)
        Optimal stiffness K_p (N/m) and the minimal standard deviation (m), shaped
        like ``drag``.
    """
    g = _positive_array(drag, "drag", "N*s/m")
    tau = as_positive(delay, "delay")
    temp = as_positive(temperature, "temperature")
    u = U_OPTIMAL
    k_opt = u * g / tau
    std = np.sqrt(BOLTZMANN * temp * tau / g * (1.0 + math.sin(u)) / (u * math.cos(u)))
    if g.ndim == 0:
        return float(k_opt), float(std)
    return k_opt, std


__all__ = ["U_OPTIMAL", "closed_loop_variance", "optimal_trapping", "stability_limit"]
