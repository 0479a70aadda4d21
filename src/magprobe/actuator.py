"""The actuator description: poles, charges, bias, flux matrix, Hall gains, frames, limits
(docs/physics.md §1–3).

An actuator has ``n_poles`` poles (n ≥ 2); every array is shaped by n.  Three presets:

* :meth:`Actuator.hexapole` — the six poles along ±x, ±y, ±z of F. Long, "Three-
  Dimensional Motion Control and Dynamic Force Sensing of a Magnetically Propelled
  Micro Particle Using a Hexapole Magnetic Actuator", PhD dissertation, The Ohio State
  University, 2016, ch. 2 (geometry, point charges, K_I) and ch. 4 (Hall sensing);
* :meth:`Actuator.octupole` — eight poles at the cube corners ρ(±1, ±1, ±1)/√3;
* :meth:`Actuator.quadrupole` — four poles in the x–y plane (±x, ±y): a planar
  actuator that cannot push along z at the centre.

Everything is SI: distances in m, reluctance in A/Wb, Hall flux gains in Wb/V,
currents in A.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ._toml import read_table, write_table
from ._validation import as_array, as_choice, as_int, as_positive

#: Pole unit directions in the actuation frame {a}: P1 +x, P2 −x, P3 +y, P4 −y, P5 +z, P6 −z.
HEXAPOLE_DIRECTIONS = np.array([
    [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
    [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
])

#: Octupole pole directions (cube corners): antipodal pairs (P1, P2), (P3, P4), (P5, P6),
#: (P7, P8) like the hexapole's; the odd poles form one tetrahedron, the even the other.
#: Upper layer (z > 0): P1, P4, P6, P7; lower layer: P2, P3, P5, P8.
OCTUPOLE_DIRECTIONS = np.array([
    [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0],
    [1.0, -1.0, -1.0], [-1.0, 1.0, 1.0],
    [-1.0, 1.0, -1.0], [1.0, -1.0, 1.0],
    [-1.0, -1.0, 1.0], [1.0, 1.0, -1.0],
]) / np.sqrt(3.0)

#: Quadrupole pole directions: P1 +x, P2 −x, P3 +y, P4 −y (all in the x–y plane).
QUADRUPOLE_DIRECTIONS = HEXAPOLE_DIRECTIONS[:4].copy()

#: Hall flux gain of the octupole and quadrupole presets, Wb/V, every pole: as for the
#: hexapole's defaults, about 2 V on a sensor at the 3 A current limit.
UNIFORM_HALL_GAIN = 1.50e-7

#: Yoke ring order (1-based pole numbers) read off the measured coupling (docs/physics.md §1).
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
    """Nominal K_I = E − 11ᵀ/n (Eq. 2.8 for n = 6: 5/6 on the diagonal, −1/6 off it).

    Every coil's flux returns equally through the other n − 1 poles (zero total charge).
    """
    n = as_int(n, "n", minimum=2)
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


def _as_flux_matrix(flux_matrix, n: int = 6) -> tuple[np.ndarray, str]:
    """K_I (n, n) and its kind from a name ("nominal"; "measured" for n = 6) or an array."""
    if isinstance(flux_matrix, str):
        if flux_matrix == "nominal":
            return nominal_flux_matrix(n), "nominal"
        if flux_matrix == "measured" and n == 6:
            return MEASURED_FLUX_MATRIX.copy(), "measured"
        names = "'nominal', 'measured'" if n == 6 else "'nominal'"
        raise ValueError(f"flux_matrix: expected {names} or a {n}x{n} array for {n} poles, "
                         f"got {flux_matrix!r}")
    return as_array(flux_matrix, "flux_matrix", shape=(n, n)), "custom"


def _n_of(directions) -> int:
    """Number of poles of a directions array (n, 3)."""
    d = as_array(directions, "directions", last_shape=(3,))
    if d.ndim != 2 or d.shape[0] < 2:
        raise ValueError(f"directions: expected shape (n, 3) with n >= 2 poles, got {d.shape}")
    return d.shape[0]


@dataclass(frozen=True)
class Actuator:
    """An n-pole actuator described by effective magnetic point charges.

    The number of poles n is the number of rows of ``directions``
    (:attr:`n_poles`); every other per-pole array must match it.  The defaults are
    the seed's hexapole; ``bias``, ``flux_matrix`` and ``hall_gains`` left at
    ``None`` take the defaults for n (zero bias, nominal K_I = E − 11ᵀ/n, Hall gains
    of the hexapole for n = 6 and :data:`UNIFORM_HALL_GAIN` otherwise).

    Parameters
    ----------
    directions : array (n, 3)
        Unit pole directions in the actuation frame (normalized on construction).
    rho : float
        Effective charge distance from the centre, m (900 µm for the hexapole).
    bias : array (n, 3), optional
        Per-charge bias vectors b_i, m (charges at ρ u_i + b_i).
    turns : int
        Actuation-coil turns N_c.
    reluctance : float
        Air reluctance ℜ_a, A/Wb.
    flux_matrix : array (n, n), optional
        Flux distribution matrix K_I (column j: flux in each pole per unit coil-j mmf).
    hall_gains : array (n,), optional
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
    bias: np.ndarray | None = None
    turns: float = 70.0
    reluctance: float = 6.3e8
    flux_matrix: np.ndarray | None = None
    hall_gains: np.ndarray | None = None
    current_limit: float = 3.0
    rotation: np.ndarray = field(default_factory=measurement_rotation)
    tip_distance: float = 500e-6
    valid_radius: float = 250e-6
    flux_matrix_kind: str = "nominal"

    def __post_init__(self):
        n = _n_of(self.directions)
        d = as_array(self.directions, "directions", shape=(n, 3))
        norms = np.linalg.norm(d, axis=1)
        if np.any(norms < 1e-12):
            raise ValueError(f"directions: expected {n} non-zero vectors, got a zero row")
        object.__setattr__(self, "directions", d / norms[:, None])
        object.__setattr__(self, "rho", as_positive(self.rho, "rho"))
        bias = np.zeros((n, 3)) if self.bias is None else self.bias
        object.__setattr__(self, "bias", as_array(bias, "bias", shape=(n, 3)))
        object.__setattr__(self, "turns", as_positive(self.turns, "turns"))
        object.__setattr__(self, "reluctance", as_positive(self.reluctance, "reluctance"))
        k = nominal_flux_matrix(n) if self.flux_matrix is None else self.flux_matrix
        object.__setattr__(self, "flux_matrix", as_array(k, "flux_matrix", shape=(n, n)))
        hg = self.hall_gains
        if hg is None:
            hg = DEFAULT_HALL_GAINS.copy() if n == 6 else np.full(n, UNIFORM_HALL_GAIN)
        hg = as_array(hg, "hall_gains", shape=(n,))
        if np.any(hg <= 0):
            raise ValueError(f"hall_gains: expected {n} positive gains (Wb/V), got {hg}")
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
        return cls._preset(HEXAPOLE_DIRECTIONS, flux_matrix, bias, kwargs)

    @classmethod
    def octupole(cls, flux_matrix="nominal", bias=None, **kwargs) -> Actuator:
        """Eight poles at the cube corners, charges at ρ(±1, ±1, ±1)/√3.

        Same magnetics as the hexapole: ρ = 900 µm, 70 turns, ℜ_a = 6.3e8 A/Wb, 3 A per
        coil, tips at 500 µm, nominal K_I = E − 11ᵀ/8.  Pole order:
        :data:`OCTUPOLE_DIRECTIONS` (antipodal pairs P1/P2 … P7/P8).  Hall gains:
        :data:`UNIFORM_HALL_GAIN` on every pole (~1.9 V at 3 A in an isolated pole).

        Measurement frame: the identity, {m} = {a}.  The optical axis z_m is the cube
        axis z_a, so the poles form two horizontal layers of four (upper P1, P4, P6, P7
        at z = +ρ/√3), the octupole's analogue of the hexapole's two layers of three;
        x_m bisects the upper poles P1 and P6.

        Parameters
        ----------
        flux_matrix : {"nominal"} or array (8, 8)
        bias : array (8, 3), optional
            Charge bias vectors, m (default zero).
        **kwargs
            Any other field of :class:`Actuator`.
        """
        kwargs.setdefault("rotation", np.eye(3))
        return cls._preset(OCTUPOLE_DIRECTIONS, flux_matrix, bias, kwargs)

    @classmethod
    def quadrupole(cls, flux_matrix="nominal", bias=None, **kwargs) -> Actuator:
        """Four poles in the x–y plane: P1 +x, P2 −x, P3 +y, P4 −y (charges at ρ).

        Same magnetics as the hexapole (ρ = 900 µm, 70 turns, ℜ_a = 6.3e8 A/Wb, 3 A,
        tips at 500 µm), nominal K_I = E − 11ᵀ/4, Hall gains :data:`UNIFORM_HALL_GAIN`.
        Measurement frame: the identity (the optical axis is the normal z of the pole
        plane).  All charges lie in the plane z = 0, so by mirror symmetry F_z = 0 in
        that plane for every current: a quadrupole cannot push along z at the centre,
        and the allocators report such forces as infeasible.

        Parameters
        ----------
        flux_matrix, bias, **kwargs
            As for :meth:`octupole`, with arrays (4, 4) and (4, 3).
        """
        kwargs.setdefault("rotation", np.eye(3))
        return cls._preset(QUADRUPOLE_DIRECTIONS, flux_matrix, bias, kwargs)

    @classmethod
    def preset(cls, name: str, **kwargs) -> Actuator:
        """The preset ``name`` ("hexapole", "octupole" or "quadrupole") with overrides."""
        as_choice(name, "preset", set(PRESETS))
        return getattr(cls, name)(**kwargs)

    @classmethod
    def _preset(cls, directions, flux_matrix, bias, kwargs) -> Actuator:
        n = _n_of(kwargs.get("directions", directions))
        k, kind = _as_flux_matrix(flux_matrix, n)
        kind = kwargs.pop("flux_matrix_kind", kind)
        kwargs.setdefault("directions", directions.copy())
        return cls(flux_matrix=k, bias=bias, flux_matrix_kind=kind, **kwargs)

    def replace(self, **changes) -> Actuator:
        """A copy with some fields changed (validated again).

        Changing ``directions`` to another number of poles needs the per-pole arrays
        (``bias``, ``flux_matrix``, ``hall_gains``) too, or ``None`` for their defaults.
        """
        if "flux_matrix" in changes:
            n = _n_of(changes.get("directions", self.directions))
            k, kind = _as_flux_matrix(changes["flux_matrix"], n)
            changes["flux_matrix"] = k
            changes.setdefault("flux_matrix_kind", kind)
        return replace(self, **changes)

    # ------------------------------------------------------------------ derived
    @property
    def n_poles(self) -> int:
        """Number of poles n (rows of ``directions``)."""
        return self.directions.shape[0]

    @property
    def charges(self) -> np.ndarray:
        """Charge positions c_i = ρ u_i + b_i, (n, 3), m."""
        return self.rho * self.directions + self.bias

    @property
    def mmf_gain(self) -> float:
        """N_c/ℜ_a, Wb per A of coil current."""
        return self.turns / self.reluctance

    @property
    def current_to_flux(self) -> np.ndarray:
        """T_I = (N_c/ℜ_a) K_I, (n, n), Wb/A: Φ = T_I I."""
        return self.mmf_gain * self.flux_matrix

    @property
    def hall_to_flux(self) -> np.ndarray:
        """D_H = diag(d_H), (n, n), Wb/V: Φ = D_H V_H."""
        return np.diag(self.hall_gains)

    def to_measurement(self, v):
        """Rotate vectors (..., 3) from {a} to {m}."""
        return np.asarray(v, dtype=float) @ self.rotation.T

    def to_actuation(self, v):
        """Rotate vectors (..., 3) from {m} to {a}."""
        return np.asarray(v, dtype=float) @ self.rotation

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict:
        """Plain-data form (lists of floats); ``n_poles`` is informational (checked on load)."""
        return {
            "n_poles": self.n_poles, "rho": self.rho, "turns": self.turns,
            "reluctance": self.reluctance,
            "current_limit": self.current_limit, "tip_distance": self.tip_distance,
            "valid_radius": self.valid_radius, "flux_matrix_kind": self.flux_matrix_kind,
            "directions": self.directions.tolist(), "bias": self.bias.tolist(),
            "flux_matrix": self.flux_matrix.tolist(), "hall_gains": self.hall_gains.tolist(),
            "rotation": self.rotation.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Actuator:
        """Build from :meth:`to_dict` output; unknown keys raise ``ValueError``.

        Besides the fields, two keys are understood: ``preset`` (``"hexapole"``,
        ``"octupole"`` or ``"quadrupole"``: start from that preset, the other keys
        override it) and ``n_poles`` (checked against the result).  Without ``preset``
        the preset with the same number of poles as ``n_poles`` (or as ``directions``)
        is the base, and the hexapole when none has that number.
        """
        if not isinstance(data, dict):
            raise TypeError(f"data: expected a dict, got {type(data).__name__}")
        allowed = set(cls.__dataclass_fields__) | {"preset", "n_poles"}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"actuator: unknown keys {sorted(unknown)}; expected a subset of "
                             f"{sorted(allowed)}")
        data = dict(data)
        n_expected = data.pop("n_poles", None)
        n_hint = (as_int(n_expected, "n_poles") if n_expected is not None
                  else _n_of(data["directions"]) if "directions" in data else 6)
        name = as_choice(data.pop("preset", _PRESET_BY_N.get(n_hint, "hexapole")), "preset",
                         set(PRESETS))
        flux = data.pop("flux_matrix", "nominal")
        out = cls.preset(name, flux_matrix=flux, **data)
        if n_expected is not None and as_int(n_expected, "n_poles") != out.n_poles:
            raise ValueError(f"n_poles: the file says {n_expected}, but its arrays describe "
                             f"{out.n_poles} poles")
        return out

    def save(self, path) -> Path:
        """Write the actuator as TOML (SI units: m, A/Wb, Wb/V, A)."""
        header = (f"# magprobe actuator, {self.n_poles} poles (SI units: rho, bias, "
                  "tip_distance, valid_radius in m;\n"
                  "# reluctance in A/Wb; hall_gains in Wb/V; current_limit in A)\n")
        return write_table(path, "actuator", self.to_dict(), header)

    @classmethod
    def load(cls, path) -> Actuator:
        """Read an actuator from a TOML file with an ``[actuator]`` table (or top-level keys)."""
        return cls.from_dict(read_table(path, "actuator"))


#: Names accepted by :meth:`Actuator.preset` and the ``preset`` key of an actuator TOML.
PRESETS = ("hexapole", "octupole", "quadrupole")
_PRESET_BY_N = {6: "hexapole", 8: "octupole", 4: "quadrupole"}
