"""The result of a position-PSD fit (:class:`PSDFit`, on :class:`magprobe.results.FitResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..results import FitResult, Quantity, dumps, to_jsonable, write_text_atomic

#: Fitted parameters of the PSD models, and their SI units.
PARAMS = ("stiffness", "drag", "delay", "noise")
UNITS = {"stiffness": "N/m", "drag": "N*s/m", "delay": "s", "noise": "m"}


@dataclass
class PSDFit(FitResult):
    """Result of :func:`fit_position_psd`.

    Attributes
    ----------
    stiffness, drag, delay : Quantity
        K_p (N/m), γ (N·s/m), τ_D (s); float values for 1-D input, arrays (n_axes,) otherwise.
    noise : Quantity
        Rms white measurement noise per sample (m), fitted or as given (stderr 0).  The
        fit parameter is σ²; when σ sits at its bound 0 the reported stderr is the
        square root of the stderr of σ² (a scale, not a Gaussian error).
    chi2_reduced, p_value : float or ndarray
        Goodness of fit per axis: χ² = Σ ν_b (P_b/S_b − 1)² over the fitted bins (ν_b the
        bin's Gamma shape = segments × bins averaged), divided by (bins − free parameters);
        p is the upper tail of χ² with that many degrees of freedom.
    frequency : ndarray (n_bins,), Hz
        Centres of the fitted (blocked) bins.
    psd, model_psd : ndarray (n_axes, n_bins), m²/Hz
        Blocked one-sided spectrum and fitted model averaged over the same bins.
    """

    stiffness: Quantity
    drag: Quantity
    delay: Quantity
    noise: Quantity
    chi2_reduced: float | np.ndarray
    p_value: float | np.ndarray
    dof: int
    frequency: np.ndarray
    psd: np.ndarray
    model_psd: np.ndarray
    bin_shape: np.ndarray
    model: str
    rate: float
    temperature: float
    exposure: float
    exclude: list = field(default_factory=list)
    correlation: np.ndarray | None = None
    success: bool | np.ndarray = True

    @property
    def n_axes(self):
        return self.psd.shape[0]

    def report(self):
        """Human-readable summary (values with standard errors, goodness of fit)."""
        axes = ["x", "y", "z"] if self.n_axes == 3 else [str(i) for i in range(self.n_axes)]
        lines = [f"Position PSD fit ({self.model} model, {self.rate:g} Hz, "
                 f"exposure {self.exposure:g} T, {self.temperature:g} K, "
                 f"{self.frequency.size} bins)"]
        scale = {"stiffness": (1e6, "pN/µm"), "drag": (1e9, "nN·s/m"), "delay": (1e3, "ms"),
                 "noise": (1e9, "nm")}
        chi = np.atleast_1d(self.chi2_reduced)
        pv = np.atleast_1d(self.p_value)
        for i, ax in enumerate(axes):
            parts = []
            for name in PARAMS:
                q = getattr(self, name)
                v = np.atleast_1d(q.value)[i] * scale[name][0]
                s = np.atleast_1d(q.stderr)[i] * scale[name][0]
                parts.append(f"{name} {v:.4g} ± {s:.2g} {scale[name][1]}")
            parts.append(f"χ²_red {chi[i]:.3f} (p = {pv[i]:.3g})")
            lines.append(f"  {ax}: " + ", ".join(parts))
        if self.exclude:
            lines.append("  excluded: " + ", ".join(f"{a:g}–{b:g} Hz" for a, b in self.exclude))
        return "\n".join(lines)

    def to_dict(self, spectrum=False):
        """Plain-JSON dictionary (SI units); ``spectrum=True`` adds the fitted bins."""
        out = {name: getattr(self, name).to_dict() for name in PARAMS}
        if spectrum:
            out["spectrum"] = {"frequency": self.frequency.tolist(), "psd": self.psd.tolist(),
                               "model_psd": self.model_psd.tolist(),
                               "bin_shape": self.bin_shape.tolist()}
        if self.correlation is not None:
            out["correlation"] = np.asarray(self.correlation).tolist()
        out.update({
            "chi2_reduced": to_jsonable(self.chi2_reduced), "p_value": to_jsonable(self.p_value),
            "dof": int(self.dof), "model": self.model, "rate": float(self.rate),
            "temperature": float(self.temperature), "exposure": float(self.exposure),
            "exclude": [[float(a), float(b)] for a, b in self.exclude],
            "n_bins": int(self.frequency.size),
        })
        return out

    def to_json(self, path=None, spectrum=False, **kwargs):
        """JSON text of :meth:`to_dict`; also written (atomically) to ``path`` when given."""
        text = dumps(self.to_dict(spectrum), **kwargs)
        if path is not None:
            write_text_atomic(path, text)
        return text

    def plot(self, fig=None):
        """Blocked spectrum and fitted model per axis (log–log); returns a Figure
        (drawn by :func:`magprobe.report.calibration_figures.psd_fit_figure`)."""
        from ..report.calibration_figures import psd_fit_figure
        return psd_fit_figure(self, fig=fig)


__all__ = ["PARAMS", "PSDFit", "UNITS"]
