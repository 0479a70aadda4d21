"""The validated force model (docs/physics.md §3, §5).

``ForceModel`` maps inputs u (coil currents in A, or Hall voltages in V) to pole
fluxes Φ = T u (T = (N_c/ℜ_a) K_I or D_H), fluxes to the field of the point
charges, and the field to the force on a linear or Langevin bead:

* linear:   F = g ⊙ α J B,                 J = ∂B/∂p (symmetric)
* Langevin: F = g ⊙ m_s L(a|B|) J B/|B|    (= m_s L(a|B|) ∇|B|)

with g the calibratable force gain (1 = the physical model; a scalar or one per
axis of the model's frame).  Positions and forces are in the actuation frame {a}
or, with ``frame="measurement"``, in the camera frame {m} (p_m = R p_a).  Inputs have
one entry per pole: n = ``actuator.n_poles`` (:attr:`ForceModel.n_poles`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from . import field as fk
from ._validation import as_array, as_choice
from .actuator import Actuator
from .bead import Bead


@dataclass(frozen=True)
class ParameterVector:
    """A named flat vector of model parameters (for calibration).

    Attributes
    ----------
    names : tuple of str
        One name per entry, e.g. ``"gain_x"``, ``"K[0,3]"``, ``"b[2,1]"``, ``"a"``.
    values : ndarray
        Values in SI (gains dimensionless, K_I dimensionless, b in m, d_H in Wb/V,
        a in 1/T).
    """

    names: tuple
    values: np.ndarray

    def as_dict(self) -> dict:
        return dict(zip(self.names, map(float, self.values), strict=True))

    def to_json(self) -> str:
        return json.dumps(self.as_dict())


class ForceModel:
    """Field and force of the bead for given inputs.

    Parameters
    ----------
    actuator : Actuator
    bead : Bead
    inputs : {"current", "hall"}
        Inputs are coil currents (A) or Hall voltages (V).
    magnetization : {"linear", "langevin"}
        Linear bead (α = m_s a/3) or Langevin saturation.
    gain : float or array (3,)
        Force gain multiplying the physical force, per axis of ``frame`` (default 1).
    frame : {"actuation", "measurement"}
        Frame of positions and forces.
    """

    def __init__(self, actuator: Actuator, bead: Bead | None = None, inputs: str = "current",
                 magnetization: str = "linear", gain=1.0, frame: str = "actuation"):
        if not isinstance(actuator, Actuator):
            raise TypeError(f"actuator: expected an Actuator, got {type(actuator).__name__}")
        bead = Bead.m450() if bead is None else bead
        if not isinstance(bead, Bead):
            raise TypeError(f"bead: expected a Bead, got {type(bead).__name__}")
        self.actuator = actuator
        self.bead = bead
        self.inputs = as_choice(inputs, "inputs", {"current", "hall"})
        self.magnetization = as_choice(magnetization, "magnetization", {"linear", "langevin"})
        self.frame = as_choice(frame, "frame", {"actuation", "measurement"})
        g = as_array(gain, "gain")
        if g.shape not in ((), (3,)):
            raise ValueError(f"gain: expected a scalar or shape (3,), got {g.shape}")
        self.gain = np.broadcast_to(g, (3,)).copy()
        self._charges = actuator.charges
        self._input_to_flux = (actuator.current_to_flux if self.inputs == "current"
                               else actuator.hall_to_flux)
        self._rot = actuator.rotation if self.frame == "measurement" else np.eye(3)

    # ------------------------------------------------------------------ basics
    def __repr__(self):
        return (f"ForceModel(inputs={self.inputs!r}, magnetization={self.magnetization!r}, "
                f"frame={self.frame!r}, K={self.actuator.flux_matrix_kind!r}, "
                f"gain={self.gain.tolist()})")

    @property
    def n_poles(self) -> int:
        """Number of poles n = number of inputs (currents or Hall voltages)."""
        return self.actuator.n_poles

    @property
    def charges(self) -> np.ndarray:
        """Charge positions (n, 3) in the actuation frame, m."""
        return self._charges

    @property
    def input_to_flux(self) -> np.ndarray:
        """T (n, n) with Φ = T u; Wb/A (currents) or Wb/V (Hall voltages)."""
        return self._input_to_flux

    @property
    def input_limit(self) -> float:
        """Per-coil input limit: the current limit (A), or for a Hall model the Hall
        voltage that the current limit produces in an isolated pole (V)."""
        a = self.actuator
        if self.inputs == "current":
            return a.current_limit
        return float(a.current_limit * a.mmf_gain * np.max(np.diag(a.flux_matrix))
                     / np.min(a.hall_gains))

    @property
    def input_unit(self) -> str:
        return "A" if self.inputs == "current" else "V"

    @property
    def linear(self) -> bool:
        return self.magnetization == "linear"

    def with_(self, **changes) -> ForceModel:
        """A copy with constructor arguments changed (``actuator``, ``bead``, ``gain``, …)."""
        kw = dict(actuator=self.actuator, bead=self.bead, inputs=self.inputs,
                  magnetization=self.magnetization, gain=self.gain, frame=self.frame)
        kw.update(changes)
        return ForceModel(**kw)

    # ------------------------------------------------------------------ validation
    def check_position(self, p, name: str = "p") -> np.ndarray:
        """Validate positions (..., 3) in the model frame; return them in {a}.

        Raises ``ValueError`` outside the actuator's valid sphere (``valid_radius``).
        """
        p = as_array(p, name, last_shape=(3,))
        pa = p @ self._rot if self.frame == "measurement" else p
        r = np.linalg.norm(pa, axis=-1)
        vr = self.actuator.valid_radius
        if np.any(r > vr):
            raise ValueError(f"{name}: expected positions within the valid region |p| <= "
                             f"{vr * 1e6:.0f} µm, got |p| up to {np.max(r) * 1e6:.1f} µm")
        return pa

    def check_inputs(self, u, name: str = "u") -> np.ndarray:
        """Validate inputs (..., n): one current (A) or Hall voltage (V) per pole."""
        return as_array(u, name, last_shape=(self.n_poles,))

    def to_model_frame(self, pa):
        """Positions or vectors (..., 3) from the actuation frame {a} to the model frame."""
        pa = np.asarray(pa, dtype=float)
        return pa @ self._rot.T if self.frame == "measurement" else pa

    def _out(self, fa):
        """Rotate (..., 3) vectors from {a} to the model frame and apply the gain."""
        f = fa @ self._rot.T if self.frame == "measurement" else fa
        return f * self.gain

    # ------------------------------------------------------------------ forward model
    def flux(self, u):
        """Pole fluxes Φ (..., n), Wb, for inputs u (..., n)."""
        u = self.check_inputs(u)
        return u @ self._input_to_flux.T

    def field(self, p, u):
        """Flux density B (..., 3), T, in the model frame."""
        pa = self.check_position(p)
        phi = self.flux(u)
        b = fk.field(pa, self._charges, phi)
        b = b @ self._rot.T if self.frame == "measurement" else b
        return self._finite(b, u, "field")

    def field_jacobian(self, p, u):
        """∂B/∂p (..., 3, 3), T/m, in the model frame."""
        pa = self.check_position(p)
        j = fk.field_jacobian(pa, self._charges, self.flux(u))
        return self._rot @ j @ self._rot.T

    def _alpha_terms(self):
        bd = self.bead
        return bd.susceptibility, bd.saturation_moment, bd.langevin_a

    def force(self, p, u):
        """Force on the bead (..., 3), N, in the model frame.

        Parameters
        ----------
        p : array (..., 3), m
        u : array (..., n), A (currents) or V (Hall voltages)
        """
        if (type(self) is ForceModel and type(p) is np.ndarray and type(u) is np.ndarray
                and p.shape == (3,)
                and u.shape == (self.n_poles,) and p.dtype == np.float64
                and u.dtype == np.float64):
            f = self._force_one(p, u)
            if f is not None:
                return f
        pa = self.check_position(p)
        phi = self.flux(u)
        alpha, ms, a = self._alpha_terms()
        # compiled kernel over the flattened leading axes (the NumPy kernel
        # field.force_from_flux is the plain twin; tests check they agree to 1e-12)
        shape = np.broadcast_shapes(pa.shape[:-1], phi.shape[:-1])
        pf = np.ascontiguousarray(np.broadcast_to(pa, shape + (3,)).reshape(-1, 3))
        n = self.n_poles
        ff = np.ascontiguousarray(np.broadcast_to(phi, shape + (n,)).reshape(-1, n))
        fa = fk.force_batch_compiled(pf, self._charges, ff, alpha, ms, a,
                                     not self.linear).reshape(shape + (3,))
        return self._finite(self._out(fa), u, "force")

    def _force_one(self, p, u):
        """:meth:`force` for one float64 point (3,) and input (n,): the same arithmetic
        (same bits) without the general path's broadcasting and validation cost, which
        dominates a per-sample Python loop (≈ 50 of ≈ 60 µs).  Returns None whenever a
        check might fail (non-finite value, near or outside the valid sphere): the
        general path then raises its error or computes the result."""
        if not math.isfinite(p[0] + p[1] + p[2] + u.sum()):   # NaN/inf: general path
            return None
        pa = p @ self._rot if self.frame == "measurement" else p
        r2 = pa[0] * pa[0] + pa[1] * pa[1] + pa[2] * pa[2]
        vr = self.actuator.valid_radius
        if not r2 < vr * vr * (1.0 - 1e-9):          # near or outside: general path
            return None
        phi = u @ self._input_to_flux.T
        alpha, ms, a = self._alpha_terms()
        fa = fk.force_batch_compiled(np.ascontiguousarray(pa).reshape(1, 3), self._charges,
                                     phi.reshape(1, -1), alpha, ms, a,
                                     not self.linear).reshape(3)
        out = self._out(fa)
        # overflow: the general path raises
        return out if math.isfinite(out[0] + out[1] + out[2]) else None

    def _finite(self, out, u, what):
        """``out`` unless finite inputs overflowed float64 on the way (then ValueError)."""
        if not np.all(np.isfinite(out)):
            big = float(np.max(np.abs(np.asarray(u, dtype=float))))
            raise ValueError(f"u: inputs too large: the {what} overflows float64 (max |u| = "
                             f"{big:.3g} {self.input_unit})")
        return out

    def quadratic_form(self, p):
        """M_k (..., 3, n, n) with F_k = uᵀ M_k u for the linear bead (model frame, gain in).

        For a Langevin model this is the small-field (linear) quadratic form.
        """
        pa = self.check_position(p)
        g = fk.flux_gradient_matrices(pa, self._charges)                 # (...,3,n,n)
        t = self._input_to_flux
        m = self.bead.susceptibility * np.einsum("ia,...kij,jb->...kab", t, g, t)
        if self.frame == "measurement":
            m = np.einsum("lk,...kab->...lab", self._rot, m)
        return m * self.gain[:, None, None]

    # ------------------------------------------------------------------ Jacobians
    def _langevin_factors(self, b):
        """g(|B|) = m_s L(a|B|)/|B| and h(|B|) = g'(|B|)/|B| for the Langevin bead."""
        ms, a = self.bead.saturation_moment, self.bead.langevin_a
        x = a * np.sqrt(np.einsum("...a,...a->...", b, b))
        return ms * a * fk.langevin_ratio(x), ms * a**3 * fk.langevin_ratio_slope(x)

    def _state(self, pa, u):
        phi = u @ self._input_to_flux.T
        s = fk.distribution_matrix(pa, self._charges)
        ds = fk.distribution_jacobian(pa, self._charges)
        b = np.einsum("...ai,...i->...a", s, phi)
        jac = np.einsum("...abi,...i->...ab", ds, phi)
        jb = np.einsum("...ab,...b->...a", jac, b)
        return phi, s, ds, b, jac, jb

    def input_jacobian(self, p, u):
        """∂F/∂u (..., 3, n), N/A or N/V, analytic."""
        pa = self.check_position(p)
        u = self.check_inputs(u)
        phi, s, ds, b, jac, jb = self._state(pa, u)
        t = self._input_to_flux
        # d(JB)/dΦ = J S + (dS · B); both (...,3,n)
        djb = np.einsum("...ab,...bi->...ai", jac, s) + np.einsum("...abi,...b->...ai", ds, b)
        if self.linear:
            dfa = self.bead.susceptibility * djb
        else:
            gfac, hfac = self._langevin_factors(b)
            db = s                                                  # dB/dΦ (...,3,n)
            dfa = (gfac[..., None, None] * djb
                   + hfac[..., None, None] * jb[..., :, None]
                   * np.einsum("...a,...ai->...i", b, db)[..., None, :])
        dfa = dfa @ t
        out = self._rot @ dfa if self.frame == "measurement" else dfa
        return out * self.gain[:, None]

    def position_jacobian(self, p, u):
        """∂F/∂p (..., 3, 3), N/m, analytic, in the model frame."""
        pa = self.check_position(p)
        u = self.check_inputs(u)
        phi, s, ds, b, jac, jb = self._state(pa, u)
        hess = fk.field_hessian(pa, self._charges, phi)             # (...,a,b,c)
        # ∂(J B)_k/∂p_l = Σ_a H_akl B_a + Σ_a J_ak J_al
        djb = np.einsum("...akl,...a->...kl", hess, b) + np.einsum("...ak,...al->...kl", jac, jac)
        if self.linear:
            dfa = self.bead.susceptibility * djb
        else:
            gfac, hfac = self._langevin_factors(b)
            # d|B|/dp_l · g'(|B|) = hfac · (J B)_l
            dfa = gfac[..., None, None] * djb + hfac[..., None, None] * jb[..., :, None] * \
                jb[..., None, :]
        out = self._rot @ dfa @ self._rot.T if self.frame == "measurement" else dfa
        return out * self.gain[:, None]

    # ------------------------------------------------------------------ parameters
    def parameters(self, which=("gain", "flux", "bias", "langevin_a")) -> ParameterVector:
        """The calibratable parameters as a named flat vector.

        Parameters
        ----------
        which : sequence of {"gain", "flux", "bias", "langevin_a"}
            ``gain``: gain_x, gain_y, gain_z; ``flux``: the n² entries K[i,j] of K_I
            (current model) or the n d_H[i] (Hall model, Wb/V); ``bias``: the 3n
            entries b[i,j], m; ``langevin_a``: a, 1/T (Langevin model only).
        """
        n = self.n_poles
        names, values = [], []
        for w in which:
            as_choice(w, "which", {"gain", "flux", "bias", "langevin_a"})
            if w == "gain":
                names += ["gain_x", "gain_y", "gain_z"]
                values += list(self.gain)
            elif w == "flux" and self.inputs == "current":
                k = self.actuator.flux_matrix
                names += [f"K[{i},{j}]" for i in range(n) for j in range(n)]
                values += list(k.ravel())
            elif w == "flux":
                names += [f"d_H[{i}]" for i in range(n)]
                values += list(self.actuator.hall_gains)
            elif w == "bias":
                names += [f"b[{i},{j}]" for i in range(n) for j in range(3)]
                values += list(self.actuator.bias.ravel())
            elif w == "langevin_a" and not self.linear:
                names.append("a")
                values.append(self.bead.langevin_a)
        return ParameterVector(tuple(names), np.array(values, dtype=float))

    def with_parameters(self, names, values) -> ForceModel:
        """A new model with the named parameters (see :meth:`parameters`) set to ``values``."""
        values = as_array(values, "values", last_shape=None)
        names = tuple(names)
        if values.shape != (len(names),):
            raise ValueError(f"values: expected shape ({len(names)},), got {values.shape}")
        gain = self.gain.copy()
        k = self.actuator.flux_matrix.copy()
        dh = self.actuator.hall_gains.copy()
        bias = self.actuator.bias.copy()
        a = self.bead.langevin_a
        ms = self.bead.saturation_moment
        for n, v in zip(names, values, strict=True):
            if n in ("gain_x", "gain_y", "gain_z"):
                gain["xyz".index(n[-1])] = v
            elif n.startswith("K["):
                i, j = map(int, n[2:-1].split(","))
                k[i, j] = v
            elif n.startswith("d_H["):
                dh[int(n[4:-1])] = v
            elif n.startswith("b["):
                i, j = map(int, n[2:-1].split(","))
                bias[i, j] = v
            elif n == "a":
                # keep the small-field susceptibility m_s a/3 when only a changes? No:
                # a is the Langevin slope at fixed m_s (docs/physics.md §4).
                a = v
            else:
                raise ValueError(f"names: unknown parameter {n!r}")
        act = self.actuator.replace(flux_matrix=k, hall_gains=dh, bias=bias,
                                    flux_matrix_kind=self.actuator.flux_matrix_kind)
        bead = Bead(self.bead.radius, ms, a, self.bead.name)
        return self.with_(actuator=act, bead=bead, gain=gain)
