"""Field-map fit of the point-charge model (docs/physics.md §2, seed §2.2.3 / Fig. 2.6).

Given measured or simulated field vectors B at points p for several coil-current
sets I, fit the effective charge distance ρ, the flux per ampere-turn (equivalently
the air reluctance ℜ_a = N_c / (flux per A)), and optionally the 18 bias components
b, by least squares on the field vectors.  The result reports the relative error
norm |B_model − B_data| / |B_data| at every point (the error-norm map of Fig. 2.6).

Data layout (CSV or arrays): one row per (point, current set) with columns
``I1..I6`` (A), ``x, y, z`` (m), ``Bx, By, Bz`` (T).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import field as fk
from .._validation import as_array
from ..actuator import Actuator
from ..results import FitResult, to_jsonable

FIELDMAP_COLUMNS = ("I1", "I2", "I3", "I4", "I5", "I6", "x", "y", "z", "Bx", "By", "Bz")


def load_fieldmap_csv(path):
    """Read a field-map CSV (header with the columns of :data:`FIELDMAP_COLUMNS`).

    Returns
    -------
    currents : (n, 6) A, points : (n, 3) m, fields : (n, 3) T
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: expected an existing CSV file, got {str(path)!r}")
    data = np.genfromtxt(path, delimiter=",", names=True)
    names = data.dtype.names or ()
    missing = [c for c in FIELDMAP_COLUMNS if c not in names]
    if missing:
        raise ValueError(f"path: CSV lacks columns {missing}; expected {list(FIELDMAP_COLUMNS)}")
    cols = np.column_stack([np.atleast_1d(data[c]) for c in FIELDMAP_COLUMNS])
    cols = as_array(cols, f"CSV {path.name}")
    return cols[:, :6], cols[:, 6:9], cols[:, 9:12]


def save_fieldmap_csv(path, currents, points, fields):
    """Write a field-map CSV in the layout :func:`load_fieldmap_csv` reads (SI units)."""
    arr = np.column_stack([currents, points, fields])
    np.savetxt(path, arr, delimiter=",", header=",".join(FIELDMAP_COLUMNS), comments="")
    return Path(path)


@dataclass
class FieldMapFit(FitResult):
    """Result of :func:`fit_field_map`.

    Attributes
    ----------
    rho, rho_stderr : float, m
    flux_per_ampere, flux_per_ampere_stderr : float, Wb/A (= N_c/ℜ_a)
    reluctance : float, A/Wb
    bias : (6, 3) m (zeros when not fitted)
    relative_error : (n,) |B_fit − B|/|B| per row
    points : (n, 3) m
    """

    rho: float
    rho_stderr: float
    flux_per_ampere: float
    flux_per_ampere_stderr: float
    reluctance: float
    bias: np.ndarray
    relative_error: np.ndarray
    points: np.ndarray
    fit_bias: bool
    cost: float
    nfev: int
    extra: dict = field(default_factory=dict)

    @property
    def mean_relative_error(self) -> float:
        return float(np.mean(self.relative_error))

    @property
    def max_relative_error(self) -> float:
        return float(np.max(self.relative_error))

    def to_dict(self) -> dict:
        """Plain-JSON summary (SI units in the key names)."""
        return to_jsonable({
            "rho_m": self.rho, "rho_stderr_m": self.rho_stderr,
            "flux_per_ampere_Wb_per_A": self.flux_per_ampere,
            "flux_per_ampere_stderr_Wb_per_A": self.flux_per_ampere_stderr,
            "reluctance_A_per_Wb": self.reluctance, "bias_m": self.bias,
            "mean_relative_error": self.mean_relative_error,
            "max_relative_error": self.max_relative_error,
            "p99_relative_error": float(np.percentile(self.relative_error, 99)),
            "fit_bias": self.fit_bias, "nfev": self.nfev,
        })

    def report(self) -> str:
        lines = [
            "[[Field-map fit: point-charge model]]",
            f"    rho             = {self.rho * 1e6:10.3f} ± {self.rho_stderr * 1e6:.3f} µm",
            f"    flux per ampere = {self.flux_per_ampere:10.4e} ± "
            f"{self.flux_per_ampere_stderr:.2e} Wb/A",
            f"    reluctance      = {self.reluctance:10.4e} A/Wb (N_c = {self.extra.get('turns')})",
            f"    bias fitted     = {self.fit_bias}",
            f"    relative error  : mean {self.mean_relative_error:.3%}, "
            f"99th pct {np.percentile(self.relative_error, 99):.3%}, "
            f"max {self.max_relative_error:.3%} over {self.relative_error.size} rows",
        ]
        return "\n".join(lines)

    def plot(self, plane_tol=None):
        """Error-norm map: relative error per point, projected on the xy plane (Figure;
        drawn by :func:`magprobe.report.calibration_figures.fieldmap_error_figure`)."""
        from ..report.calibration_figures import fieldmap_error_figure
        return fieldmap_error_figure(self)


