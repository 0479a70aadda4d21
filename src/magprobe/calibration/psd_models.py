"""Position power spectrum of a bead trapped by delayed proportional feedback.

Source: F. Long, "Three-Dimensional Motion Control and Dynamic Force Sensing of a
Magnetically Propelled Micro Particle Using a Hexapole Magnetic Actuator", PhD
dissertation, The Ohio State University, 2016,
Chapter 3 (Eq. 3.8, Fig. 3.15).

Two models of the one-sided position PSD are fitted to a blocked (Welch, boxcar,
non-overlapping) spectrum by maximum likelihood:

``model="continuous"``
    Eq. 3.8, the stationary solution of γẋ(t) = −K_p x(t − τ_D) + F_T(t),

        S_c(f) = 4 k_B T γ / |i2πfγ + K_p e^(−i2πfτ_D)|²,

    observed through a camera that averages the position over an exposure of
    ``exposure``·T (blur |sinc(e f T)|²) and samples at ``rate`` = 1/T, so that the
    sampled spectrum is aliased: S(f) = Σ_n S_c(f + n·rate)·sinc²(e(f + n·rate)T), plus
    a white measurement-noise floor 2σ²T.  This is the classic tweezers correction
    (Berg-Sørensen & Flyvbjerg 2004) applied to the delayed loop.

``model="discrete"`` (default, for camera-rate feedback data)
    The exact spectrum of the sampled-data loop that a camera-based controller
    actually runs: frame k is the average of the position over the exposure window
    [kT − eT, kT] plus white noise (σ), the controller applies F = −K_p·y_k held
    constant for one period (zero-order hold) after a pure delay, and the bead
    integrates γẋ = F + F_T exactly.  The loop delay is reported as the same τ_D as in
    Eq. 3.8 — the delay from the centre of the exposure to the centre of the held
    force — so the pure delay after the exposure is τ_D − (1 + e)T/2 (a continuous
    parameter: fractional delays enter through the modified z-transform).  A fast
    first-order actuator lag τ_a is absorbed in τ_D (phase −ωτ_a; the magnitude error
    (ωτ_a)²/2 is < 0.4 % at the Nyquist frequency for a 10 kHz amplifier at 1606 Hz).
    Eq. 3.8 treats the zero-order hold and the in-loop exposure averaging as pure
    delays; at the optimal gain this biases the fit systematically (fitted to the exact
    expected spectrum of the twin's loop: K_p −0.8 %, γ +0.5 % at 1606 Hz; K_p −1.9 % at
    200 Hz), a large part of a 3 % budget.  The discrete model is exact for that loop
    (bias ~1e-6; the calibration tests), hence the default for camera-rate feedback data.

The discrete model in closed form: with z = e^(iωT), Δm the first difference of the
exposure-averaged free Brownian motion (an MA(1) sequence, autocovariances R_0, R_1
below), N(z) = (1 − z⁻¹)·G(z) the differenced pulse transfer function of
"held force → averaged position" (finite: the pulse response becomes the constant
T/γ after a few samples),

    S_y(f) = 2T [S_Δm(ω) + σ²|1 − z⁻¹|²] / |1 − z⁻¹ + K_p N(z)|².
"""

from __future__ import annotations

import math

import numpy as np

from ..constants import BOLTZMANN, ROOM_TEMPERATURE  # J/K, K


def psd_continuous(f, stiffness, drag, delay, temperature=ROOM_TEMPERATURE):
    """Eq. 3.8 without sampling effects: one-sided PSD in m²/Hz at frequencies ``f`` (Hz)."""
    w = 2.0 * np.pi * np.asarray(f, dtype=float)
    den = 1j * w * drag + stiffness * np.exp(-1j * w * delay)
    return 4.0 * BOLTZMANN * temperature * drag / np.abs(den) ** 2


def _sinc2(x):
    return np.sinc(x) ** 2


