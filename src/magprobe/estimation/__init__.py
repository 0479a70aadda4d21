"""Force sensing: the joint state–parameter Kalman estimator (the seed's Chapter 5).

* :class:`JointEstimator` — online, per sample, and a loop observer.
* :func:`estimate_force_and_drag` — offline on arrays or run logs (compiled batch).
* :mod:`.thermal` — drag from the thermal variance (Eq. 5.11–5.12).
* :mod:`.allan` — drag from the Allan variance of the force-free residual motion.
* :mod:`.adaptive` — the innovation-adaptive variant and its bandwidth/noise trade.
* :mod:`.studies` — the seed's §5.3 studies on the twin (figures in :mod:`.figures`).
"""

from .joint import JointEstimator, delay_samples
from .offline import ForceDragEstimate, estimate_force_and_drag, nis_in_band_fraction
from .simulate import SyntheticRun, simulate_trap

__all__ = ["ForceDragEstimate", "JointEstimator", "SyntheticRun", "delay_samples",
           "estimate_force_and_drag", "nis_in_band_fraction", "simulate_trap"]
