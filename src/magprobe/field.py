"""Vectorized kernels for the field of magnetic point charges (docs/physics.md §2, §5).

No validation happens here: these are the inner kernels that the validated layer
(:mod:`magprobe.force`) and the compiled loops call.  Every function broadcasts
over leading axes: positions ``p`` are ``(..., 3)``, charge positions ``charges``
are ``(..., n, 3)`` (usually ``(n, 3)``; n = 6 for the hexapole), fluxes ``flux`` are
``(..., n)``.

Units: positions in m, flux in Wb, field in T.  A pole carrying flux Φ_i behaves
as a magnetic charge q_i = Φ_i/μ0 at ``charges[i]``, so

    B(p) = (1/4π) Σ_i Φ_i (p − c_i)/|p − c_i|³ = S(p) Φ,

with the 3×n *distribution matrix* S (units 1/m²).  In the dissertation's
normalized coordinates (p̂ = p/ρ) the same kernel gives the charge-bead matrix
R̂ = 4π ρ² S, and L̂_k = ∂(R̂ᵀR̂)/∂p̂_k.
"""

from __future__ import annotations

import numba
import numpy as np

FOUR_PI = 4.0 * np.pi
_EYE3 = np.eye(3)


def charge_positions(rho, directions, bias=None):
    """Effective charge positions c_i = ρ u_i + b_i.

    Parameters
    ----------
    rho : float
        Charge distance from the centre, m.
    directions : array (n, 3)
        Unit pole directions.
    bias : array (n, 3), optional
        Per-charge bias vectors, m.
    """
    c = rho * np.asarray(directions, dtype=float)
    if bias is not None:
        c = c + np.asarray(bias, dtype=float)
    return c


def _separation(p, charges):
    r = np.asarray(p, dtype=float)[..., None, :] - charges          # (..., n, 3)
    d2 = np.einsum("...ij,...ij->...i", r, r)
    inv_d = 1.0 / np.sqrt(d2)
    return r, inv_d


def distribution_matrix(p, charges):
    """S(p), shape (..., 3, n), such that B = S Φ (units 1/m² when p is in m)."""
    r, inv_d = _separation(p, charges)
    return np.swapaxes(r * (inv_d**3)[..., None], -1, -2) / FOUR_PI


def distribution_jacobian(p, charges):
    """∂S_ai/∂p_b, shape (..., 3, 3, n), symmetric and traceless in (a, b)."""
    r, inv_d = _separation(p, charges)
    i3 = inv_d**3
    i5 = inv_d**5
    rr = r[..., :, None] * r[..., None, :]                            # (...,n,3,3)
    t = _EYE3 * i3[..., None, None] - 3.0 * rr * i5[..., None, None]
    return np.moveaxis(t, -3, -1) / FOUR_PI


def distribution_hessian(p, charges):
    """∂²S_ai/∂p_b∂p_c, shape (..., 3, 3, 3, n), fully symmetric in (a, b, c)."""
    r, inv_d = _separation(p, charges)
    i5 = inv_d**5
    i7 = inv_d**7
    e = _EYE3
    d_r = (e[:, :, None] * r[..., None, None, :]
           + e[:, None, :] * r[..., None, :, None]
           + e[None, :, :] * r[..., :, None, None])                   # (...,n,3,3,3)
    rrr = r[..., :, None, None] * r[..., None, :, None] * r[..., None, None, :]
    t = -3.0 * d_r * i5[..., None, None, None] + 15.0 * rrr * i7[..., None, None, None]
    return np.moveaxis(t, -4, -1) / FOUR_PI


def field(p, charges, flux):
    """Flux density B(p), shape (..., 3), T."""
    return np.einsum("...ai,...i->...a", distribution_matrix(p, charges), flux)


def field_jacobian(p, charges, flux):
    """∂B_a/∂p_b, shape (..., 3, 3), T/m (symmetric, traceless)."""
    return np.einsum("...abi,...i->...ab", distribution_jacobian(p, charges), flux)


def field_hessian(p, charges, flux):
    """∂²B_a/∂p_b∂p_c, shape (..., 3, 3, 3), T/m²."""
    return np.einsum("...abci,...i->...abc", distribution_hessian(p, charges), flux)


