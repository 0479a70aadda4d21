"""Pole magnetics of the twin: coupled poles, rate-dependent hysteresis, degauss (any n).

docs/physics.md §3 and §9; Long 2016, Ch. 2 (Hopkinson's law, the flux distribution
matrix) and Ch. 4.3–4.5 (hysteresis, remanence, the Hall inner loop).  The linear
(nominal) model is Hopkinson's law
Φ_lin = T_I I with T_I = (N_c/ℜ_a) K_I (``Actuator.current_to_flux``).  Soft iron adds
hysteresis, remanence and an eddy-current lag; the twin models each pole as

    x_i   = (T_I I)_i                                   linear flux of pole i, Wb
    τ ẋe_i = x_i − xe_i                                 eddy-current lag (first order)
    h_i   = xe_i / Φ_fs,i                               normalised field (1 at full scale)
    Φ_i   = (1 − w_i) xe_i + w_i Φ_sat,i P_i(h_i)       pole flux, Wb

where Φ_fs,i = (N_c/ℜ_a) |K_I[i, i]| I_lim is the full-scale flux of pole i (its own
coil at the current limit I_lim, 3 A), Φ_sat,i = ``saturation`` · Φ_fs,i, and P_i is a
scalar Preisach operator with values in [−1, 1].  The yoke coupling enters through
T_I (the mmf of every coil reaches every pole), the hysteresis per pole.

Preisach operator
-----------------
The hysteron density on the half plane α ≥ β (up/down switching fields) is

    μ(α, β) = f(α) f(−β) + f(β) f(−α),

f a normalised switching-field density centred on the coercive field h_c with width σ
(logistic, the default, Gaussian or Lorentzian).  Its Everett function is analytic,

    E(α, β) = [F(α) − F(β)] [F(−β) − F(−α)],      F = ∫ f (a CDF),

so one step costs two evaluations of F plus a few multiplications.  The state is the
usual staircase of dominant reversal points (a bounded stack per pole, ``stack_depth``);
a monotone input that passes a previous extremum wipes out the closed minor loop
(return-point memory).  With the stack bottom at negative saturation, the up-switched
measure S₊ is accumulated per reversal point and P = 2 S₊ − 1.  μ is symmetric under
(α, β) → (−β, −α), so the ideally demagnetised state has P = 0; :meth:`PoleMagnetics.reset`
builds it as a fine alternating staircase (an ideal degauss).  If the stack is full
when a new reversal arrives, one stored reversal pair is forgotten (the one whose
Preisach-plane rectangle is smallest); the output stays continuous and exact, and
differs from a deep stack only while a later input re-enters that forgotten loop.

Defaults (see :class:`HysteresisParams`) give a remanent flux of 3.2–3.3 % of full
scale after a full-scale (±3 A, 10 Hz) loop of a pole's own coil (the ring neighbours
keep −2 %), a coercive current of ≈ 0.08 A at 10 Hz (0.13 A at 100 Hz: eddy lag),
a largest deviation from the linear model of ≈ 4.8 % of full scale on the major loop
(the seed saw biased current→Hall curves and a steady trapping offset, §4.4.1), and
an eddy lag of 30 µs.

Compiled interface (used by the plant's numba loop)
---------------------------------------------------
``PoleMagnetics.pack()`` returns ``(mstate, mparams)``, flat float64 arrays, and
``magnetics_step(mstate, mparams, currents, dt, out_flux)`` advances ``mstate`` in place
by ``dt`` seconds for coil currents held over the step (zero-order hold; the eddy
filter is integrated exactly) and writes the n pole fluxes at the end of the step.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numba
import numpy as np

from .._validation import as_array, as_choice, as_int, as_positive

__all__ = [
    "HysteresisParams",
    "PoleMagnetics",
    "HysteresisLoop",
    "magnetics_step",
    "degauss_waveform",
    "hysteresis_loop",
]

#: Layout version written into slot 0 of both packed arrays.
_LAYOUT = 2.0
# mparams: a header, one block of _PP parameters per pole, then T_I (n², row-major, Wb/A)
_P_MODE, _P_DIST, _P_TAU, _P_DEPTH, _P_N = 1, 2, 3, 4, 5
_P_POLE = 8                   # start of the per-pole blocks
_PP = 8                       # parameters per pole, at these offsets in its block:
_Q_FS = 0                     # Φ_fs, Wb
_Q_INVFS = 1                  # 1/Φ_fs, 1/Wb
_Q_SAT = 2                    # Φ_sat, Wb
_Q_W = 3                      # weight w
_Q_HC = 4                     # coercive field h_c, normalised
_Q_SIG = 5                    # switching width σ, normalised
_Q_LINV = 6                   # logistic: 1/s, s = σ√3/π
_Q_LEXP = 7                   # logistic: exp(h_c/s)
_PER_POLE_FIELDS = {"full_scale": _Q_FS, "inv_full_scale": _Q_INVFS, "saturation": _Q_SAT,
                    "weight": _Q_W, "coercive_field": _Q_HC, "switching_width": _Q_SIG,
                    "logistic_inv_scale": _Q_LINV, "logistic_exp": _Q_LEXP}
# mstate: a header, one block per pole (see _pole_block), then 3n scratch slots
_S_DEPTH, _S_OVERFLOW, _S_STEPS, _S_DT, _S_DECAY = 1, 2, 3, 4, 5
_S_POLES = 8
_B_N, _B_DIR, _B_U, _B_FU, _B_GU, _B_XE = 0, 1, 2, 3, 4, 5
_B_STACK = 8                  # then r[D], F(r)[D], F(−r)[D], S₊[D]
_BOTTOM = -1.0e300            # stack bottom: negative saturation
_DIST_CODES = {"lorentzian": 0.0, "gaussian": 1.0, "logistic": 2.0}
#: Steps of the alternating staircase that :meth:`PoleMagnetics.reset` builds.
_DEMAG_STEPS = 24
_PER_POLE = ("weight", "coercive_field", "switching_width")


@numba.njit(cache=True)
def _pole_block(depth):
    return _B_STACK + 4 * depth


@numba.njit(cache=True, inline="always")
def _t_offset(n):
    """Offset of T_I in mparams for n poles."""
    return _P_POLE + _PP * n


def _param_size(n: int) -> int:
    return _P_POLE + _PP * n + n * n


def _state_size(n: int, depth: int) -> int:
    return _S_POLES + n * _B_STACK + 4 * n * depth + 3 * n


# ====================================================================== parameters
@dataclass(frozen=True)
class HysteresisParams:
    """Parameters of the pole hysteresis (plain fields, TOML-friendly, validated).

    Fields given "per pole" accept one float for all poles or a sequence of one value
    per pole (its length is checked against the actuator by :class:`PoleMagnetics`).
    Fields in "full-scale units" are fractions of the full-scale flux of the pole
    (its own coil at the actuator's current limit).

    Parameters
    ----------
    weight : float or sequence of n, default 0.06
        Fraction w of the pole flux carried by the hysteretic channel, in [0, 1]
        (w = 0: linear model with the eddy lag only).
    coercive_field : float or sequence of n, default 0.05
        Centre h_c of the switching-field density, full-scale units (≥ 0).
    switching_width : float or sequence of n, default 0.2
        Width σ of the switching-field density (Lorentzian half width or Gaussian
        standard deviation), full-scale units (> 0).
    saturation : float, default 1.0
        Saturation flux of the hysteretic channel Φ_sat / Φ_fs (> 0).  With the
        defaults the major loop's tips sit on the linear full-scale flux (to 1e-4).
    distribution : {"logistic", "gaussian", "lorentzian"}, default "logistic"
        Shape of the switching-field density f (σ is its standard deviation for
        "logistic" and "gaussian", its half width for "lorentzian").  The logistic
        density (exponential tails, F = 1/(1 + e^(−(x−h_c)/s)), s = σ√3/π) costs one
        exp per pole-step and behaves like the Gaussian; the Lorentzian's heavy tails
        saturate slowly (tips ~3 % below linear) and degauss less completely.
    eddy_time_constant : float, default 30e-6
        Time constant τ of the first-order eddy-current lag on the field, s (≥ 0;
        0 disables the lag).
    stack_depth : int, default 128
        Maximum number of reversal points kept per pole (≥ 2·24 + 8 = 56; the
        demagnetised start state uses 49).
    degauss_residual : float, default 1.0
        Incomplete degauss, in [0, 1]: the degauss ends with one half-sine pulse of
        this fraction of its amplitude in the degauss pattern, leaving the remanence
        of that excursion (measured with the defaults: 1 leaves 3.6–4.2 % of full
        scale in every pole, 0.33 leaves 1.6–2.9 %; 0: the ideal degauss, < 0.1 %).
        The default leaves a seed-like remanence: ≈ 0.3 pN on the bead at the centre
        with no current (measured, measured K_I), which a current-based model cannot
        represent; the Hall sensors see it (offsets from two opposite degausses,
        :func:`magprobe.experiments.hall.symmetric_hall_offsets`).
        Long 2016 §4.5.2 (Fig. 4.25: the flux does not start from zero "due to
        remnant magnetization")
        and §4.4.1 (Fig. 4.5: most current→Hall curves biased during trapping).

    Notes
    -----
    Measured with the defaults, the measured K_I and a ±3 A 10 Hz loop of one pole's
    own coil: remanent flux 3.2–3.3 % of full scale, coercive current ≈ 0.08 A, largest
    deviation from the linear model 4.8 % of full scale; incremental gain on 0.5 A
    steps 0.94–1.09 of the linear gain.  The ideal degauss (``degauss_residual=0``)
    leaves < 0.1 % of the remanence; the default one 3.6–4.2 % of full scale.
    """

    weight: float | tuple = 0.06
    coercive_field: float | tuple = 0.05
    switching_width: float | tuple = 0.2
    saturation: float = 1.0
    distribution: str = "logistic"
    eddy_time_constant: float = 30e-6
    stack_depth: int = 128
    degauss_residual: float = 1.0

    def __post_init__(self):
        for name in _PER_POLE:
            value = getattr(self, name)
            arr = as_array(value, name)
            if arr.ndim == 0:
                stored = float(arr)
            elif arr.ndim == 1 and arr.size >= 1:
                stored = tuple(float(v) for v in arr)
            else:
                raise ValueError(f"{name}: expected a float or one value per pole, "
                                 f"got shape {arr.shape}")
            if name == "weight" and (np.any(arr < 0) or np.any(arr > 1)):
                raise ValueError(f"weight: expected values in [0, 1], got {value}")
            if name == "coercive_field" and np.any(arr < 0):
                raise ValueError(f"coercive_field: expected values >= 0, got {value}")
            if name == "switching_width" and np.any(arr <= 0):
                raise ValueError(f"switching_width: expected values > 0, got {value}")
            object.__setattr__(self, name, stored)
        object.__setattr__(self, "saturation", as_positive(self.saturation, "saturation"))
        as_choice(self.distribution, "distribution", _DIST_CODES)
        object.__setattr__(self, "eddy_time_constant",
                           as_positive(self.eddy_time_constant, "eddy_time_constant",
                                       allow_zero=True))
        depth = as_int(self.stack_depth, "stack_depth", minimum=2 * _DEMAG_STEPS + 8)
        object.__setattr__(self, "stack_depth", depth)
        res = as_positive(self.degauss_residual, "degauss_residual", allow_zero=True)
        if res > 1.0:
            raise ValueError(f"degauss_residual: expected a value in [0, 1], got {res}")
        object.__setattr__(self, "degauss_residual", res)

    def per_pole(self, name: str, n_poles: int = 6) -> np.ndarray:
        """The (n_poles,) array of a per-pole field (``weight``, ``coercive_field``,
        ``switching_width``)."""
        if name not in _PER_POLE:
            raise ValueError(f"name: expected one of {list(_PER_POLE)}, got {name!r}")
        value = np.asarray(getattr(self, name), dtype=float)
        if value.ndim == 1 and value.size != n_poles:
            raise ValueError(f"{name}: expected a float or {n_poles} values (one per pole), "
                             f"got {value.size}")
        return np.broadcast_to(value, (n_poles,)).copy()

    @property
    def is_linear(self) -> bool:
        """True when the model reduces exactly to Φ = T_I I (w = 0 and τ = 0)."""
        return bool(np.all(np.asarray(self.weight) == 0) and self.eddy_time_constant == 0)

    def replace(self, **changes) -> HysteresisParams:
        """A copy with some fields changed (validated again)."""
        data = self.to_dict()
        unknown = set(changes) - set(data)
        if unknown:
            raise ValueError(f"hysteresis: unknown fields {sorted(unknown)}; expected a subset "
                             f"of {sorted(data)}")
        data.update(changes)
        return HysteresisParams(**data)

    def to_dict(self) -> dict:
        """Plain data (floats, lists, str, int) for TOML."""
        out = asdict(self)
        for name in _PER_POLE:
            if isinstance(out[name], tuple):
                out[name] = list(out[name])
        return out

    @classmethod
    def from_dict(cls, data: dict) -> HysteresisParams:
        """Build from :meth:`to_dict` output; unknown keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise TypeError(f"data: expected a dict, got {type(data).__name__}")
        allowed = {f.name for f in fields(cls)}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"hysteresis: unknown keys {sorted(unknown)}; expected a subset "
                             f"of {sorted(allowed)}")
        return cls(**data)


# ====================================================================== compiled core
@numba.njit(cache=True, inline="always")
def _cdf_pair(v, mparams, i, dist):
    """(F(v), F(−v)) of pole i's switching-field CDF (centre h_c, width σ; dimensionless)."""
    o = _P_POLE + _PP * i
    if dist == 2.0:
        # logistic with standard deviation σ: one exp serves both values
        z = min(max(v * mparams[o + _Q_LINV], -700.0), 700.0)   # e finite and > 0
        e = math.exp(z)
        c = mparams[o + _Q_LEXP]
        return e / (e + c), 1.0 / (1.0 + c * e)
    hc = mparams[o + _Q_HC]
    sig = mparams[o + _Q_SIG]
    if dist == 0.0:
        return (0.5 + math.atan((v - hc) / sig) * 0.3183098861837907,
                0.5 + math.atan((-v - hc) / sig) * 0.3183098861837907)
    return (0.5 * math.erfc((hc - v) / sig * 0.7071067811865476),
            0.5 * math.erfc((hc + v) / sig * 0.7071067811865476))


@numba.njit(cache=True)
def _forget_pair(ms, r0, depth, n):
    """Forget one stored reversal pair (r_j, r_j+1), 1 ≤ j ≤ n−3; return the new n.

    Forgetting the pair can only matter while a later input re-enters the rectangle
    [r_j−1, r_j+1] × [r_j, r_j+2] of the Preisach plane; the pair whose rectangle is
    smallest is chosen.  The cumulative S₊ of the other points are exact and kept, so
    the output stays continuous, and it is exact again once the input passes the
    forgotten loop's outer extremum.
    """
    best = 1
    area = math.inf
    for j in range(1, n - 2):
        a = abs(ms[r0 + j + 1] - ms[r0 + j - 1]) * abs(ms[r0 + j + 2] - ms[r0 + j])
        if a < area:
            area = a
            best = j
    for q in range(4):
        base = r0 + q * depth
        for j in range(best, n - 2):
            ms[base + j] = ms[base + j + 2]
    return n - 2


@numba.njit(cache=True, inline="always")
def _preisach_update(ms, b, depth, v, fv, gv):
    """Move the pole in block ``b`` of ``ms`` to normalised input ``v``; return P(v) ∈ [−1, 1].

    ``fv, gv`` are F(v) and F(−v) (from :func:`_cdf_pair`)."""
    n = int(ms[b + _B_N])
    d = ms[b + _B_DIR]
    r0 = b + _B_STACK
    f0 = r0 + depth
    g0 = f0 + depth
    s0 = g0 + depth
    u = ms[b + _B_U]
    if v != u:
        if (d > 0.0 and v < u) or (d < 0.0 and v > u):
            # reversal at u: push it (if the stack is full, forget one stored minor loop)
            if n >= depth:
                n = _forget_pair(ms, r0, depth, n)
                ms[_S_OVERFLOW] += 1.0
            k = n - 1
            fu = ms[b + _B_FU]
            gu = ms[b + _B_GU]
            ms[r0 + n] = u
            ms[f0 + n] = fu
            ms[g0 + n] = gu
            ms[s0 + n] = ms[s0 + k] + d * (fu - ms[f0 + k]) * (ms[g0 + k] - gu)
            n += 1
            d = -d
        # wipe-out: passing the previous extremum of the same kind closes a minor loop
        if d > 0.0:
            while n >= 3 and v >= ms[r0 + n - 2]:
                n -= 2
        else:
            while n >= 3 and v <= ms[r0 + n - 2]:
                n -= 2
        ms[b + _B_N] = n
        ms[b + _B_DIR] = d
        ms[b + _B_U] = v
        ms[b + _B_FU] = fv
        ms[b + _B_GU] = gv
    k = n - 1
    splus = ms[s0 + k] + d * (ms[b + _B_FU] - ms[f0 + k]) * (ms[g0 + k] - ms[b + _B_GU])
    return 2.0 * splus - 1.0


@numba.njit(cache=True)
def _linear_flux(mparams, currents, out_flux):
    n = currents.shape[0]
    o = _t_offset(n)
    t = mparams[o:o + n * n].reshape((n, n))
    np.dot(t, currents, out_flux)


@numba.njit(cache=True)
def magnetics_step(mstate, mparams, currents, dt, out_flux):
    """Advance the pole magnetics by ``dt`` and write the n pole fluxes.

    Parameters
    ----------
    mstate : ndarray, float64 (state size,)
        Packed state from :meth:`PoleMagnetics.pack`; updated in place.
    mparams : ndarray, float64 (params size,)
        Packed parameters from :meth:`PoleMagnetics.pack`; read only.
    currents : ndarray, float64 (n,)
        Coil currents held over the step, A.
    dt : float
        Step length, s (> 0; not checked here).
    out_flux : ndarray, float64 (n,)
        Receives the pole fluxes Φ at the end of the step, Wb.

    Notes
    -----
    In linear mode (``enabled=False`` or zero weight and zero eddy time constant) the
    result is ``actuator.current_to_flux @ currents`` bit for bit (same BLAS call).
    """
    mstate[_S_STEPS] += 1.0
    if mparams[_P_MODE] == 0.0:
        _linear_flux(mparams, currents, out_flux)
        return
    depth = int(mparams[_P_DEPTH])
    tau = mparams[_P_TAU]
    if dt != mstate[_S_DT]:              # cache exp(−dt/τ) for repeated step lengths
        mstate[_S_DT] = dt
        mstate[_S_DECAY] = math.exp(-dt / tau) if tau > 0.0 else 0.0
    a = mstate[_S_DECAY]
    dist = mparams[_P_DIST]
    block = _pole_block(depth)
    n = currents.shape[0]
    sc = _S_POLES + n * block
    ot = _t_offset(n)
    # three passes over the poles, so that the n special-function evaluations
    # pipeline instead of forming one long dependency chain
    for i in range(n):
        o = ot + n * i
        x = 0.0
        for j in range(n):
            x += mparams[o + j] * currents[j]
        b = _S_POLES + i * block
        xe = x + (mstate[b + _B_XE] - x) * a if tau > 0.0 else x
        mstate[b + _B_XE] = xe
        mstate[sc + i] = xe * mparams[_P_POLE + _PP * i + _Q_INVFS]
    for i in range(n):
        fv, gv = _cdf_pair(mstate[sc + i], mparams, i, dist)
        mstate[sc + n + i] = fv
        mstate[sc + 2 * n + i] = gv
    for i in range(n):
        b = _S_POLES + i * block
        p = _preisach_update(mstate, b, depth, mstate[sc + i], mstate[sc + n + i],
                             mstate[sc + 2 * n + i])
        o = _P_POLE + _PP * i
        w = mparams[o + _Q_W]
        out_flux[i] = (1.0 - w) * mstate[b + _B_XE] + w * mparams[o + _Q_SAT] * p


@numba.njit(cache=True)
def _simulate(mstate, mparams, currents, dt, out):
    n = currents.shape[1]
    buf = np.empty(n)
    cur = np.empty(n)
    for k in range(currents.shape[0]):
        for j in range(n):
            cur[j] = currents[k, j]
        magnetics_step(mstate, mparams, cur, dt, buf)
        for j in range(n):
            out[k, j] = buf[j]


@numba.njit(cache=True)
def _set_inputs(mstate, mparams, h_sequence):
    """Drive every pole's Preisach operator through ``h_sequence`` (normalised), no lag."""
    depth = int(mparams[_P_DEPTH])
    dist = mparams[_P_DIST]
    block = _pole_block(depth)
    for i in range(int(mparams[_P_N])):
        b = _S_POLES + i * block
        for v in h_sequence:
            fv, gv = _cdf_pair(v, mparams, i, dist)
            _preisach_update(mstate, b, depth, v, fv, gv)


# ====================================================================== Python layer
class PoleMagnetics:
    """Hysteretic, coupled pole magnetics of an actuator (state + packed arrays).

    Parameters
    ----------
    actuator : Actuator
        The (true) actuator: its ``current_to_flux`` T_I (Wb/A), ``flux_matrix`` and
        ``current_limit`` (A, the full scale) are used.
    params : HysteresisParams, optional
        Hysteresis parameters (defaults documented there).
    enabled : bool
        False: Φ = T_I I exactly, no state.

    Notes
    -----
    :meth:`pack` returns the live arrays: the plant advances them in place with
    :func:`magnetics_step` and :meth:`simulate` uses the same state.
    """

    def __init__(self, actuator, params: HysteresisParams | None = None, enabled: bool = True):
        from ..actuator import Actuator
        if not isinstance(actuator, Actuator):
            raise TypeError(f"actuator: expected an Actuator, got {type(actuator).__name__}")
        if params is None:
            params = HysteresisParams()
        if not isinstance(params, HysteresisParams):
            raise TypeError(f"params: expected HysteresisParams, got {type(params).__name__}")
        if not isinstance(enabled, (bool, np.bool_)):
            raise TypeError(f"enabled: expected a bool, got {type(enabled).__name__}")
        diag = np.abs(np.diag(actuator.flux_matrix))
        if np.any(diag <= 0):
            raise ValueError("actuator: expected a flux matrix with a non-zero diagonal "
                             f"(the full-scale flux of each pole), got diagonal {diag}")
        self.actuator = actuator
        self.params = params
        self.enabled = bool(enabled)
        depth = params.stack_depth
        n = diag.size
        self.n_poles = n
        full_scale = actuator.mmf_gain * diag * actuator.current_limit
        mp = np.zeros(_param_size(n))
        mp[0] = _LAYOUT
        mp[_P_MODE] = 1.0 if (self.enabled and not params.is_linear) else 0.0
        mp[_P_DIST] = _DIST_CODES[params.distribution]
        mp[_P_TAU] = params.eddy_time_constant
        mp[_P_DEPTH] = depth
        mp[_P_N] = n
        ot = _t_offset(n)
        mp[ot:ot + n * n] = np.ascontiguousarray(actuator.current_to_flux).ravel()
        poles = mp[_P_POLE:ot].reshape(n, _PP)          # a view: one row per pole
        sig = params.per_pole("switching_width", n)
        hc = params.per_pole("coercive_field", n)
        scale = sig * np.sqrt(3.0) / np.pi
        poles[:, _Q_FS] = full_scale
        poles[:, _Q_INVFS] = 1.0 / full_scale
        poles[:, _Q_SAT] = params.saturation * full_scale
        poles[:, _Q_W] = params.per_pole("weight", n)
        poles[:, _Q_HC] = hc
        poles[:, _Q_SIG] = sig
        poles[:, _Q_LINV] = 1.0 / scale
        poles[:, _Q_LEXP] = np.exp(hc / scale)
        self._mparams = mp
        self._mstate = np.zeros(_state_size(n, depth))
        self.reset()

    def _pole_params(self, name: str) -> np.ndarray:
        """One per-pole parameter (see ``_PER_POLE_FIELDS``) as an (n,) copy."""
        ot = _t_offset(self.n_poles)
        return self._mparams[_P_POLE:ot].reshape(self.n_poles, _PP)[:, _PER_POLE_FIELDS[name]]

    # ------------------------------------------------------------------ state
    @property
    def full_scale_flux(self) -> np.ndarray:
        """Φ_fs,i = (N_c/ℜ_a)|K_I[i,i]| I_lim, (n,), Wb."""
        return self._pole_params("full_scale").copy()

    @property
    def linear(self) -> bool:
        """True when :func:`magnetics_step` reduces to Φ = T_I I."""
        return self._mparams[_P_MODE] == 0.0

    def pack(self) -> tuple[np.ndarray, np.ndarray]:
        """The live packed ``(mstate, mparams)`` float64 1-D arrays for :func:`magnetics_step`."""
        return self._mstate, self._mparams

    def reset(self) -> None:
        """Return to the ideally demagnetised state (zero field, P ≈ 0, no eddy field).

        The demagnetised staircase is built by an alternating input decaying linearly
        from beyond the switching region to zero in 24 steps, quadratically finer near
        zero (an ideal degauss).
        """
        ms = self._mstate
        ms[:] = 0.0
        depth = self.params.stack_depth
        ms[0] = _LAYOUT
        ms[_S_DEPTH] = depth
        block = _pole_block(depth)
        for i in range(self.n_poles):
            b = _S_POLES + i * block
            ms[b + _B_N] = 1.0
            ms[b + _B_DIR] = 1.0
            ms[b + _B_U] = _BOTTOM
            ms[b + _B_FU] = 0.0
            ms[b + _B_GU] = 1.0
            ms[b + _B_STACK] = _BOTTOM               # r[0]
            ms[b + _B_STACK + depth] = 0.0           # F(r0)
            ms[b + _B_STACK + 2 * depth] = 1.0       # F(−r0)
            ms[b + _B_STACK + 3 * depth] = 0.0       # S₊(r0)
        hc = self.params.per_pole("coercive_field", self.n_poles)
        sig = self.params.per_pole("switching_width", self.n_poles)
        span = float(np.max(hc + 8.0 * sig))
        # every extremum smaller than the one before (a zig-zag about α = −β)
        amps = span * (1.0 - np.arange(2 * _DEMAG_STEPS) / (2 * _DEMAG_STEPS)) ** 2
        seq = np.empty(2 * _DEMAG_STEPS + 1)
        seq[:-1] = amps * np.where(np.arange(2 * _DEMAG_STEPS) % 2 == 0, 1.0, -1.0)
        seq[-1] = 0.0
        _set_inputs(ms, self._mparams, seq)
        ms[_S_OVERFLOW] = 0.0
        ms[_S_STEPS] = 0.0

    @property
    def stack_sizes(self) -> np.ndarray:
        """Number of reversal points held per pole, (n,) int."""
        block = _pole_block(self.params.stack_depth)
        return np.array([int(self._mstate[_S_POLES + i * block + _B_N])
                         for i in range(self.n_poles)])

    @property
    def overflows(self) -> int:
        """How many times a full stack forgot a stored minor loop."""
        return int(self._mstate[_S_OVERFLOW])

    def flux(self) -> np.ndarray:
        """The pole fluxes (n,) Wb for the present state at the present (lagged) field."""
        if self.linear:
            raise ValueError("flux: the linear model has no state; use simulate(currents, dt)")
        n = self.n_poles
        out = np.empty(n)
        block = _pole_block(self.params.stack_depth)
        w_all = self._pole_params("weight")
        sat_all = self._pole_params("saturation")
        for i in range(n):
            b = _S_POLES + i * block
            n = int(self._mstate[b + _B_N])
            k = b + _B_STACK + n - 1
            depth = self.params.stack_depth
            splus = (self._mstate[k + 3 * depth] + self._mstate[b + _B_DIR]
                     * (self._mstate[b + _B_FU] - self._mstate[k + depth])
                     * (self._mstate[k + 2 * depth] - self._mstate[b + _B_GU]))
            w = w_all[i]
            xe = self._mstate[b + _B_XE]
            out[i] = (1.0 - w) * xe + w * sat_all[i] * (2.0 * splus - 1.0)
        return out

    def copy(self) -> PoleMagnetics:
        """An independent copy with the same parameters and the same present state."""
        out = PoleMagnetics.__new__(PoleMagnetics)
        out.actuator = self.actuator
        out.params = self.params
        out.enabled = self.enabled
        out.n_poles = self.n_poles
        out._mparams = self._mparams.copy()
        out._mstate = self._mstate.copy()
        return out

    # ------------------------------------------------------------------ running
    def simulate(self, currents, dt) -> np.ndarray:
        """Run the compiled step over a current history.

        Parameters
        ----------
        currents : array (steps, n)
            Coil currents, A, each held for ``dt``.
        dt : float
            Step length, s.

        Returns
        -------
        ndarray (steps, n)
            Pole fluxes at the end of each step, Wb.  The state carries over between calls.
        """
        cur = as_array(currents, "currents")
        if cur.ndim != 2 or cur.shape[1] != self.n_poles:
            raise ValueError(f"currents: expected shape (steps, {self.n_poles}), got "
                             f"{cur.shape}")
        dt = as_positive(dt, "dt")
        out = np.empty(cur.shape)
        _simulate(self._mstate, self._mparams, np.ascontiguousarray(cur), dt, out)
        return out

    def degauss(self, amplitude=None, cycles=40, frequency=100.0, rate=100e3, **kwargs):
        """Apply :func:`degauss_waveform` (amplitude default: the current limit; the
        ``residual`` default: ``params.degauss_residual``).

        Returns the flux history (steps, n), Wb.
        """
        if amplitude is None:
            amplitude = self.actuator.current_limit
        kwargs.setdefault("pattern", degauss_pattern(self.n_poles))
        kwargs.setdefault("residual", self.params.degauss_residual)
        cur = degauss_waveform(amplitude, cycles, frequency, rate, **kwargs)
        return self.simulate(cur, 1.0 / rate)


# ====================================================================== waveforms, loops
#: Default degauss pattern: opposite poles driven with opposite signs.  A common-mode
#: current (all coils equal) gives no flux with the nominal K_I (zero row sums).
DEGAUSS_PATTERN = (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


def degauss_pattern(n_poles: int) -> np.ndarray:
    """Alternating ±1 over n poles (the hexapole's :data:`DEGAUSS_PATTERN` for n = 6)."""
    return np.where(np.arange(int(n_poles)) % 2 == 0, 1.0, -1.0)


def degauss_waveform(amplitude, cycles=40, frequency=100.0, rate=100e3, decay="linear",
                     pattern=DEGAUSS_PATTERN, ratio=0.85, residual=0.0) -> np.ndarray:
    """Decaying alternating coil currents that end at zero (a degauss procedure).

    Parameters
    ----------
    amplitude : float
        Initial current amplitude, A (> 0; use the current limit to wipe any history).
    cycles : int
        Number of sine periods (≥ 1).
    frequency : float
        Sine frequency, Hz (> 0).
    rate : float
        Sample rate of the returned currents, Hz (> 2·frequency).
    decay : {"linear", "exponential"}
        Envelope: linear to zero, or geometric with ``ratio`` per cycle shifted to end
        at zero.
    pattern : sequence of n
        Per-coil sign/scale of the common waveform (default: ±1 on opposite poles of
        the hexapole; see :func:`degauss_pattern` for other pole counts).
    ratio : float
        Amplitude ratio per cycle for ``decay="exponential"`` (0 < ratio < 1).
    residual : float
        Incomplete degauss, in [0, 1]: a final half-sine pulse of ``residual`` ·
        ``amplitude`` lasting one period (0: none; see
        :attr:`HysteresisParams.degauss_residual`).

    Returns
    -------
    ndarray (steps, n)
        Currents, A, sampled at ``rate``; the last row is exactly zero.
    """
    amplitude = as_positive(amplitude, "amplitude")
    cycles = as_int(cycles, "cycles", minimum=1)
    frequency = as_positive(frequency, "frequency")
    rate = as_positive(rate, "rate")
    if rate <= 2.0 * frequency:
        raise ValueError(f"rate: expected more than 2·frequency = {2 * frequency} Hz, got {rate}")
    as_choice(decay, "decay", ("linear", "exponential"))
    pattern = as_array(pattern, "pattern")
    if pattern.ndim != 1 or pattern.size < 1:
        raise ValueError(f"pattern: expected one value per coil (1-D), got shape "
                         f"{pattern.shape}")
    ratio = as_positive(ratio, "ratio")
    if ratio >= 1.0:
        raise ValueError(f"ratio: expected 0 < ratio < 1, got {ratio}")
    duration = cycles / frequency
    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    s = np.clip(t / duration, 0.0, 1.0)
    if decay == "linear":
        env = 1.0 - s
    else:
        floor = ratio ** cycles
        env = (ratio ** (s * cycles) - floor) / (1.0 - floor)
    wave = amplitude * env * np.sin(2.0 * np.pi * frequency * t)
    wave[-1] = 0.0
    residual = as_positive(residual, "residual", allow_zero=True)
    if residual > 1.0:
        raise ValueError(f"residual: expected a value in [0, 1], got {residual}")
    if residual > 0:
        m = int(round(rate / frequency)) + 1
        pulse = residual * amplitude * np.sin(np.pi * np.arange(m) / (m - 1))
        pulse[-1] = 0.0
        wave = np.concatenate([wave, pulse[1:]])
    return wave[:, None] * pattern[None, :]


@dataclass(frozen=True)
class HysteresisLoop:
    """A recorded loop: coil currents, pole fluxes, and the linear-model flux.

    Attributes
    ----------
    currents : ndarray (steps, n)
        Coil currents, A.
    flux : ndarray (steps, n)
        Pole fluxes of the hysteretic model, Wb.
    linear_flux : ndarray (steps, n)
        T_I I, Wb.
    equivalent_current : ndarray (steps, n)
        Per pole, the own-coil current giving the same linear flux,
        (T_I I)_i / ((N_c/ℜ_a) K_I[i, i]), A — the natural x axis of a pole's loop.
    """

    currents: np.ndarray
    flux: np.ndarray
    linear_flux: np.ndarray
    equivalent_current: np.ndarray


def hysteresis_loop(magnetics: PoleMagnetics, currents, dt, reset=True) -> HysteresisLoop:
    """Run a current waveform through ``magnetics`` and return the loop for plotting.

    Parameters
    ----------
    magnetics : PoleMagnetics
        The model (its state is advanced).
    currents : array (steps, n)
        Coil currents, A.
    dt : float
        Step, s.
    reset : bool
        Reset to the demagnetised state first.
    """
    if not isinstance(magnetics, PoleMagnetics):
        raise TypeError(f"magnetics: expected PoleMagnetics, got {type(magnetics).__name__}")
    cur = as_array(currents, "currents")
    if reset and not magnetics.linear:
        magnetics.reset()
    flux = magnetics.simulate(cur, dt)
    act = magnetics.actuator
    lin = cur @ act.current_to_flux.T
    eq = lin / (act.mmf_gain * np.diag(act.flux_matrix))
    return HysteresisLoop(currents=cur, flux=flux, linear_flux=lin, equivalent_current=eq)
