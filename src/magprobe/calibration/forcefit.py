"""Force-model calibration from steered motion (docs/physics.md; seed §2.5, §4.4.2, §4.6.3).

While the bead is steered slowly the magnetic force balances the drag, F = γ v
(Eq. 2.18, 4.8).  Filtering both sides with the same first-order low-pass
H(s) = 1/(τs + 1) (τ = 0.05 s, Eq. 4.9) suppresses the thermal force and the tracking
noise:

    F_meas = γ ⊙ LPF(dP_m/dt)        F_fit(θ) = LPF(F_model(P_m, u; θ))

(``scipy.signal.bilinear`` gives the discrete filters s/(τs+1) and 1/(τs+1), so
both sides are filtered identically), and the parameters θ minimize
J = Σ |F_meas − F_fit(θ)|² (``scipy.optimize.least_squares`` with an analytic
Jacobian).  The error per point is √(J/3N) (N kept samples).

Variants (``model=``), all with positions and forces in the camera frame {m}:

=====================  ===================================================  ==========
name                   parameters                                           seed
=====================  ===================================================  ==========
``current-nominal``    per-axis gain; nominal K_I                           Eq. 2.20
``current-measured``   per-axis gain; measured K̂_I                          Eq. 2.20
``current-scaled``     per-axis gain, c; K̂_I with lower-pole rows × c       Eq. 2.20
``current-parametric`` k_1..k_6, m, s of K_I (Eq. 4.5; gauge δ ≡ 0), bias b  Eq. 4.11
``hall``               gain, d_H2..d_H6 (d_H1 fixed: it sets the scale), b  Eq. 4.10
``hall-langevin``      gain, a, d_H2..d_H6, b; Langevin bead                Eq. 4.18
=====================  ===================================================  ==========

The flux gains enter the force quadratically and the gains linearly, so with the
bias at zero the model is linear in the products of the flux parameters; a linear
least-squares solve for those products, followed by a rank-1 factorization, gives
the starting point (the result does not depend on a user's guess).  The bias b of
each charge is fitted perpendicular to its pole axis by default: a shift along the
axis only rescales that pole's field at the centre, which its flux gain already does.

Gauge of ``current-parametric``: K_I + c·11ᵀ (the same extra flux c·Σ_j I_j in every
pole) is again of the form of Eq. 4.5, with (k_i + c, m − c, s − c, δ − c), and six
equal charges on the symmetric poles give no field and no field gradient at the
centre, so that direction changes the force only at O(|p|²/ρ²) relative (measured:
3e-4 of the rms force for c = 0.009 over a 50 µm ball, with or without the charge
bias).  It is not identifiable from motion near the centre and it trades against the
charge bias, so the fit fixes the gauge: the opposite-pole coupling, the weakest of
the three (the seed orders k ≫ m > s > δ), is held at δ ≡ 0 and k_1..k_6, m, s are
fitted.  A true K_I with opposite coupling δ is represented by (k_i + δ, m − δ, s − δ)
(:data:`PARAMETRIC_GAUGE`); compare those gauge-invariant combinations.
Standard errors
come from the Jacobian at the solution with a HAC (sandwich) covariance of the
scores, because the filtered residuals are correlated over ~τ (AR(1)-like, lag-1
correlation 0.82 at 100 points/s): the scores are prewhitened by an AR(1) and the
rest is taken with a Parzen window of 2τ (Andrews & Monahan 1992).  On 100 seeds of
synthetic thermal data this brought the 2σ coverage from (0.93, 0.88, 0.87) with
Newey–West over 20τ to (0.97, 0.93, 0.90), std of the z-scores (1.15, 1.31, 1.36) →
(1.01, 1.09, 1.19).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from .. import field as fk
from .._validation import as_array, as_choice, as_int, as_positive
from ..actuator import (
    LOWER_POLES,
    MEASURED_FLUX_MATRIX,
    Actuator,
    coupling_classes,
    nominal_flux_matrix,
)
from ..bead import Bead
from ..force import ForceModel
from ..results import FitResult, Quantity, format_value

VARIANTS = ("current-nominal", "current-measured", "current-scaled", "current-parametric",
            "hall", "hall-langevin")

#: The gauge of "current-parametric": the opposite-pole coupling δ held fixed, and how
#: a K_I of Eq. 4.5 with parameters (k, m, s, δ) maps onto the fitted ones.
PARAMETRIC_GAUGE = {"delta": 0.0, "fitted": "k_i + δ, m − δ, s − δ"}

#: Default low-pass time constant of Eq. 4.9, s.
DEFAULT_TAU = 0.05


# ============================================================================ variants

@dataclass
class Variant:
    """A parametrization of the force model for calibration.

    Φ = T(θ) u with T(θ) = T0 + Σ_j θ_j A_j (affine in the flux parameters θ);
    F = g ⊙ R F_a(Rᵀ p, Φ; charges + b, bead(a)) with g per axis, scalar or fixed 1.
    """

    name: str
    actuator: Actuator          # base actuator (bias of the start, rotation, limits)
    bead: Bead
    inputs: str
    magnetization: str
    gain: str                   # "axis" | "scalar" | "none"
    t0: np.ndarray              # (6, 6)
    flux_names: tuple
    flux_units: tuple
    flux_mats: np.ndarray       # (nθ, 6, 6)
    flux_ref: np.ndarray        # (nθ,) typical magnitudes (scaling and start)
    bias_mode: str              # "none" | "transverse" | "full"
    fit_a: bool

    # ------------------------------------------------------------------ bias layout
    @property
    def bias_basis(self):
        """(B (18, nb), names): b.ravel() = B β for the fitted bias components β.

        "transverse": per charge the two components perpendicular to its pole axis (a
        shift along the axis is nearly degenerate with that pole's flux gain: both
        scale its field at the centre, differing only at O(|p|/ρ)); "full": all 18.
        """
        if self.bias_mode == "none":
            return np.zeros((18, 0)), ()
        if self.bias_mode == "full":
            return np.eye(18), tuple(f"b[{i},{j}]" for i in range(6) for j in range(3))
        cols, names = [], []
        for i, u in enumerate(self.actuator.directions):
            if np.count_nonzero(np.abs(u) > 1e-12) == 1:          # axis-aligned pole
                for j in np.flatnonzero(np.abs(u) <= 1e-12):
                    c = np.zeros(18)
                    c[3 * i + j] = 1.0
                    cols.append(c)
                    names.append(f"b[{i},{j}]")
            else:
                t = np.linalg.svd(u[None, :])[2][1:]               # two unit normals
                for k in range(2):
                    c = np.zeros(18)
                    c[3 * i:3 * i + 3] = t[k]
                    cols.append(c)
                    names.append(f"bt[{i},{k}]")
        return np.array(cols).T, tuple(names)

    @property
    def n_bias(self) -> int:
        return self.bias_basis[0].shape[1]

    # ------------------------------------------------------------------ layout
    @property
    def gain_names(self):
        return {"axis": ("gain_x", "gain_y", "gain_z"), "scalar": ("gain",),
                "none": ()}[self.gain]

    @property
    def names(self) -> tuple:
        out = list(self.gain_names) + list(self.flux_names)
        if self.fit_a:
            out.append("a")
        out += list(self.bias_basis[1])
        return tuple(out)

    @property
    def units(self) -> tuple:
        out = [""] * len(self.gain_names) + list(self.flux_units)
        if self.fit_a:
            out.append("1/T")
        out += ["m"] * self.n_bias
        return tuple(out)

    @property
    def scale(self) -> np.ndarray:
        """Typical magnitude of each parameter (internal variables are θ/scale)."""
        s = [1.0] * len(self.gain_names) + list(self.flux_ref)
        if self.fit_a:
            s.append(self.bead.langevin_a)
        s += [1e-6] * self.n_bias
        return np.array(s, dtype=float)

    def bounds(self, bias_limit):
        """(lower, upper) of θ: positive gains, flux gains and a; |b_ij| <= bias_limit."""
        ng, nf = len(self.gain_names), len(self.flux_names)
        lo = [0.0] * ng
        lo += [0.0 if not n_.startswith(("m", "s", "delta")) else -np.inf
               for n_ in self.flux_names]
        lo += [0.0] * int(self.fit_a)
        lo += [-bias_limit] * self.n_bias
        hi = [np.inf] * (ng + nf + int(self.fit_a)) + [bias_limit] * self.n_bias
        return np.array(lo), np.array(hi)

    def split(self, theta):
        theta = np.asarray(theta, dtype=float)
        ng, nf = len(self.gain_names), len(self.flux_names)
        g = np.ones(3) if ng == 0 else np.broadcast_to(theta[:ng], (3,)).copy()
        flux = theta[ng:ng + nf]
        k = ng + nf
        a = self.bead.langevin_a
        if self.fit_a:
            a = theta[k]
            k += 1
        basis = self.bias_basis[0]
        bias = (basis @ theta[k:k + basis.shape[1]]).reshape(6, 3) if basis.shape[1] \
            else self.actuator.bias
        return g, flux, a, bias

    def transfer(self, flux) -> np.ndarray:
        """T(θ) (6, 6): Φ = T u."""
        return self.t0 + np.tensordot(flux, self.flux_mats, axes=(0, 0))

    # ------------------------------------------------------------------ model
    def model(self, theta) -> ForceModel:
        """The calibrated ForceModel (frame "measurement") for parameter vector θ."""
        g, flux, a, bias = self.split(theta)
        t = self.transfer(flux)
        act = self.actuator
        if self.inputs == "current":
            act = act.replace(flux_matrix=t / act.mmf_gain, bias=bias,
                              flux_matrix_kind=f"calibrated ({self.name})")
        else:
            act = act.replace(hall_gains=np.diag(t).copy(), bias=bias)
        bead = Bead(self.bead.radius, self.bead.saturation_moment, float(a), self.bead.name)
        return ForceModel(act, bead, inputs=self.inputs, magnetization=self.magnetization,
                          gain=g, frame="measurement")

    def geometry(self, pa):
        """The field's distribution matrix (n, 3, 6) and its Jacobian (n, 3, 3, 6) at
        positions pa (n, 3) in {a} for the fixed charges (a variant without bias
        parameters): :meth:`evaluate`'s ``geometry``, the same in every iteration."""
        if self.n_bias:
            raise ValueError("geometry: the charges move with the bias parameters; "
                             "evaluate computes it per θ")
        charges = self.actuator.rho * self.actuator.directions + self.actuator.bias
        return fk.distribution_matrix(pa, charges), fk.distribution_jacobian(pa, charges)

    def evaluate(self, theta, pa, u, want_jac=True, geometry=None):
        """Force (n, 3) in {m}, N, and ∂F/∂θ (n, 3, P) for positions pa (n, 3) in {a};
        ``geometry``: :meth:`geometry` of pa (a variant without bias parameters)."""
        g, flux, a, bias = self.split(theta)
        bead = self.bead
        t = self.transfer(flux)
        charges = self.actuator.rho * self.actuator.directions + bias
        phi = u @ t.T
        if geometry is not None and not self.n_bias:
            s, ds = geometry
        else:
            s = fk.distribution_matrix(pa, charges)                   # (n,3,6)
            ds = fk.distribution_jacobian(pa, charges)                # (n,3,3,6)
        b = np.einsum("nai,ni->na", s, phi)
        jac = np.einsum("nabi,ni->nab", ds, phi)
        jb = np.einsum("nab,nb->na", jac, b)
        linear = self.magnetization == "linear"
        if linear:
            gfac = np.full(len(pa), bead.susceptibility)
            hfac = None
        else:
            x = a * np.sqrt(np.einsum("na,na->n", b, b))
            ms = bead.saturation_moment
            gfac = ms * a * fk.langevin_ratio(x)
            hfac = ms * a**3 * fk.langevin_ratio_slope(x)
        fa = gfac[:, None] * jb
        rot = self.actuator.rotation
        f0 = fa @ rot.T                                                 # {m}, no gain
        force = f0 * g
        if not want_jac:
            return force, None
        cols = []
        if self.gain == "axis":
            cols.append(np.einsum("nk,kj->nkj", f0, np.eye(3)))
        elif self.gain == "scalar":
            cols.append(f0[:, :, None])
        if len(self.flux_names):
            djb = (np.einsum("nab,nbi->nai", jac, s) + np.einsum("nabi,nb->nai", ds, b))
            dfdphi = gfac[:, None, None] * djb
            if not linear:
                dfdphi = dfdphi + hfac[:, None, None] * jb[:, :, None] * \
                    np.einsum("na,nai->ni", b, s)[:, None, :]
            au = np.einsum("jil,nl->nji", self.flux_mats, u)           # ∂Φ/∂θ_j (n,j,6)
            cols.append(np.einsum("nki,nji->nkj", dfdphi, au))
        if self.fit_a:
            xx = a * np.sqrt(np.einsum("na,na->n", b, b))
            dg = bead.saturation_moment * (fk.langevin_ratio(xx)
                                           + xx**2 * fk.langevin_ratio_slope(xx))
            cols.append((dg[:, None] * jb)[:, :, None])
        if self.n_bias:
            t1 = _hessian_dot(pa, charges, b) + np.einsum("nak,nali->nkil", jac, ds)
            djb_dc = -phi[:, None, :, None] * t1                        # (n,3k,6i,3l)
            dc = gfac[:, None, None, None] * djb_dc
            if not linear:
                bdb = -phi[:, :, None] * np.einsum("na,nali->nil", b, ds)   # B·∂B/∂c_il
                dc = dc + hfac[:, None, None, None] * jb[:, :, None, None] * bdb[:, None]
            cols.append(dc.reshape(len(pa), 3, 18) @ self.bias_basis[0])
        dfa = np.concatenate(cols, axis=2)
        ng = len(self.gain_names)
        dfm = dfa.copy()
        dfm[:, :, ng:] = np.einsum("kc,ncj->nkj", rot, dfa[:, :, ng:]) * g[None, :, None]
        return force, dfm

    def product_features(self, pa, u):
        """Linear-bead, zero-bias features: F_k = Σ_{a≤b} w_ab X_kab with w = g θ̃_a θ̃_b.

        θ̃ = (1, θ) when T0 ≠ 0, else θ.  Returns X (n, 3, n_products) in {m} and the
        index pairs.
        """
        mats = ([self.t0] if np.any(self.t0) else []) + list(self.flux_mats)
        charges = self.actuator.rho * self.actuator.directions
        gk = fk.flux_gradient_matrices(pa, charges)                    # (n,3,6,6)
        phis = np.einsum("aij,nj->nai", np.array(mats), u)             # (n,P,6)
        alpha = self.bead.susceptibility
        q = alpha * np.einsum("nai,nkij,nbj->nkab", phis, gk, phis)
        q = np.einsum("lk,nkab->nlab", self.actuator.rotation, q)
        pairs = [(i, j) for i in range(len(mats)) for j in range(i, len(mats))]
        x = np.stack([q[:, :, i, j] * (1.0 if i == j else 2.0) for i, j in pairs], axis=2)
        return x, pairs

    def start_from_products(self, w, pairs):
        """θ from the product solution w (3, n_products) per axis or (n_products,)."""
        const = bool(np.any(self.t0))
        n = max(max(p) for p in pairs) + 1
        w = np.atleast_2d(w)
        mats = np.zeros((w.shape[0], n, n))
        for c, (i, j) in enumerate(pairs):
            mats[:, i, j] = mats[:, j, i] = w[:, c]
        total = mats.sum(axis=0)
        evals, evecs = np.linalg.eigh(total)
        v = evecs[:, -1] * np.sqrt(max(evals[-1], 0.0) / mats.shape[0])
        if const:
            theta_t = v / v[0] if abs(v[0]) > 0 else np.r_[1.0, v[1:]]
        else:
            theta_t = v if v.sum() >= 0 else -v
        outer = np.outer(theta_t, theta_t)
        gains = np.array([np.sum(m * outer) / np.sum(outer * outer) for m in mats])
        flux = theta_t[1:] if const else theta_t
        if not const and self.gain == "none":
            flux = theta_t * np.sqrt(max(np.mean(gains), 0.0))
        out = []
        if self.gain == "axis":
            out += list(np.broadcast_to(gains, (3,)))
        elif self.gain == "scalar":
            out.append(float(np.mean(gains)))
        out += list(flux)
        if self.fit_a:
            out.append(self.bead.langevin_a)
        out += [0.0] * self.n_bias
        return np.array(out, dtype=float)


