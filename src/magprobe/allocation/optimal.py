"""Exact minimum-norm current allocation anywhere in the workspace (docs/physics.md §6, Eq. 3.4).

``OptimalAllocator(model).solve(p, F_d)`` returns the global minimizer of |u|²
subject to F(p, u) = F_d for a linear-bead :class:`~magprobe.ForceModel` (currents
or Hall set-points, either frame, any pole count).  The problem is a QCQP with three
quadratic equality constraints uᵀM_k u = F_k; its stationary points satisfy
(E − Σλ_k M_k)u = 0, so λ lies on the determinant surface det(E − Σλ_k M_k) = 0 and
|u|² = λ·F there.  The algorithm (compiled, :mod:`._kernels`):

1. scale-invariance: u* = √|F_d| · u*_unit(F_d/|F_d|) (Eq. 2.15);
2. **certified** — a few Newton steps on the convex Lagrangian dual
   min_μ λ_max(M_d + μ₁N₁ + μ₂N₂) (= max λ·F s.t. E − Σλ_k M_k ⪰ 0), whose value bounds
   |u|² from below.  A KKT point with E − Σλ_k M_k ⪰ 0 (a smooth dual minimizer, or any
   point found below reaching the bound within 1e-9) is the global optimum, proved:
   ``certified`` in :meth:`solve_detailed` (≈ 100 % of cases for the nominal K_I, 16–18 %
   for the measured one in the camera frame);
3. **searched** — otherwise (the dual is not tight: the global optimum has
   E − Σλ_k M_k with one negative eigenvalue, i.e. it lies on the second sheet of the
   determinant surface), damped KKT Newton from

   a. ``n_starts`` points spread over the dual's top two-dimensional eigenspace, and
   b. the sheet search: multiplier directions ω on a polar grid of the hemisphere
      ω·F > 0 (``sheet_rings`` rings × ``sheet_phi`` directions plus the pole); along
      each ray the outer two sheets are met at λ = ω/σ_j(Σω_k M_k) (σ_j the top and the
      second eigenvalue), where the eigenvector satisfies the stationarity exactly and
      Newton only has to meet the constraints,

   and the feasible stationary point of least norm is returned.  The search is not a
   proof: it is validated against a 64-start reference (KKT Newton from random inputs,
   itself checked against multi-start SLSQP) on 4×10⁴ random cases per model
   (tests/allocation/test_allocation_global.py, benchmarks/allocation.py).

The ± sign (±u give the same force) is fixed by the previous solution when one is
given, else by making the largest-magnitude input positive.

Unreachable forces.  If some weights c with c·F_d > 0 make Σ c_k M_k negative
semidefinite, no input produces F_d (c·F(u) ≤ 0 for every u): the dual value
min_{c·d = 1} λ_max(Σ c_k M_k) is ≤ 0.  A quadrupole (poles in one plane) has M_z = 0 in
that plane, so any force with a z component is unreachable there (and off the plane
only forces toward it are, or nearly: pushing away needs thousands of amperes).  When
the KKT solve fails, the allocator computes this dual value; if it is ≤ 0, or its
bound |u|² ≥ |F_d|/(s·value) (s = max|M|) exceeds n·limit² (so every solution has
some |u_i| above the limit), it raises :class:`UnreachableForceError` (a
``ValueError``: the control loop flags the sample INFEASIBLE and stops) instead of
returning a wrong answer.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, as_int, as_positive
from . import _kernels as kern
from ._base import (
    AllocationResult,
    apply_limit,
    check_model,
    frame_map,
    prepare,
)
from .wrappers import align_sign

#: A failed case counts as unreachable when the dual bound on the least |u| exceeds
#: this multiple of the input limit times √n (1: every solution breaks the limit).
UNREACHABLE_FACTOR = 1.0


class UnreachableForceError(ValueError):
    """No inputs of the actuator produce the requested force at that position."""


def dual_value(m, d) -> float:
    """min over c with c·d = 1 of λ_max(Σ_k c_k M_k) for one scaled form m (3, n, n).

    Convex in the two free coordinates of c; minimized by Nelder–Mead (scipy) from
    c = d and from c along each axis that d has a component on.  Its inverse bounds the
    least |u|² with uᵀM_k u = d_k from below; ≤ 0 means no u reaches d.
    """
    from scipy.optimize import minimize
    d = np.asarray(d, dtype=float) / np.linalg.norm(d)
    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)

    def top(mu):
        c = d + mu[0] * e1 + mu[1] * e2
        return np.linalg.eigvalsh(np.einsum("k,kab->ab", c, m))[-1]

    best = top(np.zeros(2))
    for k in range(3):
        if abs(d[k]) > 1e-12:                 # c = e_k/d_k satisfies c·d = 1
            ck = np.eye(3)[k] / d[k]
            starts = np.array([ck @ e1, ck @ e2])
            r = minimize(top, starts, method="Nelder-Mead",
                         options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 2000})
            best = min(best, float(r.fun), top(starts))
    r = minimize(top, np.zeros(2), method="Nelder-Mead",
                 options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 2000})
    return float(min(best, r.fun))


class OptimalAllocator:
    """Exact (global) minimum-norm inputs for a linear-bead force model.

    Parameters
    ----------
    model : ForceModel
        Linear-bead model (``magnetization="linear"``); any frame, currents or Hall
        inputs.  For a Langevin bead use :class:`LangevinAllocator`.
    n_starts : int
        KKT Newton starts spread over the dual's top eigenspace (default 8).
    dual_iterations : int
        Newton steps on the dual problem (default 5).
    limit : float, optional
        Per-input limit (A or V); default ``model.input_limit``.
    sheet_rings, sheet_phi : int
        Polar grid of multiplier directions for the sheet search of uncertified cases
        (``sheet_rings`` rings of ``sheet_phi`` directions plus the pole; default 3 × 8;
        ``sheet_rings=0`` turns the search off).
    """

    def __init__(self, model, n_starts: int = 8, dual_iterations: int = 5, limit=None,
                 sheet_rings: int = 3, sheet_phi: int = 8):
        model = check_model(model)
        if not model.linear:
            raise ValueError("model: expected a linear-bead ForceModel (magnetization='linear'); "
                             "for a Langevin bead use LangevinAllocator")
        self.model = model
        self.n_starts = as_int(n_starts, "n_starts", minimum=1)
        self.dual_iterations = as_int(dual_iterations, "dual_iterations", minimum=0)
        self.limit = model.input_limit if limit is None else as_positive(limit, "limit")
        self.sheet_rings = as_int(sheet_rings, "sheet_rings", minimum=0)
        self.sheet_phi = as_int(sheet_phi, "sheet_phi", minimum=1)
        self._charges = np.ascontiguousarray(model.charges)
        self._t = np.ascontiguousarray(model.input_to_flux)
        self._alpha = float(model.bead.susceptibility)
        self._w = frame_map(model)
        self._maxit = 30

    def __repr__(self):
        return f"OptimalAllocator({self.model!r}, n_starts={self.n_starts})"

    # ------------------------------------------------------------------ core
    def _run(self, pa, f, previous):
        n = pa.shape[0]
        k = self.model.n_poles
        if previous is None:
            refs = np.zeros((n, k))
            use_ref = False
        else:
            prev = as_array(previous, "previous", last_shape=(k,))
            refs = np.ascontiguousarray(np.broadcast_to(prev.reshape(-1, k)
                                                        if prev.ndim > 1 else prev, (n, k)))
            use_ref = True
        u, lam, res, cert, gap = kern.solve_batch(pa, f, self._charges, self._t, self._alpha,
                                                  self._w, refs, use_ref, self.n_starts,
                                                  self._maxit, self.dual_iterations,
                                                  self.sheet_rings, self.sheet_phi)
        bad = (np.linalg.norm(f, axis=1) > 0) & ~(res < 1e-10)
        if np.any(bad):
            self._raise_failed(pa[bad], f[bad], n)
        return u, lam, cert, gap

    def quadratic_form_actuation(self, pa) -> np.ndarray:
        """M (3, n, n) at one actuation-frame position pa (3,) m (model frame forces)."""
        k = self.model.n_poles
        out = np.empty((3, k, k))
        kern.quadratic_form_point(np.ascontiguousarray(pa, dtype=float), self._charges,
                                  self._t, self._alpha, self._w, out)
        return out

    def _raise_failed(self, pa, f, n):
        """Raise UnreachableForceError when a failed case is unreachable, else
        FloatingPointError (a KKT solve that did not converge)."""
        k = self.model.n_poles
        for pi, fi in zip(pa, f, strict=True):
            m = self.quadratic_form_actuation(pi)
            sc = np.max(np.abs(m))
            dual = dual_value(m / sc, fi) if sc > 0 else 0.0
            fn = np.linalg.norm(fi)
            u2 = fn / (sc * dual) if dual > 0 else np.inf
            if u2 > k * (UNREACHABLE_FACTOR * self.limit) ** 2:
                pm = self.model.to_model_frame(pi)
                why = ("no inputs give a force with this direction there" if dual <= 0 else
                       f"it needs |u| >= {np.sqrt(u2):.3g} {self.model.input_unit}, the "
                       f"limit is {self.limit:.3g} {self.model.input_unit} per pole")
                if self._planar():
                    why += ("; the poles lie in one plane, so forces out of it cannot be "
                            "produced in that plane and only forces toward it off the plane")
                raise UnreachableForceError(
                    f"F_d: {len(f)} of {n} forces are not reachable with this {k}-pole "
                    f"actuator, e.g. F_d = {np.round(fi * 1e12, 3).tolist()} pN at p = "
                    f"{np.round(pm * 1e6, 2).tolist()} µm ({why})")
        raise FloatingPointError(
            f"OptimalAllocator: the KKT solve did not converge for {len(f)} of {n} "
            "cases (a singular configuration?)")

    def _planar(self) -> bool:
        c = self._charges - self._charges.mean(axis=0)
        return bool(np.linalg.svd(c, compute_uv=False)[-1] <= 1e-9 * np.max(np.abs(c)))

    def solve(self, p, F_d, *, previous=None, saturate: bool = False,
              full_output: bool = False):
        """Minimum-norm inputs for the desired force.

        Parameters
        ----------
        p : array (..., 3), m
            Bead positions in the model frame.
        F_d : array (..., 3), N
            Desired forces in the model frame (broadcast against ``p``).
        previous : array (..., n), optional
            Previous inputs (A or V); fixes the ± branch so consecutive set-points do
            not flip sign.
        saturate : bool
            Scale solutions beyond the limit down to it (direction kept; flagged).
        full_output : bool
            Return an :class:`AllocationResult` instead of the inputs.

        Returns
        -------
        inputs : ndarray (..., n), A or V  (or an AllocationResult)
        """
        if full_output:
            return self.solve_detailed(p, F_d, previous=previous, saturate=saturate)
        _, pa, f, shape = prepare(self.model, p, F_d)
        u, _, _, _ = self._run(pa, f, previous)
        if saturate:
            u, _, _ = apply_limit(u, self.limit, True)
        return u.reshape(shape + (self.model.n_poles,))

    def solve_detailed(self, p, F_d, *, previous=None, saturate: bool = False):
        """Like :meth:`solve` but returns an :class:`AllocationResult` (force, errors,
        KKT residual, multipliers ``extra["lambda"]`` (A²/N or V²/N), feasibility,
        saturation, certificates and ``extra["dual_gap"]`` = |u|²/bound − 1)."""
        pm, pa, f, shape = prepare(self.model, p, F_d)
        u, lam, cert, gap = self._run(pa, f, previous)
        m = self.model.quadratic_form(pm)                               # (N,3,n,n)
        mu = np.einsum("nkab,nb->nka", m, u)
        r = u - np.einsum("nk,nka->na", lam, mu)
        un = np.linalg.norm(u, axis=1)
        kkt = np.where(un > 0, np.linalg.norm(r, axis=1) / np.where(un > 0, un, 1.0), 0.0)
        u_out, feasible, saturated = apply_limit(u, self.limit, saturate)
        return AllocationResult.build(
            self.model, pm, u_out, f, feasible, saturated, self.limit, shape,
            kkt_residual=kkt, certified=cert,
            extra={"lambda": lam, "dual_gap": gap, "unsaturated_inputs": u})

    def unit_solution(self, p, directions):
        """u*_unit (..., n) for |F| = 1 N along ``directions`` (normalized), A/√N or V/√N."""
        d = as_array(directions, "directions", last_shape=(3,))
        nrm = np.linalg.norm(d, axis=-1, keepdims=True)
        if np.any(nrm == 0):
            raise ValueError("directions: expected non-zero vectors, got a zero vector")
        return self.solve(p, d / nrm)

    def tracker(self, mode: str = "global", recheck: int = 100, n_keep: int = 4):
        """A stateful single-point solver for control loops (see :class:`AllocationTracker`)."""
        return AllocationTracker(self, mode=mode, recheck=recheck, n_keep=n_keep)


#: Primed memories of fresh trackers (:meth:`AllocationTracker.prime`), by problem;
#: at most ``_PRIMED_MAX`` kept (oldest dropped first), ≈ 0.36 MB each.
_PRIMED: dict = {}
_PRIMED_MAX = 16


class AllocationTracker:
    """Warm-started single-point allocation along a trajectory.

    Keeps the previous solution so that consecutive set-points stay on one ± branch.

    Parameters
    ----------
    allocator : OptimalAllocator
    mode : {"global", "fast", "warm"}
        Default ``"global"`` (the compiled loop reproduces it). ``"global"``: every call
        runs the full global search, then aligns the sign with the previous solution.
        ``"fast"``: the last full search's ``n_keep`` least-norm KKT points (the optimum and
        its runners-up) are each continued by KKT Newton from the previous sample, the
        least-norm one is returned (so a runner-up overtaking the optimum hands over at
        once), and it is checked against the Lagrangian certificate (1 + 1e-9) E − Σλ_k
        M_k ≻ 0 (a Cholesky factorization).

        *Certified* (proved global, weak duality): a sample whose returned point passes
        that check (``certified``).  *Searched only* (not proved): every other sample;
        it is the least-norm point the tracked branches, the stored searches and the
        search below reach, validated against the full search and a 64-start
        reference on trapping and tracking paths (benchmarks/allocation.py,
        ``in_kernel``).

        When the optimum carries the certificate, or for runners-up more than ``LAZY``
        above it in |u|², the runners-up get one Newton step only (they stay tracked as
        starts; none of them can be below a certified optimum).  Uncertified smooth
        steps run the *rolling search*: every ``ROLL_EVERY``-th such call, ``ROLL_RAYS``
        ray(s) of the full search's sheet grid (1 + ``sheet_rings`` × ``sheet_phi``
        multiplier directions, cycled) at this sample's problem, each converged KKT
        point merged into the tracked set (``slices``; one that undercuts the tracked
        optimum is a ``birth`` and is returned at once).  The trade: a branch born
        below the tracked ones between two passes over a ray is found within
        ``ROLL_EVERY`` × (1 + rings × phi) uncertified samples (75 with the defaults),
        for 15–22 µs more on one sample in ``ROLL_EVERY`` (measured), instead of a
        ≈ 0.5 ms full search every ``recheck`` samples; the dual's eigenspace starts of
        the full search are not repeated.  ``ROLL_RAYS = 0`` restores the scheduled full search
        every ``recheck`` uncertified calls.  The full search still runs when the
        optimum's Newton fails or there is no previous solution (``fallbacks``), and
        after an uncertified handover (branches crossing: an untracked one may be
        lower) when no stored search is near (``rechecks``; with one near, the handover
        is treated as a jump, below); a recheck that finds a smaller norm than the
        continued one counts as a ``switch``.

        A step that is not smooth (the position moved more than ``STEP_RADIUS`` or the
        force turned more than ``STEP_ANGLE`` since the last call: trapping, where the
        feedback force turns at random) starts instead from the candidates of the
        nearest stored full search in force direction (within ``MEMORY_RADIUS`` and
        ``MEMORY_ANGLE``; a ring buffer of ``MEMORY``; the unit solution depends only on
        (p, F̂) and scales as √|F|), or from the previous candidates when the previous
        force is nearer in direction, widened to the three nearest stored searches when
        uncertified, and runs the full search when none is stored near (``misses``),
        or when the result is uncertified and its |u|²/|F| exceeds ``MEMORY_RISE``
        times the nearest stored optimum's (``rises``).  :meth:`prime` stores full
        searches at a trap's set point before the loop starts, so that a held bead's
        jumps do not miss.  The whole decision is one compiled function,
        :func:`._kernels.tracker_solve`, with the state in arrays (:meth:`fast_state`);
        the compiled loop (:func:`magprobe.control.fastloop.run_loop_compiled`) calls
        the same function on the same arrays, so both loops make the same decisions.
        ``"warm"``: Newton from the previous solution only (falls
        back to the global solve when Newton fails; it can stay on a local minimum after the
        global optimum switched branch).
    recheck : int
        ``"fast"`` mode with ``ROLL_RAYS = 0``: uncertified calls between scheduled full
        searches (default 100; the rolling search replaces them otherwise).
    n_keep : int
        ``"fast"`` mode: candidates continued (default 4).

    Attributes
    ----------
    counts : dict
        ``calls``; ``certified`` (fast: the continued optimum carried the certificate);
        ``continued`` (fast: uncertified continued optimum accepted); ``remembered``
        (fast: uncertified, started from stored searches after a jump); ``handovers``
        (fast: a runner-up became the least norm); ``full`` (full searches);
        ``fallbacks`` (full searches forced by a failed Newton or no previous
        solution); ``rechecks`` (scheduled full searches, and those after an uncertified
        handover); ``switches`` (a recheck found a norm smaller by more than 1e-9
        relative); ``misses`` (a jump with no stored search near: full search);
        ``rises`` (a jump whose uncertified result failed the rise test: full search);
        ``slices`` (rolling-search slices run); ``births`` (a slice found a point below
        the tracked optimum).
    """

    MODES = ("global", "fast", "warm")
    #: names of :attr:`counts`, in the order of the compiled counter array
    COUNT_NAMES = ("calls", "certified", "continued", "remembered", "handovers", "full",
                   "fallbacks", "rechecks", "switches", "misses", "rises", "slices",
                   "births")
    #: "fast": a step counts as smooth (continue the candidates) within these, m and rad
    STEP_RADIUS, STEP_ANGLE = 0.2e-6, np.radians(3.0)
    #: "fast": stored full searches (ring buffer) and how near a jump must land to one
    MEMORY, MEMORY_RADIUS, MEMORY_ANGLE = 1024, 1.0e-6, np.radians(10.0)
    #: "fast": an uncertified result from stored searches is accepted only when its
    #: |u|²/|F| is at most this multiple of the nearest stored optimum's
    MEMORY_RISE = 1.1
    #: "fast": runners-up more than this relative |u|² above the optimum get one Newton
    #: step per sample instead of a converged solve (see :func:`._kernels._continue`)
    LAZY = 0.25
    #: "fast": the lazy factor after :meth:`prime` (the stored searches are then dense:
    #: measured global on the trapping paths; 0.1 without priming gave 1–4 non-global
    #: samples in 6000–18,000, benchmarks/allocation.py)
    PRIMED_LAZY = 0.1
    #: "fast": the rolling search (see the class docstring): sheet-search rays per slice
    #: (0 turns it off: a scheduled full search every ``recheck`` uncertified calls) and
    #: uncertified continued calls per slice
    ROLL_RAYS, ROLL_EVERY = 1, 3

    def __init__(self, allocator: OptimalAllocator, mode: str = "global", recheck: int = 100,
                 n_keep: int = 4):
        if mode not in self.MODES:
            raise ValueError(f"mode: expected one of {self.MODES}, got {mode!r}")
        self.allocator = allocator
        self.mode = mode
        self.recheck = as_int(recheck, "recheck", minimum=1)
        self.n_keep = as_int(n_keep, "n_keep", minimum=1)
        a = allocator
        model = a.model
        rot = model.frame == "measurement"
        self._arot = np.ascontiguousarray(model._rot if rot else np.eye(3))
        tp = np.zeros(kern.TP_SIZE)
        tp[[kern.TP_STEP_R, kern.TP_STEP_COS, kern.TP_MEM_R, kern.TP_MEM_COS, kern.TP_RISE,
            kern.TP_RECHECK, kern.TP_STARTS, kern.TP_MAXIT, kern.TP_DUAL, kern.TP_RINGS,
            kern.TP_PHI, kern.TP_ROTATE, kern.TP_VALID, kern.TP_LAZY, kern.TP_ROLL_RAYS,
            kern.TP_ROLL_EVERY]] = (
            self.STEP_RADIUS, np.cos(self.STEP_ANGLE), self.MEMORY_RADIUS,
            np.cos(self.MEMORY_ANGLE), self.MEMORY_RISE, self.recheck, a.n_starts, a._maxit,
            a.dual_iterations, a.sheet_rings, a.sheet_phi, float(rot),
            model.actuator.valid_radius, self.LAZY, self.ROLL_RAYS if a.sheet_rings else 0,
            self.ROLL_EVERY)
        self._tp = tp
        self.reset()

    def reset(self):
        """Forget the previous solution and zero the counters."""
        k = self.allocator.model.n_poles
        self._u = None
        self._lam = None
        mm, kk = self.MEMORY, self.n_keep
        # the "fast" state, in arrays the compiled decision (kern.tracker_solve) updates
        self._ts = np.zeros(kern.TS_SIZE, dtype=np.int64)
        self._cu, self._cl = np.zeros((kk, k)), np.zeros((kk, 3))
        self._last, self._uprev = np.zeros(6), np.zeros(k)
        self._mem = (np.zeros((mm, 3)), np.zeros((mm, 3)), np.zeros((mm, kk, k)),
                     np.zeros((mm, kk, 3)), np.zeros(mm, dtype=np.int64), np.zeros(mm))
        self._counts = np.zeros(len(self.COUNT_NAMES), dtype=np.int64)
        self._tp[kern.TP_LAZY] = self.LAZY                # prime() lowers it
        self._out = np.zeros(k)
        a = self.allocator
        # the compiled decision's arguments after (p, f), built once (per-call Python
        # overhead of solve() in mode "fast": ~2 µs instead of ~8 µs)
        self._fast_args = (a._charges, a._t, a._alpha, a._w, self._arot, *self.fast_state(),
                           self._out)

    @property
    def counts(self) -> dict:
        """The counters (see the class docstring), as a dict of ints."""
        return dict(zip(self.COUNT_NAMES, self._counts.tolist(), strict=True))

    @property
    def fresh(self) -> bool:
        """True until the tracker solves or is primed (after :meth:`reset` again)."""
        if self.mode == "fast":
            return not self._ts.any() and not self._counts.any()
        return self._u is None and not self._counts.any()

    @property
    def previous(self):
        if self.mode == "fast":
            return self._uprev.copy() if self._ts[kern.TS_HAVE_U] else None
        return None if self._u is None else self._u.copy()

    @property
    def model(self):
        """The allocator's force model (the loop computes the model force with it)."""
        return self.allocator.model

    def fast_state(self) -> tuple:
        """The "fast" state arrays in :func:`._kernels.tracker_solve` argument order
        (from ``tp`` to ``counts``), for a compiled loop that calls the same decision."""
        return (self._tp, self._ts, self._cu, self._cl, self._last, self._uprev,
                *self._mem, self._counts)

    def prime(self, p, n_directions: int = 1000):
        """"fast" mode: store full searches at position ``p`` (3,) m (model frame) for
        ``n_directions`` force directions (a Fibonacci sphere) in the memory of stored
        searches, before the loop starts (≈ 0.5 ms CPU each).

        A trap's set point is known before its loop runs: primed there, a held bead's
        jumps (the feedback force turns at random) land next to a stored search instead
        of starting a full search in the loop (``misses``).  Primed entries are ordinary
        memory entries (the ring buffer overwrites them in turn); the counters are not
        changed.  The lazy factor drops to ``PRIMED_LAZY`` until :meth:`reset` (measured
        global with the default 1000 directions on held-bead paths; reset, or use a
        fresh tracker, before steering away from the primed point).  Both loop
        engines prime a fresh tracker for a set-point run
        (:func:`magprobe.control.loop.prime_for_set_point`).
        Returns ``self``.
        """
        if self.mode != "fast":
            raise ValueError(f"prime: the tracker's mode must be 'fast', got {self.mode!r}")
        n = as_int(n_directions, "n_directions", minimum=1)
        pm = np.asarray(p, dtype=float)
        if pm.shape != (3,) or not np.isfinite(pm).all():
            raise ValueError(f"p: expected a finite (3,) position, got {p!r}")
        self.allocator.model.check_position(pm)
        a = self.allocator
        # a fresh tracker's memory after priming is a function of the problem alone:
        # reused within the process (a trapping stage primes every K_p run at one point)
        fresh = self.fresh
        key = (pm.tobytes(), n, self.n_keep, self.MEMORY, self._tp.tobytes(),
               a._charges.shape, a._t.shape,
               a._charges.tobytes(), a._t.tobytes(), np.asarray(a._alpha).tobytes(),
               a._w.tobytes(), self._arot.tobytes())
        hit = _PRIMED.get(key) if fresh else None
        if hit is not None:
            self._ts[:] = hit[0]
            for dst, src in zip(self._mem, hit[1], strict=True):
                dst[...] = src
        else:
            k = np.arange(n) + 0.5
            z = 1.0 - 2.0 * k / n
            phi = np.pi * (1.0 + 5.0 ** 0.5) * k
            r = np.sqrt(1.0 - z * z)
            dirs = np.ascontiguousarray(np.stack([r * np.cos(phi), r * np.sin(phi), z], 1))
            kern.tracker_prime(pm, dirs, a._charges, a._t, a._alpha, a._w, self._arot,
                               self._tp, self._ts, *self._mem, self.n_keep)
            if fresh:
                if len(_PRIMED) >= _PRIMED_MAX:
                    _PRIMED.pop(next(iter(_PRIMED)))
                _PRIMED[key] = (self._ts.copy(), tuple(m.copy() for m in self._mem))
        self._tp[kern.TP_LAZY] = self.PRIMED_LAZY
        return self

    def _accept(self, u, lam):
        if self._u is not None:
            u = align_sign(u, self._u)
        self._u, self._lam = u, lam
        return u.copy()

    def _fast(self, p, f):
        code = kern.tracker_solve(p, f, *self._fast_args)
        if code != kern.TRACK_OK:
            if code == kern.TRACK_NONFINITE:
                raise ValueError("p, F_d: expected finite values, got NaN/inf")
            a = self.allocator
            pa = a.model.check_position(p)             # raises outside the valid region
            a._raise_failed(pa.reshape(1, 3), f.reshape(1, 3), 1)
        return self._out.copy()

    def solve(self, p, F_d):
        """Inputs (n,) for one position (3,) m and force (3,) N (model frame)."""
        a = self.allocator
        p = np.asarray(p, dtype=float)
        f = np.asarray(F_d, dtype=float)
        if p.shape != (3,) or f.shape != (3,):
            raise ValueError(f"p, F_d: expected shapes (3,) and (3,), got {p.shape} and {f.shape}")
        if self.mode == "fast":                 # the kernel checks finiteness (cheaper)
            return self._fast(p, f)
        if not (np.isfinite(p).all() and np.isfinite(f).all()):
            raise ValueError("p, F_d: expected finite values, got NaN/inf")
        pa = a.model.check_position(p)
        k = a.model.n_poles
        self._counts[0] += 1
        if not np.any(f):
            self._u = np.zeros(k)
            self._lam = None
            return np.zeros(k)
        if self.mode == "warm" and self._lam is not None and np.any(self._u):
            u, lam, res = kern.solve_warm(pa, f, a._charges, a._t, a._alpha, a._w,
                                          self._u, self._lam, a._maxit)
            if res < 1e-10:
                return self._accept(u, lam)
        refs = (self._u if self._u is not None else np.zeros(k)).reshape(1, k)
        u, lam, res, _, _ = kern.solve_batch(pa.reshape(1, 3), f.reshape(1, 3), a._charges,
                                             a._t, a._alpha, a._w, refs, self._u is not None,
                                             a.n_starts, a._maxit, a.dual_iterations,
                                             a.sheet_rings, a.sheet_phi)
        if not res[0] < 1e-10:
            a._raise_failed(pa.reshape(1, 3), f.reshape(1, 3), 1)
        self._u, self._lam = u[0], lam[0]
        return u[0].copy()
