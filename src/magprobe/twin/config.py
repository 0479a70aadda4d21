"""Configuration of the digital twin (seed defaults, TOML round trip, validation).

Every number defaults to the seed setup (PHYSICS.md §7–9); see :class:`TwinConfig`.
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

try:  # the pole magnetics (hysteresis) live in their own module
    from .magnetics import HysteresisParams
except ImportError:  # pragma: no cover - until magnetics.py lands
    HysteresisParams = None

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

#: Seed drags, N·s/m in {m} (PHYSICS.md §7).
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


def _default_bead_block(n_inner: int, max_block: int = 8) -> int:
    return min(max_block, n_inner)


@dataclass(frozen=True)
class TwinConfig:
    """All parameters of the digital twin (SI units).

    Parameters
    ----------
    camera_rate : float
        Camera/tracker frame rate, Hz (1606 or 200 in the seed).
    camera_delay_samples : int, optional
        Integer delay of the tracker, frames (default 3 above 400 Hz, else 2).
    exposure : float
        Fraction of the frame period the camera integrates, in (0, 1]; rounded to a
        whole number of bead sub-steps (see :attr:`effective_exposure` of the plant).
    camera_noise : array (3,)
        Tracking noise standard deviation per camera axis {m}, m.
    frame_drop_probability : float
        Probability that a frame is dropped (fault injection), in [0, 1).
    inner_rate : float, optional
        Magnetic inner-loop rate, Hz; must be an integer multiple of camera_rate
        (default: the multiple nearest 100 kHz, e.g. 62 × 1606 Hz).
    mode : {"full", "fast"}
        "full": amplifiers, Hall sensors, PI and hysteresis stepped at inner_rate;
        "fast": closed-form first-order electronics, no hysteresis, bead stepped
        ``fast_substeps`` times per camera frame.
    bead_block : int, optional
        Inner steps per bead step in full mode (the block-averaged flux drives a held
        force), default 8 (≈ 80 µs); blocks restart at every frame, so the last block of
        a frame is shorter when it does not divide inner_rate/camera_rate.
    fast_substeps : int, optional
        Bead steps per camera frame in fast mode; must divide inner_rate/camera_rate
        (default 1 for full exposure, else the smallest divisor that represents the
        exposure fraction to within 0.02).
    temperature : float
        K.
    drag : array (3,) or None
        Drag per camera axis {m}, N·s/m; None (``"fluid"`` in TOML): from ``fluid``
        and ``height`` (Faxén parallel, Schäffer/Brenner perpendicular), fixed at the
        configured height.
    fluid : Fluid
        Used when drag is None.
    height : float or None
        Bead-centre height above the cover glass, m (None: bulk drag).
    actuator : Actuator
        The TRUE actuator (default measured K_I with a nonzero bias).
    bead : Bead
        The TRUE bead (default the recalibrated M-450).
    magnetization : {"langevin", "linear"}
    amplifier_bandwidth : float
        First-order current-amplifier bandwidth, Hz.
    amplifier_limit : float, optional
        Amplifier saturation, A (default the actuator's current limit).
    dac_bits : int or None
        DAC resolution over ±amplifier_limit (None: no quantization).
    hall_noise : float
        White Hall-voltage noise per ADC sample, V rms.
    hall_offsets : array (6,)
        Hall-sensor offsets, V.
    hall_bandwidth : float
        First-order Hall-sensor bandwidth, Hz.
    hall_rise_time : float
        10–90 % rise time of the default Hall-drive PI loop, s.
    measurement_coil_turns : float
        Turns N_m of each measurement coil (EMF = −N_m dΦ/dt).
    hysteresis : bool, optional
        Hysteretic pole magnetics (default True in full mode, False in fast mode).
    hysteresis_params : HysteresisParams or None
        Parameters of the pole magnetics (None: their defaults).
    """

    camera_rate: float = 1606.0
    camera_delay_samples: int | None = None
    exposure: float = 1.0
    camera_noise: np.ndarray = field(default_factory=lambda: np.array([0.6e-9, 0.6e-9, 1.2e-9]))
    frame_drop_probability: float = 0.0
    inner_rate: float | None = None
    mode: str = "full"
    bead_block: int | None = None
    fast_substeps: int | None = None
    temperature: float = 295.0
    drag: np.ndarray | None = field(default_factory=lambda: np.array(SEED_DRAG_1606))
    fluid: Fluid = field(default_factory=Fluid.water)
    height: float | None = None
    actuator: Actuator = field(default_factory=default_true_actuator)
    bead: Bead = field(default_factory=Bead.m450_recalibrated)
    magnetization: str = "langevin"
    amplifier_bandwidth: float = 10e3
    amplifier_limit: float | None = None
    dac_bits: int | None = None
    hall_noise: float = 1e-3
    hall_offsets: np.ndarray = field(default_factory=lambda: DEFAULT_HALL_OFFSETS.copy())
    hall_bandwidth: float = 100e3
    hall_rise_time: float = 0.3e-3
    measurement_coil_turns: float = 20.0
    hysteresis: bool | None = None
    hysteresis_params: object | None = None
    _auto: frozenset = field(default=frozenset(), init=False, repr=False, compare=False)

    def __post_init__(self):
        s = object.__setattr__
        auto = set()
        cam = as_positive(self.camera_rate, "camera_rate")
        s(self, "camera_rate", cam)
        if self.camera_delay_samples is None:
            auto.add("camera_delay_samples")
            s(self, "camera_delay_samples", 3 if cam > 400.0 else 2)
        s(self, "camera_delay_samples",
          as_int(self.camera_delay_samples, "camera_delay_samples", minimum=0))
        ex = as_positive(self.exposure, "exposure")
        if ex > 1.0:
            raise ValueError(f"exposure: expected a fraction of the frame period in (0, 1], "
                             f"got {ex}")
        s(self, "exposure", ex)
        cn = as_array(self.camera_noise, "camera_noise", shape=(3,))
        if np.any(cn < 0):
            raise ValueError(f"camera_noise: expected non-negative values (m), got {cn}")
        s(self, "camera_noise", cn)
        p = as_positive(self.frame_drop_probability, "frame_drop_probability", allow_zero=True)
        if p >= 1.0:
            raise ValueError(f"frame_drop_probability: expected a value in [0, 1), got {p}")
        s(self, "frame_drop_probability", p)
        if self.inner_rate is None:
            auto.add("inner_rate")
            s(self, "inner_rate", default_inner_rate(cam))
        ir = as_positive(self.inner_rate, "inner_rate")
        n_inner = integer_ratio(ir, cam, "inner_rate", "camera_rate")
        s(self, "inner_rate", float(n_inner * cam))
        s(self, "mode", as_choice(self.mode, "mode", {"full", "fast"}))
        if self.bead_block is None:
            auto.add("bead_block")
            s(self, "bead_block", _default_bead_block(n_inner))
        bb = as_int(self.bead_block, "bead_block", minimum=1)
        if bb > n_inner:
            raise ValueError(f"bead_block: expected at most inner_rate/camera_rate "
                             f"({n_inner}) inner steps, got {bb}")
        s(self, "bead_block", bb)
        if self.fast_substeps is None:
            auto.add("fast_substeps")
            divisors = [d for d in range(1, n_inner + 1) if n_inner % d == 0]
            s(self, "fast_substeps", next(
                (d for d in divisors if abs(max(1, round(ex * d)) / d - ex) <= 0.02),
                divisors[-1]))
        fs = as_int(self.fast_substeps, "fast_substeps", minimum=1)
        if n_inner % fs:
            raise ValueError(f"fast_substeps: expected a divisor of inner_rate/camera_rate "
                             f"({n_inner}), got {fs}")
        s(self, "fast_substeps", fs)
        s(self, "temperature", as_positive(self.temperature, "temperature"))
        if self.drag is not None:
            d = as_array(self.drag, "drag", shape=(3,))
            if np.any(d <= 0):
                raise ValueError(f"drag: expected three positive drags (N·s/m), got {d}")
            s(self, "drag", d)
        if not isinstance(self.fluid, Fluid):
            raise TypeError(f"fluid: expected a Fluid, got {type(self.fluid).__name__}")
        if self.height is not None:
            h = as_positive(self.height, "height")
            if h <= self.bead.radius:
                raise ValueError(f"height: expected a centre height above the glass > bead "
                                 f"radius ({self.bead.radius} m), got {h} m")
            s(self, "height", h)
        if not isinstance(self.actuator, Actuator):
            raise TypeError(f"actuator: expected an Actuator, got {type(self.actuator).__name__}")
        if not isinstance(self.bead, Bead):
            raise TypeError(f"bead: expected a Bead, got {type(self.bead).__name__}")
        s(self, "magnetization",
          as_choice(self.magnetization, "magnetization", {"langevin", "linear"}))
        s(self, "amplifier_bandwidth", as_positive(self.amplifier_bandwidth,
                                                   "amplifier_bandwidth"))
        if self.amplifier_limit is None:
            auto.add("amplifier_limit")
            s(self, "amplifier_limit", self.actuator.current_limit)
        s(self, "amplifier_limit", as_positive(self.amplifier_limit, "amplifier_limit"))
        if self.dac_bits is not None:
            s(self, "dac_bits", as_int(self.dac_bits, "dac_bits", minimum=2))
        s(self, "hall_noise", as_positive(self.hall_noise, "hall_noise", allow_zero=True))
        s(self, "hall_offsets", as_array(self.hall_offsets, "hall_offsets", shape=(6,)))
        s(self, "hall_bandwidth", as_positive(self.hall_bandwidth, "hall_bandwidth"))
        s(self, "hall_rise_time", as_positive(self.hall_rise_time, "hall_rise_time"))
        s(self, "measurement_coil_turns",
          as_positive(self.measurement_coil_turns, "measurement_coil_turns"))
        if self.hysteresis is None:
            auto.add("hysteresis")
            s(self, "hysteresis", self.mode == "full")
        if not isinstance(self.hysteresis, (bool, np.bool_)):
            raise TypeError(f"hysteresis: expected a bool, got {type(self.hysteresis).__name__}")
        s(self, "hysteresis", bool(self.hysteresis))
        if self.hysteresis and self.mode == "fast":
            raise ValueError("hysteresis: expected False in mode='fast' (the camera-rate twin "
                             "has no inner loop), got True")
        if self.hysteresis_params is not None and HysteresisParams is not None and \
                not isinstance(self.hysteresis_params, HysteresisParams):
            raise TypeError(f"hysteresis_params: expected HysteresisParams, got "
                            f"{type(self.hysteresis_params).__name__}")
        s(self, "_auto", frozenset(auto))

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
        """A validated copy with some fields changed; derived defaults (inner_rate,
        camera_delay_samples, bead_block, hysteresis, amplifier_limit) are recomputed
        unless given."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self) if f.init}
        if unknown:
            raise ValueError(f"replace: unknown fields {sorted(unknown)}")
        for name in self._auto:
            changes.setdefault(name, None)
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ derived
    @property
    def camera_period(self) -> float:
        """1/camera_rate, s."""
        return 1.0 / self.camera_rate

    @property
    def inner_period(self) -> float:
        """1/inner_rate, s."""
        return 1.0 / self.inner_rate

    @property
    def inner_per_frame(self) -> int:
        """inner_rate / camera_rate (an integer)."""
        return int(round(self.inner_rate / self.camera_rate))

    @property
    def true_drag(self) -> np.ndarray:
        """Base drag (3,) in {m}, N·s/m (``drag`` or from fluid and height)."""
        if self.drag is not None:
            return self.drag.copy()
        return self.fluid.drag(self.bead.radius, self.height)

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict:
        """Plain data (TOML-able; None-valued fields are left out)."""
        out = {}
        for f in dataclasses.fields(self):
            if not f.init or f.name.startswith("_"):
                continue
            if f.name in self._auto:
                continue
            v = getattr(self, f.name)
            if f.name == "drag" and v is None:
                v = "fluid"               # TOML has no null: drag from fluid and height
            if v is None:
                continue
            if f.name == "actuator":
                v = v.to_dict()
            elif f.name == "bead":
                v = dataclasses.asdict(v)
            elif f.name == "fluid":
                v = dataclasses.asdict(v)
            elif f.name == "hysteresis_params":
                v = {k: (x.tolist() if isinstance(x, np.ndarray) else x)
                     for k, x in dataclasses.asdict(v).items()}
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: dict) -> TwinConfig:
        """Build from :meth:`to_dict` output (unknown keys raise ``ValueError``)."""
        if not isinstance(data, dict):
            raise TypeError(f"data: expected a dict, got {type(data).__name__}")
        allowed = {f.name for f in dataclasses.fields(cls) if f.init and not
                   f.name.startswith("_")}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"twin: unknown keys {sorted(unknown)}; expected a subset of "
                             f"{sorted(allowed)}")
        data = dict(data)
        if data.get("drag") == "fluid":
            data["drag"] = None
        if "actuator" in data:
            data["actuator"] = Actuator.from_dict(data["actuator"])
        if "bead" in data:
            data["bead"] = Bead(**data["bead"])
        if "fluid" in data:
            data["fluid"] = Fluid(**data["fluid"])
        if "hysteresis_params" in data:
            if HysteresisParams is None:
                raise ValueError("hysteresis_params: the magnetics module is not available")
            data["hysteresis_params"] = HysteresisParams(**data["hysteresis_params"])
        return cls(**data)

    def save(self, path) -> Path:
        """Write the configuration as TOML (SI units) under a ``[twin]`` table."""
        header = "# magprobe digital-twin configuration (SI units: Hz, s, m, K, N·s/m, A, V)\n"
        return write_table(path, "twin", self.to_dict(), header)

    @classmethod
    def load(cls, path) -> TwinConfig:
        """Read a configuration written by :meth:`save` (missing keys take defaults)."""
        return cls.from_dict(read_table(path, "twin"))