def flux_gradient_matrices(p, charges):
    """G_k = sym(Sᵀ ∂_k S), shape (..., 3, n, n), 1/m⁵.

    For a linear bead of susceptibility α (A·m²/T) the force is
    F_k = α Φᵀ G_k Φ = (α/2) ∂_k |B|².
    """
    s = distribution_matrix(p, charges)
    ds = distribution_jacobian(p, charges)                            # (...,3a,3k,n)
    g = np.einsum("...ai,...akj->...kij", s, ds)
    return 0.5 * (g + np.swapaxes(g, -1, -2))


def charge_bead_matrix(p_hat, charges_hat):
    """R̂(p̂, ĉ), shape (..., 3, n): column i is (p̂ − ĉ_i)/|p̂ − ĉ_i|³ (dimensionless)."""
    return FOUR_PI * distribution_matrix(p_hat, charges_hat)


def gradient_matrices(p_hat, charges_hat):
    """L̂_k(p̂) = ∂(R̂ᵀR̂)/∂p̂_k, shape (..., 3, n, n) (dimensionless, symmetric)."""
    return 2.0 * FOUR_PI**2 * flux_gradient_matrices(p_hat, charges_hat)


# --------------------------------------------------------------------------- Langevin

_SERIES_X = 0.05      # below this, the 5-term series is exact to ~1e-13 relative
_SERIES_SLOPE_X = 0.1


def _ratio_series(x2):
    return (1.0 / 3.0 - x2 / 45.0 + 2.0 * x2**2 / 945.0 - x2**3 / 4725.0
            + 2.0 * x2**4 / 93555.0)


def langevin(x):
    """Langevin function L(x) = coth x − 1/x (odd; a Taylor series near 0)."""
    x = np.asarray(x, dtype=float)
    return x * langevin_ratio(x)


def langevin_ratio(x):
    """L(x)/x, finite at 0 (→ 1/3); series for |x| < 0.05 (no cancellation)."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < _SERIES_X
    xs = np.where(small, 1.0, x)
    return np.where(small, _ratio_series(x * x), (1.0 / np.tanh(xs) - 1.0 / xs) / xs)


def langevin_ratio_slope(x):
    """(d/dx [L(x)/x]) / x, finite at 0 (→ −2/45)."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < _SERIES_SLOPE_X
    xs = np.where(small, 1.0, x)
    lx = 1.0 / np.tanh(xs) - 1.0 / xs
    dl = 1.0 / xs**2 - 1.0 / np.sinh(xs) ** 2
    big = (dl / xs - lx / xs**2) / xs
    x2 = x * x
    series = (-2.0 / 45.0 + 8.0 * x2 / 945.0 - 6.0 * x2**2 / 4725.0
              + 16.0 * x2**3 / 93555.0)
    return np.where(small, series, big)


def susceptibility_factor(bmag, alpha, m_s, a, langevin_bead):
    """Effective α(|B|) with F = α(|B|) (∂B/∂p) B: α (linear) or m_s L(a|B|)/|B|."""
    if not langevin_bead:
        return np.full(np.shape(bmag), alpha)
    return m_s * a * langevin_ratio(a * bmag)


def force_from_flux(p, charges, flux, alpha, m_s=0.0, a=0.0, langevin_bead=False):
    """Force on the bead, shape (..., 3), N.

    Linear bead: F = α J B; Langevin bead: F = m_s L(a|B|) J B/|B|, with J = ∂B/∂p.
    """
    s = distribution_matrix(p, charges)
    ds = distribution_jacobian(p, charges)
    b = np.einsum("...ai,...i->...a", s, flux)
    jac = np.einsum("...abi,...i->...ab", ds, flux)
    jb = np.einsum("...ab,...b->...a", jac, b)
    if not langevin_bead:
        return alpha * jb
    bmag = np.sqrt(np.einsum("...a,...a->...", b, b))
    return susceptibility_factor(bmag, alpha, m_s, a, True)[..., None] * jb


# --------------------------------------------------------------------------- compiled

