"""The calibration bundle: everything a truth-blind experiment takes from data.

A :class:`Calibration` holds the drag per camera axis (N·s/m), the loop delay (s),
the force-model variant with its fitted parameters (and standard errors), the Hall
gains (Wb/V) and offsets (V), the remanence as equivalent coil currents (A, when the
current model was fitted on I + I_r), the date, the seed and the source files.  It round-trips
through TOML (``[calibration]`` table) and JSON, and :meth:`Calibration.force_model`
rebuilds the calibrated :class:`~magprobe.force.ForceModel` a controller uses.
"""

from __future__ import annotations

import datetime as _dt
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._validation import as_array, as_choice, as_positive
from ..actuator import Actuator
from ..bead import Bead
from ..force import ForceModel
from ..results import dumps, write_text_atomic

SCHEMA = "magprobe-calibration"
SCHEMA_VERSION = 1


def _now():
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _bead_dict(bead: Bead) -> dict:
    return {"radius": bead.radius, "saturation_moment": bead.saturation_moment,
            "langevin_a": bead.langevin_a, "name": bead.name}


def _drop_none(d):
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_drop_none(v) for v in d]
    return d


@dataclass
class Calibration:
    """Calibrated values of one setup (SI units; camera frame {m}).

    Attributes
    ----------
    drag : ndarray (3,), N·s/m — per camera axis
    loop_delay : float, s — total loop delay τ_D (e.g. from a PSD fit)
    force_model_name : str — a :data:`~magprobe.calibration.forcefit.VARIANTS` name
    params : dict name -> float — fitted parameters (see the variant)
    stderr : dict name -> float — their standard errors
    actuator : Actuator — base actuator of the fit (geometry, rotation, nominal gains)
    bead : Bead — bead of the fit
    flux_matrix : ndarray (6, 6) or None — K̂_I used by the measured/scaled variants
    hall_gains : ndarray (6,), Wb/V — calibrated (Hall variants) or nominal
    hall_offsets : ndarray (6,) or None, V
    error_per_point : float or None, N
    date : str — ISO 8601 (UTC)
    seed : int or None
    sources : list of str — recordings used
    drag_stderr : ndarray (3,) or None, N·s/m; loop_delay_stderr : float or None, s
    notes : str
    remanence_current : ndarray (n_poles,) or None, A
        The remanent flux as equivalent coil currents I_r, when the (current) model was
        fitted on I + I_r: a controller solves the model for u = I + I_r and drives
        I = u − I_r (:meth:`TrapSettings.input_offset
        <magprobe.experiments.settings.TrapSettings.input_offset>`).
    """

    drag: np.ndarray
    loop_delay: float
    force_model_name: str
    params: dict
    stderr: dict = field(default_factory=dict)
    actuator: Actuator = field(default_factory=Actuator.hexapole)
    bead: Bead = field(default_factory=Bead.m450)
    flux_matrix: np.ndarray | None = None
    hall_gains: np.ndarray | None = None
    hall_offsets: np.ndarray | None = None
    error_per_point: float | None = None
    date: str = field(default_factory=_now)
    seed: int | None = None
    sources: list = field(default_factory=list)
    drag_stderr: np.ndarray | None = None
    loop_delay_stderr: float | None = None
    notes: str = ""
    remanence_current: np.ndarray | None = None

    def __post_init__(self):
        from .forcefit import VARIANTS
        g = as_array(self.drag, "drag")
        if g.shape not in ((), (3,)) or np.any(g <= 0):
            raise ValueError(f"drag: expected a positive scalar or 3 positive values (N·s/m), "
                             f"got {g}")
        self.drag = np.broadcast_to(g, (3,)).astype(float).copy()
        self.loop_delay = as_positive(self.loop_delay, "loop_delay", allow_zero=True)
        as_choice(self.force_model_name, "force_model_name", set(VARIANTS))
        if not isinstance(self.params, dict):
            raise TypeError(f"params: expected a dict name -> value, got "
                            f"{type(self.params).__name__}")
        self.params = {str(k): float(v) for k, v in self.params.items()}
        self.stderr = {str(k): float(v) for k, v in self.stderr.items()}
        if not isinstance(self.actuator, Actuator):
            raise TypeError(f"actuator: expected an Actuator, got {type(self.actuator).__name__}")
        if not isinstance(self.bead, Bead):
            raise TypeError(f"bead: expected a Bead, got {type(self.bead).__name__}")
        if self.flux_matrix is not None:
            self.flux_matrix = as_array(self.flux_matrix, "flux_matrix", shape=(6, 6))
        if self.hall_gains is None:
            self.hall_gains = self.force_model().actuator.hall_gains.copy()
        self.hall_gains = as_array(self.hall_gains, "hall_gains", shape=(6,))
        if self.hall_offsets is not None:
            self.hall_offsets = as_array(self.hall_offsets, "hall_offsets", shape=(6,))
        if self.drag_stderr is not None:
            self.drag_stderr = np.broadcast_to(as_array(self.drag_stderr, "drag_stderr"),
                                               (3,)).astype(float).copy()
        if self.remanence_current is not None:
            self.remanence_current = as_array(self.remanence_current, "remanence_current",
                                              shape=(self.actuator.n_poles,))
            if self.inputs != "current":
                raise ValueError(f"remanence_current: only for a current model, got the "
                                 f"{self.force_model_name!r} model")
        self.sources = [str(s) for s in self.sources]

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_fit(cls, fit, *, psd=None, drag=None, loop_delay=None, seed=None, sources=(),
                 **kwargs):
        """Bundle a :class:`~magprobe.calibration.forcefit.ForceModelFit`.

        Parameters
        ----------
        fit : ForceModelFit
        psd : PSDFit, optional
            A position-PSD fit of the trapped bead (three camera axes): gives the drag
            per axis and the loop delay (mean over the axes) with their standard errors
            unless ``drag`` / ``loop_delay`` are given.
        drag : array (3,), N·s/m, optional
            Default: from ``psd``, else the drag the fit used.
        loop_delay : float, s, optional
            Default: from ``psd``, else 0.
        seed : int, optional
        sources : sequence of str
        **kwargs
            Other fields (drag_stderr, loop_delay_stderr, notes, hall_offsets,
            remanence_current).
        """
        from .forcefit import ForceModelFit
        if not isinstance(fit, ForceModelFit):
            raise TypeError(f"fit: expected a ForceModelFit, got {type(fit).__name__}")
        if psd is not None:
            for name in ("drag", "delay"):
                if not hasattr(psd, name):
                    raise TypeError(f"psd: expected a PSDFit (no attribute {name!r}), got "
                                    f"{type(psd).__name__}")
            if drag is None:
                drag = np.broadcast_to(np.asarray(psd.drag.value, float), (3,))
                kwargs.setdefault("drag_stderr",
                                  np.broadcast_to(np.asarray(psd.drag.stderr, float), (3,)))
            if loop_delay is None:
                d = np.atleast_1d(np.asarray(psd.delay.value, float))
                e = np.atleast_1d(np.asarray(psd.delay.stderr, float))
                loop_delay = float(np.mean(d))
                kwargs.setdefault("loop_delay_stderr", float(np.sqrt(np.sum(e**2)) / e.size))
        loop_delay = 0.0 if loop_delay is None else loop_delay
        base = fit.base
        fm = base.get("flux_matrix")
        kwargs.setdefault("hall_offsets", base.get("hall_offsets"))
        return cls(drag=fit.drag if drag is None else drag, loop_delay=loop_delay,
                   force_model_name=fit.variant,
                   params={k: float(q.value) for k, q in fit.params.items()},
                   stderr={k: float(q.stderr) for k, q in fit.params.items()},
                   actuator=Actuator.from_dict(base["actuator"]),
                   bead=Bead(**base["bead"]), flux_matrix=None if fm is None else fm,
                   hall_gains=fit.model.actuator.hall_gains.copy(),
                   error_per_point=fit.error_per_point, seed=seed, sources=list(sources),
                   **kwargs)

    # ------------------------------------------------------------------ use
    def force_model(self) -> ForceModel:
        """The calibrated ForceModel (frame "measurement", the variant's inputs)."""
        from .forcefit import make_variant
        n_bias = sum(k.startswith(("b[", "bt[")) for k in self.params)
        biased = self.force_model_name in ("current-parametric", "hall", "hall-langevin")
        mode = ("full" if n_bias == 18 else "transverse" if n_bias else "none") if biased \
            else None
        var = make_variant(self.force_model_name, self.actuator, self.bead,
                           flux_matrix=self.flux_matrix, fit_bias=mode)
        missing = [n for n in var.names if n not in self.params]
        extra = [n for n in self.params if n not in var.names]
        if missing or extra:
            raise ValueError(f"params: the {self.force_model_name!r} model expects "
                             f"{list(var.names)}; missing {missing}, unexpected {extra}")
        return var.model(np.array([self.params[n] for n in var.names]))

    @property
    def inputs(self) -> str:
        """"current" or "hall": what the calibrated model takes."""
        return "hall" if self.force_model_name.startswith("hall") else "current"

    def report(self) -> str:
        lines = [f"Calibration ({self.date}, seed {self.seed}): model "
                 f"{self.force_model_name!r}",
                 f"  drag (x, y, z): {', '.join(f'{g:.4g}' for g in self.drag)} N·s/m",
                 f"  loop delay: {self.loop_delay * 1e3:.4g} ms"]
        if self.error_per_point is not None:
            lines.append(f"  error per point: {self.error_per_point * 1e12:.4g} pN")
        shown = {k: v for k, v in self.params.items() if not k.startswith(("b[", "bt["))}
        for k, v in shown.items():
            e = self.stderr.get(k, float("nan"))
            lines.append(f"  {k:10s} = {v:.6g} ± {e:.3g}")
        if self.remanence_current is not None:
            lines.append("  remanence as currents: "
                         f"{', '.join(f'{i:.4g}' for i in self.remanence_current)} A")
        lines.append(f"  Hall gains: {', '.join(f'{d:.4g}' for d in self.hall_gains)} Wb/V")
        if self.sources:
            lines.append(f"  sources: {', '.join(self.sources)}")
        return "\n".join(lines)

    def __str__(self):
        return self.report()

    # ------------------------------------------------------------------ serialization
    def to_dict(self) -> dict:
        """Plain data (SI; lists of floats); None fields are left out."""
        d = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
             "force_model": self.force_model_name, "date": self.date, "seed": self.seed,
             "sources": list(self.sources), "notes": self.notes,
             "drag": self.drag.tolist(),
             "drag_stderr": None if self.drag_stderr is None else self.drag_stderr.tolist(),
             "loop_delay": self.loop_delay, "loop_delay_stderr": self.loop_delay_stderr,
             "error_per_point": self.error_per_point,
             "hall_gains": self.hall_gains.tolist(),
             "hall_offsets": None if self.hall_offsets is None else self.hall_offsets.tolist(),
             "params": dict(self.params), "stderr": dict(self.stderr),
             "flux_matrix": None if self.flux_matrix is None else self.flux_matrix.tolist(),
             "remanence_current": None if self.remanence_current is None
             else self.remanence_current.tolist(),
             "actuator": self.actuator.to_dict(), "bead": _bead_dict(self.bead)}
        return _drop_none(json.loads(dumps(d)))

    @classmethod
    def from_dict(cls, d) -> Calibration:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        if not isinstance(d, dict):
            raise TypeError(f"d: expected a dict, got {type(d).__name__}")
        d = dict(d)
        schema = d.pop("schema", SCHEMA)
        if schema != SCHEMA:
            raise ValueError(f"schema: expected {SCHEMA!r}, got {schema!r}")
        d.pop("schema_version", None)
        known = {"force_model", "date", "seed", "sources", "notes", "drag", "drag_stderr",
                 "loop_delay", "loop_delay_stderr", "error_per_point", "hall_gains",
                 "hall_offsets", "params", "stderr", "flux_matrix", "actuator", "bead",
                 "remanence_current"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"calibration: unknown keys {sorted(unknown)}; expected a subset "
                             f"of {sorted(known)}")
        for k in ("force_model", "drag", "loop_delay", "params"):
            if k not in d:
                raise ValueError(f"calibration: missing key {k!r}")
        act = Actuator.from_dict(d.pop("actuator")) if "actuator" in d else Actuator.hexapole()
        bead = Bead(**d.pop("bead")) if "bead" in d else Bead.m450()
        return cls(force_model_name=d.pop("force_model"), actuator=act, bead=bead, **d)

    def to_json(self, path=None) -> str:
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            write_text_atomic(path, text)
        return text

    def save(self, path) -> Path:
        """Write TOML (``.toml``) or JSON (``.json``), atomically."""
        import tomli_w
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".json":
            write_text_atomic(path, self.to_json())
        elif suffix == ".toml":
            header = ("# magprobe calibration (SI: drag N·s/m, loop_delay s, hall_gains Wb/V,\n"
                      "# hall_offsets V, remanence_current A, error_per_point N; params as\n"
                      "# named by the model)\n")
            write_text_atomic(path, header + tomli_w.dumps({"calibration": self.to_dict()}))
        else:
            raise ValueError(f"path: expected a .toml or .json file name, got {str(path)!r}")
        return path

    @classmethod
    def load(cls, path) -> Calibration:
        """Read a calibration written by :meth:`save` (TOML or JSON)."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"path: expected an existing calibration file, got {str(path)!r}")
        text = path.read_text(encoding="utf-8")
        try:
            if path.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                data = tomllib.loads(text)
                data = data.get("calibration", data)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"path: {path} is not valid {path.suffix[1:].upper()} "
                             f"({exc})") from exc
        return cls.from_dict(data)


__all__ = ["Calibration"]
