"""Position-PSD calibration of a bead trapped by delayed proportional feedback.

One import point for the pieces, each in its own module:

* :mod:`magprobe.calibration.psd_models` — the spectral models (Eq. 3.8 continuous and
  aliased, and the exact sampled-data loop);
* :mod:`magprobe.calibration.psd_fit` — the maximum-likelihood fit
  (:func:`fit_position_psd`, :func:`fit_log_psd`);
* :mod:`magprobe.calibration.psd_result` — its result, :class:`PSDFit`;
* :mod:`magprobe.control.theory` — the delayed-loop theory (variance, stability limit,
  optimum), which belongs to the loop and is re-exported here.
"""

from ..constants import BOLTZMANN  # noqa: F401  (re-exported)
from ..control.theory import U_OPTIMAL, closed_loop_variance, optimal_trapping, stability_limit
from .psd_fit import fit_log_psd, fit_position_psd
from .psd_models import psd_aliased, psd_continuous, psd_discrete
from .psd_result import PSDFit

__all__ = ["PSDFit", "U_OPTIMAL", "closed_loop_variance", "fit_log_psd", "fit_position_psd",
           "optimal_trapping", "psd_aliased", "psd_continuous", "psd_discrete",
           "stability_limit"]
