"""The actuator description: poles, charges, bias, flux matrix, Hall gains, frames, limits.

PHYSICS.md §1–3.  Everything is SI: distances in m, reluctance in A/Wb, Hall
flux gains in Wb/V, currents in A.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ._toml import read_table, write_table
from ._validation import as_array, as_positive

#: Pole unit directions in the actuation frame {a}: P1 +x, P2 −x, P3 +y, P4 −y, P5 +z, P6 −z.
HEXAPOLE_DIRECTIONS = np.array([
    [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
    [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
])

#: Yoke ring order (1-based pole numbers) read off the measured coupling (PHYSICS.md §1).
RING_ORDER = (1, 4, 6, 2, 3, 5)
#: Lower (1, 3, 6) and upper (2, 4, 5) poles, 1-based.
LOWER_POLES = (1, 3, 6)
UPPER_POLES = (2, 4, 5)

#: Measured flux distribution matrix K_I (Eq. 2.19), off-diagonal signs restored.
MEASURED_FLUX_MATRIX = np.array([
    [+0.6022, -0.0124, -0.0285, -0.1507, -0.1668, -0.0229],
    [-0.0103, +0.9322, -0.1740, -0.0787, -0.0680, -0.1780],
    [-0.0294, -0.1655, +0.6291, -0.0121, -0.1458, -0.0319],
    [-0.1540, -0.0712, -0.0112, +0.9040, -0.0746, -0.1501],
    [-0.1805, -0.0712, -0.1521, -0.0769, +0.9026, -0.0095],
    [-0.0235, -0.1726, -0.0331, -0.1506, -0.0123, +0.6122],
])

#: Default Hall flux gains d_Hi (Wb/V).  The dissertation does not print them; these
#: put ~2 V on a sensor at the 3 A current limit, as for an EQ-730L class sensor.
DEFAULT_HALL_GAINS = np.array([1.50e-7, 1.45e-7, 1.55e-7, 1.48e-7, 1.52e-7, 1.47e-7])


def nominal_flux_matrix(n: int = 6) -> np.ndarray:
    """Nominal K_I = E − 11ᵀ/n (Eq. 2.8): 5/6 on the diagonal, −1/6 off it."""
    return np.eye(n) - np.full((n, n), 1.0 / n)


def coupling_classes() -> dict[str, list[tuple[int, int]]]:
    """The 0-based pole pairs of each coupling level: ring neighbours, same layer, opposite."""
    ring = [(RING_ORDER[i] - 1, RING_ORDER[(i + 1) % 6] - 1) for i in range(6)]
    layer = [(a - 1, b - 1) for grp in (LOWER_POLES, UPPER_POLES)
             for i, a in enumerate(grp) for b in grp[i + 1:]]
    opposite = [(0, 1), (2, 3), (4, 5)]
    return {"ring": ring, "layer": layer, "opposite": opposite}


def parametric_flux_matrix(k, m: float, s: float, delta: float) -> np.ndarray:
    """Parametric K_I (Eq. 4.5): diagonal k_1..k_6, couplings −m (ring neighbours),
    −s (same-layer poles) and −δ (opposite poles); magnitudes given as positive numbers.

    Parameters
    ----------
    k : array (6,)
        Diagonal actuation gains (dimensionless).
    m, s, delta : float
        Coupling magnitudes of ring neighbours, same-layer pairs and opposite pairs.
    """
    k = as_array(k, "k", shape=(6,))
    out = np.diag(k)
    for level, value in zip(("ring", "layer", "opposite"), (m, s, delta), strict=True):
        for i, j in coupling_classes()[level]:
            out[i, j] = out[j, i] = -float(value)
    return out


def measurement_rotation() -> np.ndarray:
    """Rotation R with p_m = R p_a (rows: the {m} axes written in {a}).

    z_m is the optical axis, along (−1, −1, 1)/√3 in {a} (upper poles P2, P4, P5 lie
    above).  The dissertation leaves x_m free; magprobe puts x_m along the horizontal
    projection of pole 1's direction, (2, −1, 1)/√6, and y_m = z_m × x_m.
    """
    z = np.array([-1.0, -1.0, 1.0]) / np.sqrt(3.0)
    x = np.array([2.0, -1.0, 1.0]) / np.sqrt(6.0)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


def _as_flux_matrix(flux_matrix) -> tuple[np.ndarray, str]:
    if isinstance(flux_matrix, str):
        if flux_matrix == "nominal":
            return nominal_flux_matrix(), "nominal"
        if flux_matrix == "measured":
            return MEASURED_FLUX_MATRIX.copy(), "measured"
        raise ValueError(
            f"flux_matrix: expected 'nominal', 'measured' or a 6x6 array, got {flux_matrix!r}")
    return as_array(flux_matrix, "flux_matrix", shape=(6, 6)), "custom"


@dataclass(frozen=True)
class Actuator:
    """A six-pole actuator described by effective magnetic point charges.

    Parameters
    ----------
    directions : array (6, 3)
        Unit pole directions in the actuation frame.
    rho : float
        Effective charge distance from the centre, m (900 µm for the hexapole).
    bias : array (6, 3)
        Per-charge bias vectors b_i, m (charges at ρ u_i + b_i).
    turns : int
        Actuation-coil turns N_c.
    reluctance : float
        Air reluctance ℜ_a, A/Wb.
    flux_matrix : array (6, 6)
        Flux distribution matrix K_I (column j: flux in each pole per unit coil-j mmf).
    hall_gains : array (6,)
        Hall flux gains d_Hi, Wb/V (Φ_i = d_Hi V_Hi).
    current_limit : float
        Per-coil current limit, A.
    rotation : array (3, 3)
        Proper rotation from the actuation to the measurement frame, p_m = R p_a.
    tip_distance : float
        Distance of the pole tips from the centre, m.
    valid_radius : float
        Radius of the sphere about the centre in which the point-charge model is
        accepted, m.  Default 250 µm: half-way to the tips (the model was checked
        against FEM within ~100 µm; the experiments stay within ~50 µm).
    flux_matrix_kind : str
        Label of where K_I came from ("nominal", "measured", "parametric", "custom").
    """

    directions: np.ndarray = field(default_factory=lambda: HEXAPOLE_DIRECTIONS.copy())
    rho: float = 900e-6
    bias: np.ndarray = field(default_factory=lambda: np.zeros((6, 3)))
    turns: float = 70.0
    reluctance: float = 6.3e8
    flux_matrix: np.ndarray = field(default_factory=nominal_flux_matrix)
    hall_gains: np.ndarray = field(default_factory=lambda: DEFAULT_HALL_GAINS.copy())
    current_limit: float = 3.0
    rotation: np.ndarray = field(default_factory=measurement_rotation)
    tip_distance: float = 500e-6
    valid_radius: float = 250e-6
    flux_matrix_kind: str = "nominal"

    def __post_init__(self):
        d = as_array(self.directions, "directions", shape=(6, 3))
        norms = np.linalg.norm(d, axis=1)
        if np.any(norms < 1e-12):
            raise ValueError("directions: expected six non-zero vectors, got a zero row")
        object.__setattr__(self, "directions", d / norms[:, None])
        object.__setattr__(self, "rho", as_positive(self.rho, "rho"))
        object.__setattr__(self, "bias", as_array(self.bias, "bias", shape=(6, 3)))
        object.__setattr__(self, "turns", as_positive(self.turns, "turns"))
        object.__setattr__(self, "reluctance", as_positive(self.reluctance, "reluctance"))
        object.__setattr__(self, "flux_matrix",
                           as_array(self.flux_matrix, "flux_matrix", shape=(6, 6)))
        hg = as_array(self.hall_gains, "hall_gains", shape=(6,))
        if np.any(hg <= 0):
            raise ValueError(f"hall_gains: expected six positive gains (Wb/V), got {hg}")
        object.__setattr__(self, "hall_gains", hg)
        object.__setattr__(self, "current_limit",
                           as_positive(self.current_limit, "current_limit"))
        rot = as_array(self.rotation, "rotation", shape=(3, 3))
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9) or np.linalg.det(rot) < 0:
            raise ValueError("rotation: expected a proper rotation matrix (R Rᵀ = E, det R = +1)")
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "tip_distance", as_positive(self.tip_distance, "tip_distance"))
        vr = as_positive(self.valid_radius, "valid_radius")
        if vr >= self.tip_distance:
            raise ValueError(f"valid_radius: expected less than tip_distance "
                             f"({self.tip_distance} m), got {vr} m")
        object.__setattr__(self, "valid_radius", vr)
        c = self.charges
        if np.min(np.linalg.norm(c, axis=1)) <= vr:
            raise ValueError("bias: a charge lies inside the valid region; expected |ρu_i + b_i| "
                             f"> valid_radius = {vr} m")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def hexapole(cls, flux_matrix="nominal", bias=None, **kwargs) -> Actuator:
        """The dissertation's hexapole (ρ = 900 µm, 70 turns, ℜ_a = 6.3e8 A/Wb, 3 A).

        Parameters
        ----------
        flux_matrix : {"nominal", "measured"} or array (6, 6)
            K_I: Eq. 2.8, Eq. 2.19, or any 6×6 array (e.g. from
            :func:`parametric_flux_matrix`).
        bias : array (6, 3), optional
            Charge bias vectors, m (default zero).
        **kwargs
            Any other field of :class:`Actuator`.
        """
        k, kind = _as_flux_matrix(flux_matrix)
        kind = kwargs.pop("flux_matrix_kind", kind)
        if bias is None:
            bias = np.zeros((6, 3))
        return cls(flux_matrix=k, bias=bias, flux_matrix_kind=kind, **kwargs)

    def replace(self, **changes) -> Actuator:
        """A copy with some fields changed (validated again)."""
        if "flux_matrix" in changes:
            k, kind = _as_flux_matrix(changes["flux_matrix"])
            changes["flux_matrix"] = k
            changes.setdefault("flux_matrix_kind", kind)
        return replace(self, **changes)

    # ------------------------------------------------------------------ derived
    @property
    def charges(self) -> np.ndarray:
        """Charge positions c_i = ρ u_i + b_i, (6, 3), m."""
        return self.rho * self.directions + self.bias

    @property
    def mmf_gain(self) -> float:
        """N_c/ℜ_a, Wb per A of coil current."""
        return self.turns / self.reluctance

    @property
    def current_to_flux(self) -> np.ndarray:
        """T_I = (N_c/ℜ_a) K_I, (6, 6), Wb/A: Φ = T_I I."""
        return self.mmf_gain * self.flux_matrix

    @property
    def hall_to_flux(self) -> np.ndarray:
        """D_H = diag(d_H), (6, 6), Wb/V: Φ = D_H V_H."""
        return np.diag(self.hall_gains)

    def to_measurement(self, v):
        """Rotate vectors (..., 3) from {a} to {m}."""
        return np.asarray(v, dtype=float) @ self.rotation.T

    def to_actuation(self, v):
        """Rotate vectors (..., 3) from {m} to {a}."""
        return np.asarray(v, dtype=float) @ self.rotation

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict:
        """Plain-data form (lists of floats) with units in the key comments of to_toml."""
        return {
            "rho": self.rho, "turns": self.turns, "reluctance": self.reluctance,
            "current_limit": self.current_limit, "tip_distance": self.tip_distance,
            "valid_radius": self.valid_radius, "flux_matrix_kind": self.flux_matrix_kind,
            "directions": self.directions.tolist(), "bias": self.bias.tolist(),
            "flux_matrix": self.flux_matrix.tolist(), "hall_gains": self.hall_gains.tolist(),
            "rotation": self.rotation.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Actuator:
        """Build from :meth:`to_dict` output; unknown keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise TypeError(f"data: expected a dict, got {type(data).__name__}")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"actuator: unknown keys {sorted(unknown)}; expected a subset of "
                             f"{sorted(allowed)}")
        data = dict(data)
        if isinstance(data.get("flux_matrix"), str):
            k, kind = _as_flux_matrix(data["flux_matrix"])
            data["flux_matrix"] = k
            data.setdefault("flux_matrix_kind", kind)
        return cls(**data)

    def save(self, path) -> Path:
        """Write the actuator as TOML (SI units: m, A/Wb, Wb/V, A)."""
        header = ("# magprobe actuator (SI units: rho, bias, tip_distance, valid_radius in m;\n"
                  "# reluctance in A/Wb; hall_gains in Wb/V; current_limit in A)\n")
        return write_table(path, "actuator", self.to_dict(), header)

    @classmethod
    def load(cls, path) -> Actuator:
        """Read an actuator from a TOML file with an ``[actuator]`` table (or top-level keys)."""
        return cls.from_dict(read_table(path, "actuator"))