def fit_field_map(currents, points, fields, actuator: Actuator | None = None, *,
                  fit_bias=False, rho0=None, flux_per_ampere0=None) -> FieldMapFit:
    """Fit ρ, the flux per ampere (reluctance) and optionally the bias b to a field map.

    Parameters
    ----------
    currents : array (n, 6), A
        Coil currents of each row.
    points : array (n, 3), m
        Measurement positions (actuation frame).
    fields : array (n, 3), T
        Measured flux density.
    actuator : Actuator, optional
        Supplies pole directions, turns and the flux matrix K_I (default hexapole).
    fit_bias : bool
        Also fit the bias components.  A common radial shift of all charges is the
        same as a change of ρ, so the fitted bias has zero mean radial component
        (mean_i b_i·u_i = 0); 17 bias parameters are free.
    rho0, flux_per_ampere0 : float, optional
        Starting values (default: the actuator's).
    """
    act = Actuator.hexapole() if actuator is None else actuator
    currents = as_array(currents, "currents", last_shape=(6,))
    points = as_array(points, "points", last_shape=(3,))
    fields = as_array(fields, "fields", last_shape=(3,))
    if currents.ndim != 2 or not (currents.shape[0] == points.shape[0] == fields.shape[0]):
        raise ValueError(f"currents, points, fields: expected (n, 6), (n, 3), (n, 3) with the "
                         f"same n, got {currents.shape}, {points.shape}, {fields.shape}")
    if currents.shape[0] < 4:
        raise ValueError(f"points: expected at least 4 rows, got {currents.shape[0]}")
    mmf = currents @ act.flux_matrix.T                         # K_I I per row (A)
    scale = np.sqrt(np.mean(np.sum(fields**2, axis=1)))
    if not scale > 0:
        raise ValueError("fields: expected a non-zero field map, got all zeros")
    rho0 = act.rho if rho0 is None else float(rho0)
    s0 = act.mmf_gain if flux_per_ampere0 is None else float(flux_per_ampere0)
    # parameters scaled to O(1): rho/rho0, s/s0, bias/rho0
    def unpack(x):
        rho = x[0] * rho0
        s = x[1] * s0
        if not fit_bias:
            return rho, s, np.zeros((6, 3))
        bias = x[2:].reshape(6, 3) * rho0
        radial = np.mean(np.sum(bias * act.directions, axis=1))
        return rho, s, bias - radial * act.directions

    def residual(x):
        rho, s, bias = unpack(x)
        c = fk.charge_positions(rho, act.directions, bias)
        b = fk.field(points, c, s * mmf)
        return ((b - fields) / scale).ravel()

    x0 = np.concatenate([[1.0, 1.0], np.zeros(18 if fit_bias else 0)])
    lower = np.concatenate([[0.2, 1e-3], np.full(x0.size - 2, -0.5)])
    upper = np.concatenate([[5.0, 1e3], np.full(x0.size - 2, 0.5)])
    from scipy.optimize import least_squares

    sol = least_squares(residual, x0, bounds=(lower, upper), method="trf",
                        x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    rho, s, bias = unpack(sol.x)
    # standard errors from the Jacobian (residual variance estimated from the fit)
    dof = max(sol.fun.size - sol.x.size, 1)
    s2 = 2 * sol.cost / dof
    # pseudo-inverse: with fit_bias one direction (the mean radial bias) is projected out
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
    se = np.sqrt(np.abs(np.diag(cov)))
    c = fk.charge_positions(rho, act.directions, bias)
    bfit = fk.field(points, c, s * mmf)
    rel = np.linalg.norm(bfit - fields, axis=1) / np.linalg.norm(fields, axis=1)
    return FieldMapFit(rho=rho, rho_stderr=float(se[0] * rho0), flux_per_ampere=s,
                       flux_per_ampere_stderr=float(se[1] * s0),
                       reluctance=act.turns / s, bias=bias, relative_error=rel,
                       points=points, fit_bias=fit_bias, cost=float(sol.cost),
                       nfev=int(sol.nfev), extra={"turns": act.turns})
