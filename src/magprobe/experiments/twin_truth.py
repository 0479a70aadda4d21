"""The twin's truth, for SCORING only ("twin truth" columns, ``true`` metric fields).

Nothing here may set a gain, a K_p grid or a controller model: the experiments take
those from :class:`magprobe.experiments.settings.TrapSettings` (nominal priors or a
calibration from data).  A test scans ``experiments/`` and allows the twin's truth
(``config.true_drag``, ``effective_loop_delay``, ``true_model``) only in this module.
"""

from __future__ import annotations

import numpy as np


def twin_truth_drag(config) -> np.ndarray:
    """The twin's base drag (3,) in the camera frame, N·s/m (scores only)."""
    return np.asarray(config.true_drag, dtype=float)


def twin_truth_delay(plant) -> float:
    """The twin's effective loop delay τ_D, s (scores only)."""
    return float(plant.effective_loop_delay())


def twin_truth_model(plant):
    """The twin's own force model (true actuator and bead, camera frame; scores only)."""
    return plant.true_model


def twin_truth_settings(config, plant=None):
    """:class:`TrapSettings` holding the twin's true drag and delay and its own force
    model (the reference "perfectly calibrated" controller; tests and scores only)."""
    from ..force import ForceModel
    from ..twin import Twin
    from .settings import TrapSettings
    plant = Twin(config, seed=0) if plant is None else plant
    tm = twin_truth_model(plant)
    act = tm.actuator
    current = ForceModel(act, tm.bead, inputs="current", magnetization=tm.magnetization,
                         frame="measurement")
    hall = ForceModel(act, tm.bead, inputs="hall", magnetization=tm.magnetization,
                      frame="measurement")
    return TrapSettings(drag=twin_truth_drag(config), delay=twin_truth_delay(plant),
                        current_model=current, hall_model=hall, source="twin truth")


class TwinTruthObserver:
    """Loop observer recording the twin's true pole fluxes and force (scores only).

    Fields ``twin_flux`` (n,) Wb and ``twin_force`` (3,) N (camera frame), from
    ``Measurement.truth``; NaN when the plant reports no truth.  ``scores_only``: its
    outputs stay in ``LoopResult.extras`` and are not written to the stage logs.
    """

    scores_only = True

    def __init__(self, n_poles: int = 6):
        from ..schema import FieldSpec
        self.n = int(n_poles)
        self.fields = {"twin_flux": FieldSpec((self.n,), "Wb", description="twin truth: "
                                              "pole fluxes"),
                       "twin_force": FieldSpec((3,), "N", description="twin truth: "
                                               "magnetic force")}

    def observe(self, measurement, inputs, model_force):
        t = measurement.truth
        if t is None:
            return {"twin_flux": np.full(self.n, np.nan), "twin_force": np.full(3, np.nan)}
        return {"twin_flux": t.flux, "twin_force": t.force}


class TruthReplay:
    """The twin's true pole fluxes and force of a finished run, replayed (scores only).

    A compiled loop records no observer outputs, so instead of
    :class:`TwinTruthObserver` the pole magnetics are copied when the run starts
    (:meth:`start`, after the degauss) and, after the run, driven through the recorded
    coil currents (the amplifier outputs, one step per camera frame held for the
    frame); the force is the twin's own model (true actuator and bead) at the true
    position under those fluxes.  Differences from the live observer: the inner-rate
    current ripple inside a frame is not replayed, and the force is taken at the frame's
    end rather than at each bead step's start (measured against the observer in
    tests/experiments/test_hysteresis_budget.py::test_truth_replay_matches_the_live_observer).

    ``replay(res)`` returns ``res`` with ``extras["twin_flux"]`` (n,) Wb and
    ``extras["twin_force"]`` (3,) N per sample, as the observer would have left them.
    """

    scores_only = True

    def __init__(self):
        self._mag = self._plant = None

    def start(self, plant) -> None:
        """Snapshot ``plant``'s magnetics (call right before the loop starts)."""
        self._plant, self._mag = plant, plant.magnetics.copy()

    def replay(self, res):
        if self._mag is None:
            raise ValueError("replay: call start(plant) before the run")
        cur = np.asarray(res.currents, dtype=float)
        ok = np.all(np.isfinite(cur), axis=1)
        if not np.all(ok):                  # a row without currents holds the last ones
            idx = np.maximum.accumulate(np.where(ok, np.arange(len(ok)), -1))
            cur = np.where((idx >= 0)[:, None], cur[np.maximum(idx, 0)], 0.0)
        flux = self._mag.simulate(cur, 1.0 / float(res.rate))
        model = twin_truth_model(self._plant)
        u_eff = flux @ np.linalg.pinv(model.input_to_flux).T
        force = model.force(res.true_position, u_eff)
        res.extras["twin_flux"] = flux
        res.extras["twin_force"] = force
        return res


