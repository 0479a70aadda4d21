"""Delivered vs commanded: how much of the commanded force and stiffness the trap gives.

Per direction (±x, ±y, ±z of the camera frame) the controller's model allocates the
inputs for a force of ``force`` N at the centre; the twin (bead pinned at the centre)
then exerts its TRUE magnetic force (``Measurement.truth.force``, used only to score).
The magnetic state the force is measured in is named by ``state``: ``"trapping"``
(default) is the state the pipeline's trapping and PSD runs operate in — the twin's
ideally demagnetised start (no degauss), then a short closed-loop trap at the centre
with the controller — and the force is commanded from there; ``"degaussed"`` commands
right after the default incomplete degauss, with its full remanence; and
``"degaussed-trapping"`` degausses, traps, then commands (the steering runs also start
after a degauss; the trap's currents reshape the degauss's remanence but do not undo it;
measured in docs/physics.md, "Which magnetic state"). The ratio is the delivered
component along the commanded direction over the commanded magnitude; the cross ratio is
the perpendicular part. The PSD part fits the position spectrum of a trapped bead and
sets the fitted (delivered) stiffness beside the commanded K_p per axis
(:func:`~magprobe.experiments.psd_run.psd_calibration_run`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from .._validation import as_choice, as_positive
from .common import make_allocator, run_standard_loop, spawn_seeds

#: The magnetic states :func:`delivered_force` measures in.
STATES = ("trapping", "degaussed", "degaussed-trapping")

#: The other states the PSD part of :func:`delivered_vs_commanded` can trap in.
PSD_STATES = ("degaussed", "hall-degaussed")

#: The six directions (camera frame {m}).
DIRECTIONS = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0),
              "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}


@dataclass
class DeliveredForce:
    """Delivered force per commanded force at the centre, per direction (SI).

    Attributes
    ----------
    label : str
        The controller model's name (e.g. "nominal", "calibrated").
    force : float, N
        Commanded magnitude.
    directions : list of str
    delivered : (6, 3) N, the twin's true force per direction (score)
    ratio : (6,) delivered component along the commanded direction / commanded magnitude
    cross : (6,) |perpendicular delivered component| / commanded magnitude
    state : str
        The magnetic state commanded from (:data:`STATES`).
    remanence : (6, n_poles) A
        The remanent flux of the state commanded from as equivalent coil currents (the
        pre-trap's last 0.5 s, or ``hold`` s at zero current after the degauss), read
        with the Hall sensors (offsets from two opposite degausses, nominal Hall gains,
        :func:`~magprobe.experiments.calibration_studies.remanence_current`).
    """

    label: str
    force: float
    directions: list
    delivered: np.ndarray
    ratio: np.ndarray
    cross: np.ndarray
    state: str = "degaussed"
    remanence: np.ndarray | None = None

    @property
    def max_deviation(self) -> float:
        """max |ratio − 1| over the directions."""
        return float(np.max(np.abs(self.ratio - 1.0)))

    def to_dict(self) -> dict:
        return {"label": self.label, "force_N": self.force, "directions": self.directions,
                "delivered_N": self.delivered.tolist(), "ratio": self.ratio.tolist(),
                "cross": self.cross.tolist(), "max_deviation": self.max_deviation,
                "state": self.state,
                "remanence_A": None if self.remanence is None else self.remanence.tolist()}


def delivered_force(config, model, force=1e-12, label="model", hold=0.02, seed=0,
                    directions=tuple(DIRECTIONS), offset=None, state="trapping",
                    settings=None, pretrap=1.5, kp_fraction=0.45) -> DeliveredForce:
    """Command ``force`` (N) along each direction at the centre and read the true force.

    Parameters
    ----------
    config : TwinConfig
    model : ForceModel
        The controller's model (camera frame; current or Hall inputs — a Hall model
        drives the twin's Hall inner loop, set-points offset by the Hall sensor offsets
        from two opposite degausses,
        :func:`~magprobe.experiments.hall.symmetric_hall_offsets`).
    force : float, N
    hold : float, s
        Time the inputs are held before the force is read (bead pinned at the centre).
    seed : int
    offset : array (n_poles,), optional
        Added to the allocated inputs, as the loop's allocator does
        (:meth:`TrapSettings.input_offset <magprobe.experiments.settings.TrapSettings.
        input_offset>`: −I_r, the calibrated remanence fed forward in current drive);
        the pre-trap's allocator adds it too.
    state : {"trapping", "degaussed", "degaussed-trapping"}
        The magnetic state commanded from.  ``"trapping"``: from the twin's
        demagnetised start (as :func:`~magprobe.experiments.psd_run.psd_calibration_run`
        and the trapping stage) the bead is trapped at the centre for ``pretrap`` s (P
        control, K_p = ``kp_fraction`` of the settings' stability limit, current drive,
        the controller model ``settings.current_model`` — or ``model`` when it has
        current inputs and no settings are given), then pinned and commanded; every
        direction starts from the same pre-trap state (a fresh twin of the same seed).
        ``"degaussed"``: commanded right after the degauss (one seed per direction).
        ``"degaussed-trapping"``: the degauss, then the pre-trap.
    settings : TrapSettings, optional
        The pre-trap controller's gains and model (truth-blind); default the nominal
        priors at the camera rate.
    pretrap : float, s
    kp_fraction : float
    """
    from ..actuator import Actuator
    from ..control.controllers import PController
    from ..twin import Twin
    from .calibration_studies import remanence_current
    from .hall import symmetric_hall_offsets
    from .settings import TrapSettings
    force = as_positive(force, "force")
    hold = as_positive(hold, "hold")
    state = as_choice(state, "state", STATES)
    unknown = [d for d in directions if d not in DIRECTIONS]
    if unknown:
        raise ValueError(f"directions: expected names from {list(DIRECTIONS)}, got {unknown}")
    trapping = state.endswith("trapping")
    if trapping:
        pretrap = as_positive(pretrap, "pretrap")
        if settings is None:
            settings = TrapSettings.nominal(config.camera_rate)
            if model.inputs == "current":
                settings = settings.with_models(current_model=model)
        trap_model = settings.current_model
        kp = settings.kp(kp_fraction)
        seeds = spawn_seeds(seed, 1) * len(directions)      # one pre-trap state
    else:
        seeds = spawn_seeds(seed, len(directions))
    act = Actuator.hexapole()                 # nominal Hall gains (the sensors' data sheet)
    delivered = np.zeros((len(directions), 3))
    remanence = np.zeros((len(directions), config.n_poles))
    for i, (name, s) in enumerate(zip(directions, seeds, strict=True)):
        plant = Twin(config, seed=s)
        if state == "trapping":                    # offsets from a twin of the same seed
            hall_offsets = symmetric_hall_offsets(Twin(config, seed=s))
        else:
            hall_offsets = symmetric_hall_offsets(plant)        # ends degaussed
        if trapping:
            res = run_standard_loop(plant, PController(kp),
                                    make_allocator("optimal", trap_model, offset=offset),
                                    np.zeros(3), pretrap, max_input=trap_model.input_limit)
            if res.stopped:
                raise RuntimeError(f"delivered_force: pre-trap stopped: {res.stop_reason}")
            w = res.t > res.t[-1] - min(0.5, 0.5 * pretrap)      # the last 0.5 s
            rec = SimpleNamespace(currents=res.currents[w], hall_voltages=res.hall_voltages[w])
        else:
            rec = _zero_current_reading(plant, hold)
        remanence[i] = remanence_current(rec, hall_offsets, act)
        f_cmd = force * np.asarray(DIRECTIONS[name])
        u = np.asarray(make_allocator("optimal", model, offset=offset).solve(np.zeros(3), f_cmd),
                       float)
        if model.inputs == "hall":
            plant.set_drive("hall")
            u = u + hall_offsets
        plant.apply(u)
        n = max(1, int(round(hold / plant.camera_period)))
        for _ in range(n):
            plant.set_position(np.zeros(3))
            plant.advance(plant.camera_period)
        delivered[i] = plant.measure().truth.force
    unit = np.array([DIRECTIONS[d] for d in directions])
    along = np.sum(delivered * unit, axis=1)
    cross = np.linalg.norm(delivered - along[:, None] * unit, axis=1)
    return DeliveredForce(label=label, force=force, directions=list(directions),
                          delivered=delivered, ratio=along / force, cross=cross / force,
                          state=state, remanence=remanence)


def _zero_current_reading(plant, duration):
    """Currents and Hall voltages over ``duration`` s at zero current (bead pinned)."""
    plant.zero_currents()
    cur, hv = [], []
    for _ in range(max(1, int(round(duration / plant.camera_period)))):
        plant.set_position(np.zeros(3))
        plant.advance(plant.camera_period)
        m = plant.measure()
        cur.append(m.currents)
        hv.append(m.hall_voltages)
    return SimpleNamespace(currents=np.array(cur), hall_voltages=np.array(hv))


@dataclass
class DeliveredComparison:
    """Delivered/commanded force and PSD/commanded stiffness for several controller models."""

    forces: dict = field(default_factory=dict)          # label -> DeliveredForce (trapping)
    other_states: dict = field(default_factory=dict)    # state -> label -> DeliveredForce
    hall: dict = field(default_factory=dict)            # state -> label -> (Hall drive)
    stiffness_ratio: dict = field(default_factory=dict)  # label -> (3,) fitted / commanded
    stiffness_stderr: dict = field(default_factory=dict)  # label -> (3,)
    #: PSD state ("degaussed": current drive after the default degauss; "hall-degaussed":
    #: the Hall model on the Hall loop, after it) -> label -> (ratio (3,), stderr (3,))
    stiffness_states: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"forces": {k: v.to_dict() for k, v in self.forces.items()},
                "other_states": {s: {k: v.to_dict() for k, v in f.items()}
                                 for s, f in self.other_states.items()},
                "hall": {s: {k: v.to_dict() for k, v in f.items()}
                         for s, f in self.hall.items()},
                "stiffness_ratio": {k: np.asarray(v).tolist()
                                    for k, v in self.stiffness_ratio.items()},
                "stiffness_stderr": {k: np.asarray(v).tolist()
                                     for k, v in self.stiffness_stderr.items()},
                "stiffness_states": {s: {k: [np.asarray(r).tolist(), np.asarray(e).tolist()]
                                         for k, (r, e) in f.items()}
                                     for s, f in self.stiffness_states.items()}}

    def plot(self, fig=None):
        """Bars: delivered/commanded force per direction and PSD/commanded stiffness per
        axis, one colour per model; the ±5 % band shaded."""
        from ..report.study_figures import delivered_figure
        return delivered_figure(self, fig=fig)


def delivered_vs_commanded(config, settings: dict, force=1e-12, psd_duration=20.0,
                           kp_fraction=0.45, seed=0, log_dir=None,
                           other_states=("degaussed",), pretrap=1.5,
                           hall_states=(), psd_states=()) -> DeliveredComparison:
    """Delivered/commanded force (six directions) and PSD/commanded stiffness (three
    axes) for each ``label -> TrapSettings`` of ``settings`` (e.g. nominal, calibrated).

    The forces are measured in the operating state (:func:`delivered_force`,
    ``state="trapping"``: a ``pretrap`` s closed-loop trap with the settings' own
    controller at ``kp_fraction`` of its limit, as the PSD part traps) and in each of
    ``other_states`` (:data:`STATES`; :attr:`DeliveredComparison.other_states`).
    ``hall_states`` (:data:`STATES`): the same with each settings' Hall model driving
    the twin's Hall inner loop (:attr:`DeliveredComparison.hall`; its force model reads
    the pole flux, so the remanence is seen; in the ``*trapping`` states the pre-trap is
    the current-drive trap, then the Hall loop takes over).  ``psd_duration`` (s) of
    trapping per model; 0 skips the PSD part, which runs in the PSD stage's state
    (never-magnetised poles, current drive) and in each of ``psd_states``
    (:data:`PSD_STATES`; :attr:`DeliveredComparison.stiffness_states`).
    """
    from .psd_run import psd_calibration_run
    psd_states = tuple(as_choice(s, "psd_states", PSD_STATES) for s in psd_states)
    hall_states = tuple(as_choice(s, "hall_states", STATES) for s in hall_states)
    out = DeliveredComparison()
    for k, (label, st) in enumerate(settings.items()):
        out.forces[label] = delivered_force(config, st.current_model, force=force,
                                            label=label, seed=seed + k,
                                            offset=st.input_offset(), state="trapping",
                                            settings=st, pretrap=pretrap,
                                            kp_fraction=kp_fraction)
        for state in other_states:
            out.other_states.setdefault(state, {})[label] = delivered_force(
                config, st.current_model, force=force, label=label, seed=seed + k,
                offset=st.input_offset(), state=state, settings=st, pretrap=pretrap,
                kp_fraction=kp_fraction)
        for state in hall_states:
            out.hall.setdefault(state, {})[label] = delivered_force(
                config, st.hall_model, force=force, label=label, seed=seed + k, state=state,
                settings=st, pretrap=pretrap, kp_fraction=kp_fraction)
        if psd_duration > 0:
            run = psd_calibration_run(config, duration=psd_duration, kp_fraction=kp_fraction,
                                      seed=seed + 100 + k, settings=st, log_dir=log_dir,
                                      log_name=f"psd_delivered_{label}")
            out.stiffness_ratio[label] = run.stiffness_ratio
            out.stiffness_stderr[label] = (np.atleast_1d(run.fit.stiffness.stderr)
                                           / run.commanded_stiffness)
            for state in psd_states:
                run = psd_calibration_run(
                    config, duration=psd_duration, kp_fraction=kp_fraction,
                    seed=seed + 100 + k, settings=st, log_dir=log_dir, degauss=True,
                    drive="hall" if state.startswith("hall") else "current",
                    log_name=f"psd_delivered_{label}_{state}")
                out.stiffness_states.setdefault(state, {})[label] = (
                    run.stiffness_ratio,
                    np.atleast_1d(run.fit.stiffness.stderr) / run.commanded_stiffness)
    return out
