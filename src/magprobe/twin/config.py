"""Configuration of the digital twin: nested sections, seed presets, TOML round trip.

Every number defaults to the seed setup (the dissertation's 1606 Hz FPGA hexapole, see
:meth:`TwinConfig.seed_1606`).  A :class:`TwinConfig` is made of sections, one per part
of the twin, each a small validated frozen dataclass:

========== =================== ==============================================
section    class               contents
========== =================== ==============================================
simulation SimulationConfig    mode, inner rate, bead block, fast sub-steps
camera     CameraConfig        frame rate, delay, exposure, noise, drops
amplifier  AmplifierConfig     bandwidth, saturation, DAC
hall       HallConfig          Hall noise, offsets, bandwidth, Hall-drive rise time
magnetics  MagneticsConfig     hysteresis on/off and parameters, measurement coils
bead       (Bead)              the TRUE bead, and its magnetization law
fluid      FluidConfig         drag (or the fluid it follows from), temperature
surface    SurfaceConfig       bead-centre height above the cover glass
actuator   (Actuator)          the TRUE actuator (its own TOML table)
========== =================== ==============================================

A field left ``None`` is derived (and re-derived by :meth:`TwinConfig.replace`): the
inner rate from the camera rate, the camera delay, the bead block, the fast sub-steps,
the hysteresis switch from the mode, the amplifier limit from the actuator and the Hall
offsets from the pole count.  The flat keywords of earlier versions
(``TwinConfig(camera_rate=..., hall_noise=...)``, ``seed_1606(mode=..., exposure=...)``,
``config.replace(dac_bits=...)``) still work and map onto the sections (see
:data:`FLAT_KEYS`); the same flat names read the resolved values back
(``config.camera_delay_samples``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._toml import read_table, write_table
from .._validation import as_array, as_choice, as_int, as_positive, integer_ratio
from ..actuator import Actuator
from ..bead import Bead
from ..fluid import Fluid
from .magnetics import HysteresisParams

#: Fixed, nonzero charge bias of the TRUE actuator, m (a few µm; the nominal model a
#: controller uses has b = 0, so this is a deliberate model error of the twin).
DEFAULT_TRUE_BIAS = 1e-6 * np.array([
    [+0.0, +2.1, -1.4],
    [+0.0, -1.6, +2.4],
    [-2.3, +0.0, +1.2],
    [+1.8, +0.0, -2.0],
    [+1.5, -2.6, +0.0],
    [-1.1, +1.9, +0.0],
])

#: Hall flux gains d_Hi of the TRUE sensors, Wb/V: the seed's recalculated coefficient
#: d_H = 5.99e-8 (Ch. 4.6.4) with a few % spread between poles.  They differ from the
#: nominal gains a controller assumes (``actuator.DEFAULT_HALL_GAINS``, ~1.5e-7), so a
#: Hall-based model has something to calibrate.
DEFAULT_TRUE_HALL_GAINS = 5.99e-8 * np.array([1.0, 1.04, 0.97, 1.06, 0.95, 1.02])

#: Default Hall-sensor offsets, V (a few mV, as for uncalibrated EQ-730L sensors).
DEFAULT_HALL_OFFSETS = 1e-3 * np.array([2.0, -1.5, 1.0, -2.5, 0.5, 1.5])

#: Seed drags, N·s/m in {m} (the dissertation's water drags at 1606 Hz and 200 Hz).
SEED_DRAG_1606 = (3.71e-8, 3.71e-8, 6.43e-8)
SEED_DRAG_200 = (5.51e-8, 5.51e-8, 1.31e-7)


def default_true_actuator() -> Actuator:
    """The TRUE actuator of the twin: measured K_I (Eq. 2.19), a nonzero bias and the
    true Hall gains (:data:`DEFAULT_TRUE_HALL_GAINS`)."""
    return Actuator.hexapole(flux_matrix="measured", bias=DEFAULT_TRUE_BIAS.copy(),
                             hall_gains=DEFAULT_TRUE_HALL_GAINS.copy())


def default_inner_rate(camera_rate: float, target: float = 100e3) -> float:
    """The integer multiple of ``camera_rate`` nearest ``target`` (Hz)."""
    return max(1, int(round(target / camera_rate))) * camera_rate


def default_hall_offsets(n_poles: int) -> np.ndarray:
    """Hall offsets (n,), V: :data:`DEFAULT_HALL_OFFSETS`, repeated cyclically for n ≠ 6."""
    return np.resize(DEFAULT_HALL_OFFSETS, int(n_poles))


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


def _plain(v):
    """TOML-able form of a section value (arrays to lists)."""
    return v.tolist() if isinstance(v, np.ndarray) else v


class _Section:
    """Shared TOML helpers of the sections (plain fields; None fields left out); two
    sections are equal when their plain data are."""

    def __eq__(self, other):
        return type(other) is type(self) and self.to_dict() == other.to_dict()

    __hash__ = None

    def to_dict(self) -> dict:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None}

    @classmethod
    def from_dict(cls, data: dict):
        if not isinstance(data, dict):
            raise TypeError(f"{cls.KEY}: expected a table (dict), got {type(data).__name__}")
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"{cls.KEY}: unknown keys {sorted(unknown)}; expected a subset "
                             f"of {sorted(allowed)}")
        return cls(**data)


@dataclass(frozen=True, eq=False)
class SimulationConfig(_Section):
    """How the twin is stepped.

    Parameters
    ----------
    mode : {"full", "fast"}
        "full": amplifiers, Hall sensors, PI and hysteresis stepped at ``inner_rate``;
        "fast": closed-form first-order electronics, no hysteresis, bead stepped
        ``fast_substeps`` times per camera frame.
    inner_rate : float, optional
        Magnetic inner-loop rate, Hz; an integer multiple of the camera rate (default:
        the multiple nearest 100 kHz, e.g. 62 × 1606 Hz).
    bead_block : int, optional
        Inner steps per bead step in full mode (the block-averaged flux drives a held
        force), default min(8, inner steps per frame); blocks restart at every frame.
    fast_substeps : int, optional
        Bead steps per camera frame in fast mode; must divide the inner steps per frame
        (default 1 for full exposure, else the smallest divisor that represents the
        exposure fraction to within 0.02).
    """

    KEY = "simulation"
    mode: str = "full"
    inner_rate: float | None = None
    bead_block: int | None = None
    fast_substeps: int | None = None

    def __post_init__(self):
        _set(self, "mode", as_choice(self.mode, "mode", {"full", "fast"}))
        if self.inner_rate is not None:
            _set(self, "inner_rate", as_positive(self.inner_rate, "inner_rate"))
        if self.bead_block is not None:
            _set(self, "bead_block", as_int(self.bead_block, "bead_block", minimum=1))
        if self.fast_substeps is not None:
            _set(self, "fast_substeps", as_int(self.fast_substeps, "fast_substeps", minimum=1))


@dataclass(frozen=True, eq=False)
class CameraConfig(_Section):
    """The camera / tracker.

    Parameters
    ----------
    rate : float
        Frame rate, Hz (1606 or 200 in the seed).
    delay_samples : int, optional
        Integer tracker delay, frames (default 3 above 400 Hz, else 2).
    exposure : float
        Fraction of the frame period the camera integrates, in (0, 1]; rounded to a
        whole number of bead sub-steps (see ``Twin.effective_exposure``).
    noise : array (3,)
        Tracking noise standard deviation per camera axis {m}, m.
    drop_probability : float
        Probability that a frame is dropped (fault injection), in [0, 1).
    """

    KEY = "camera"
    rate: float = 1606.0
    delay_samples: int | None = None
    exposure: float = 1.0
    noise: np.ndarray = field(default_factory=lambda: np.array([0.6e-9, 0.6e-9, 1.2e-9]))
    drop_probability: float = 0.0

    def __post_init__(self):
        _set(self, "rate", as_positive(self.rate, "camera_rate"))
        if self.delay_samples is not None:
            _set(self, "delay_samples",
                 as_int(self.delay_samples, "camera_delay_samples", minimum=0))
        ex = as_positive(self.exposure, "exposure")
        if ex > 1.0:
            raise ValueError(f"exposure: expected a fraction of the frame period in (0, 1], "
                             f"got {ex}")
        _set(self, "exposure", ex)
        cn = as_array(self.noise, "camera_noise", shape=(3,))
        if np.any(cn < 0):
            raise ValueError(f"camera_noise: expected non-negative values (m), got {cn}")
        _set(self, "noise", cn)
        p = as_positive(self.drop_probability, "frame_drop_probability", allow_zero=True)
        if p >= 1.0:
            raise ValueError(f"frame_drop_probability: expected a value in [0, 1), got {p}")
        _set(self, "drop_probability", p)


@dataclass(frozen=True, eq=False)
class AmplifierConfig(_Section):
    """The current amplifiers (first order, saturating, optional DAC).

    Parameters
    ----------
    bandwidth : float
        First-order bandwidth, Hz.
    limit : float, optional
        Saturation, A (default the actuator's current limit).
    dac_bits : int, optional
        DAC resolution over ±limit (None: no quantization).
    """

    KEY = "amplifier"
    bandwidth: float = 10e3
    limit: float | None = None
    dac_bits: int | None = None

    def __post_init__(self):
        _set(self, "bandwidth", as_positive(self.bandwidth, "amplifier_bandwidth"))
        if self.limit is not None:
            _set(self, "limit", as_positive(self.limit, "amplifier_limit"))
        if self.dac_bits is not None:
            _set(self, "dac_bits", as_int(self.dac_bits, "dac_bits", minimum=2))


@dataclass(frozen=True, eq=False)
class HallConfig(_Section):
    """The Hall sensors and the Hall-drive inner loop.

    Parameters
    ----------
    noise : float
        White Hall-voltage noise per ADC sample, V rms.
    offsets : array (n,), optional
        Sensor offsets, V (default :func:`default_hall_offsets`).
    bandwidth : float
        First-order sensor bandwidth, Hz.
    rise_time : float
        10–90 % rise time of the default Hall-drive PI loop, s.
    """

    KEY = "hall"
    noise: float = 1e-3
    offsets: np.ndarray | None = None
    bandwidth: float = 100e3
    rise_time: float = 0.3e-3

    def __post_init__(self):
        _set(self, "noise", as_positive(self.noise, "hall_noise", allow_zero=True))
        if self.offsets is not None:
            off = as_array(self.offsets, "hall_offsets")
            if off.ndim != 1:
                raise ValueError(f"hall_offsets: expected one offset per pole (1-D), got "
                                 f"shape {off.shape}")
            _set(self, "offsets", off)
        _set(self, "bandwidth", as_positive(self.bandwidth, "hall_bandwidth"))
        _set(self, "rise_time", as_positive(self.rise_time, "hall_rise_time"))


@dataclass(frozen=True, eq=False)
class MagneticsConfig(_Section):
    """The pole magnetics and the measurement coils.

    Parameters
    ----------
    hysteresis : bool, optional
        Hysteretic pole magnetics (default True in full mode, False in fast mode).
    params : HysteresisParams, optional
        Parameters of the Preisach poles and the eddy lag (None: their defaults).
    measurement_coil_turns : float
        Turns N_m of each measurement coil (EMF = −N_m dΦ/dt).
    """

    KEY = "magnetics"
    hysteresis: bool | None = None
    params: HysteresisParams | None = None
    measurement_coil_turns: float = 20.0

    def __post_init__(self):
        if self.hysteresis is not None:
            if not isinstance(self.hysteresis, (bool, np.bool_)):
                raise TypeError(f"hysteresis: expected a bool, got "
                                f"{type(self.hysteresis).__name__}")
            _set(self, "hysteresis", bool(self.hysteresis))
        if self.params is not None and not isinstance(self.params, HysteresisParams):
            raise TypeError(f"hysteresis_params: expected HysteresisParams, got "
                            f"{type(self.params).__name__}")
        _set(self, "measurement_coil_turns",
             as_positive(self.measurement_coil_turns, "measurement_coil_turns"))

    def to_dict(self) -> dict:
        out = super().to_dict()
        if self.params is not None:
            out["params"] = self.params.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict):
        data = dict(data)
        if isinstance(data.get("params"), dict):
            data["params"] = HysteresisParams.from_dict(data["params"])
        return super().from_dict(data)


@dataclass(frozen=True, eq=False)
class FluidConfig(_Section):
    """The medium: drag and temperature.

    Parameters
    ----------
    drag : array (3,) or None
        Drag per camera axis {m}, N·s/m; None (``"medium"`` in TOML): from ``medium``
        and the surface height (Faxén parallel, Brenner perpendicular).
    medium : Fluid
        Used when ``drag`` is None.
    temperature : float
        Temperature of the thermal force, K.
    """

    KEY = "fluid"
    drag: np.ndarray | None = field(default_factory=lambda: np.array(SEED_DRAG_1606))
    medium: Fluid = field(default_factory=Fluid.water)
    temperature: float = 295.0

    def __post_init__(self):
        if self.drag is not None:
            d = as_array(self.drag, "drag", shape=(3,))
            if np.any(d <= 0):
                raise ValueError(f"drag: expected three positive drags (N·s/m), got {d}")
            _set(self, "drag", d)
        if not isinstance(self.medium, Fluid):
            raise TypeError(f"fluid: expected a Fluid, got {type(self.medium).__name__}")
        _set(self, "temperature", as_positive(self.temperature, "temperature"))

    def to_dict(self) -> dict:
        return {"drag": "medium" if self.drag is None else self.drag.tolist(),
                "medium": dataclasses.asdict(self.medium), "temperature": self.temperature}

    @classmethod
    def from_dict(cls, data: dict):
        data = dict(data)
        if isinstance(data.get("drag"), str):
            if data["drag"] not in ("medium", "fluid"):
                raise ValueError(f"fluid.drag: expected three drags or 'medium', got "
                                 f"{data['drag']!r}")
            data["drag"] = None
        if isinstance(data.get("medium"), dict):
            data["medium"] = Fluid(**data["medium"])
        return super().from_dict(data)


@dataclass(frozen=True, eq=False)
class SurfaceConfig(_Section):
    """The cover glass below the bead.

    Parameters
    ----------
    height : float or None
        Bead-centre height above the cover glass, m (None: far from any wall); sets the
        wall-corrected drag when ``fluid.drag`` is None.
    """

    KEY = "surface"
    height: float | None = None

    def __post_init__(self):
        if self.height is not None:
            _set(self, "height", as_positive(self.height, "height"))


#: The sections of a TwinConfig, by name.
SECTIONS = {c.KEY: c for c in (SimulationConfig, CameraConfig, AmplifierConfig, HallConfig,
                               MagneticsConfig, FluidConfig, SurfaceConfig)}

#: The flat keywords of earlier versions: name -> (section, field).
FLAT_KEYS = {
    "mode": ("simulation", "mode"), "inner_rate": ("simulation", "inner_rate"),
    "bead_block": ("simulation", "bead_block"),
    "fast_substeps": ("simulation", "fast_substeps"),
    "camera_rate": ("camera", "rate"), "camera_delay_samples": ("camera", "delay_samples"),
    "exposure": ("camera", "exposure"), "camera_noise": ("camera", "noise"),
    "frame_drop_probability": ("camera", "drop_probability"),
    "amplifier_bandwidth": ("amplifier", "bandwidth"),
    "amplifier_limit": ("amplifier", "limit"), "dac_bits": ("amplifier", "dac_bits"),
    "hall_noise": ("hall", "noise"), "hall_offsets": ("hall", "offsets"),
    "hall_bandwidth": ("hall", "bandwidth"), "hall_rise_time": ("hall", "rise_time"),
    "hysteresis": ("magnetics", "hysteresis"), "hysteresis_params": ("magnetics", "params"),
    "measurement_coil_turns": ("magnetics", "measurement_coil_turns"),
    "drag": ("fluid", "drag"), "temperature": ("fluid", "temperature"),
    "height": ("surface", "height"),
}
_TOP = ("actuator", "bead", "magnetization")


def _flat_property(name):
    sec, fld = FLAT_KEYS[name]

    def get(self):
        return self._resolved.get(name, getattr(getattr(self, sec), fld))
    get.__doc__ = f"``{sec}.{fld}`` (resolved when derived)."
    return property(get)


@dataclass(frozen=True, init=False, eq=False)
class TwinConfig:
    """All parameters of the digital twin (SI units), in sections.

    Parameters
    ----------
    simulation, camera, amplifier, hall, magnetics, fluid, surface : section, optional
        See :class:`SimulationConfig` … :class:`SurfaceConfig` (defaults: the seed).
    actuator : Actuator, optional
        The TRUE actuator (default :func:`default_true_actuator`: measured K_I, nonzero
        bias); any number of poles.
    bead : Bead, optional
        The TRUE bead (default the recalibrated M-450).
    magnetization : {"langevin", "linear"}
        Magnetization law of the bead.
    **flat
        Flat keywords of earlier versions (:data:`FLAT_KEYS`), applied on top of the
        sections; ``fluid`` also accepts a :class:`~magprobe.fluid.Fluid` (the medium).
    """

    simulation: SimulationConfig
    camera: CameraConfig
    amplifier: AmplifierConfig
    hall: HallConfig
    magnetics: MagneticsConfig
    fluid: FluidConfig
    surface: SurfaceConfig
    actuator: Actuator
    bead: Bead
    magnetization: str
    _resolved: dict = field(repr=False, compare=False)

    def __init__(self, *, simulation=None, camera=None, amplifier=None, hall=None,
                 magnetics=None, fluid=None, surface=None, actuator=None, bead=None,
                 magnetization="langevin", **flat):
        sections = {"simulation": simulation, "camera": camera, "amplifier": amplifier,
                    "hall": hall, "magnetics": magnetics, "fluid": fluid, "surface": surface}
        changes: dict[str, dict] = {k: {} for k in SECTIONS}
        if isinstance(fluid, Fluid):
            sections["fluid"] = None
            changes["fluid"]["medium"] = fluid
        unknown = set(flat) - set(FLAT_KEYS)
        if unknown:
            raise ValueError(f"TwinConfig: unknown fields {sorted(unknown)}; expected "
                             f"sections {sorted(SECTIONS)}, {list(_TOP)} or flat keys "
                             f"{sorted(FLAT_KEYS)}")
        for name, value in flat.items():
            sec, fld = FLAT_KEYS[name]
            changes[sec][fld] = value
        for key, cls in SECTIONS.items():
            sec = sections[key]
            if sec is None:
                sec = cls(**changes[key])
            elif not isinstance(sec, cls):
                raise TypeError(f"{key}: expected a {cls.__name__}, got {type(sec).__name__}")
            elif changes[key]:
                sec = dataclasses.replace(sec, **changes[key])
            _set(self, key, sec)
        actuator = default_true_actuator() if actuator is None else actuator
        if not isinstance(actuator, Actuator):
            raise TypeError(f"actuator: expected an Actuator, got {type(actuator).__name__}")
        bead = Bead.m450_recalibrated() if bead is None else bead
        if not isinstance(bead, Bead):
            raise TypeError(f"bead: expected a Bead, got {type(bead).__name__}")
        _set(self, "actuator", actuator)
        _set(self, "bead", bead)
        _set(self, "magnetization",
             as_choice(magnetization, "magnetization", {"langevin", "linear"}))
        _set(self, "_resolved", self._resolve())

    def _resolve(self) -> dict:
        """Derived values and the checks that span sections."""
        out = {}
        sim, cam = self.simulation, self.camera
        out["camera_delay_samples"] = (3 if cam.rate > 400.0 else 2) \
            if cam.delay_samples is None else cam.delay_samples
        ir = default_inner_rate(cam.rate) if sim.inner_rate is None else sim.inner_rate
        n_inner = integer_ratio(ir, cam.rate, "inner_rate", "camera_rate")
        out["inner_rate"] = float(n_inner * cam.rate)
        bb = min(8, n_inner) if sim.bead_block is None else sim.bead_block
        if bb > n_inner:
            raise ValueError(f"bead_block: expected at most inner_rate/camera_rate "
                             f"({n_inner}) inner steps, got {bb}")
        out["bead_block"] = bb
        fs = sim.fast_substeps
        if fs is None:
            divisors = [d for d in range(1, n_inner + 1) if n_inner % d == 0]
            ex = cam.exposure
            fs = next((d for d in divisors if abs(max(1, round(ex * d)) / d - ex) <= 0.02),
                      divisors[-1])
        if n_inner % fs:
            raise ValueError(f"fast_substeps: expected a divisor of inner_rate/camera_rate "
                             f"({n_inner}), got {fs}")
        out["fast_substeps"] = fs
        hyst = (sim.mode == "full") if self.magnetics.hysteresis is None \
            else self.magnetics.hysteresis
        if hyst and sim.mode == "fast":
            raise ValueError("hysteresis: expected False in mode='fast' (the camera-rate twin "
                             "has no inner loop), got True")
        out["hysteresis"] = hyst
        if self.magnetics.params is not None:
            for name in ("weight", "coercive_field", "switching_width"):
                self.magnetics.params.per_pole(name, self.n_poles)
        out["amplifier_limit"] = self.actuator.current_limit if self.amplifier.limit is None \
            else self.amplifier.limit
        n = self.n_poles
        off = default_hall_offsets(n) if self.hall.offsets is None else self.hall.offsets
        if off.shape != (n,):
            raise ValueError(f"hall_offsets: expected shape ({n},) (one per pole), got "
                             f"{off.shape}")
        out["hall_offsets"] = off
        h = self.surface.height
        if h is not None and h <= self.bead.radius:
            raise ValueError(f"height: expected a centre height above the glass > bead "
                             f"radius ({self.bead.radius} m), got {h} m")
        return out

    def __eq__(self, other):
        """Equal when every section, the actuator and the bead hold the same data."""
        return isinstance(other, TwinConfig) and self.to_dict() == other.to_dict()

    __hash__ = None

    # ------------------------------------------------------------------ presets
    @classmethod
    def seed_1606(cls, **overrides) -> TwinConfig:
        """The FPGA setup: 1606 Hz camera, 3-frame delay, water drags 3.71e-8/6.43e-8."""
        kw = dict(camera_rate=1606.0, camera_delay_samples=3, drag=np.array(SEED_DRAG_1606))
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def seed_200(cls, **overrides) -> TwinConfig:
        """The PC setup: 200 Hz camera, 2-frame delay, drags 5.51e-8/1.31e-7.

        The exposure is short (0.2 of the 5 ms frame): the seed calibrated τ_D = 12 ms,
        2.4 samples, which it explains as 2 samples of measurement delay plus 0.5 of
        zero-order hold; a full-frame exposure would add another half sample (15 ms).
        With 0.2 the twin's τ_D is 13.05 ms.
        """
        kw = dict(camera_rate=200.0, camera_delay_samples=2, exposure=0.2,
                  drag=np.array(SEED_DRAG_200))
        kw.update(overrides)
        return cls(**kw)

    def replace(self, **changes) -> TwinConfig:
        """A validated copy with some sections or fields changed (flat keys accepted);
        derived values are recomputed unless given."""
        kw = {key: getattr(self, key) for key in (*SECTIONS, *_TOP)}
        if isinstance(changes.get("fluid"), Fluid):
            changes["fluid_medium"] = changes.pop("fluid")
        medium = changes.pop("fluid_medium", None)
        for key in list(changes):
            if key in kw:
                kw[key] = changes.pop(key)
        if medium is not None:
            kw["fluid"] = dataclasses.replace(kw["fluid"], medium=medium)
        unknown = set(changes) - set(FLAT_KEYS)
        if unknown:
            raise ValueError(f"replace: unknown fields {sorted(unknown)}")
        return TwinConfig(**kw, **changes)

    # ------------------------------------------------------------------ derived
    @property
    def n_poles(self) -> int:
        """Number of poles of the actuator."""
        return int(self.actuator.n_poles)

    @property
    def camera_period(self) -> float:
        """1/camera_rate, s."""
        return 1.0 / self.camera.rate

    @property
    def inner_period(self) -> float:
        """1/inner_rate, s."""
        return 1.0 / self.inner_rate

    @property
    def inner_per_frame(self) -> int:
        """inner_rate / camera_rate (an integer)."""
        return int(round(self.inner_rate / self.camera.rate))

    @property
    def true_drag(self) -> np.ndarray:
        """Base drag (3,) in {m}, N·s/m (``fluid.drag`` or from the medium and height)."""
        if self.fluid.drag is not None:
            return self.fluid.drag.copy()
        return self.fluid.medium.drag(self.bead.radius, self.surface.height)

    @property
    def hysteresis_params(self) -> HysteresisParams:
        """The pole-magnetics parameters (defaults when none were given)."""
        p = self.magnetics.params
        return HysteresisParams() if p is None else p

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict:
        """Plain data, one table per section (TOML-able; derived values left out)."""
        out = {key: getattr(self, key).to_dict() for key in SECTIONS}
        out["bead"] = {**dataclasses.asdict(self.bead), "magnetization": self.magnetization}
        out["actuator"] = self.actuator.to_dict()
        return {k: v for k, v in out.items() if v != {}}

    @classmethod
    def from_dict(cls, data: dict) -> TwinConfig:
        """Build from :meth:`to_dict` output (or the flat keys of earlier versions);
        unknown keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise TypeError(f"data: expected a dict, got {type(data).__name__}")
        data = dict(data)
        allowed = set(SECTIONS) | set(_TOP) | set(FLAT_KEYS)
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"twin: unknown keys {sorted(unknown)}; expected a subset of "
                             f"{sorted(allowed)}")
        kw = {}
        if isinstance(data.get("fluid"), dict) and "viscosity" in data["fluid"]:
            data["fluid"] = Fluid(**data["fluid"])      # an earlier version's flat fluid
        for key, sec in SECTIONS.items():
            if isinstance(data.get(key), dict):
                kw[key] = sec.from_dict(data.pop(key))
        if "actuator" in data:
            kw["actuator"] = Actuator.from_dict(data.pop("actuator"))
        if isinstance(data.get("bead"), dict):
            bead = dict(data.pop("bead"))
            if "magnetization" in bead:
                kw["magnetization"] = bead.pop("magnetization")
            kw["bead"] = Bead(**bead)
        # flat keys of earlier versions
        if data.get("drag") in ("fluid", "medium"):
            data["drag"] = None
        if isinstance(data.get("hysteresis_params"), dict):
            data["hysteresis_params"] = HysteresisParams.from_dict(data["hysteresis_params"])
        return cls(**kw, **data)

    def save(self, path) -> Path:
        """Write the configuration as TOML (SI units), one ``[twin.<section>]`` table each."""
        header = "# magprobe digital-twin configuration (SI units: Hz, s, m, K, N·s/m, A, V)\n"
        return write_table(path, "twin", self.to_dict(), header)

    @classmethod
    def load(cls, path) -> TwinConfig:
        """Read a configuration written by :meth:`save` (missing keys take defaults)."""
        return cls.from_dict(read_table(path, "twin"))


for _name in FLAT_KEYS:
    setattr(TwinConfig, _name, _flat_property(_name))
del _name
