"""The joint state–parameter Kalman estimator of external force and drag (online).

The seed's Chapter 5 (Eq. 5.4–5.10): per axis, the measured increment of the bead
position over one sample is the motion due to the modelled magnetic force (delayed
by ``delay`` samples), the motion due to an unknown external force and a thermal
step::

    x[k] − x[k−1] = τ_s (F_model[k−1−d] + F_ext[k−1]) / γ + Δx_T[k]

The filter state is ``[Δx_E[k], Δx_E[k−1], 1/γ]`` with an AR(2) model of the
external motion (weight β) and a random walk of 1/γ; the external force is
``F̂_E = Δx_E/(θ τ_s)``.  See :mod:`magprobe.estimation._kernel` for the exact
arithmetic (R from physics, Joseph form, dropped frames, thermal variance, adaptive
q_E).

:class:`JointEstimator` is the online object: ``update(position, model_force)`` per
sample, and it is a :class:`magprobe.plant.Observer` for
:func:`magprobe.control.run_loop` (its estimates and variances go to the run log).

Defaults of the process noise (documented tuning, not fitted):

* ``q_E``: from ``force_bandwidth`` B (Hz) with the random-walk formula
  ``q_E = R₀ K²/(1 − K)``, ``K = 1 − exp(−2π B τ_s)``, R₀ the initial R; this is the
  exact steady-state bandwidth for β = 0, and with β > 0 the measured one is
  measured by :func:`magprobe.estimation.studies.force_drag_step_study`.
* ``q_θ = (drag_walk · θ₀)² τ_s``: a relative random walk of 1/γ per √s.
* β = 0 (F_E a random walk).  The seed's β close to 1 (F_E an integrated AR(1))
  follows steps faster but noisier: on synthetic 1606 Hz water data with the same
  q_E, β = 0.9 gave a 14 Hz step response with 0.14 pN noise (1.6× the thermal
  limit at that bandwidth), β = 0 gave 5–6 Hz at 0.055 pN (≈ 1.0×).

Closed-loop bias of γ̂ (cause).  In a trap the model force is fed back from past
positions, i.e. from past thermal steps: F_model[k−1−d] is anti-correlated with the
steps before k−1−d.  The random-walk model of F_E makes the filter's prediction of
Δx_E a running average of past innovations (memory ≈ 1/(2πB) for the force
bandwidth B), which is correlated with the same past steps, so the regression of the
increment on F_model inherits a positive correlation: θ̂ = 1/γ̂ comes out high, γ̂
low.  This is the closed-loop identification result (Ljung): with noise-only
excitation the direct estimate is consistent only when the noise model is right,
and a random walk of F_E with the q_E of a 4.4 Hz bandwidth is not (the true force
is constant or stepwise).  The bias grows with B over the trap corner
K_p/(2πγ).  Measured on :func:`magprobe.estimation.simulate_trap` data (no modelling
error, 4-sample delay, 1606 Hz, 20 s): γ̂/γ − 1 = −3 % at K_p = 0.6 of the stability
limit πγ/(2τ_D) and −7 % at 0.4 (what a 1.5× drag step makes of a 0.6 trap) with
B = 4.4 Hz; −0.5 % and −2 % with B = 0.5 Hz; after a simultaneous 1 pN step −10 %.
It is not the delay model (integer vs fractional d, exposure or command latency
change it by < 2 % on the twin) nor the tracking noise (zero noise: the same).
Neither β (0…0.95 at equal step bandwidth) nor the innovation-adaptive q_E removes
it.  F̂_E is not affected (the mean motion balance fixes it whatever γ̂ is).
:func:`magprobe.estimation.studies.closed_loop_drag_bias` predicts it for a given
trap by simulation.  A force-model error enters γ̂ one-to-one on top: in glycerol the
stiff trap needs ~0.3 A rms, where a linear-bead model calibrated at water forces
overestimates the force and γ̂ reads 10–20 % high (the twin's own Langevin model:
within 5 %).

Reference: F. Long, "Three-Dimensional Motion Control and Dynamic Force Sensing of a
Magnetically Propelled Micro Particle Using a Hexapole Magnetic Actuator", PhD
dissertation, The Ohio State University, 2016, Chapter 5.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, as_finite, as_int, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE
from ..schema import FieldSpec
from . import _kernel as kn

#: Default tuning (see the module docstring).
DEFAULT_BETA = 0.0
DEFAULT_FORCE_BANDWIDTH = 4.4     # Hz, the seed's measured force bandwidth
DEFAULT_DRAG_WALK = 0.5           # relative random walk of 1/γ per √s
DEFAULT_FORGETTING = 0.998        # λ of the thermal-variance recursion (Eq. 5.11)
ADAPTIVE_CEILING = 25.0           # adaptive q_E stays <= 25 q_E0 (gain up to ~5x)


def _per_axis(value, name, n_axes, positive=True, allow_zero=False):
    v = as_array(value, name)
    if v.ndim == 0:
        v = np.full(n_axes, float(v))
    if v.shape != (n_axes,):
        raise ValueError(f"{name}: expected a scalar or shape ({n_axes},), got {v.shape}")
    if positive and (np.any(v < 0) or (not allow_zero and np.any(v == 0))):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}: expected values {rel}, got {v}")
    return v


#: Longest loop delay the filter takes, samples (its input ring holds this many).
MAX_DELAY_SAMPLES = 100_000


def filter_setup(rate, delay, drag, temperature=ROOM_TEMPERATURE, *, n_axes=3, noise=0.0,
                 exposure=0.0, beta=DEFAULT_BETA, force_bandwidth=DEFAULT_FORCE_BANDWIDTH,
                 drag_walk=DEFAULT_DRAG_WALK, forgetting=DEFAULT_FORGETTING, adaptive=0.0,
                 initial_force=0.0, force_uncertainty=5e-12, drag_uncertainty=0.5):
    """Validated filter settings → (d, X, P, par, aux, settings dict) for the kernels.

    Parameters are those of :class:`JointEstimator` (SI); ``settings`` is their plain
    record (for results and logs).
    """
    rate = as_positive(rate, "rate")
    if isinstance(delay, bool) or not isinstance(delay, (int, float, np.integer, np.floating)):
        raise TypeError(f"delay: expected a number of samples (int, or float for a "
                        f"fractional delay), got {type(delay).__name__}")
    delay = float(delay)
    if not np.isfinite(delay) or delay < 0 or delay > MAX_DELAY_SAMPLES:
        raise ValueError(f"delay: expected a number of samples >= 0 (at most "
                         f"{MAX_DELAY_SAMPLES}), got {delay}")
    d = int(np.floor(delay))
    w = delay - d
    n_axes = as_int(n_axes, "n_axes", minimum=1)
    temperature = as_positive(temperature, "temperature")
    gamma0 = _per_axis(drag, "drag", n_axes)
    sig = _per_axis(noise, "noise", n_axes, allow_zero=True)
    exposure = as_finite(exposure, "exposure")
    if not 0.0 <= exposure <= 1.0:
        raise ValueError(f"exposure: expected a fraction in [0, 1], got {exposure}")
    beta = as_finite(beta, "beta")
    if not 0.0 <= beta < 1.0:
        raise ValueError(f"beta: expected 0 <= beta < 1, got {beta}")
    bw = as_positive(force_bandwidth, "force_bandwidth")
    if bw >= rate / 2:
        raise ValueError(f"force_bandwidth: expected < rate/2 = {rate / 2} Hz, got {bw}")
    walk = as_positive(drag_walk, "drag_walk", allow_zero=True)
    lam = as_finite(forgetting, "forgetting")
    if not 0.0 < lam < 1.0:
        raise ValueError(f"forgetting: expected 0 < forgetting < 1, got {lam}")
    alpha = as_finite(adaptive, "adaptive")
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"adaptive: expected 0 (fixed Q) or a factor in (0, 1), got {alpha}")
    f0 = _per_axis(initial_force, "initial_force", n_axes, positive=False)
    fu = as_positive(force_uncertainty, "force_uncertainty")
    du = as_positive(drag_uncertainty, "drag_uncertainty")

    tau = 1.0 / rate
    theta0 = 1.0 / gamma0
    kt2 = 2.0 * BOLTZMANN * temperature * tau * (1.0 - exposure / 3.0)
    rn = 2.0 * sig**2
    r0 = kt2 * theta0 + rn
    gain = 1.0 - np.exp(-2.0 * np.pi * bw * tau)
    qe = r0 * gain**2 / (1.0 - gain)
    qth = (walk * theta0) ** 2 * tau

    par = np.zeros((n_axes, kn.N_PAR))
    par[:, kn.P_TAU] = tau
    par[:, kn.P_KT2] = kt2
    par[:, kn.P_RN] = rn
    par[:, kn.P_BETA] = beta
    par[:, kn.P_QE0] = qe
    par[:, kn.P_QTH] = qth
    par[:, kn.P_THFLOOR] = 1e-3 * theta0
    par[:, kn.P_LAM] = lam
    par[:, kn.P_ALPHA] = alpha
    par[:, kn.P_W] = w
    par[:, kn.P_QMAX] = ADAPTIVE_CEILING * qe
    aux = np.zeros((n_axes, kn.N_AUX))
    aux[:, kn.A_QE] = qe
    aux[:, kn.A_SIGT2] = r0
    aux[:, kn.A_PREV] = np.nan
    X = np.zeros((n_axes, 3))
    X[:, 0] = X[:, 1] = tau * theta0 * f0
    X[:, 2] = theta0
    P = np.zeros((n_axes, 3, 3))
    P[:, 0, 0] = P[:, 1, 1] = (tau * theta0 * fu) ** 2
    P[:, 2, 2] = (du * theta0) ** 2
    scales = np.concatenate([np.atleast_1d(v) for v in (
        kt2, r0, qe, theta0, P[:, 0, 0], P[:, 2, 2])])
    if not np.all(np.isfinite(scales) & (scales > 0)):
        raise ValueError(f"rate, drag, temperature, noise: the filter's variances over- or "
                         f"underflow float64 (rate = {rate:.3g} Hz, drag = {gamma0} N·s/m, "
                         f"temperature = {temperature:.3g} K, noise = {sig} m, "
                         f"force_uncertainty = {fu:.3g} N); expected SI values of a bead "
                         f"experiment")
    settings = dict(rate=rate, delay=d + w, drag=gamma0, temperature=temperature, noise=sig,
                    exposure=exposure, beta=beta, force_bandwidth=bw, drag_walk=walk,
                    forgetting=lam, adaptive=alpha, initial_force=f0,
                    force_uncertainty=fu, drag_uncertainty=du, q_E=qe, q_theta=qth)
    return d, X, P, par, aux, settings


class JointEstimator:
    """Online joint Kalman estimator of external force and drag, per axis.

    Parameters
    ----------
    rate : float, Hz
        Sample (camera) rate; τ_s = 1/rate.
    delay : int or float, samples (>= 0)
        d in ``F_model[k−1−d]``: the loop delay from the force input to the measured
        position, stated or from a PSD fit (:func:`delay_samples`).  A fractional
        delay d + w (0 < w < 1) uses ``(1 − w) F_model[k−1−d] + w F_model[k−2−d]``
        (e.g. 3.5 for a 3-frame camera delay with full-frame exposure, whose
        averaged increments weigh two force samples equally).
    drag : float or array (n_axes,), N·s/m
        Initial drag γ₀ (e.g. from a PSD fit); the filter tracks γ from there.
    temperature : float, K
    n_axes : int
        Number of axes (3 for positions (3,)).
    noise : float or array (n_axes,), m
        Rms white position-measurement noise per sample (0.6/0.6/1.2 nm in the seed).
    exposure : float
        Camera exposure as a fraction of the frame (0: point samples); the thermal
        increment of exposure-averaged positions has variance 2k_BTτ_s(1 − e/3)/γ.
    beta : float in [0, 1)
        AR(2) weight of the external motion (Eq. 5.5); 0: a random walk of F_E.
    force_bandwidth : float, Hz
        Sets q_E (see the module docstring).
    drag_walk : float, 1/√s
        Relative random walk of 1/γ (sets q_θ).
    forgetting : float in (0, 1)
        λ of the recursive thermal variance (Eq. 5.11); memory ≈ 1/(1 − λ) samples.
    adaptive : float in [0, 1)
        0: fixed Q (the seed); else the innovation-based adaptation factor α of q_E.
    initial_force : float or array (n_axes,), N
    force_uncertainty : float, N
        Initial standard deviation of the external force.
    drag_uncertainty : float
        Initial relative standard deviation of 1/γ.
    model : magprobe.ForceModel, optional
        Used by :meth:`observe` to compute the model force from the measurement:
        a Hall-input model from ``measurement.hall_voltages − hall_offsets``, a
        current-input model from ``measurement.currents``.  None: the loop's
        ``model_force`` (the controller model for the applied inputs).  ``delay``
        always counts from the applied inputs; measured currents and Hall voltages at
        sample k report the inputs applied at k − 1, so with a ``model`` the filter
        runs with ``delay − 1`` (:func:`measured_input_delay`).
    hall_offsets : array (n_poles,), V, optional
        Hall zero offsets subtracted before a Hall-input model (a user measures them
        with the coils off).
    name : str
        Prefix of the run-log fields (``{name}_force`` …).
    """

    def __init__(self, rate, delay, drag, temperature=ROOM_TEMPERATURE, *, n_axes=3,
                 noise=0.0, exposure=0.0, beta=DEFAULT_BETA,
                 force_bandwidth=DEFAULT_FORCE_BANDWIDTH, drag_walk=DEFAULT_DRAG_WALK,
                 forgetting=DEFAULT_FORGETTING, adaptive=0.0, initial_force=0.0,
                 force_uncertainty=5e-12, drag_uncertainty=0.5, model=None,
                 hall_offsets=None, name="kalman"):
        if model is not None:
            delay = measured_input_delay(delay)
        d, X, P, par, aux, settings = filter_setup(
            rate, delay, drag, temperature, n_axes=n_axes, noise=noise, exposure=exposure,
            beta=beta, force_bandwidth=force_bandwidth, drag_walk=drag_walk,
            forgetting=forgetting, adaptive=adaptive, initial_force=initial_force,
            force_uncertainty=force_uncertainty, drag_uncertainty=drag_uncertainty)
        self.settings = settings
        self.delay = d
        self.n_axes = X.shape[0]
        n = self.n_axes
        self._L = d + 3
        lay, size = kn.packed_layout(n, self._L)
        self._buf = np.zeros(size)

        def view(name, shape):
            a, b = lay[name]
            return self._buf[a:b].reshape(shape)
        self._X, self._P = view("X", (n, 3)), view("P", (n, 3, 3))
        self._par, self._aux = view("par", (n, kn.N_PAR)), view("aux", (n, kn.N_AUX))
        self._ring, self._counter = view("ring", (n, self._L)), view("counter", (2,))
        self._out = view("out", (n, kn.N_OUT))
        self._X[:], self._P[:], self._par[:], self._aux[:] = X, P, par, aux
        self._counter[:] = (0, d)
        self._init = self._buf.copy()
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"name: expected an identifier-like prefix, got {name!r}")
        self.name = name
        self._source = "loop"
        if model is not None:
            inputs = getattr(model, "inputs", None)
            if inputs not in ("hall", "current") or not callable(getattr(model, "force",
                                                                          None)):
                raise TypeError(f"model: expected a magprobe.ForceModel, got "
                                f"{type(model).__name__}")
            if self.n_axes != 3:
                raise ValueError(f"model: needs n_axes=3, got {self.n_axes}")
            self._source = inputs
        self.model = model
        self.hall_offsets = None if hall_offsets is None else as_array(hall_offsets,
                                                                        "hall_offsets")
        n = self.n_axes
        unit_shape = (n,)
        self.fields = {
            f"{name}_force": FieldSpec(unit_shape, "N", description="estimated external "
                                       "force (joint Kalman)"),
            f"{name}_drag": FieldSpec(unit_shape, "N*s/m", description="estimated drag "
                                      "(joint Kalman)"),
            f"{name}_force_var": FieldSpec(unit_shape, "N^2", description="variance of "
                                           f"{name}_force"),
            f"{name}_drag_var": FieldSpec(unit_shape, "(N*s/m)^2", description="variance of "
                                          f"{name}_drag"),
            f"{name}_nis": FieldSpec(unit_shape, "", description="normalized innovation "
                                     "squared (NaN: no update)"),
            f"{name}_thermal_drag": FieldSpec(unit_shape, "N*s/m", description="drag from "
                                              "the thermal variance (Eq. 5.11-5.12)"),
            f"{name}_model_force": FieldSpec(unit_shape, "N", description="model force "
                                             "fed to the estimator"),
        }

    # ------------------------------------------------------------------ online
    def reset(self) -> None:
        """Back to the initial state."""
        self._buf[:] = self._init

    def update(self, position, model_force) -> np.ndarray:
        """Process one sample; returns the outputs (n_axes, 8) (a view, overwritten next call).

        Parameters
        ----------
        position : array (n_axes,), m
            Measured position; NaN (all or some axes) for a dropped frame.
        model_force : array (n_axes,), N
            Model magnetic force of the inputs applied at this sample (finite).

        Columns of the result: force (N), drag (N·s/m), force variance (N²), drag
        variance, innovation (m), innovation variance S (m²), NIS, thermal drag.
        """
        n = self.n_axes
        pos = position
        if type(pos) is not np.ndarray or pos.dtype != np.float64 or pos.shape != (n,):
            pos = as_array(position, "position", shape=(n,), finite=False)
        f = model_force
        if type(f) is not np.ndarray or f.dtype != np.float64 or f.shape != (n,):
            f = as_array(model_force, "model_force", shape=(n,), finite=False)
        if kn.online_step(pos, f, self._buf, n, self._L):
            as_array(f, "model_force", shape=(n,))          # raises, naming the argument
        return self._out

    @property
    def samples(self) -> int:
        """Samples processed so far."""
        return int(self._counter[0])

    @property
    def force(self) -> np.ndarray:
        """Current external-force estimate (n_axes,), N."""
        return self._out[:, kn.O_FORCE].copy()

    @property
    def drag(self) -> np.ndarray:
        """Current drag estimate (n_axes,), N·s/m."""
        return self._out[:, kn.O_DRAG].copy()

    @property
    def state(self) -> np.ndarray:
        """Filter state (n_axes, 3): [Δx_E[k] (m), Δx_E[k−1] (m), 1/γ (m/(N·s))]."""
        return self._X.copy()

    @property
    def covariance(self) -> np.ndarray:
        """State covariance (n_axes, 3, 3)."""
        return self._P.copy()

    # ------------------------------------------------------------------ observer
    def model_force_of(self, measurement, model_force) -> np.ndarray:
        """The model force this estimator uses for a loop sample (N, (3,))."""
        if self._source == "loop":
            return np.asarray(model_force, dtype=float)
        if self._source == "hall":
            v = np.asarray(measurement.hall_voltages, dtype=float)
            if self.hall_offsets is not None:
                v = v - self.hall_offsets
            return self.model.force(measurement.position, v)
        return self.model.force(measurement.position, measurement.currents)

    def observe(self, measurement, inputs, model_force) -> dict:
        """:class:`magprobe.plant.Observer` hook: one loop sample → the logged outputs."""
        pos = np.asarray(measurement.position, dtype=float)
        if not measurement.frame_ok:
            pos = np.full(self.n_axes, np.nan)
        f = self.model_force_of(measurement, model_force)
        out = self.update(pos, f)
        n = self.name
        return {f"{n}_force": out[:, kn.O_FORCE].copy(),
                f"{n}_drag": out[:, kn.O_DRAG].copy(),
                f"{n}_force_var": out[:, kn.O_VFORCE].copy(),
                f"{n}_drag_var": out[:, kn.O_VDRAG].copy(),
                f"{n}_nis": out[:, kn.O_NIS].copy(),
                f"{n}_thermal_drag": out[:, kn.O_TDRAG].copy(),
                f"{n}_model_force": f.copy()}


def measured_input_delay(delay):
    """The filter's delay for model forces of *measured* inputs (currents or Hall
    voltages read at sample k reflect the inputs applied at k − 1): ``delay − 1``."""
    d = as_positive(delay, "delay", allow_zero=True)
    if d < 1:
        raise ValueError(f"delay: expected >= 1 sample with a model of measured inputs "
                         f"(they lag the applied inputs by one sample), got {d}")
    return int(d) - 1 if float(d).is_integer() else d - 1.0


def delay_samples(loop_delay, rate, integer=False):
    """``delay`` for the estimator from a loop delay τ_D (s) that includes the
    zero-order hold's half sample (as a PSD fit reports it): τ_D·rate − 1/2 samples
    (clipped at 0); ``integer=True`` rounds it (halves up)."""
    loop_delay = as_positive(loop_delay, "loop_delay", allow_zero=True)
    rate = as_positive(rate, "rate")
    d = max(0.0, loop_delay * rate - 0.5)
    return int(np.floor(d + 0.5 + 1e-9)) if integer else float(d)


__all__ = ["DEFAULT_BETA", "DEFAULT_DRAG_WALK", "DEFAULT_FORCE_BANDWIDTH",
           "DEFAULT_FORGETTING", "JointEstimator", "delay_samples", "filter_setup",
           "measured_input_delay"]