def psd_aliased(f, stiffness, drag, delay, rate, temperature=ROOM_TEMPERATURE, exposure=0.0,
                noise=0.0, n_alias=16):
    """Eq. 3.8 as seen by a sampling camera: blur, aliasing and a white noise floor.

    Parameters
    ----------
    f : array_like, Hz
        Frequencies in (0, rate/2].
    stiffness, drag, delay : float
        K_p (N/m), γ (N·s/m), τ_D (s).
    rate : float, Hz
        Sampling rate.
    temperature : float, K
    exposure : float
        Exposure time as a fraction of the sample period (0 = instantaneous samples).
    noise : float, m
        Rms white measurement noise per sample.
    n_alias : int
        Aliases summed on each side (the remainder is added analytically for e = 0);
        16 keeps the relative error below 2e-5.

    Returns
    -------
    ndarray, m²/Hz (one-sided)
    """
    f = np.asarray(f, dtype=float)
    n = np.arange(-n_alias, n_alias + 1)
    fa = f[..., None] + n * rate
    s = psd_continuous(fa, stiffness, drag, delay, temperature)
    if exposure > 0:
        s = s * _sinc2(exposure * fa / rate)
        out = s.sum(axis=-1)
    else:
        out = s.sum(axis=-1)
        # tail: S_c ≈ 4kT/(γ(2πf)²); Σ_{n>N} 1/(f + n r)² ≈ 1/(r²(N + 1/2 + f/r))
        c = 4.0 * BOLTZMANN * temperature / (drag * 4.0 * np.pi**2 * rate**2)
        out = out + c * (1.0 / (n_alias + 0.5 + f / rate) + 1.0 / (n_alias + 0.5 - f / rate))
    return out + 2.0 * noise**2 / rate


def _box_abs(delta, h):
    """E|Δ + U1 − U2| for U1, U2 uniform on [0, h] (h >= 0)."""
    a = np.abs(delta)
    if h <= 0:
        return a
    return np.where(a < h, a + (h - np.minimum(a, h)) ** 3 / (3.0 * h * h), a)


def _ramp2(t):
    return np.where(t > 0, 0.5 * t * t, 0.0)


def psd_discrete(f, stiffness, drag, delay, rate, temperature=ROOM_TEMPERATURE, exposure=1.0,
                 noise=0.0):
    """Exact PSD of the sampled-data P loop (camera → held force → bead), m²/Hz one-sided.

    The loop: frame y_k = mean of x over [kT − eT, kT] + noise (σ); force −K_p·y_k held on
    [kT + τ_c, (k + 1)T + τ_c] with τ_c = τ_D − (1 + e)T/2; γẋ = F + F_T.  See the module
    docstring for the closed form.

    Parameters
    ----------
    f : array_like, Hz
        Frequencies in (0, rate/2].
    stiffness, drag, delay : float
        K_p (N/m), γ (N·s/m), τ_D (s, exposure centre → held-force centre).
    rate : float, Hz
        Camera and control rate 1/T.
    temperature : float, K
    exposure : float
        Exposure fraction e of the period, 0 <= e <= 1.
    noise : float, m
        Rms white measurement noise per frame.
    """
    t = 1.0 / rate
    e = float(exposure)
    h = e * t
    dcoef = BOLTZMANN * temperature / drag
    # thermal: first difference of the exposure-averaged Brownian motion (MA(1))
    b0, b1, b2 = (float(_box_abs(x, h)) for x in (0.0, t, 2 * t))
    r0 = -dcoef * (2 * b0 - 2 * b1)
    r1 = -dcoef * (2 * b1 - b0 - b2)
    w = 2.0 * np.pi * np.asarray(f, dtype=float) * t
    zi = np.exp(-1j * w)
    s_dm = r0 + 2.0 * r1 * np.cos(w)
    one_m = 1.0 - zi
    # differenced pulse response of "unit force held for T after τ_c" → averaged position
    tau_c = delay - 0.5 * (1.0 + e) * t
    k0 = math.floor(tau_c / t) - 1
    k1 = math.ceil((tau_c + t + h) / t) + 2
    k = np.arange(k0, k1 + 1)
    tk = k * t - tau_c
    if h > 0:
        g = (_ramp2(tk) - _ramp2(tk - h) - _ramp2(tk - t) + _ramp2(tk - t - h)) / (h * drag)
    else:
        g = (np.maximum(tk, 0.0) - np.maximum(tk - t, 0.0)) / drag
    nk = np.diff(np.concatenate([[0.0], g]))  # g_k - g_{k-1}; g = 0 before k0
    npoly = (nk * np.exp(-1j * w[..., None] * k)).sum(axis=-1)
    den = one_m + stiffness * npoly
    num = s_dm + noise**2 * np.abs(one_m) ** 2
    return 2.0 * t * num / np.abs(den) ** 2


__all__ = ["psd_aliased", "psd_continuous", "psd_discrete"]