def _hessian_dot(p, charges, b):
    """Σ_a B_a ∂²S_ai/∂p_k∂p_l, shape (n, 3k, 6i, 3l) — the distribution Hessian
    (:func:`magprobe.field.distribution_hessian`) contracted with B without forming it."""
    r = p[:, None, :] - charges                                    # (n,6,3)
    inv = 1.0 / np.sqrt(np.einsum("nij,nij->ni", r, r))
    br = np.einsum("na,nia->ni", b, r)
    i5, i7 = inv**5, inv**7
    t = (-3.0 * (b[:, None, :, None] * r[:, :, None, :] + b[:, None, None, :] * r[:, :, :, None]
                 + np.eye(3) * br[:, :, None, None]) * i5[:, :, None, None]
         + 15.0 * (br * i7)[:, :, None, None] * r[:, :, :, None] * r[:, :, None, :])
    return np.moveaxis(t, 1, 2) / (4.0 * np.pi)                    # (n,k,i,l)


def make_variant(name, actuator=None, bead=None, *, flux_matrix=None, fit_bias=None) -> Variant:
    """Build the parametrization ``name`` (one of :data:`VARIANTS`).

    Parameters
    ----------
    actuator : Actuator, optional
        Geometry, rotation, N_c/ℜ_a, nominal Hall gains (default the hexapole).
    bead : Bead, optional
        Bead of the model (default nominal M-450); m_s fixed, a fitted by hall-langevin.
    flux_matrix : array (6, 6), optional
        K̂_I of "current-measured"/"current-scaled" (default the seed's Eq. 2.19).
    fit_bias : {None, False, True, "transverse", "full"}
        Charge-bias components to fit (variants current-parametric, hall and
        hall-langevin only): "transverse" (default; True means the same) fits the 12
        components perpendicular to the pole axes, "full" all 18, False none.
    """
    as_choice(name, "model", set(VARIANTS))
    act = Actuator.hexapole() if actuator is None else actuator
    if not isinstance(act, Actuator):
        raise TypeError(f"actuator: expected an Actuator, got {type(act).__name__}")
    bead = Bead.m450() if bead is None else bead
    if not isinstance(bead, Bead):
        raise TypeError(f"bead: expected a Bead, got {type(bead).__name__}")
    act = act.replace(bias=np.zeros((6, 3)))
    mmf = act.mmf_gain
    k_hat = (MEASURED_FLUX_MATRIX if flux_matrix is None
             else as_array(flux_matrix, "flux_matrix", shape=(6, 6)))
    default_bias = name in ("current-parametric", "hall", "hall-langevin")
    if fit_bias is None:
        fb = "transverse" if default_bias else "none"
    elif fit_bias is True:
        fb = "transverse"
    elif fit_bias is False:
        fb = "none"
    else:
        fb = as_choice(fit_bias, "fit_bias", {"transverse", "full", "none"})
    if fb != "none" and not default_bias:
        raise ValueError(f"fit_bias: the {name!r} model has no bias parameters")
    empty = np.zeros((0, 6, 6))
    common = dict(actuator=act, bead=bead, bias_mode=fb)
    if name in ("current-nominal", "current-measured"):
        k = nominal_flux_matrix() if name == "current-nominal" else k_hat
        return Variant(name, inputs="current", magnetization="linear", gain="axis",
                       t0=mmf * k, flux_names=(), flux_units=(), flux_mats=empty,
                       flux_ref=np.zeros(0), fit_a=False, **common)
    if name == "current-scaled":
        low = np.zeros(6)
        low[[i - 1 for i in LOWER_POLES]] = 1.0
        return Variant(name, inputs="current", magnetization="linear", gain="axis",
                       t0=mmf * (1 - low)[:, None] * k_hat, flux_names=("c",),
                       flux_units=("",), flux_mats=(mmf * low[:, None] * k_hat)[None],
                       flux_ref=np.ones(1), fit_a=False, **common)
    if name == "current-parametric":
        mats, names = [], []
        for i in range(6):
            e = np.zeros((6, 6))
            e[i, i] = mmf
            mats.append(e)
            names.append(f"k[{i}]")
        for level, nm in (("ring", "m"), ("layer", "s")):      # gauge: δ ≡ 0 (see above)
            e = np.zeros((6, 6))
            for i, j in coupling_classes()[level]:
                e[i, j] = e[j, i] = -mmf
            mats.append(e)
            names.append(nm)
        ref = np.r_[np.full(6, 0.7), 0.1, 0.05]
        return Variant(name, inputs="current", magnetization="linear", gain="none",
                       t0=np.zeros((6, 6)), flux_names=tuple(names),
                       flux_units=("",) * 8, flux_mats=np.array(mats), flux_ref=ref,
                       fit_a=False, **common)
    dh = act.hall_gains
    t0 = np.zeros((6, 6))
    t0[0, 0] = dh[0]
    mats = np.zeros((5, 6, 6))
    for j in range(5):
        mats[j, j + 1, j + 1] = 1.0
    return Variant(name, inputs="hall",
                   magnetization="langevin" if name == "hall-langevin" else "linear",
                   gain="scalar", t0=t0, flux_names=tuple(f"d_H[{i}]" for i in range(1, 6)),
                   flux_units=("Wb/V",) * 5, flux_mats=mats, flux_ref=dh[1:].copy(),
                   fit_a=name == "hall-langevin", **common)


