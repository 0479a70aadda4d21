"""Amplifiers, Hall sensors, measurement coils and the Hall-drive PI (docs/physics.md §3,
§9; Long 2016, Ch. 4).

* Current amplifier: first order with bandwidth f_a (τ_a = 1/2πf_a) from the held
  set-point, saturated at ±I_amp (the set-point is clipped), optional DAC
  quantization of the set-point over ±I_amp.
* Hall sensor i: V_Hi = y_i + offset_i + white noise, y a first-order (bandwidth
  f_H) low-pass of Φ_i/d_Hi, sampled at the inner (ADC) rate.
* Measurement coil i: EMF_i = −N_m dΦ_i/dt.
* Hall drive: a discrete PI per pole at the inner rate on the Hall voltage,
  commanding the amplifier set-point, with conditional-integration anti-windup at
  the amplifier limit.  Default gains put the 10–90 % rise time near 0.3 ms.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .._validation import as_array, as_positive


def time_constant(bandwidth):
    """τ = 1/(2π f) of a first-order system of bandwidth f (Hz), s."""
    return 1.0 / (2.0 * np.pi * as_positive(bandwidth, "bandwidth"))


def dac_step(limit, bits):
    """Quantization step of a ``bits`` DAC spanning ±limit (A), or 0 for no DAC."""
    if bits is None:
        return 0.0
    return 2.0 * float(limit) / float(2 ** int(bits))


@numba.njit(cache=True)
def quantize(x, step):
    """Round x to the DAC grid of ``step`` (no-op for step = 0)."""
    if step <= 0.0:
        return x
    return step * math.floor(x / step + 0.5)


def quantize_array(x, step):
    """Vectorized :func:`quantize`."""
    x = np.asarray(x, dtype=float)
    if step <= 0.0:
        return x.copy()
    return step * np.floor(x / step + 0.5)


@numba.njit(cache=True)
def cascade_end(y0, xa, xc, tau_s, tau_h, h):
    """Output after h of a first-order filter (τ_h, start y0) driven by xa + xc e^{−t/τ_s}."""
    eh = math.exp(-h / tau_h)
    es = math.exp(-h / tau_s)
    if abs(tau_s - tau_h) < 1e-9 * tau_h:
        return xa + (y0 - xa) * eh + xc * (h / tau_h) * eh
    c = xc * tau_s / (tau_s - tau_h)
    return xa + c * es + (y0 - xa - c) * eh


@numba.njit(cache=True)
def pi_step(err, integ, kp, ki, dt, limit):
    """One PI update with conditional-integration anti-windup.

    Returns (command, new integrator state); the command is clipped to ±limit and
    the integrator does not grow further while the command is saturated in the
    direction of the error.
    """
    new_integ = integ + ki * dt * err
    u = kp * err + new_integ
    if u > limit:
        if err > 0.0:
            new_integ = integ
        u = limit
    elif u < -limit:
        if err < 0.0:
            new_integ = integ
        u = -limit
    if new_integ > limit:
        new_integ = limit
    elif new_integ < -limit:
        new_integ = -limit
    return u, new_integ


def hall_loop_gain(actuator):
    """Diagonal DC gain g_i = (T_I)_ii / d_Hi of current -> Hall voltage, V/A."""
    return np.diag(actuator.current_to_flux) / actuator.hall_gains


def default_hall_gains(actuator, rise_time=0.3e-3):
    """Default PI gains (kp (n,) V⁻¹·A, ki (n,) A/(V·s)) for a 10–90 % rise ≈ rise_time.

    Integral action only: with the amplifier much faster than the loop, the closed
    loop is close to first order with τ = 1/(k_i g_i), and rise = τ ln 9.
    """
    rise_time = as_positive(rise_time, "rise_time")
    g = hall_loop_gain(actuator)
    tau = rise_time / np.log(9.0)
    return np.zeros_like(g), 1.0 / (tau * g)


def hall_closed_loop_tau(actuator, kp, ki):
    """Approximate first-order closed-loop time constant per pole, (1 + k_p g)/(k_i g), s."""
    g = hall_loop_gain(actuator)
    kp = np.broadcast_to(as_array(kp, "kp"), g.shape)
    ki = np.broadcast_to(as_array(ki, "ki"), g.shape)
    if np.any(ki <= 0):
        raise ValueError(f"ki: expected positive integral gains, got {ki}")
    return (1.0 + kp * g) / (ki * g)
