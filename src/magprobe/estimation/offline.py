"""Offline force and drag estimation on arrays and run logs (the compiled batch path).

:func:`estimate_force_and_drag` runs the same filter as
:class:`magprobe.estimation.JointEstimator` (same kernel arithmetic, one compiled
loop over the samples) and returns a :class:`ForceDragEstimate`.
"""

from __future__ import annotations

import os

import numpy as np

from .._validation import as_array, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE
from ..results import FitResult, Quantity, format_value
from ..schema import Flags
from . import _kernel as kn
from .joint import filter_setup, measured_input_delay


def nis_band(window: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² band of the mean NIS over ``window`` scalar innovations."""
    from scipy.stats import chi2
    lo, hi = chi2.ppf([(1 - confidence) / 2, (1 + confidence) / 2], window)
    return float(lo / window), float(hi / window)


def nis_in_band_fraction(nis, window=100, confidence=0.95) -> np.ndarray:
    """Fraction of non-overlapping ``window``-sample blocks whose mean NIS lies in its
    χ² band (per axis; a consistent filter gives ≈ ``confidence``).  NaN samples (no
    update) are left out; blocks with fewer than half their samples are skipped."""
    nis = np.asarray(nis, dtype=float)
    x = nis.reshape(nis.shape[0], -1)
    nb = x.shape[0] // window
    if nb < 1:
        raise ValueError(f"nis: expected at least window = {window} samples, got {x.shape[0]}")
    blocks = x[:nb * window].reshape(nb, window, -1)
    ok = np.isfinite(blocks)
    cnt = ok.sum(axis=1)
    mean = np.where(ok, blocks, 0.0).sum(axis=1) / np.maximum(cnt, 1)
    out = np.empty(x.shape[1])
    for a in range(x.shape[1]):
        use = cnt[:, a] >= window // 2
        if not np.any(use):
            out[a] = np.nan
            continue
        lo = np.empty(use.sum())
        hi = np.empty(use.sum())
        for i, c in enumerate(cnt[use, a]):
            lo[i], hi[i] = nis_band(int(c), confidence)
        m = mean[use, a]
        out[a] = float(np.mean((m >= lo) & (m <= hi)))
    return out.reshape(nis.shape[1:]) if nis.ndim > 1 else out[0]


class ForceDragEstimate(FitResult):
    """Result of :func:`estimate_force_and_drag` (SI; leading shape of the positions).

    Attributes
    ----------
    t : ndarray (n,), s
    force, force_var : ndarray (n,) or (n, n_axes), N and N²
        External force F̂_E and its variance (delta method).
    drag, drag_var : ndarray, N·s/m and (N·s/m)²
        Kalman drag γ̂ = 1/θ̂ and its variance.
    thermal_drag : ndarray, N·s/m
        Drag from the recursive thermal variance of the innovations (Eq. 5.11–5.12);
        biased low when measurement noise is comparable to the thermal step.
    innovation, innovation_var, nis : ndarray, m, m², 1
        y, S and y²/S per sample (NaN where only the time update ran).
    settings : dict
        The filter's parameters (rate, delay, drag₀, noise, tuning, q_E, q_θ).
    """

    def __init__(self, t, out, settings, squeeze):
        self.t = t
        self.settings = settings
        cols = {"force": kn.O_FORCE, "drag": kn.O_DRAG, "force_var": kn.O_VFORCE,
                "drag_var": kn.O_VDRAG, "innovation": kn.O_INNOV,
                "innovation_var": kn.O_S, "nis": kn.O_NIS, "thermal_drag": kn.O_TDRAG}
        for name, c in cols.items():
            v = out[:, :, c]
            setattr(self, name, v[:, 0].copy() if squeeze else v.copy())

    def __len__(self):
        return self.t.size

    def window(self, start=0.0, stop=None) -> np.ndarray:
        """Boolean mask of samples with start <= t < stop (s)."""
        return (self.t >= start) & (self.t < (np.inf if stop is None else stop))

    def nis_in_band_fraction(self, window=100, confidence=0.95):
        """See :func:`nis_in_band_fraction` (per axis)."""
        return nis_in_band_fraction(self.nis, window, confidence)

    def summary(self, start=None) -> dict:
        """Means over ``t >= start`` (default: the second half) as Quantities."""
        start = self.t[self.t.size // 2] if start is None else start
        m = self.window(start)
        n = max(int(m.sum()), 1)

        def q(v, unit):
            v = v[m]
            return Quantity(np.mean(v, axis=0), np.std(v, axis=0) / np.sqrt(n), unit)
        return {"force": q(self.force, "N"), "drag": q(self.drag, "N*s/m"),
                "thermal_drag": q(self.thermal_drag, "N*s/m")}

    def to_dict(self) -> dict:
        s = self.summary()
        return {"kind": "joint_kalman_estimate", "samples": int(self.t.size),
                "settings": self.settings, "summary_second_half": s,
                "nis_in_band_fraction": np.atleast_1d(self.nis_in_band_fraction()).tolist()
                if self.t.size >= 100 else None}

    def report(self) -> str:
        s = self.summary()
        st = self.settings
        lines = [f"Joint Kalman force/drag estimate: {self.t.size} samples at "
                 f"{st['rate']:.6g} Hz, delay {st['delay']:.4g} samples",
                 f"  mean force (2nd half)      {format_value(s['force'].value * 1e12, 4)} pN",
                 f"  mean drag (2nd half)       {format_value(s['drag'].value, 4)} N*s/m",
                 f"  thermal-variance drag      {format_value(s['thermal_drag'].value, 4)} "
                 f"N*s/m",
                 f"  initial drag               {format_value(st['drag'], 4)} N*s/m"]
        if self.t.size >= 100:
            lines.append(f"  NIS in 95% band (100-sample blocks) "
                         f"{format_value(self.nis_in_band_fraction(), 3)}")
        return "\n".join(lines)

    def plot(self, true_force=None, true_drag=None):
        """Figure: external force (pN) and drag (Kalman and thermal) against time."""
        from .figures import estimate_figure
        return estimate_figure(self, true_force=true_force, true_drag=true_drag)


def _initial_drag(x, rate, temperature, exposure, noise):
    """A data-only start value: γ₀ from the median-based variance of the increments."""
    dx = np.diff(x, axis=0)
    mad = np.nanmedian(np.abs(dx - np.nanmedian(dx, axis=0)), axis=0)
    var = (1.4826 * mad) ** 2 - 2 * np.asarray(noise) ** 2
    var = np.where(var > 0, var, np.nanvar(dx, axis=0))
    return 2 * BOLTZMANN * temperature * (1 - exposure / 3) / (rate * var)


def _from_log(rec, model, hall_offsets):
    """(positions (n,3), model forces (n,3), rate) from a RunData or a path."""
    if isinstance(rec, (str, os.PathLike)):
        from ..io import RunLog
        rec = RunLog.load(rec)
    if "position_measured" not in rec:
        raise ValueError("positions: the run log has no 'position_measured' field")
    t = np.asarray(rec["time"], dtype=float)
    x = np.array(rec["position_measured"], dtype=float)
    x[rec.flagged(Flags.FRAME_DROPPED)] = np.nan
    if model is not None:
        inputs = getattr(model, "inputs", None)
        if inputs == "hall":
            u = np.asarray(rec["hall_voltage"], dtype=float)
            if hall_offsets is not None:
                u = u - as_array(hall_offsets, "hall_offsets")
        elif inputs == "current":
            u = np.asarray(rec["current_actual"], dtype=float)
        else:
            raise TypeError(f"model: expected a magprobe.ForceModel, got {type(model).__name__}")
        pf = np.where(np.isfinite(x), x, 0.0)
        f = model.force(pf, u)
    else:
        names = [k for k in rec.fields if k.endswith("_model_force")]
        f = np.asarray(rec[names[0] if names else "force_desired"], dtype=float)
    rate = 1.0 / float(np.median(np.diff(t)))
    return t, x, f, rate


def estimate_force_and_drag(positions, model_forces=None, rate=None, delay=None,
                            temperature=ROOM_TEMPERATURE, *, drag=None, model=None,
                            hall_offsets=None, **tuning) -> ForceDragEstimate:
    """External force and drag from measured positions and model forces (offline).

    Parameters
    ----------
    positions : array (n,) or (n, n_axes), m; or a run log (path or ``RunData``)
        Measured positions; NaN marks a dropped frame (time update only).  A run log
        gives ``position_measured`` (frames flagged dropped become NaN), the rate from
        its time stamps and the model forces (see ``model``).
    model_forces : array, same shape as positions, N
        Model magnetic force of the inputs applied at each sample (finite).  For a
        run log: ignored; the forces come from ``model`` when given (Hall model:
        ``hall_voltage − hall_offsets``; current model: ``current_actual``), else from
        an observer's ``*_model_force`` field, else ``force_desired``.
    rate : float, Hz
        Sample rate (a run log: from its time stamps unless given).
    delay : int or float, samples (required)
        Loop delay d of the dynamics (a fraction interpolates, see JointEstimator)
        ``x[k] − x[k−1] = τ_s (F_model[k−1−d] + F_ext[k−1]) / γ + thermal step``.
    temperature : float, K
    drag : float or (n_axes,), N·s/m, optional
        Initial drag; default from the thermal variance of the increments.
    model : magprobe.ForceModel, optional (run logs only)
        Its forces come from measured inputs, so the filter runs with ``delay − 1``
        (``delay`` counts from the applied inputs, as for the loop's model force).
    hall_offsets : array (n_poles,), V, optional
    **tuning
        ``noise``, ``exposure``, ``beta``, ``force_bandwidth``, ``drag_walk``,
        ``forgetting``, ``adaptive``, ``initial_force``, ``force_uncertainty``,
        ``drag_uncertainty`` as in :class:`magprobe.estimation.JointEstimator`.

    Returns
    -------
    ForceDragEstimate
        ``.force`` (N) and ``.drag`` (N·s/m) with the leading shape of ``positions``.
    """
    if delay is None:
        raise ValueError("delay: expected the loop delay in samples (from a PSD fit: "
                         "magprobe.estimation.delay_samples(τ_D, rate)), got None")
    if isinstance(positions, (np.ndarray, np.generic, list, tuple, int, float)):
        x = as_array(positions, "positions", finite=False)
        if model_forces is None:
            raise ValueError("model_forces: expected an array like positions, got None")
        f = as_array(model_forces, "model_forces", finite=False)
        if rate is None:
            raise ValueError("rate: expected the sample rate in Hz, got None")
        rate = as_positive(rate, "rate")
        t = np.arange(x.shape[0] if x.ndim else 0) / rate
    else:
        t, x, f, log_rate = _from_log(positions, model, hall_offsets)
        rate = log_rate if rate is None else as_positive(rate, "rate")
        if model is not None:          # measured inputs lag the applied ones by a sample
            delay = measured_input_delay(delay)
    if x.ndim not in (1, 2) or x.shape[0] < 2:
        raise ValueError(f"positions: expected shape (n,) or (n, n_axes) with n >= 2, got "
                         f"{x.shape}")
    if f.shape != x.shape:
        raise ValueError(f"model_forces: expected shape {x.shape} (as positions), got "
                         f"{f.shape}")
    if np.any(np.isinf(x)):
        raise ValueError("positions: expected finite values or NaN (dropped frames), got inf")
    if not np.all(np.isfinite(f)):
        bad = int(np.size(f) - np.count_nonzero(np.isfinite(f)))
        raise ValueError(f"model_forces: expected finite values, got {bad} NaN/inf entries")
    squeeze = x.ndim == 1
    x2 = np.ascontiguousarray(x.reshape(x.shape[0], -1))
    f2 = np.ascontiguousarray(f.reshape(f.shape[0], -1))
    n_axes = x2.shape[1]
    if drag is None:
        temperature = as_positive(temperature, "temperature")
        drag = _initial_drag(x2, rate, temperature, tuning.get("exposure", 0.0),
                             tuning.get("noise", 0.0))
        if not np.all(np.isfinite(drag) & (drag > 0)):
            raise ValueError(f"positions: their increments give no start drag ({drag} "
                             f"N·s/m: no thermal motion, or values out of range); pass "
                             f"drag= (N·s/m)")
    d, X, P, par, aux, settings = filter_setup(rate, delay, drag, temperature,
                                               n_axes=n_axes, **tuning)
    out = np.empty((x2.shape[0], n_axes, kn.N_OUT))
    kn.batch_filter(x2, f2, d, X, P, par, aux, out)
    return ForceDragEstimate(t, out, settings, squeeze)


__all__ = ["ForceDragEstimate", "estimate_force_and_drag", "nis_band", "nis_in_band_fraction"]
