"""Compact real-time allocation (docs/physics.md §6, Eq. 3.5–3.6).

Per force orientation r̂(θ, φ) = [cosθ cosφ, cosθ sinφ, sinθ] on a grid, each unit
input (the exact minimum-norm solution for |F| = 1 N) is fitted over a cube as a
polynomial in the position; with the quadratic basis this is exactly the seed's
I_i ≈ P̄ᵀ C_i(θ, φ) P̄, P̄ = [x, y, z, 1] (10 coefficients per input), either as the
second-order Taylor expansion at the centre (Eq. 3.5, ``method="taylor"``) or by
least squares over a grid in the cube (Eq. 3.6, ``method="ls"``).  Cubic (20) and
quartic (35 coefficients) bases are the richer options.

Evaluation: bilinear interpolation of the coefficients between the four
surrounding orientations, each corner's ± branch aligned with the first corner's
(by the sign of the dot product of their centre solutions), then
u = √|F| · Σ_b coef_b · basis_b(p/h) with h the cube half-width.  Positions outside
the fitted cube raise ``ValueError`` (``outside="raise"``, default) or are solved by
the exact :class:`OptimalAllocator` (``outside="exact"``).  The same evaluation is
written as a self-contained C99 file by :meth:`CompactAllocator.to_c`.

Switch regions: where the global optimum switches branch inside the cube (the
fitted branch folds, e.g. near the symmetric orientations θ ∈ {0, ±45°},
φ ∈ {k·45°} of the hexapole) no smooth fit is accurate.  :meth:`CompactAllocator.fit`
therefore checks the table against the forward model at seeded random cases (24 per
position block of a 4×4×4 split of the cube and per orientation cell) and flags the
blocks whose worst relative force error exceeds ``flag_tolerance`` (0.5 %) in
``mask``; :meth:`~CompactAllocator.solve` hands those cases to the exact solver and the
C export returns 3 for them (the caller's exact solver or tracker takes over).

Accuracy of the default ``fit(model)`` (nominal hexapole, quartic basis, 37×72
orientations, 10 pN, ±45 µm cube, 20k cases independent of the validation cases):
worst relative force error 0.67 %, p99 0.39 %, median 0.14 %, with 14.8 % of the
cases flagged (11.1 % of the blocks).  Without the mask the same table's worst case
is 9.2 % (the quadratic basis: 8.8 %, p99 1.8 %).  The Taylor form is accurate near
the centre (error ∝ r³) and diverges in the corners.
"""

from __future__ import annotations

import json
from pathlib import Path

import numba
import numpy as np

from .._validation import as_array, as_choice, as_int, as_positive
from . import _kernels as kern
from ._base import AllocationResult, apply_limit, check_model, prepare, relative_force_error
from .optimal import OptimalAllocator

#: Monomials of the scaled position (x, y, z) = p/h per basis (exponent triples).
BASES = {
    "quadratic": [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (2, 0, 0), (0, 2, 0), (0, 0, 2),
                  (1, 1, 0), (1, 0, 1), (0, 1, 1)],
}
BASES["cubic"] = BASES["quadratic"] + [(3, 0, 0), (0, 3, 0), (0, 0, 3), (2, 1, 0), (2, 0, 1),
                                       (1, 2, 0), (0, 2, 1), (1, 0, 2), (0, 1, 2), (1, 1, 1)]
BASES["quartic"] = BASES["cubic"] + [(i, j, 4 - i - j) for i in range(4, -1, -1)
                                     for j in range(4 - i, -1, -1)]


def orientation_grid(n_theta: int, n_phi: int):
    """θ (n_theta,) from −π/2 to π/2 inclusive and φ (n_phi,) from −π (periodic), rad."""
    theta = np.linspace(-np.pi / 2, np.pi / 2, n_theta)
    phi = -np.pi + 2 * np.pi * np.arange(n_phi) / n_phi
    return theta, phi


