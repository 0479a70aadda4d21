"""The plant contract: what the control loop needs from whatever plays the plant.

The loop (:func:`magprobe.control.run_loop`) talks to a plant only through
:class:`Plant`: the digital twin (:class:`magprobe.twin.Twin`), a replay of a recorded
run, a plant in another process, or a hardware driver (amplifiers + camera) all
implement it.  One camera period of the loop is::

    m = plant.measure()          # Measurement: time, camera position, Hall, currents, flags
    plant.apply(u)               # (n_poles,) coil currents, A (or Hall set-points, V)
    plant.advance(plant.camera_period)

Safety contract: ``zero_currents()`` puts every coil to zero *now* (within the sample in
which the loop decides to stop); a plant that cannot reach its actuators raises
``RuntimeError`` from ``apply``/``measure`` and the loop stops with that reason.

:class:`Observer` is the second contract of the loop: something that watches every
sample (e.g. the Kalman force estimator) and returns named outputs for the run log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .schema import FieldSpec, Flags

DRIVES = ("current", "hall")


@dataclass(frozen=True)
class Truth:
    """What only a simulator knows at a measurement (all SI, frame of the positions).

    Attributes
    ----------
    position : ndarray (3,), m — true bead position.
    flux : ndarray (n_poles,), Wb — true pole fluxes.
    force : ndarray (3,), N — true magnetic force (averaged over the last frame).
    """

    position: np.ndarray
    flux: np.ndarray
    force: np.ndarray


@dataclass(frozen=True)
class Measurement:
    """One sample of the plant's instruments.

    Attributes
    ----------
    t : float, s
        Sample time.
    position : ndarray (3,), m
        Tracked bead position (camera), in the plant's position frame.
    hall_voltages : ndarray (n_poles,), V
        Hall sensor voltages (NaN entries where a sensor gives nothing).
    currents : ndarray (n_poles,), A
        Measured coil currents.
    flags : int
        Bits of :class:`magprobe.schema.Flags` the plant sets itself (e.g.
        ``FRAME_DROPPED`` when no new camera frame came; ``position`` then repeats the
        last one).
    frame_index : int
        Camera frames completed so far (−1 when the plant does not count frames).
    emf : ndarray (n_poles,), V, optional
        Measurement-coil EMFs, when the plant has measurement coils.
    truth : Truth, optional
        Filled by a simulator only; ``None`` for hardware and replays of hardware.
    """

    t: float
    position: np.ndarray
    hall_voltages: np.ndarray
    currents: np.ndarray
    flags: int = 0
    frame_index: int = -1
    emf: np.ndarray | None = None
    truth: Truth | None = None

    @property
    def frame_ok(self) -> bool:
        """False when the frame was dropped."""
        return not (int(self.flags) & int(Flags.FRAME_DROPPED))

    @property
    def true_position(self) -> np.ndarray | None:
        """True position (m) when the plant knows it, else None."""
        return None if self.truth is None else self.truth.position

    @property
    def flux(self) -> np.ndarray | None:
        """True pole fluxes (Wb) when the plant knows them, else None."""
        return None if self.truth is None else self.truth.flux

    @property
    def force(self) -> np.ndarray | None:
        """True magnetic force (N) when the plant knows it, else None."""
        return None if self.truth is None else self.truth.force


@runtime_checkable
class Plant(Protocol):
    """The contract of a plant (twin, replay, remote, hardware).

    Attributes
    ----------
    camera_period : float, s
        Sample period of the loop (one camera frame).
    n_poles : int
        Number of poles (length of ``inputs``, ``currents``, ``hall_voltages``).
    drive : str
        ``"current"`` (``apply`` takes coil currents, A) or ``"hall"`` (Hall-voltage
        set-points, V, tracked by the plant's own inner loop).
    """

    @property
    def camera_period(self) -> float: ...

    @property
    def n_poles(self) -> int: ...

    @property
    def drive(self) -> str: ...

    def measure(self) -> Measurement:
        """The instruments' readings now."""
        ...

    def apply(self, inputs) -> None:
        """Hold ``inputs`` (n_poles,) from now on (zero-order hold)."""
        ...

    def advance(self, dt: float) -> None:
        """Let ``dt`` seconds pass (a simulator integrates; hardware waits)."""
        ...

    def zero_currents(self) -> None:
        """Safe state: every coil to zero now."""
        ...


@runtime_checkable
class Observer(Protocol):
    """Watches every loop sample and returns named outputs for the run log.

    ``fields`` declares the outputs up front (name → :class:`FieldSpec`), so the run
    log's schema is written before the first sample.  ``observe`` is called once per
    sample, after the inputs of that sample are chosen, with the measurement, the
    applied inputs (n_poles,) and the model force (3,), N — the force the loop's
    force model predicts for those inputs at the measured position.  It returns a dict
    with exactly the declared names.
    """

    fields: dict[str, FieldSpec]

    def observe(self, measurement: Measurement, inputs: np.ndarray,
                model_force: np.ndarray) -> dict: ...


__all__ = ["DRIVES", "Measurement", "Observer", "Plant", "Truth"]
