"""What a controller may know about the setup: drag, loop delay and force models.

Every experiment takes its K_p grid (fractions of πγ̂/(2τ̂_D)) and its controller model
from a :class:`TrapSettings`, either

* nominal priors (:meth:`TrapSettings.nominal`): the Stokes drag of the stated fluid
  for the nominal bead radius, the tracker's documented pipeline delay, the nominal
  hexapole model (nominal K_I, zero bias, linear bead, nominal Hall gains); or
* a calibration made from data (:meth:`TrapSettings.from_calibration`): the drag per
  axis and loop delay of a PSD fit and the force models fitted to steered motion
  (the ``calibration`` stage of ``magprobe run``).

The twin's truth never enters here; the experiments compare against it only in their
scoring helpers (:mod:`magprobe.experiments.twin_truth`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_array, as_choice, as_int, as_positive
from ..bead import Bead
from ..calibration.psd import stability_limit
from ..fluid import Fluid
from ..force import ForceModel
from .common import controller_model


def pipeline_delay(rate, delay_samples=None) -> float:
    """The documented loop delay of a camera tracker, s (no calibration).

    ``delay_samples`` frames of tracker delay (exposure, transfer, computation: 3 at
    the 1606 Hz FPGA tracker, 2 at 200 Hz; default from the rate) plus half a frame of
    zero-order hold (seed §2.4, §3.5).
    """
    rate = as_positive(rate, "rate")
    if delay_samples is None:
        delay_samples = 3 if rate > 400 else 2
    d = as_int(delay_samples, "delay_samples", minimum=0)
    return (d + 0.5) / rate


@dataclass(frozen=True)
class TrapSettings:
    """Drag, loop delay and controller models a controller is allowed to use (SI).

    Parameters
    ----------
    drag : array (3,), N·s/m
        Drag per camera axis.
    delay : float, s
        Total loop delay τ_D.
    current_model : ForceModel
        Current-input model in the camera frame (for current drive).
    hall_model : ForceModel
        Hall-voltage-input model in the camera frame (for the Hall inner loop).
    source : str
        Where the values come from ("nominal" or "calibration …").
    remanence_current : array (n_poles,), A, optional
        The calibrated remanence as equivalent coil currents I_r (the current model was
        fitted on I + I_r).
    feed_forward : bool
        With ``remanence_current``: current drive solves the model for u = I + I_r and
        applies I = u − I_r (:meth:`input_offset`, :meth:`allocator`).  Default False:
        measured on the default (remanent) twin, feeding the calibrated I_r forward
        halves the PSD stiffness on x and z (0.50, 0.71, 0.51 of K_p against 1.01,
        1.02, 0.92 without) and leaves the delivered/commanded force at the centre at
        0.94–1.52: the remanence follows the applied currents (the Hall-read I_r of a
        trapping run is ≈ 0 without the offset and ≈ −I_r with it), so a constant
        offset is not the remanence of the run it is applied in.
    """

    drag: np.ndarray
    delay: float
    current_model: ForceModel
    hall_model: ForceModel
    source: str = "nominal"
    remanence_current: np.ndarray | None = None
    feed_forward: bool = False

    def __post_init__(self):
        drag = as_array(self.drag, "drag", shape=(3,))
        if np.any(drag <= 0):
            raise ValueError(f"drag: expected three positive drags (N·s/m), got {drag}")
        object.__setattr__(self, "drag", drag.copy())
        object.__setattr__(self, "delay", as_positive(self.delay, "delay"))
        for name, inputs in (("current_model", "current"), ("hall_model", "hall")):
            m = getattr(self, name)
            if not isinstance(m, ForceModel):
                raise TypeError(f"{name}: expected a ForceModel, got {type(m).__name__}")
            if m.inputs != inputs or m.frame != "measurement":
                raise ValueError(f"{name}: expected inputs={inputs!r} in the camera frame, "
                                 f"got inputs={m.inputs!r}, frame={m.frame!r}")
        if self.remanence_current is not None:
            object.__setattr__(self, "remanence_current", as_array(
                self.remanence_current, "remanence_current",
                shape=(self.current_model.n_poles,)).copy())
        if not isinstance(self.feed_forward, bool):
            raise TypeError(f"feed_forward: expected a bool, got "
                            f"{type(self.feed_forward).__name__}")
        if self.feed_forward and self.remanence_current is None:
            raise ValueError("feed_forward: expected a remanence_current to feed forward")

    @classmethod
    def nominal(cls, rate=1606.0, fluid: Fluid | None = None, delay_samples=None,
                bead: Bead | None = None) -> TrapSettings:
        """Priors before any calibration: Stokes drag of ``fluid`` (default water) for the
        nominal bead, :func:`pipeline_delay`, the nominal controller models."""
        fluid = Fluid.water() if fluid is None else fluid
        bead = Bead.m450() if bead is None else bead
        return cls(drag=fluid.drag(bead.radius), delay=pipeline_delay(rate, delay_samples),
                   current_model=controller_model(inputs="current"),
                   hall_model=controller_model(inputs="hall"), source="nominal")

    @classmethod
    def from_calibration(cls, calibration, hall_calibration=None,
                         feed_forward=False) -> TrapSettings:
        """Settings from a :class:`magprobe.calibration.Calibration` (drag, delay, force
        model, remanence as currents); ``hall_calibration`` supplies the Hall model when
        the first is current-based (else the nominal Hall model is kept);
        ``feed_forward``: feed the calibration's ``remanence_current`` forward in
        current drive (see the class)."""
        cal_model = calibration.force_model()
        models = {"current": controller_model(inputs="current"),
                  "hall": controller_model(inputs="hall")}
        models[cal_model.inputs] = cal_model
        if hall_calibration is not None:
            hm = hall_calibration.force_model()
            models[hm.inputs] = hm
        rem = calibration.remanence_current if cal_model.inputs == "current" else None
        return cls(drag=np.broadcast_to(np.asarray(calibration.drag, float), (3,)),
                   delay=float(calibration.loop_delay), current_model=models["current"],
                   hall_model=models["hall"], source="calibration", remanence_current=rem,
                   feed_forward=bool(feed_forward) and rem is not None)

    def with_models(self, current_model=None, hall_model=None) -> TrapSettings:
        """A copy with one or both controller models replaced (a new current model
        drops the remanence feed-forward, which belongs to the calibrated one)."""
        return TrapSettings(self.drag, self.delay,
                            self.current_model if current_model is None else current_model,
                            self.hall_model if hall_model is None else hall_model, self.source,
                            *((self.remanence_current, self.feed_forward)
                              if current_model is None else ()))

    def input_offset(self, inputs="current"):
        """What the allocator adds to the model's inputs: −I_r (A) for current drive
        with the remanence fed forward (:attr:`feed_forward`), else None."""
        inputs = as_choice(inputs, "inputs", ("current", "hall"))
        if inputs == "hall" or not self.feed_forward:
            return None
        return -self.remanence_current

    def allocator(self, kind="optimal", inputs="current"):
        """The loop's allocator for ``inputs`` drive (:func:`~magprobe.experiments.common.
        make_allocator` of :meth:`model`, offset by :meth:`input_offset`)."""
        from .common import make_allocator
        return make_allocator(kind, self.model(inputs), offset=self.input_offset(inputs))

    def model(self, inputs="current") -> ForceModel:
        """The controller model for ``inputs`` ("current" or "hall")."""
        inputs = as_choice(inputs, "inputs", ("current", "hall"))
        return self.current_model if inputs == "current" else self.hall_model

    @property
    def stability_limit(self) -> np.ndarray:
        """πγ̂/(2τ̂_D) per axis, N/m."""
        return stability_limit(self.drag, self.delay)

    def kp(self, fraction) -> np.ndarray:
        """K_p per axis as ``fraction`` (scalar or (3,)) of :attr:`stability_limit`, N/m."""
        f = as_array(fraction, "fraction")
        if f.shape not in ((), (3,)) or np.any(f <= 0):
            raise ValueError(f"fraction: expected a positive scalar or (3,), got {f}")
        return f * self.stability_limit

    def to_dict(self) -> dict:
        d = {"source": self.source, "drag_Ns_per_m": self.drag.tolist(),
             "delay_s": self.delay, "current_model": repr(self.current_model),
             "hall_model": repr(self.hall_model)}
        if self.remanence_current is not None:
            d["remanence_current_A"] = self.remanence_current.tolist()
            d["feed_forward"] = self.feed_forward
        return d