@numba.njit(cache=True, fastmath=False)
def _langevin_ratio_scalar(x):
    if abs(x) < _SERIES_X:
        x2 = x * x
        return (1.0 / 3.0 - x2 / 45.0 + 2.0 * x2 * x2 / 945.0 - x2 * x2 * x2 / 4725.0
                + 2.0 * x2 * x2 * x2 * x2 / 93555.0)
    return (1.0 / np.tanh(x) - 1.0 / x) / x


@numba.njit(cache=True, fastmath=False, inline="always")
def _offset_point(p, charges, i):
    """p − c_i (m) and 1/|p − c_i| (1/m): the geometry of one point source."""
    r0 = p[0] - charges[i, 0]
    r1 = p[1] - charges[i, 1]
    r2 = p[2] - charges[i, 2]
    return r0, r1, r2, 1.0 / np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)


@numba.njit(cache=True, fastmath=False)
def distribution_point(p, charges, out_s, out_ds):
    """Compiled single-point S (3, n) and ∂S/∂p (3, 3, n) of the point-charge model.

    ``out_s[a, i]`` = (p − c_i)_a / (4π|p − c_i|³) (1/m², T per Wb of pole i) and
    ``out_ds[a, b, i]`` = ∂S_ai/∂p_b (1/m³); the compiled counterpart of
    :func:`distribution_matrix` and :func:`distribution_jacobian` for one position
    p (3,) m, used by the allocation kernels.
    """
    inv4pi = 1.0 / (4.0 * np.pi)
    for i in range(charges.shape[0]):
        r0, r1, r2, inv_d = _offset_point(p, charges, i)
        i3 = inv_d * inv_d * inv_d * inv4pi
        i5 = 3.0 * i3 * inv_d * inv_d
        r = (r0, r1, r2)
        for a in range(3):
            out_s[a, i] = r[a] * i3
            for b in range(3):
                out_ds[a, b, i] = -r[a] * r[b] * i5
            out_ds[a, a, i] += i3


@numba.njit(cache=True, fastmath=False)
def force_point(p, charges, flux, alpha, m_s, a, langevin_bead, out_b, out_f):
    """Compiled single-point kernel: writes B (T) into out_b and F (N) into out_f.

    Same formula as :func:`force_from_flux`; used inside compiled loops (the twin).
    """
    b0 = 0.0
    b1 = 0.0
    b2 = 0.0
    j00 = j01 = j02 = j11 = j12 = j22 = 0.0
    inv4pi = 1.0 / (4.0 * np.pi)
    for i in range(charges.shape[0]):
        rx, ry, rz, inv_d = _offset_point(p, charges, i)
        i3 = inv_d * inv_d * inv_d * flux[i] * inv4pi
        i5 = 3.0 * i3 * inv_d * inv_d
        b0 += rx * i3
        b1 += ry * i3
        b2 += rz * i3
        j00 += i3 - rx * rx * i5
        j11 += i3 - ry * ry * i5
        j22 += i3 - rz * rz * i5
        j01 -= rx * ry * i5
        j02 -= rx * rz * i5
        j12 -= ry * rz * i5
    out_b[0] = b0
    out_b[1] = b1
    out_b[2] = b2
    if langevin_bead:
        bm = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        g = m_s * a * _langevin_ratio_scalar(a * bm)
    else:
        g = alpha
    out_f[0] = g * (j00 * b0 + j01 * b1 + j02 * b2)
    out_f[1] = g * (j01 * b0 + j11 * b1 + j12 * b2)
    out_f[2] = g * (j02 * b0 + j12 * b1 + j22 * b2)


@numba.njit(cache=True, parallel=False)
def force_batch_compiled(p, charges, flux, alpha, m_s, a, langevin_bead):
    """Compiled batch force: p (m, 3) m, flux (m, n) Wb -> F (m, 3) N (n charges)."""
    n = p.shape[0]
    out = np.empty((n, 3))
    bb = np.empty(3)
    ff = np.empty(3)
    for k in range(n):
        force_point(p[k], charges, flux[k], alpha, m_s, a, langevin_bead, bb, ff)
        out[k, 0] = ff[0]
        out[k, 1] = ff[1]
        out[k, 2] = ff[2]
    return out