# ============================================================================ data

def lowpass_filters(tau, rate):
    """Discrete (b, a) of 1/(τs+1) and s/(τs+1) at ``rate`` Hz (bilinear transform;
    read-only arrays, computed once per (τ, rate))."""
    return _lowpass_filters(float(tau), float(rate))


@functools.lru_cache(maxsize=64)
def _lowpass_filters(tau, rate):
    from scipy.signal import bilinear
    out = []
    for num in ([1.0], [1.0, 0.0]):
        b, a = bilinear(num, [tau, 1.0], fs=rate)
        b.flags.writeable = a.flags.writeable = False
        out.append((b, a))
    return tuple(out)


def _filt(ba, x):
    """Filter along axis 0, starting in the steady state of x[0].

    For the positions this means "at rest before the segment"; the model force is
    filtered from a zero state, the force of a bead at rest.  With a bead already
    moving at the segment start the two sides then differ by a transient of relative
    size ≈ dt/(2τ)·e^(−t/τ), gone after the settle time.
    """
    from scipy.signal import lfilter, lfilter_zi
    b, a = ba
    zi = lfilter_zi(b, a)
    zi = zi.reshape((-1,) + (1,) * (x.ndim - 1)) * x[:1]
    return lfilter(b, a, x, axis=0, zi=zi)[0]


