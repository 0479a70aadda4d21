"""Delivered vs commanded: how much of the commanded force and stiffness the trap gives.

Per direction (±x, ±y, ±z of the camera frame) the controller's model allocates the
inputs for a force of ``force`` N at the centre; the twin (degaussed, bead pinned at
the centre) then exerts its TRUE magnetic force (``Measurement.truth.force``, used only
to score).  The ratio is the delivered component along the commanded direction over
the commanded magnitude; the cross ratio is the perpendicular part.  The PSD part fits
the position spectrum of a trapped bead and sets the fitted (delivered) stiffness
beside the commanded K_p per axis (:func:`~magprobe.experiments.psd_run.psd_calibration_run`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import as_positive
from .common import make_allocator, spawn_seeds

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
    """

    label: str
    force: float
    directions: list
    delivered: np.ndarray
    ratio: np.ndarray
    cross: np.ndarray

    @property
    def max_deviation(self) -> float:
        """max |ratio − 1| over the directions."""
        return float(np.max(np.abs(self.ratio - 1.0)))

    def to_dict(self) -> dict:
        return {"label": self.label, "force_N": self.force, "directions": self.directions,
                "delivered_N": self.delivered.tolist(), "ratio": self.ratio.tolist(),
                "cross": self.cross.tolist(), "max_deviation": self.max_deviation}


def delivered_force(config, model, force=1e-12, label="model", hold=0.02, seed=0,
                    directions=tuple(DIRECTIONS), offset=None) -> DeliveredForce:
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
        input_offset>`: −I_r, the calibrated remanence fed forward in current drive).
    """
    from ..twin import Twin
    from .hall import symmetric_hall_offsets
    force = as_positive(force, "force")
    hold = as_positive(hold, "hold")
    unknown = [d for d in directions if d not in DIRECTIONS]
    if unknown:
        raise ValueError(f"directions: expected names from {list(DIRECTIONS)}, got {unknown}")
    seeds = spawn_seeds(seed, len(directions))
    delivered = np.zeros((len(directions), 3))
    for i, (name, s) in enumerate(zip(directions, seeds, strict=True)):
        plant = Twin(config, seed=s)
        if model.inputs == "hall":
            offsets = symmetric_hall_offsets(plant)        # ends degaussed
        else:
            plant.degauss()
            offsets = 0.0
        f_cmd = force * np.asarray(DIRECTIONS[name])
        u = np.asarray(make_allocator("optimal", model, offset=offset).solve(np.zeros(3), f_cmd),
                       float)
        if model.inputs == "hall":
            plant.set_drive("hall")
        plant.apply(u + offsets)
        n = max(1, int(round(hold / plant.camera_period)))
        for _ in range(n):
            plant.set_position(np.zeros(3))
            plant.advance(plant.camera_period)
        delivered[i] = plant.measure().truth.force
    unit = np.array([DIRECTIONS[d] for d in directions])
    along = np.sum(delivered * unit, axis=1)
    cross = np.linalg.norm(delivered - along[:, None] * unit, axis=1)
    return DeliveredForce(label=label, force=force, directions=list(directions),
                          delivered=delivered, ratio=along / force, cross=cross / force)


@dataclass
class DeliveredComparison:
    """Delivered/commanded force and PSD/commanded stiffness for several controller models."""

    forces: dict = field(default_factory=dict)          # label -> DeliveredForce
    stiffness_ratio: dict = field(default_factory=dict)  # label -> (3,) fitted / commanded
    stiffness_stderr: dict = field(default_factory=dict)  # label -> (3,)

    def to_dict(self) -> dict:
        return {"forces": {k: v.to_dict() for k, v in self.forces.items()},
                "stiffness_ratio": {k: np.asarray(v).tolist()
                                    for k, v in self.stiffness_ratio.items()},
                "stiffness_stderr": {k: np.asarray(v).tolist()
                                     for k, v in self.stiffness_stderr.items()}}

    def plot(self, fig=None):
        """Bars: delivered/commanded force per direction and PSD/commanded stiffness per
        axis, one colour per model; the ±5 % band shaded."""
        from ..report.study_figures import delivered_figure
        return delivered_figure(self, fig=fig)


def delivered_vs_commanded(config, settings: dict, force=1e-12, psd_duration=20.0,
                           kp_fraction=0.45, seed=0, log_dir=None) -> DeliveredComparison:
    """Delivered/commanded force (six directions) and PSD/commanded stiffness (three
    axes) for each ``label -> TrapSettings`` of ``settings`` (e.g. nominal, calibrated).

    ``psd_duration`` (s) of trapping per model; 0 skips the PSD part.
    """
    from .psd_run import psd_calibration_run
    out = DeliveredComparison()
    for k, (label, st) in enumerate(settings.items()):
        out.forces[label] = delivered_force(config, st.current_model, force=force,
                                            label=label, seed=seed + k,
                                            offset=st.input_offset())
        if psd_duration > 0:
            run = psd_calibration_run(config, duration=psd_duration, kp_fraction=kp_fraction,
                                      seed=seed + 100 + k, settings=st, log_dir=log_dir,
                                      log_name=f"psd_delivered_{label}")
            out.stiffness_ratio[label] = run.stiffness_ratio
            out.stiffness_stderr[label] = (np.atleast_1d(run.fit.stiffness.stderr)
                                           / run.commanded_stiffness)
    return out
