"""Synthetic steered-motion recordings straight from a ForceModel (no twin).

:func:`synthetic_recording` integrates γ ṗ = F(p, u(t)) with the trapezoidal rule
(the discrete integrator that matches the bilinear filters of the calibration), so
that a noise-free recording made from a model of known parameters satisfies the
calibration's force balance exactly; optional white position noise is seeded.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, as_positive
from ..force import ForceModel


def sinusoid_inputs(n, rate, amplitude=1.0, *, frequencies=None, ramp=1.0, lead=0.5,
                    seed=0):
    """Inputs (n, 6): six sinusoids of distinct frequencies with random phases.

    The first ``lead`` s are zero and the amplitude then ramps up over ``ramp`` s
    (the bead starts at rest).  Units follow ``amplitude`` (A or V).
    """
    rng = np.random.default_rng(seed)
    f = (np.array([0.13, 0.21, 0.29, 0.37, 0.45, 0.53]) if frequencies is None
         else as_array(frequencies, "frequencies", shape=(6,)))
    t = np.arange(n) / rate
    ph = rng.uniform(0, 2 * np.pi, 6)
    env = np.clip((t - lead) / ramp, 0.0, 1.0)[:, None] if ramp > 0 else (t >= lead)[:, None]
    return amplitude * env * np.sin(2 * np.pi * f * t[:, None] + ph)


def synthetic_recording(model: ForceModel, inputs, drag, rate, *, p0=(0.0, 0.0, 0.0),
                        noise=0.0, thermal=None, seed=0, iterations=4, hall=None):
    """A :class:`~magprobe.io.recording.Recording` of γ ṗ = F(p, u) without thermal force.

    Parameters
    ----------
    model : ForceModel
        The true model; its frame is taken as the camera frame (use frame
        "measurement").
    inputs : array (n, 6)
        Inputs of the model (A or V) per sample.
    drag : float or array (3,), N·s/m
    rate : float, Hz
    p0 : array (3,), m
    noise : float, m
        White position noise (std) added to the recorded positions.
    thermal : float, K, optional
        Add the Brownian displacement of temperature ``thermal`` (variance
        2 k_B T dt/γ per step and axis) — the thermal force of the fit's noise.
    seed : int
    iterations : int
        Fixed-point iterations of the implicit trapezoidal step.
    hall : array (n, 6), optional
        Hall voltages to store (e.g. for a Hall model, pass ``inputs``).
    """
    from ..io.recording import Recording
    if not isinstance(model, ForceModel):
        raise TypeError(f"model: expected a ForceModel, got {type(model).__name__}")
    u = as_array(inputs, "inputs", last_shape=(6,))
    g = np.broadcast_to(as_array(drag, "drag"), (3,))
    rate = as_positive(rate, "rate")
    dt = 1.0 / rate
    n = u.shape[0]
    p = np.empty((n, 3))
    p[0] = as_array(p0, "p0", shape=(3,))
    rng = np.random.default_rng(seed)
    if thermal is not None:
        from ..constants import BOLTZMANN
        kick = rng.normal(0.0, 1.0, (n, 3)) * np.sqrt(
            2 * BOLTZMANN * as_positive(thermal, "thermal") * dt / g)
    else:
        kick = np.zeros((n, 3))
    v_prev = model.force(p[0], u[0]) / g
    for k in range(1, n):
        guess = p[k - 1] + dt * v_prev + kick[k]
        for _ in range(iterations):
            v = model.force(guess, u[k]) / g
            guess = p[k - 1] + 0.5 * dt * (v_prev + v) + kick[k]
        p[k] = guess
        v_prev = model.force(p[k], u[k]) / g
    rec_p = p + (rng.normal(0, noise, p.shape) if noise > 0 else 0.0)
    t = np.arange(n) * dt
    currents = u if model.inputs == "current" else np.zeros_like(u)
    hv = hall if hall is not None else (u if model.inputs == "hall" else None)
    return Recording.from_arrays(t, rec_p, currents, hv, attrs={"source": "synthetic"})


__all__ = ["sinusoid_inputs", "synthetic_recording"]