def _interp_nan(x):
    """Linear interpolation over NaN rows (a row is NaN if any entry is)."""
    bad = ~np.all(np.isfinite(x.reshape(len(x), -1)), axis=1)
    if not bad.any():
        return x
    if bad.all():
        raise ValueError("recording: a segment holds only NaN samples")
    idx = np.arange(len(x))
    good = ~bad
    flat = x.reshape(len(x), -1).copy()
    for j in range(flat.shape[1]):
        flat[bad, j] = np.interp(idx[bad], idx[good], flat[good, j])
    return flat.reshape(x.shape)


@dataclass
class _Segment:
    pa: np.ndarray        # (n, 3) positions in {a}, m
    u: np.ndarray         # (n, 6) inputs
    keep: np.ndarray      # indices of the kept samples
    measured: np.ndarray  # (k, 3) filtered measured force, N
    time: np.ndarray      # (k,) s
    source: int


def _prepare(recordings, variant, drag, tau, delay, settle, stride, hall_offsets):
    segs = []
    rate0 = None
    for r_i, rec in enumerate(recordings):
        if rate0 is None:
            rate0 = rec.rate
        if variant.inputs == "hall":
            if rec.hall_voltages is None:
                raise ValueError(f"recordings[{r_i}]: the {variant.name!r} model needs Hall "
                                 f"voltages; the recording has none")
            u_all = rec.hall_voltages - (0.0 if hall_offsets is None else hall_offsets)
        else:
            u_all = rec.currents
        if rec.n_poles != 6:
            raise ValueError(f"recordings[{r_i}]: expected 6 poles (the force model's), got "
                             f"{rec.n_poles}")
        lp, dlp = lowpass_filters(tau, rec.rate)
        d = int(round(delay * rec.rate))
        ns = int(np.ceil(settle * rec.rate))
        st = max(1, int(stride)) if stride is not None else max(1, int(rec.rate // 100))
        bounds = [0] + [i + 1 for i, _ in rec.gaps] + [len(rec)]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if b - a - d <= ns + 1:
                continue
            pos = _interp_nan(rec.position[a + d:b])
            u = _interp_nan(u_all[a:b - d] if d else u_all[a:b])
            pa = pos @ variant.actuator.rotation
            r = np.linalg.norm(pa, axis=1)
            vr = variant.actuator.valid_radius
            if np.any(r > vr):
                raise ValueError(f"recordings[{r_i}]: positions up to {r.max() * 1e6:.1f} µm "
                                 f"from the centre; expected within {vr * 1e6:.0f} µm")
            fmeas = _filt(dlp, pos) * drag
            keep = np.arange(ns, len(pos), st)
            segs.append(_Segment(pa, u, keep, fmeas[keep], rec.time[a + d:b][keep], r_i))
    if not segs:
        raise ValueError(f"recordings: no segment is longer than the settle time ({settle} s)"
                         f" plus the delay")
    return segs, rate0


# ============================================================================ fit

class _Problem:
    """Residuals and Jacobian over all segments (filtered, kept samples), in pN."""

    SCALE = 1e12    # residuals in pN internally

    def __init__(self, variant, segs, tau, rates, chunk=20000):
        self.variant = variant
        self.segs = segs
        self.tau = tau
        self.rates = rates
        self.chunk = chunk
        self.measured = np.concatenate([s.measured for s in segs])
        self._cache = (None, None, None)
        self._geometry = {}     # (segment, chunk start) -> the variant's fixed geometry

    def _eval(self, theta, want_jac):
        key = (theta.tobytes(), want_jac)
        if self._cache[0] == key:
            return self._cache[1], self._cache[2]
        from scipy.signal import lfilter, lfilter_zi
        fs, js = [], []
        for i, (s, rate) in enumerate(zip(self.segs, self.rates, strict=True)):
            lp, _ = lowpass_filters(self.tau, rate)
            b, a = lp
            zi0 = lfilter_zi(b, a)
            zf = zj = None
            n = len(s.pa)
            fk_out = np.empty((len(s.keep), 3))
            jk_out = None
            for c0 in range(0, n, self.chunk):
                c1 = min(n, c0 + self.chunk)
                geo = None
                if getattr(self.variant, "n_bias", 1) == 0:   # fixed charges: once
                    geo = self._geometry.get((i, c0))
                    if geo is None:
                        geo = self._geometry[(i, c0)] = self.variant.geometry(s.pa[c0:c1])
                kw = {} if geo is None else {"geometry": geo}
                f, j = self.variant.evaluate(theta, s.pa[c0:c1], s.u[c0:c1], want_jac, **kw)
                if zf is None:      # at rest before the segment, as the measured side
                    zf = np.zeros((len(zi0),) + f.shape[1:])
                ff, zf = lfilter(b, a, f, axis=0, zi=zf)
                sel = s.keep[(s.keep >= c0) & (s.keep < c1)]
                fk_out[np.searchsorted(s.keep, sel)] = ff[sel - c0]
                if want_jac:
                    if zj is None:
                        zj = np.zeros((len(zi0),) + j.shape[1:])
                        jk_out = np.empty((len(s.keep),) + j.shape[1:])
                    jj, zj = lfilter(b, a, j, axis=0, zi=zj)
                    jk_out[np.searchsorted(s.keep, sel)] = jj[sel - c0]
            fs.append(fk_out)
            js.append(jk_out)
        fmod = np.concatenate(fs)
        jac = np.concatenate(js) if want_jac else None
        self._cache = (key, fmod, jac)
        return fmod, jac

    def model_force(self, theta):
        return self._eval(np.asarray(theta, float), False)[0]

    def residual_z(self, z):
        theta = z * self.variant.scale
        f, _ = self._eval(theta, False)
        return ((f - self.measured) * self.SCALE).ravel()

    def jac_z(self, z):
        theta = z * self.variant.scale
        _, j = self._eval(theta, True)
        return (j * self.variant.scale * self.SCALE).reshape(-1, len(theta))

    def linear_start(self):
        """Starting θ from the linear product solve (bias 0, linear bead)."""
        xs = []
        from scipy.signal import lfilter, lfilter_zi
        for s, rate in zip(self.segs, self.rates, strict=True):
            b, a = lowpass_filters(self.tau, rate)[0]
            zi0 = lfilter_zi(b, a)
            z = None
            out = None
            for c0 in range(0, len(s.pa), self.chunk):
                c1 = min(len(s.pa), c0 + self.chunk)
                x, pairs = self.variant.product_features(s.pa[c0:c1], s.u[c0:c1])
                if z is None:
                    z = np.zeros((len(zi0),) + x.shape[1:])
                    out = np.empty((len(s.keep),) + x.shape[1:])
                xf, z = lfilter(b, a, x, axis=0, zi=z)
                sel = s.keep[(s.keep >= c0) & (s.keep < c1)]
                out[np.searchsorted(s.keep, sel)] = xf[sel - c0]
            xs.append(out)
        x = np.concatenate(xs) * self.SCALE           # (N, 3, nprod)
        y = self.measured * self.SCALE
        if self.variant.gain == "axis":
            w = np.array([_lstsq(x[:, k, :], y[:, k]) for k in range(3)])
        else:
            w = _lstsq(x.reshape(-1, x.shape[2]), y.ravel())
        return self.variant.start_from_products(w, pairs)


def _lstsq(a, y):
    norms = np.linalg.norm(a, axis=0)
    norms[norms == 0] = 1.0
    sol = np.linalg.lstsq(a / norms, y, rcond=None)[0]
    return sol / norms


def _parzen(x):
    """Parzen lag window on |x| <= 1 (zero beyond)."""
    x = np.abs(x)
    return np.where(x <= 0.5, 1 - 6 * x**2 + 6 * x**3, np.where(x <= 1, 2 * (1 - x)**3, 0.0))


def _hac_covariance(jac, resid, seg_lengths, lag, prewhiten=True):
    """HAC (sandwich) covariance of least-squares parameters.

    jac (N, 3, P) and resid (N, 3) in SI; rows are time samples grouped in segments.
    The scores s_n = J_nᵀ r_n are correlated over ~τ (the low-pass of Eq. 4.9).  With
    ``prewhiten`` (default) they are first whitened by an AR(1) with one coefficient ρ
    for all components (the correlation is the filter's, common to all; pooled over
    the segments, capped to [0, 0.97]), s_n = ρ s_{n−1} + e_n (prewhitening of Andrews
    & Monahan 1992), the long-run covariance of e is taken with Parzen weights over
    ``lag`` samples and recoloured, Ω = Ω_e / (1 − ρ)².  (A full VAR(1) matrix was
    unstable for the 20-parameter fits: collinear scores made (1 − A)⁻¹ blow up the
    errors 2–5×.)  Without it: Newey–West (Bartlett weights) on the raw scores.
    """
    p = jac.shape[2]
    a = np.einsum("nkp,nkq->pq", jac, jac)
    scores = np.einsum("nkp,nk->np", jac, resid)
    bounds = np.cumsum([0] + list(seg_lengths))
    segs = [scores[i0:i1] for i0, i1 in zip(bounds[:-1], bounds[1:], strict=True)]
    recolour = 1.0
    if prewhiten:
        num = sum(float(np.sum(q[1:] * q[:-1])) for q in segs if len(q) > 1)
        den = sum(float(np.sum(q[:-1] * q[:-1])) for q in segs if len(q) > 1)
        rho = min(max(num / den if den > 0 else 0.0, 0.0), 0.97)
        segs = [np.vstack([q[:1], q[1:] - rho * q[:-1]]) for q in segs]
        recolour = 1.0 / (1.0 - rho)
    meat = np.zeros((p, p))
    for q in segs:
        n = len(q)
        meat += q.T @ q
        for l_ in range(1, min(lag, n - 1) + 1):
            w = float(_parzen(l_ / (lag + 1.0))) if prewhiten else 1.0 - l_ / (lag + 1.0)
            c = q[l_:].T @ q[:-l_]
            meat += w * (c + c.T)
    meat = meat * recolour**2
    ainv = np.linalg.pinv(a)
    return ainv @ meat @ ainv, float(np.linalg.cond(a))


def _normality(resid):
    """D'Agostino–Pearson K² on the per-axis standardized residuals (scipy.stats)."""
    import scipy.stats as st
    r = np.asarray(resid, float)
    z = (r - r.mean(axis=0)) / np.where(r.std(axis=0) > 0, r.std(axis=0), 1.0)
    z = z.ravel()
    if z.size < 20:
        return {"statistic": float("nan"), "pvalue": float("nan"), "skew": float("nan"),
                "excess_kurtosis": float("nan")}
    k2, pv = st.normaltest(z)
    return {"statistic": float(k2), "pvalue": float(pv), "skew": float(st.skew(z)),
            "excess_kurtosis": float(st.kurtosis(z))}


@dataclass
class ForceErrors(FitResult):
    """Force errors of a (calibrated) model on steered-motion data.

    Attributes
    ----------
    error_per_point : float, N — √(J/3N)
    residuals : ndarray (N, 3), N — model minus measured (filtered), camera frame
    measured, predicted : ndarray (N, 3), N
    time : ndarray (N,), s
    source : ndarray (N,) int — index of the recording of each point
    normality : dict — D'Agostino K² statistic, p-value, skew, excess kurtosis
    """

    error_per_point: float
    residuals: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    time: np.ndarray
    source: np.ndarray
    normality: dict
    label: str = "prediction"

    @property
    def n_points(self) -> int:
        return int(self.residuals.shape[0])

    @property
    def rms_per_axis(self) -> np.ndarray:
        """RMS force error per camera axis, N."""
        return np.sqrt(np.mean(self.residuals**2, axis=0))

    def _stats_lines(self):
        nm = self.normality
        return [f"  error per point √(J/3N): {self.error_per_point * 1e12:.4g} pN "
                f"({self.n_points} points)",
                f"  RMS per axis (x, y, z): {format_value(self.rms_per_axis * 1e12, 4)} pN",
                f"  normality (D'Agostino K²): {nm['statistic']:.4g} (p = {nm['pvalue']:.3g}, "
                f"skew {nm['skew']:.3g}, excess kurtosis {nm['excess_kurtosis']:.3g})"]

    def report(self) -> str:
        return "\n".join([f"Force errors ({self.label})"] + self._stats_lines())

    def _stats_dict(self):
        return {"error_per_point": self.error_per_point, "n_points": self.n_points,
                "rms_per_axis": self.rms_per_axis, "normality": self.normality,
                "residuals": self.residuals, "measured": self.measured,
                "predicted": self.predicted, "time": self.time, "source": self.source}

    def to_dict(self) -> dict:
        return {"kind": "force-errors", "label": self.label, **self._stats_dict()}

    @classmethod
    def _stats_from(cls, d):
        arr = {k: np.asarray(d[k], float) for k in ("residuals", "measured", "predicted",
                                                    "time")}
        for k in ("residuals", "measured", "predicted"):
            arr[k] = arr[k].reshape(-1, 3)
        return dict(error_per_point=float(d["error_per_point"]), **arr,
                    source=np.asarray(d["source"], int), normality=dict(d["normality"]))

    @classmethod
    def from_dict(cls, d) -> ForceErrors:
        return cls(**cls._stats_from(d), label=d.get("label", "prediction"))

    def plot(self, fig=None):
        """Measured and model force per axis and the residual histograms (a Figure)."""
        from ..report.forcefit_figures import force_fit_figure
        return force_fit_figure(self, fig=fig)


@dataclass
class ForceModelFit(ForceErrors):
    """Result of :func:`fit_force_model`.

    Attributes (besides those of :class:`ForceErrors`)
    ----------
    variant : str
    params : dict name -> Quantity (value, stderr, unit)
    model : ForceModel — the calibrated model (frame "measurement")
    drag : ndarray (3,), N·s/m; tau : s; delay : s
    cost : float — J, N²; success, message, nfev
    condition : float — condition number of the scaled Jacobian
    start : dict name -> float — the linear-solve starting point
    """

    variant: str = ""
    params: dict = field(default_factory=dict)
    model: ForceModel | None = None
    drag: np.ndarray | None = None
    tau: float = DEFAULT_TAU
    delay: float = 0.0
    cost: float = float("nan")
    success: bool = False
    message: str = ""
    nfev: int = 0
    condition: float = float("nan")
    start: dict = field(default_factory=dict)
    base: dict = field(default_factory=dict)
    label: str = "fit"

    def values(self) -> np.ndarray:
        """The fitted parameter vector (order of ``params``)."""
        return np.array([float(q.value) for q in self.params.values()])

    def stderrs(self) -> np.ndarray:
        return np.array([float(q.stderr) for q in self.params.values()])

    def predict(self, recordings, *, stride=None, settle=None) -> ForceErrors:
        """The same error statistics of the calibrated model on held-out recordings."""
        recs = _as_recordings(recordings)
        var = _variant_from_base(self.variant, self.base)
        theta = self.values()
        settle = 4 * self.tau if settle is None else settle
        segs, _ = _prepare(recs, var, self.drag, self.tau, self.delay, settle, stride,
                           _offsets(self.base))
        prob = _Problem(var, segs, self.tau, [recs[s.source].rate for s in segs])
        pred = prob.model_force(theta)
        return _errors(ForceErrors, prob, pred, segs, label="prediction")

    def report(self) -> str:
        lines = [f"Force-model fit {self.variant!r} (τ = {self.tau:g} s, drag "
                 f"{format_value(self.drag, 4)} N·s/m, delay {self.delay:g} s): "
                 f"{'converged' if self.success else 'NOT converged'} "
                 f"({self.nfev} evaluations; cond(J) scaled = {self.condition:.3g})"]
        lines += self._stats_lines()
        shown = [(k, q) for k, q in self.params.items() if not k.startswith(("b[", "bt["))]
        for k, q in shown:
            lines.append(f"  {k:10s} = {float(q.value):.6g} ± {float(q.stderr):.3g} {q.unit}")
        nb = len(self.params) - len(shown)
        if nb:
            b = np.array([float(q.value) for k, q in self.params.items()
                          if k.startswith(("b[", "bt["))])
            lines.append(f"  bias b: {nb} components, |b| up to {np.max(np.abs(b)) * 1e6:.3g} µm")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"kind": "force-model-fit", "variant": self.variant, "label": self.label,
                "params": {k: q.to_dict() for k, q in self.params.items()},
                "drag": self.drag, "tau": self.tau, "delay": self.delay, "cost": self.cost,
                "success": self.success, "message": self.message, "nfev": self.nfev,
                "condition": self.condition, "start": self.start, "base": self.base,
                **self._stats_dict()}

    @classmethod
    def from_dict(cls, d) -> ForceModelFit:
        """Inverse of :meth:`to_dict` (the calibrated model is rebuilt)."""
        if d.get("kind") != "force-model-fit":
            raise ValueError(f"d: expected a force-model-fit dict, got kind {d.get('kind')!r}")
        params = {k: Quantity.from_dict(q) for k, q in d["params"].items()}
        var = _variant_from_base(d["variant"], d["base"])
        model = var.model(np.array([float(q.value) for q in params.values()]))
        return cls(**cls._stats_from(d), variant=d["variant"], params=params, model=model,
                   drag=np.asarray(d["drag"], float), tau=float(d["tau"]),
                   delay=float(d["delay"]), cost=float(d["cost"]), success=bool(d["success"]),
                   message=str(d["message"]), nfev=int(d["nfev"]),
                   condition=float(d["condition"]), start=dict(d["start"]),
                   base=dict(d["base"]), label=d.get("label", "fit"))


def _offsets(base):
    off = base.get("hall_offsets")
    return None if off is None else np.asarray(off, float)


def _variant_from_base(name, base):
    act = Actuator.from_dict(base["actuator"])
    bd = base["bead"]
    bead = Bead(bd["radius"], bd["saturation_moment"], bd["langevin_a"], bd["name"])
    fm = base.get("flux_matrix")
    return make_variant(name, act, bead, flux_matrix=None if fm is None else np.asarray(fm),
                        fit_bias=base.get("fit_bias"))


def _errors(cls, prob, pred, segs, **kw):
    resid = pred - prob.measured
    n = resid.shape[0]
    src = np.concatenate([np.full(len(s.keep), s.source) for s in segs])
    return cls(error_per_point=float(np.sqrt(np.sum(resid**2) / (3 * n))), residuals=resid,
               measured=prob.measured, predicted=pred,
               time=np.concatenate([s.time for s in segs]), source=src,
               normality=_normality(resid), **kw)


def _as_recordings(recordings):
    from ..io.recording import read_recording
    if isinstance(recordings, (list, tuple)):
        if not recordings:
            raise ValueError("recordings: expected at least one recording, got none")
        return [read_recording(r) for r in recordings]
    return [read_recording(recordings)]


@dataclass
class _FixedModel:
    """Adapter: any ForceModel (frame "measurement") through the fitting machinery."""

    fm: ForceModel

    def __post_init__(self):
        self.inputs = self.fm.inputs
        self.actuator = self.fm.actuator
        self.name = "fixed"

    def evaluate(self, theta, pa, u, want_jac=False):
        return self.fm.force(pa @ self.actuator.rotation.T, u), None


def evaluate_force_model(recordings, model, *, drag, tau=DEFAULT_TAU, delay=0.0,
                         hall_offsets=None, settle=None, stride=None,
                         label="model") -> ForceErrors:
    """The fit's error statistics for a given ForceModel (no fitting), e.g. the nominal
    model a controller uses or the twin's true model.

    Parameters are those of :func:`fit_force_model`; ``model`` is a ForceModel whose
    frame is "measurement" (positions and forces in the camera frame).
    """
    if not isinstance(model, ForceModel):
        raise TypeError(f"model: expected a ForceModel, got {type(model).__name__}")
    if model.frame != "measurement":
        raise ValueError(f"model: expected frame 'measurement' (camera frame), got "
                         f"{model.frame!r}")
    recs = _as_recordings(recordings)
    g = as_array(drag, "drag")
    if g.shape not in ((), (3,)) or np.any(g <= 0):
        raise ValueError(f"drag: expected a positive scalar or 3 positive values (N·s/m), "
                         f"got {g}")
    tau = as_positive(tau, "tau")
    settle = 4 * tau if settle is None else as_positive(settle, "settle", allow_zero=True)
    offs = None if hall_offsets is None else as_array(hall_offsets, "hall_offsets", shape=(6,))
    var = _FixedModel(model)
    segs, _ = _prepare(recs, var, np.broadcast_to(g, (3,)), tau,
                       as_positive(delay, "delay", allow_zero=True), settle, stride, offs)
    prob = _Problem(var, segs, tau, [recs[s.source].rate for s in segs])
    return _errors(ForceErrors, prob, prob.model_force(np.zeros(0)), segs, label=label)


def fit_force_model(recordings, model="current-nominal", *, drag, actuator=None, bead=None,
                    tau=DEFAULT_TAU, delay=0.0, flux_matrix=None, fit_bias=None,
                    hall_offsets=None, settle=None, stride=None, jac="analytic",
                    bias_limit=50e-6, max_nfev=200) -> ForceModelFit:
    """Calibrate a force model from steered motion (drag × velocity, Eq. 2.20–4.18).

    Parameters
    ----------
    recordings : Recording, path, LoopResult or a list of them
        Steered runs (positions in the camera frame {m}); see
        :func:`magprobe.io.read_recording`.
    model : str
        One of :data:`VARIANTS` (see the module docstring).
    drag : float or array (3,), N·s/m
        Drag per camera axis (e.g. from a PSD fit).
    actuator : Actuator, optional
        Base actuator: geometry, rotation, N_c/ℜ_a, nominal Hall gains (default the
        nominal hexapole).  Its bias is ignored (the bias is zero or fitted).
    bead : Bead, optional
        Bead of the model (default nominal M-450).
    tau : float, s
        Low-pass time constant of Eq. 4.9 (default 0.05 s).
    delay : float, s
        Measurement delay: the position of sample k is paired with the inputs of
        sample k − round(delay·rate) (default 0).
    flux_matrix : array (6, 6), optional
        Measured K̂_I for "current-measured"/"current-scaled" (default Eq. 2.19); e.g.
        :func:`magprobe.calibration.identify_flux_matrix` output.
    fit_bias : {None, False, True, "transverse", "full"}
        Charge-bias components to fit (see :func:`make_variant`; default the 12
        components perpendicular to the pole axes for the variants with a bias).
    hall_offsets : array (6,), V, optional
        Subtracted from the Hall voltages before the fit.
    settle : float, s
        Samples this long after each segment start are dropped (default 4τ).
    stride : int, optional
        Keep every ``stride``-th filtered sample (default: about 100 points per second).
    jac : {"analytic", "2-point", "3-point"}
        Jacobian passed to ``least_squares`` (finite differences for checks).
    bias_limit : float, m
        Bound on each bias component (default 50 µm; the charges sit at 900 µm).
    max_nfev : int

    Returns
    -------
    ForceModelFit
    """
    from scipy.optimize import least_squares
    recs = _as_recordings(recordings)
    var = make_variant(model, actuator, bead, flux_matrix=flux_matrix, fit_bias=fit_bias)
    g = as_array(drag, "drag")
    if g.shape not in ((), (3,)) or np.any(g <= 0):
        raise ValueError(f"drag: expected a positive scalar or 3 positive values (N·s/m), "
                         f"got {g}")
    drag3 = np.broadcast_to(g, (3,)).astype(float)
    tau = as_positive(tau, "tau")
    delay = as_positive(delay, "delay", allow_zero=True)
    settle = 4 * tau if settle is None else as_positive(settle, "settle", allow_zero=True)
    if stride is not None:
        stride = as_int(stride, "stride", minimum=1)
    as_choice(jac, "jac", {"analytic", "2-point", "3-point"})
    offs = None if hall_offsets is None else as_array(hall_offsets, "hall_offsets", shape=(6,))
    segs, _ = _prepare(recs, var, drag3, tau, delay, settle, stride, offs)
    rates = [recs[s.source].rate for s in segs]
    prob = _Problem(var, segs, tau, rates)
    theta0 = prob.linear_start()
    z0 = theta0 / var.scale
    lo, hi = var.bounds(as_positive(bias_limit, "bias_limit"))
    lo, hi = lo / var.scale, hi / var.scale
    z0 = np.clip(z0, lo, hi)
    # small dense SVDs: BLAS threads only add contention (10x slower on a loaded machine)
    with threadpool_limits(1):
        sol = least_squares(prob.residual_z, z0, jac=prob.jac_z if jac == "analytic" else jac,
                            bounds=(lo, hi), x_scale="jac", method="trf", max_nfev=max_nfev,
                            xtol=1e-12, ftol=1e-12, gtol=1e-10)
    theta = sol.x * var.scale
    pred, jmat = prob._eval(theta, True)
    resid = pred - prob.measured
    # the filtered residuals are AR(1)-like over ~τ: AR(1)-prewhitened scores, Parzen
    # window of 2τ on what is left (see _hac_covariance; plain Newey–West with a 20τ
    # window gave 10–30 % too small errors, coverage 0.87–0.93 of the 2σ intervals)
    step = segs[0].keep[1] - segs[0].keep[0] if len(segs[0].keep) > 1 else 1
    lag = int(np.ceil(2 * tau * rates[0] / step))
    cov, _ = _hac_covariance(jmat, resid, [len(s.keep) for s in segs], lag)
    cond = float(np.linalg.cond(prob.jac_z(sol.x)))
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    params = {n: Quantity(float(v), float(e), u)
              for n, v, e, u in zip(var.names, theta, se, var.units, strict=True)}
    base = {"actuator": var.actuator.to_dict(),
            "bead": {"radius": var.bead.radius, "saturation_moment": var.bead.saturation_moment,
                     "langevin_a": var.bead.langevin_a, "name": var.bead.name},
            "flux_matrix": None if flux_matrix is None else np.asarray(flux_matrix).tolist(),
            "fit_bias": var.bias_mode,
            "hall_offsets": None if offs is None else offs.tolist()}
    return _errors(ForceModelFit, prob, pred, segs, variant=model, params=params,
                   model=var.model(theta), drag=drag3, tau=tau, delay=delay,
                   cost=float(np.sum(resid**2)), success=bool(sol.success),
                   message=str(sol.message), nfev=int(sol.nfev), condition=cond,
                   start=dict(zip(var.names, map(float, theta0), strict=True)), base=base,
                   label="fit")


__all__ = ["DEFAULT_TAU", "PARAMETRIC_GAUGE", "VARIANTS", "ForceErrors", "ForceModelFit", "Variant",
           "evaluate_force_model", "fit_force_model", "lowpass_filters", "make_variant"]