def hysteresis_force_budget(config, runs, *, tau=0.05, drag=None) -> dict:
    """How far the twin's hysteretic force is from its own linear current model (scores).

    ``runs``: (LoopResult, t0) pairs recorded with :class:`TwinTruthObserver`; samples
    from t0 on.  Compares the true force with the force of the twin's own model (true
    K_I, bead and bias; Φ = T_I I), raw and after the Eq. 4.9 low-pass of time constant
    ``tau`` — the best any current-based model could do is no worse than that.  Also
    the flux error Φ_true − T_I I relative to the rms flux, raw and low-passed, and the
    thermal floor √(4k_BTγ·B), B = 1/(4τ), for the mean of ``drag`` (the fits' drag).

    Returns
    -------
    dict of floats: ``flux_error_frac``, ``flux_error_lowpassed_frac``,
    ``flux_offset_frac`` (|mean error| / rms flux, largest pole), ``force_rms_pN``,
    ``force_error_pN``, ``force_error_lowpassed_pN`` (rms per component),
    ``thermal_floor_pN``.
    """
    from scipy.signal import lfilter

    from ..calibration.forcefit import lowpass_filters
    from ..constants import BOLTZMANN
    from ..twin import Twin
    model = twin_truth_model(Twin(config.replace(hysteresis=False), seed=0))
    t_mat = config.actuator.current_to_flux
    dphi, phil, ef, el, fl = [], [], [], [], []
    if not runs:
        raise ValueError("runs: expected at least one (LoopResult, t0) pair, got none")
    for i, (res, _t0) in enumerate(runs):
        missing = {"twin_flux", "twin_force"} - set(res.extras)
        if missing:
            raise ValueError(f"runs[{i}]: expected a run recorded with TwinTruthObserver "
                             f"(extras 'twin_flux', 'twin_force'), missing {sorted(missing)}")
    for res, t0 in runs:
        k = res.t >= t0
        cur, p = res.currents[k], res.true_position[k]
        phi, force = res.extras["twin_flux"][k], res.extras["twin_force"][k]
        (b, a), _ = lowpass_filters(tau, res.rate)
        lin = cur @ t_mat.T
        err = force - model.force(p, cur)
        dphi.append(phi - lin)
        phil.append(lin)
        ef.append(err)
        el.append(lfilter(b, a, err, axis=0)[int(4 * tau * res.rate):])
        fl.append(lfilter(b, a, force, axis=0)[int(4 * tau * res.rate):])
    dphi, phil = np.concatenate(dphi), np.concatenate(phil)

    def rms(x):
        return float(np.sqrt(np.mean(np.square(x))))
    (b, a), _ = lowpass_filters(tau, runs[0][0].rate)
    drag = np.mean(twin_truth_drag(config) if drag is None else drag)
    temp = float(config.temperature)
    return {"flux_error_frac": rms(dphi) / rms(phil),
            "flux_error_lowpassed_frac": rms(lfilter(b, a, dphi, axis=0))
            / rms(lfilter(b, a, phil, axis=0)),
            "flux_offset_frac": float(np.max(np.abs(dphi.mean(axis=0)))) / rms(phil),
            "force_rms_pN": rms(np.concatenate(fl)) * 1e12,
            "force_error_pN": rms(np.concatenate(ef)) * 1e12,
            "force_error_lowpassed_pN": rms(np.concatenate(el)) * 1e12,
            "thermal_floor_pN": float(np.sqrt(4 * BOLTZMANN * temp * drag / (4 * tau)))
            * 1e12}