def orientation_vectors(theta, phi):
    """r̂(θ, φ) = [cosθ cosφ, cosθ sinφ, sinθ] (Fig. 2.7), broadcast, shape (..., 3)."""
    theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
    return np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)], -1)


def basis_matrix(x, basis: str):
    """Monomials (..., n_basis) of scaled positions x (..., 3)."""
    ex = np.array(BASES[basis])
    return np.prod(x[..., None, :] ** ex, axis=-1)


#: Position blocks per axis of the switch-region mask (BLOCKS³ = 64 bits per cell).
BLOCKS = 4
#: ``status`` codes of :meth:`CompactAllocator.evaluate` (the C export returns the same).
OK, OUTSIDE, NONFINITE, FLAGGED = 0, 1, 2, 3


@numba.njit(cache=True)
def _eval_kernel(p, f, coef, exps, half, n_theta, n_phi, mask, out, status):
    """Evaluate the compact model: p (n,3) m, f (n,3) N -> out (n, n_in), status (n,).
    Returns the count of entries outside the cube (left as NaN; the wrapper raises or
    falls back).  Status: 0 ok, 1 outside, 3 in a flagged block (out holds the estimate).

    coef (n_theta-1, n_phi, 4, n_in, nb): per orientation cell, the coefficients of its
    four corners (00, 10, 01, 11 in (θ, φ)), all on one continuous branch.  mask
    (n_theta-1, n_phi) int64: bit (bx·4 + by)·4 + bz set where the position block
    (bx, by, bz) of the 4×4×4 split of the cube is flagged for that cell.
    """
    n = p.shape[0]
    nu = coef.shape[3]
    nb = exps.shape[0]
    dth = np.pi / (n_theta - 1)
    dph = 2.0 * np.pi / n_phi
    outside = 0
    xb = np.empty(nb)
    pw = np.ones((3, 5))                  # powers 0..4 of x, y, z
    wb = np.empty((4, nb))
    for k in range(n):
        x = p[k, 0] / half
        y = p[k, 1] / half
        z = p[k, 2] / half
        if abs(x) > 1.0 or abs(y) > 1.0 or abs(z) > 1.0:
            outside += 1
            status[k] = 1
            for a in range(nu):
                out[k, a] = np.nan
            continue
        status[k] = 0
        fn = np.sqrt(f[k, 0] * f[k, 0] + f[k, 1] * f[k, 1] + f[k, 2] * f[k, 2])
        if fn == 0.0:
            for a in range(nu):
                out[k, a] = 0.0
            continue
        sz = f[k, 2] / fn
        if sz > 1.0:
            sz = 1.0
        elif sz < -1.0:
            sz = -1.0
        th = np.arcsin(sz)
        ph = np.arctan2(f[k, 1], f[k, 0])
        ti = (th + 0.5 * np.pi) / dth
        i0 = int(np.floor(ti))
        if i0 > n_theta - 2:
            i0 = n_theta - 2
        if i0 < 0:
            i0 = 0
        wt = ti - i0
        tj = (ph + np.pi) / dph
        jf = np.floor(tj)
        wp = tj - jf
        j0 = int(jf) % n_phi
        bx = min(int((x + 1.0) * 0.5 * BLOCKS), BLOCKS - 1)
        by = min(int((y + 1.0) * 0.5 * BLOCKS), BLOCKS - 1)
        bz = min(int((z + 1.0) * 0.5 * BLOCKS), BLOCKS - 1)
        if (mask[i0, j0] >> ((bx * BLOCKS + by) * BLOCKS + bz)) & 1:
            status[k] = 3
        w0 = (1.0 - wt) * (1.0 - wp)
        w1 = wt * (1.0 - wp)
        w2 = (1.0 - wt) * wp
        w3 = wt * wp
        for q in range(1, 5):
            pw[0, q] = pw[0, q - 1] * x
            pw[1, q] = pw[1, q - 1] * y
            pw[2, q] = pw[2, q - 1] * z
        for b in range(nb):
            xb[b] = pw[0, exps[b, 0]] * pw[1, exps[b, 1]] * pw[2, exps[b, 2]]
        sf = np.sqrt(fn)
        for b in range(nb):                 # corner weights × √|F| folded into the basis
            wb[0, b] = sf * w0 * xb[b]
            wb[1, b] = sf * w1 * xb[b]
            wb[2, b] = sf * w2 * xb[b]
            wb[3, b] = sf * w3 * xb[b]
        cell = coef[i0, j0]
        for a in range(nu):
            acc = 0.0
            for c in range(4):
                for b in range(nb):
                    acc += cell[c, a, b] * wb[c, b]
            out[k, a] = acc
    return outside


class CompactAllocator:
    """Fitted real-time inverse model (see the module docstring).

    Build with :meth:`fit` or :meth:`load`.

    Attributes
    ----------
    coef : ndarray (n_theta - 1, n_phi, 4, n, n_basis)
        Per orientation cell (θ_i..θ_i+1, φ_j..φ_j+1) and corner (00, 10, 01, 11), the
        coefficients of each unit input, A/√N (or V/√N), per monomial of the scaled
        position p/h.  The four corners of a cell lie on one continuous solution
        branch (continued from corner 00 by Newton), so the interpolation never mixes
        branches or signs; across cells the table follows the global optimum.
    half_width : float
        Half-width h of the fitted cube, m.
    basis : {"quadratic", "cubic", "quartic"}
    method : {"ls", "taylor"}
    mask : ndarray (n_theta - 1, n_phi) of int64
        Switch-region flags: bit (bx·4 + by)·4 + bz of a cell is set where the fit's
        validation found a force error above ``meta["flag_tolerance"]`` in position
        block (bx, by, bz) of the 4×4×4 split of the cube (zeros: nothing flagged).
    flagged : {"exact", "accept"}
        What :meth:`solve` does with inputs in a flagged block: hand them to the exact
        :class:`OptimalAllocator` (needs the model; the default when one is given) or
        keep the compact estimate.
    """

    def __init__(self, coef, half_width, basis="quadratic", method="ls", limit=3.0,
                 meta=None, model=None, outside="raise", mask=None, flagged=None):
        self.coef = np.ascontiguousarray(as_array(coef, "coef"))
        self.basis = as_choice(basis, "basis", set(BASES))
        nb = len(BASES[self.basis])
        if (self.coef.ndim != 5 or self.coef.shape[2] != 4 or self.coef.shape[3] < 2
                or self.coef.shape[4] != nb):
            raise ValueError(f"coef: expected shape (n_theta-1, n_phi, 4, n_inputs, {nb}), "
                             f"got {self.coef.shape}")
        if model is not None and model.n_poles != self.coef.shape[3]:
            raise ValueError(f"model: expected a {self.coef.shape[3]}-pole model for this "
                             f"table, got {model.n_poles} poles")
        self.half_width = as_positive(half_width, "half_width")
        self.method = as_choice(method, "method", {"ls", "taylor"})
        self.limit = as_positive(limit, "limit")
        self.meta = dict(meta or {})
        self.outside = as_choice(outside, "outside", {"raise", "exact"})
        self.model = model
        cells = self.coef.shape[:2]
        self.mask = np.zeros(cells, dtype=np.int64) if mask is None else np.asarray(mask)
        if self.mask.dtype.kind not in "iu":
            raise TypeError(f"mask: expected an integer bit mask, got dtype {self.mask.dtype}")
        self.mask = np.ascontiguousarray(self.mask).view(np.int64)
        if self.mask.shape != cells:
            raise ValueError(f"mask: expected shape {cells}, got {self.mask.shape}")
        self.flagged = as_choice("exact" if flagged is None and model is not None
                                 else flagged or "accept", "flagged", {"exact", "accept"})
        self._exact = None
        if self.outside == "exact" or self.flagged == "exact":
            if model is None:
                raise ValueError("model: outside='exact' and flagged='exact' need the "
                                 "ForceModel for the fallback")
            self._exact = OptimalAllocator(model)
        self._exps = np.ascontiguousarray(np.array(BASES[self.basis], dtype=np.int64))

    @property
    def n_poles(self) -> int:
        """Number of inputs n of the table."""
        return self.coef.shape[3]

    @property
    def n_theta(self) -> int:
        return self.coef.shape[0] + 1

    @property
    def n_phi(self) -> int:
        return self.coef.shape[1]

    def __repr__(self):
        return (f"CompactAllocator(method={self.method!r}, basis={self.basis!r}, "
                f"grid={self.n_theta}x{self.n_phi}, half_width={self.half_width * 1e6:.1f} µm)")

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(cls, model, *, half_width: float = 45e-6, n_theta: int = 37, n_phi: int = 72,
            n_grid: int = 7, method: str = "ls", basis: str = "quartic",
            taylor_step: float = 1e-6, outside: str = "raise", allocator=None,
            continuation_steps: int = 3, flag_tolerance: float | None = 0.005,
            flag_samples: int = 24, flag_seed: int = 0):
        """Fit the compact model to the exact minimum-norm solutions.

        Parameters
        ----------
        model : ForceModel
            Linear-bead model (the one the exact solver uses).
        half_width : float
            Half-width of the cube, m (45 µm: the seed's 90 µm cube).
        n_theta, n_phi : int
            Orientation grid (θ including both poles; φ periodic).
        n_grid : int
            Positions per axis of the least-squares grid (method "ls").
        method : {"ls", "taylor"}
            Eq. 3.6 (least squares over the cube) or Eq. 3.5 (Taylor at the centre,
            by central differences of the exact solution with ``taylor_step`` m).
        basis : {"quadratic", "cubic", "quartic"}
            P̄ᵀCP̄ (10 terms, the seed's Eq. 3.5–3.6 form), the full cubic (20) or quartic
            (35, the default: at the default grid, before the mask, median force error
            0.17 % against the quadratic's 0.27 %) polynomial.
        outside : {"raise", "exact"}
            What :meth:`solve` does outside the cube.
        allocator : OptimalAllocator, optional
            The exact solver (default ``OptimalAllocator(model)``).
        continuation_steps : int
            Newton continuation steps from the centre (and from the cell's reference
            orientation) to each fitted point; where continuation fails the global
            solution is used (counted in ``meta["continuation_fallbacks"]``).
        flag_tolerance : float or None
            After the fit, ``flag_samples`` seeded random cases per position block
            (4×4×4 blocks of the cube) and orientation cell, each at a random orientation
            inside the cell, are checked against the forward model; blocks where any
            relative force error exceeds ``flag_tolerance`` are flagged (``mask``), and
            :meth:`solve` hands their cases to the exact solver.  These are the regions
            where the optimum switches branch (the fitted branch folds inside the
            cube).  Half the 1 % target by default, a margin for what the samples miss;
            ``None`` flags nothing.
        flag_samples, flag_seed : int
            Cases per block and cell, and the seed of their generator.
        """
        model = check_model(model)
        h = as_positive(half_width, "half_width")
        n_theta = as_int(n_theta, "n_theta", minimum=3)
        n_phi = as_int(n_phi, "n_phi", minimum=4)
        method = as_choice(method, "method", {"ls", "taylor"})
        basis = as_choice(basis, "basis", set(BASES))
        model.check_position(np.array([h, h, h]), "half_width")
        exact = OptimalAllocator(model) if allocator is None else allocator
        if not isinstance(exact, OptimalAllocator) or exact.model is not model:
            raise TypeError("allocator: expected an OptimalAllocator of the same model")
        theta, phi = orientation_grid(n_theta, n_phi)
        if method == "ls":
            n_grid = as_int(n_grid, "n_grid", minimum=3)
            g = np.linspace(-1.0, 1.0, n_grid)
            xs = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
            design = basis_matrix(xs, basis)
            if design.shape[0] < design.shape[1]:
                raise ValueError(f"n_grid: {n_grid}³ points are too few for the {basis} basis")
            fitmap = np.linalg.pinv(design)                      # (nb, npos)
        else:
            step = as_positive(taylor_step, "taylor_step") / h
            xs = _taylor_stencil(step)
            eye = np.eye(len(xs))[:, :, None] * np.ones(model.n_poles)   # (npos, npos, n)
            fitmap = _taylor_coefficients(eye, step, basis)[:, 0, :].T
        dirs = orientation_vectors(theta[:, None], phi[None, :])      # (nt, np, 3)
        res = exact.solve_detailed(np.zeros(3), dirs)                  # |F| = 1 N
        u_nodes = np.array(res.inputs)
        lam_nodes = np.ascontiguousarray(res.extra["lambda"])
        # sign continuity along φ and from row to row (the cells continue branches anyway)
        for i in range(n_theta):
            if i > 0 and u_nodes[i, 0] @ u_nodes[i - 1, 0] < 0:
                u_nodes[i, 0] *= -1
            for j in range(1, n_phi):
                if u_nodes[i, j] @ u_nodes[i, j - 1] < 0:
                    u_nodes[i, j] *= -1
        model.check_position(xs * h, "half_width")
        rot = np.ascontiguousarray(model.actuator.rotation if model.frame == "measurement"
                                   else np.eye(3))
        coef, fails = kern.fit_cells(
            np.ascontiguousarray(dirs), np.ascontiguousarray(u_nodes), lam_nodes,
            np.ascontiguousarray(xs), h, rot, np.ascontiguousarray(fitmap), exact._charges,
            exact._t, exact._alpha, exact._w, as_int(continuation_steps, "continuation_steps",
                                                     minimum=1),
            exact._maxit, exact.n_starts,
            exact.dual_iterations)
        nb = len(BASES[basis])
        if method == "taylor" and nb > 10:
            coef[..., 10:] = 0.0
        meta = {"n_grid": n_grid if method == "ls" else None, "taylor_step": taylor_step,
                "continuation_fallbacks": int(fails),
                "input_unit": model.input_unit, "frame": model.frame,
                "inputs": model.inputs, "model": repr(model)}
        comp = cls(coef, h, basis=basis, method=method, limit=exact.limit, meta=meta,
                   model=model, outside=outside)
        if flag_tolerance is not None:
            tol = as_positive(flag_tolerance, "flag_tolerance")
            comp.mask = switch_mask(comp, model, tol, as_int(flag_samples, "flag_samples",
                                                                minimum=1),
                                    as_int(flag_seed, "flag_seed", minimum=0))
            comp.meta.update(flag_tolerance=tol, flag_samples=flag_samples,
                             flag_seed=flag_seed, flagged_fraction=comp.flagged_fraction)
        return comp

    @property
    def flagged_fraction(self) -> float:
        """Fraction of (orientation cell, position block) pairs that are flagged."""
        bits = np.unpackbits(self.mask.view(np.uint8))
        return float(bits.sum() / bits.size)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, p, F_d):
        """Raw evaluation without validation: p (n,3) m, F_d (n,3) N (C-contiguous float64)
        -> inputs (n, n_in) and a status (n,) int8: ``OK`` (0), ``OUTSIDE`` (1, NaN row)
        or ``FLAGGED`` (3, a switch-region block: the row holds the compact estimate)."""
        out = np.empty((p.shape[0], self.n_poles))
        status = np.empty(p.shape[0], dtype=np.int8)
        _eval_kernel(p, F_d, self.coef, self._exps, self.half_width, self.n_theta,
                     self.n_phi, self.mask, out, status)
        return out, status

    def solve(self, p, F_d, *, saturate: bool = False, full_output: bool = False,
              refine: int = 0):
        """Inputs (..., n) for forces F_d (..., 3) N at positions p (..., 3) m (model frame).

        Raises ``ValueError`` for positions outside the fitted cube unless the
        allocator was built with ``outside="exact"``.  Cases in a flagged block
        (``mask``) are solved exactly when ``flagged="exact"``.

        ``refine=k`` (Python only; needs the model) runs k fixed-point corrections
        F_c ← F_c + (F_d − F(p, u(F_c))) with the forward model: the median force error
        drops by ~30× per step; the worst cases (near orientations where the optimum
        switches branch) are not improved.
        """
        p = as_array(p, "p", last_shape=(3,))
        f = as_array(F_d, "F_d", last_shape=(3,))
        shape = np.broadcast_shapes(p.shape[:-1], f.shape[:-1])
        pl = np.ascontiguousarray(np.broadcast_to(p, shape + (3,)).reshape(-1, 3))
        fl = np.ascontiguousarray(np.broadcast_to(f, shape + (3,)).reshape(-1, 3))
        refine = as_int(refine, "refine", minimum=0)
        if refine and self.model is None:
            raise ValueError("refine: needs the ForceModel (pass model= to load())")
        u = self._solve_flat(pl, fl)
        if refine:
            pm, _, _, _ = prepare(self.model, pl, fl)
            fc = fl.copy()
            for _ in range(refine):
                fc = fc + (fl - self.model.force(pm, u))
                u = self._solve_flat(pl, np.ascontiguousarray(fc))
        u_out, feasible, saturated = apply_limit(u, self.limit, saturate)
        if not full_output:
            return u_out.reshape(shape + (self.n_poles,))
        if self.model is None:
            raise ValueError("full_output: needs the ForceModel (pass model= to load())")
        pm, _, _, _ = prepare(self.model, pl, fl)
        return AllocationResult.build(self.model, pm, u_out, fl, feasible, saturated,
                                      self.limit, shape)

    def _solve_flat(self, pl, fl):
        u, status = self.evaluate(pl, fl)
        if self.flagged == "exact":
            hand = status == FLAGGED
            if np.any(hand):
                u[hand] = self._exact.solve(pl[hand], fl[hand])
        bad = status == OUTSIDE
        if np.any(bad):
            n_out = int(np.count_nonzero(bad))
            if self.outside == "raise":
                worst = np.max(np.abs(pl[bad])) * 1e6
                raise ValueError(f"p: expected positions inside the fitted cube |p_i| <= "
                                 f"{self.half_width * 1e6:.1f} µm, got {n_out} outside "
                                 f"(max |p_i| = {worst:.1f} µm)")
            u[bad] = self._exact.solve(pl[bad], fl[bad])
        return u

    def c_matrices(self):
        """The quadratic model as symmetric 4×4 matrices C_i with u_i = P̄ᵀ C_i P̄ per unit
        force, P̄ = [x, y, z, 1] in m: shape (n_theta-1, n_phi, 4, n, 4, 4) (quadratic basis
        only; per cell and corner)."""
        if self.basis != "quadratic":
            raise ValueError(f"basis: c_matrices needs the quadratic basis, got {self.basis!r}")
        h = self.half_width
        c = self.coef
        out = np.zeros(c.shape[:4] + (4, 4))
        out[..., 3, 3] = c[..., 0]
        for k in range(3):
            out[..., k, 3] = out[..., 3, k] = c[..., 1 + k] / (2 * h)
            out[..., k, k] = c[..., 4 + k] / h**2
        for idx, (a, b) in zip((7, 8, 9), ((0, 1), (0, 2), (1, 2)), strict=True):
            out[..., a, b] = out[..., b, a] = c[..., idx] / (2 * h**2)
        return out

    def force_errors(self, model=None, n: int = 20000, seed: int = 0, magnitude: float = 10e-12,
                     refine: int = 0):
        """Relative force errors |F(p, u) − F_d|/|F_d| at n random (p in the cube,
        direction) cases; returns a dict (worst, p99, median, mean) and the errors."""
        model = self.model if model is None else check_model(model)
        if model is None:
            raise ValueError("model: needed to evaluate force errors")
        rng = np.random.default_rng(seed)
        p = rng.uniform(-self.half_width, self.half_width, (n, 3))
        d = rng.normal(size=(n, 3))
        f = magnitude * d / np.linalg.norm(d, axis=1, keepdims=True)
        u = self.solve(p, f, refine=refine)
        err = relative_force_error(model.force(p, u), f)
        own = self.evaluate(np.ascontiguousarray(p), np.ascontiguousarray(f))[1] == OK
        stats = {"worst": float(err.max()), "p99": float(np.quantile(err, 0.99)),
                 "median": float(np.median(err)), "mean": float(err.mean()), "n": n,
                 "flagged_fraction": float(1.0 - own.mean()),
                 "worst_unflagged": float(err[own].max()) if own.any() else 0.0,
                 "p99_unflagged": float(np.quantile(err[own], 0.99)) if own.any() else 0.0}
        return stats, err

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> Path:
        """Write the table as .npz (coefficients + JSON metadata)."""
        path = Path(path)
        meta = {"half_width": self.half_width, "basis": self.basis, "method": self.method,
                "limit": self.limit, "meta": self.meta, "format": "magprobe-compact-2"}
        np.savez(path, coef=self.coef, mask=self.mask, meta=np.array(json.dumps(meta)))
        return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")

    @classmethod
    def load(cls, path, model=None, outside: str = "raise",
             flagged: str | None = None) -> CompactAllocator:
        """Read a table written by :meth:`save` (pass ``model`` for full_output,
        ``outside="exact"`` or ``flagged="exact"``, the default with a model).  Tables
        of format 1 (before the switch-region mask) load with nothing flagged.

        A table with flagged blocks needs the model (its switch regions are solved
        exactly): without ``model`` it is a ValueError unless ``flagged="accept"`` says
        the compact estimate (force errors above the table's ``flag_tolerance``) is
        wanted there."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"path: expected an existing .npz file, got {str(path)!r}")
        with np.load(path, allow_pickle=False) as z:
            coef = z["coef"]
            mask = z["mask"] if "mask" in z.files else None
            meta = json.loads(str(z["meta"]))
        if meta.get("format") not in ("magprobe-compact-1", "magprobe-compact-2"):
            raise ValueError(f"path: not a magprobe compact table ({path})")
        if model is None and flagged is None and mask is not None and np.any(mask):
            frac = float(np.unpackbits(np.ascontiguousarray(mask).view(np.uint8)).mean())
            tol = meta.get("meta", {}).get("flag_tolerance")
            raise ValueError(
                f"model: the table {path} flags {frac:.1%} of its blocks (switch regions "
                f"where its force error exceeds {tol}): pass model= (the ForceModel it was "
                f"fitted to) so they are solved exactly, or flagged='accept' to keep the "
                f"table's estimate there")
        return cls(coef, meta["half_width"], basis=meta["basis"], method=meta["method"],
                   limit=meta["limit"], meta=meta["meta"], model=model, outside=outside,
                   mask=mask, flagged=flagged)

    def to_c(self, directory, name: str = "magprobe_compact") -> tuple[Path, Path]:
        """Write ``<name>.h`` and ``<name>.c`` (C99, self-contained, needs only <math.h>).

        API: ``int <name>_solve(const double p[3], const double f[3], double u[N])``
        with N = ``<NAME>_N_INPUTS`` (the number of poles)
        returns 0 on success, 1 outside the cube (u unchanged), 2 for non-finite input,
        3 in a flagged switch-region block (u holds the estimate: hand the case to the
        exact solver); ``int <name>_solve_batch(int n, const double *p, const double *f,
        double *u, signed char *status)`` returns the number of cases not solved (status
        per case as above; ``status`` may be NULL).  Units as in Python (m, N, A or V).
        """
        from ._cgen import write_c
        return write_c(self, Path(directory), name)


def switch_mask(comp, model, tolerance, samples, seed, chunk=200_000):
    """Flag the (orientation cell, position block) pairs where the compact model misses.

    ``samples`` seeded random cases per pair (uniform in the cell's θ, φ and in the
    block) are evaluated with the (unmasked) table and the forward ``model``; a pair is
    flagged where any relative force error exceeds ``tolerance``.  Returns the mask
    (n_theta - 1, n_phi) int64 (see :class:`CompactAllocator`).
    """
    nt, nph = comp.n_theta, comp.n_phi
    nblk = BLOCKS**3
    rng = np.random.default_rng(seed)
    cells = (nt - 1) * nph
    total = cells * nblk * samples
    bad = np.zeros(cells * nblk, dtype=bool)
    free = CompactAllocator(comp.coef, comp.half_width, basis=comp.basis, method=comp.method,
                            limit=comp.limit, flagged="accept")
    for start in range(0, total, chunk):
        idx = np.arange(start, min(start + chunk, total))
        pair = idx // samples
        cell, blk = pair // nblk, pair % nblk
        th = -np.pi / 2 + (cell // nph + rng.uniform(size=idx.size)) * np.pi / (nt - 1)
        ph = -np.pi + (cell % nph + rng.uniform(size=idx.size)) * 2 * np.pi / nph
        d = orientation_vectors(th, ph)
        b3 = np.stack([blk // BLOCKS**2, (blk // BLOCKS) % BLOCKS, blk % BLOCKS], -1)
        x = -1.0 + (b3 + rng.uniform(size=(idx.size, 3))) * (2.0 / BLOCKS)
        p = np.ascontiguousarray(x * comp.half_width)
        f = np.ascontiguousarray(10e-12 * d)
        u, _ = free.evaluate(p, f)
        err = relative_force_error(model.force(p, u), f)
        np.logical_or.at(bad, pair, ~(err <= tolerance))
    bits = bad.reshape(cells, nblk).astype(np.uint64) << np.arange(nblk, dtype=np.uint64)
    return np.bitwise_or.reduce(bits, axis=1).view(np.int64).reshape(nt - 1, nph)


def _taylor_stencil(step):
    """Scaled positions for central differences: centre, ±e_k, ±e_k±e_l (k < l)."""
    pts = [np.zeros(3)]
    e = np.eye(3)
    for k in range(3):
        pts += [step * e[k], -step * e[k]]
    for k in range(3):
        for m in range(k + 1, 3):
            for sk in (1, -1):
                for sm in (1, -1):
                    pts.append(step * (sk * e[k] + sm * e[m]))
    return np.array(pts)


def _taylor_coefficients(u, step, basis):
    """Second-order Taylor coefficients (scaled coordinates) from the stencil values
    u (m, 19, n); cubic terms are zero (Taylor to second order)."""
    nb = len(BASES[basis])
    c = np.zeros(u.shape[:1] + (u.shape[2], nb))
    u0 = u[:, 0]
    c[:, :, 0] = u0
    for k in range(3):
        up, um = u[:, 1 + 2 * k], u[:, 2 + 2 * k]
        c[:, :, 1 + k] = (up - um) / (2 * step)
        c[:, :, 4 + k] = (up - 2 * u0 + um) / (2 * step**2)
    idx = 7
    base = 7
    for _k in range(3):
        for _m in range(_k + 1, 3):
            pp, pm, mp_, mm = (u[:, base + q] for q in range(4))
            c[:, :, idx] = (pp - pm - mp_ + mm) / (4 * step**2)
            idx += 1
            base += 4
    return c
