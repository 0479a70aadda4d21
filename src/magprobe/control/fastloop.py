"""The compiled closed loop: P/PI controller → exact allocator → plant, no Python per sample.

:func:`run_loop_compiled` runs the same loop as :func:`magprobe.control.loop.run_loop`
(measure → safety → controller → allocation → saturation → apply → advance, at the
camera rate) inside one numba kernel per block of samples, for the standard pieces
only:

* a plant with a ``compiled_step()`` hook (the twin: :meth:`magprobe.twin.Twin.
  compiled_step` hands over its stepping kernel, its camera read-out and its live
  state tables; this module imports nothing from the twin);
* a :class:`~magprobe.control.controllers.PController` or
  :class:`~magprobe.control.controllers.PIController`;
* an :class:`~magprobe.allocation.OptimalAllocator` or its tracker, or the seed's
  linearized :class:`~magprobe.allocation.ConstantConstraints` (its affine map,
  :meth:`~magprobe.allocation.ConstantConstraints.affine`: allocation ``"affine"``);
* the twin's command latency (processing + magnetization lag of the presets): each
  command joins a queue and takes effect that many inner steps later, the frame's
  stepping split where one falls due, exactly as :meth:`Twin.apply`/``advance`` do
  (commands still queued at the end go back to the twin);
* the essential trips of a :class:`~magprobe.control.safety.SafetyMonitor`;
* the simulated seconds covered, to :mod:`magprobe.progress` (once per block; the
  planned duration counts, even after a stop, as in the Python loop).

Samples are written into preallocated arrays and appended to the run log in blocks
(``log.extend`` when the log has it).  The Python ``run_loop`` stays the loop for
custom controllers, allocators, observers and real-time pacing.

Allocation (``allocation=``):

``"fast"`` (default for ``OptimalAllocator(model).tracker("fast")``)
    The fast tracker's compiled decision (:func:`magprobe.allocation._kernels.
    tracker_solve`: continued candidates, the Lagrangian certificate, the memory of
    full searches, the full search when needed) on the tracker's own state arrays: the
    same decisions as the tracker in the Python loop, and the tracker's ``counts``
    count them (fallbacks, rechecks, switches).  For a set-point trajectory the loop
    primes a fresh tracker there first (:meth:`~magprobe.allocation.optimal.
    AllocationTracker.prime`: full searches stored before the first sample).
``"global"``
    Every sample runs the global search of the exact allocator (the compiled
    ``solve_batch``), its sign aligned with the previous inputs: the same arithmetic
    as ``OptimalAllocator(model).tracker("global")`` in the Python loop.
``"certified"`` (default for other allocators and trackers)
    Newton on the KKT system from the previous sample's (u, λ), accepted only when
    the Lagrangian certificate holds (else the global search): with u = M(λ) u and I − M(λ) ⪰ 0
    (checked as a Cholesky factorization of (1 + 1e-9) I − M(λ) in the allocator's
    scaled units), every feasible v has |v|² ≥ |u|² / (1 + 1e-9), so u is the global
    minimum-norm solution (weak duality; no search needed).  Otherwise (first
    sample, Newton failed, or the certificate fails, e.g. where the dual's top
    eigenvalue is double) the full global search runs.  ``LoopResult.extras
    ["allocation_fallbacks"]`` counts the samples that needed it.

Compile cost: control/ imports nothing from the twin, so :func:`block_kernel` reaches the
plant's kernels through two stubs, :func:`plant_advance` and :func:`plant_measure`,
that :func:`register_plant_kernels` overloads for the types of the hook's argument
tuples.  The kernels are thus globals of the compiled code, not arguments (numba types
a function argument by its dispatcher object, whose name holds an address, so a kernel
taking kernels never matches its on-disk cache in a new process): the block kernel
compiles once after a source change (≈ 20–40 s of CPU) and loads from numba's cache in
every later process.

Safety in the compiled path: escape (|P| > ``max_radius``, or a move of more than
``max_step`` away from the target between delivered frames), a non-finite measured
position or Hall voltage, lost frames (``max_lost_frames`` in a row), divergence
(|error| > ``max_error`` for ``error_samples`` samples), with the monitor's thresholds
and ``stop_flags``; a trip zeroes the currents in that sample, as in the Python loop.
The stuck-Hall, coil, drag-jump and oscillation detectors are NOT run here: pass
``safety=False`` to acknowledge that, or use ``engine="python"`` (fault-injection
plants, which have no ``compiled_step`` hook, are refused anyway).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .. import progress as _progress
from .._validation import as_positive
from ..allocation import _kernels as kern
from ..schema import Flags, describe_flags
from .controllers import PController, PIController
from .loop import (
    LOG_NAMES,
    LoopResult,
    _plant_failure,
    _stop_row,
    as_trajectory,
    prime_for_set_point,
)
from .safety import SafetyMonitor

FLAG_FRAME_DROPPED = int(Flags.FRAME_DROPPED)
FLAG_SATURATED = int(Flags.SATURATED)
FLAG_ESCAPED = int(Flags.ESCAPED)
FLAG_LOST = int(Flags.LOST)
FLAG_DIVERGED = int(Flags.DIVERGED)
FLAG_STOPPED = int(Flags.STOPPED)
FLAG_INFEASIBLE = int(Flags.INFEASIBLE)
FLAG_HALL_FAULT = int(Flags.HALL_FAULT)

#: Allocation modes of the compiled loop (see the module docstring).
ALLOCATION_MODES = {"global": 0, "certified": 1, "fast": 2, "affine": 3}
#: Relative slack of the Lagrangian certificate (|u|² global within this factor).
CERT_SLACK = 1e-9
#: Samples per kernel call (the log is appended once per block).
BLOCK = 2048

# stop codes returned by the kernel
_RUN, _TRIP, _ALLOC_FAIL, _OUTSIDE, _PLANT, _QUEUE_FULL = 0, 1, 2, 3, 4, 5


@numba.njit(cache=True)
def _allocate(p, f, ac, fs, u_prev, lam_prev, mem, out_u, counts):
    """Exact allocation of force f (3,) N at camera-frame position p (3,) m into out_u.

    ``ac`` = (charges, t, alpha, w, arot, valid_radius, n_starts, maxit, dual_maxit,
    mode, affine); ``affine`` (n, 7) = [u0 | ∂u/∂F | ∂u/∂p] of the constant-constraint
    allocator (mode "affine"; ignored otherwise); ``fs`` the fast tracker's state
    (``AllocationTracker.fast_state()``, used in mode "fast"); ``mem`` int64 [have_u,
    have_lam]; ``counts`` int64 [global, warm].
    Returns 0, or _OUTSIDE / _ALLOC_FAIL.
    """
    charges, t, alpha, w, arot, vr, n_starts, maxit, dual_maxit, mode, aff = ac
    nu = t.shape[1]
    if mode == 2:
        (tp, ts, cu, cl, last, up, mem_p, mem_d, mem_u, mem_l, mem_c, mem_n,
         tcounts) = fs
        code = kern.tracker_solve(p, f, charges, t, alpha, w, arot, tp, ts, cu, cl, last, up,
                                  mem_p, mem_d, mem_u, mem_l, mem_c, mem_n, tcounts, out_u)
        if code == kern.TRACK_OUTSIDE:
            return _OUTSIDE
        if code != kern.TRACK_OK:
            return _ALLOC_FAIL
        for a in range(nu):
            u_prev[a] = out_u[a]
        mem[0] = 1
        return 0
    pa = np.empty(3)
    r2 = 0.0
    for j in range(3):
        s = 0.0
        for i in range(3):
            s += p[i] * arot[i, j]
        pa[j] = s
        r2 += s * s
    if not math.sqrt(r2) <= vr:
        return _OUTSIDE
    if f[0] == 0.0 and f[1] == 0.0 and f[2] == 0.0:
        for a in range(nu):
            out_u[a] = 0.0
            u_prev[a] = 0.0
        mem[0] = 1
        mem[1] = 0
        return 0
    if mode == 3:                       # ConstantConstraints.affine(): u0 + G_F F + G_p p
        for a in range(nu):
            s = aff[a, 0]
            for k in range(3):
                s += aff[a, 1 + k] * f[k] + aff[a, 4 + k] * p[k]
            out_u[a] = s
            u_prev[a] = s
        mem[0] = 1
        return 0
    if mode == 1 and mem[1] == 1:
        nz = False
        for a in range(nu):
            if u_prev[a] != 0.0:
                nz = True
        if nz:
            mq = np.empty((3, nu, nu))
            kern.quadratic_form_point(pa, charges, t, alpha, w, mq)
            sc = np.max(np.abs(mq))
            ms = mq / sc
            fn = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
            d = f / fn
            fac = math.sqrt(fn / sc)
            u, lam, res = kern.kkt_newton(ms, d, u_prev / fac, lam_prev * sc, maxit)
            if res < 1e-10 and kern.certified_psd(ms, lam, CERT_SLACK):
                s = 0.0
                for a in range(nu):
                    s += u[a] * u_prev[a]
                sg = -fac if s < 0.0 else fac
                for a in range(nu):
                    out_u[a] = u[a] * sg
                    u_prev[a] = out_u[a]
                for k in range(3):
                    lam_prev[k] = lam[k] / sc
                counts[1] += 1
                return 0
    refs = np.empty((1, nu))
    for a in range(nu):
        refs[0, a] = u_prev[a]
    uo, lo, ro, _, _ = kern.solve_batch(pa.reshape(1, 3), f.reshape(1, 3), charges, t, alpha,
                                        w, refs, mem[0] == 1, n_starts, maxit, dual_maxit)
    counts[0] += 1
    if not ro[0] < 1e-10:
        return _ALLOC_FAIL
    for a in range(nu):
        out_u[a] = uo[0, a]
        u_prev[a] = uo[0, a]
    for k in range(3):
        lam_prev[k] = lo[0, k]
    mem[0] = 1
    mem[1] = 1
    return 0


@numba.njit(cache=True)
def _safety(pos, err, ok, hall, sp, ss, sf, last_pos, info):
    """The essential detectors of SafetyMonitor.check; returns the flags seen.

    ``sp`` = (max_radius, max_step, max_error, error_samples, max_lost_frames);
    ``ss`` int64 [lost_count, err_count, have_last_pos]; ``info`` float [|P|, away,
    lost count, error count, non-finite Hall] for the stop reason.
    """
    max_radius, max_step, max_error, error_samples, max_lost = sp
    fl = 0
    if not ok:
        fl |= FLAG_FRAME_DROPPED
        ss[0] += 1
        if ss[0] >= max_lost:
            fl |= FLAG_LOST
            info[2] = ss[0]
    else:
        ss[0] = 0
    finite = True
    for a in range(3):
        if not (math.isfinite(pos[a]) and math.isfinite(err[a])):
            finite = False
    if not finite:
        fl |= FLAG_LOST
        info[2] = -1.0
    else:
        rp = math.sqrt(pos[0] ** 2 + pos[1] ** 2 + pos[2] ** 2)
        if rp > max_radius:
            fl |= FLAG_ESCAPED
            info[0] = rp
        ne = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        if ok and ss[2] == 1:
            q = 0.0
            for a in range(3):
                q += (pos[a] + err[a] - last_pos[a]) ** 2
            away = ne - math.sqrt(q)
            if away > max_step:
                fl |= FLAG_ESCAPED
                info[1] = away
        if ok:
            for a in range(3):
                last_pos[a] = pos[a]
            ss[2] = 1
        if ne > max_error:
            ss[1] += 1
            if ss[1] >= error_samples:
                fl |= FLAG_DIVERGED
                info[3] = ss[1]
        else:
            ss[1] = 0
    for i in range(hall.shape[0]):
        if not math.isfinite(hall[i]):
            fl |= FLAG_HALL_FAULT
            info[4] = i
    return fl


def plant_advance(n_steps, adv):
    """Advance the plant by ``n_steps`` inner steps: ``advance(n_steps, *adv)`` of the
    plant kernels registered for the type of ``adv`` (:func:`register_plant_kernels`;
    callable only inside compiled code)."""
    raise TypeError("plant_advance: callable only inside compiled code, after "
                    "register_plant_kernels")


def plant_measure(state, meas, position):
    """The camera position now into ``position`` (3,), and whether the frame is new:
    ``measure(state, *meas, position)`` of the registered plant kernels (compiled code
    only)."""
    raise TypeError("plant_measure: callable only inside compiled code, after "
                    "register_plant_kernels")


_REGISTERED = set()


def register_plant_kernels(advance, measure, adv, meas) -> bool:
    """Teach :func:`block_kernel` a plant: its stepping and camera kernels, selected by
    the numba types of their argument tuples (``adv``, ``meas``: values, as the hook
    hands them over).  Returns False when that pair was registered already.

    The kernels are resolved when :func:`block_kernel` is typed, as globals of the
    implementation (never passed as values), so the compiled block kernel is a plain
    function of arrays, records and tuples that numba's on-disk cache serves in a new
    process.  numba checks only this file's time stamp: a plant whose kernels change
    should flush the cache (the twin does: :mod:`magprobe.twin.loop_kernel`).
    """
    from numba import typeof
    from numba.extending import overload
    adv_t, meas_t = typeof(adv), typeof(meas)
    key = (advance, measure, adv_t, meas_t)
    if key in _REGISTERED:
        return False

    @overload(plant_advance)
    def _advance(n_steps, adv_):
        if adv_ != adv_t:
            return None
        return lambda n_steps, adv_: advance(n_steps, *adv_)

    @overload(plant_measure)
    def _measure(state, meas_, position):
        if meas_ != meas_t:
            return None
        return lambda state, meas_, position: measure(state, *meas_, position)

    _REGISTERED.add(key)
    return True


@numba.njit(cache=True, error_model="numpy")
def block_kernel(n, adv, meas, drive, ctrl, integral, sat_prev, ac, fs, u_prev, lam_prev,
                 mem, counts, max_input, sign, desired, queue, qi, safety_on, sp, stop_flags,
                 ss, last_pos, info, t_o, pos_o, true_o, fd_o, u_o, cur_o, hall_o, fl_o,
                 u_offset):
    """Run up to n samples; returns (samples written, stop code).

    ``u_offset`` (n,): added to every allocation (an :class:`OffsetAllocator`'s
    offsets; zeros for none), before the saturation and the current sign, as in
    :func:`~magprobe.control.loop.run_loop`.

    ``queue`` = (due (Q,) int64 inner step, u (Q, n), flux set-point (Q, n), has flux
    set-point (Q,) bool) and ``qi`` int64 [head, count, latency in inner steps]: the
    twin's command queue (:meth:`Twin.apply` with a command latency), as a ring; a
    command that finds the ring full stops the run (code ``_QUEUE_FULL``) before it
    could overwrite one still waiting.
    """
    q_due, q_u, q_f, q_hf = queue
    state = adv[0]
    tmat = adv[2]
    frame_steps, inner_dt, hall_drive, lim, dac = drive
    kp, ki, force_limit, use_pi, cdt = ctrl
    npl = tmat.shape[0]
    pos = np.empty(3)
    err = np.empty(3)
    fd = np.empty(3)
    u = np.empty(npl)
    q = np.empty(npl)
    fsp = np.zeros(npl)
    cand = np.empty(3)
    st = state[0]
    for i in range(n):
        ok = plant_measure(state, meas, pos)
        t_o[i] = st.inner_steps * inner_dt
        for a in range(3):
            err[a] = desired[i, a] - pos[a]
            pos_o[i, a] = pos[a]
            true_o[i, a] = st.position[a]
        for j in range(npl):
            cur_o[i, j] = st.currents[j]
            hall_o[i, j] = st.hall_voltage[j]
        fl = 0 if ok else FLAG_FRAME_DROPPED
        trip = 0
        if safety_on:
            seen = _safety(pos, err, ok, hall_o[i], sp, ss, stop_flags, last_pos, info)
            trip = seen & stop_flags
            fl |= seen & ~stop_flags
        if trip:
            fl_o[i] = fl | trip | FLAG_STOPPED
            for a in range(3):
                fd_o[i, a] = 0.0
            for j in range(npl):
                u_o[i, j] = 0.0
            return i + 1, _TRIP
        # controller (PController / PIController.update)
        for a in range(3):
            cand[a] = integral[a] + err[a] * cdt
            fd[a] = kp[a] * err[a] + (ki[a] * cand[a] if use_pi else 0.0)
        clipped = _clip(fd, force_limit)
        if use_pi:
            if not (clipped or sat_prev[0]):
                for a in range(3):
                    integral[a] = cand[a]
            else:
                for a in range(3):
                    fd[a] = kp[a] * err[a] + ki[a] * integral[a]
                _clip(fd, force_limit)
        for a in range(3):
            fd_o[i, a] = fd[a]
        code = _allocate(pos, fd, ac, fs, u_prev, lam_prev, mem, u, counts)
        if code != 0:
            fl_o[i] = fl | FLAG_INFEASIBLE | FLAG_STOPPED
            for j in range(npl):
                u_o[i, j] = 0.0
            return i + 1, code
        for j in range(npl):
            u[j] += u_offset[j]
        peak = 0.0
        for j in range(npl):
            if abs(u[j]) > peak:
                peak = abs(u[j])
        sat = peak > max_input
        if sat:
            for j in range(npl):
                u[j] = u[j] * (max_input / peak)
            fl |= FLAG_SATURATED
        sat_prev[0] = sat
        for j in range(npl):
            u[j] = sign[i] * u[j]
            u_o[i, j] = u[j]
        fl_o[i] = fl
        # apply (Twin.apply): Hall set-points as given; currents quantized and clipped;
        # with a command latency they join the queue and take effect that much later
        if hall_drive:
            for j in range(npl):
                q[j] = u[j]
        else:
            for j in range(npl):
                v = u[j]
                if dac > 0.0:
                    v = dac * math.floor(v / dac + 0.5)
                q[j] = min(max(v, -lim), lim)
            for j in range(npl):
                s = 0.0
                for k in range(npl):
                    s += tmat[j, k] * q[k]
                fsp[j] = s
        if qi[2] > 0:
            if qi[1] >= q_due.shape[0]:     # the ring is full: never overwrite a command
                fl_o[i] = fl | FLAG_STOPPED
                return i + 1, _QUEUE_FULL
            slot = (qi[0] + qi[1]) % q_due.shape[0]
            q_due[slot] = st.inner_steps + qi[2]
            q_hf[slot] = not hall_drive
            for j in range(npl):
                q_u[slot, j] = q[j]
                q_f[slot, j] = fsp[j]
            qi[1] += 1
        else:
            for j in range(npl):
                st.setpoint[j] = q[j]
                if not hall_drive:
                    st.flux_setpoint[j] = fsp[j]
        # advance one frame (Twin._run): split where a queued command falls due
        left = frame_steps
        while left > 0:
            _commit_due(st, queue, qi)
            k = left
            if qi[1] > 0:
                k = min(left, q_due[qi[0]] - st.inner_steps)
            plant_advance(k, adv)
            if st.status != 0:
                return i + 1, _PLANT
            left -= k
        _commit_due(st, queue, qi)
    return n, _RUN


@numba.njit(cache=True)
def _commit_due(st, queue, qi):
    """Commit the queued commands due by now (Twin._commit), oldest first."""
    q_due, q_u, q_f, q_hf = queue
    while qi[1] > 0 and q_due[qi[0]] <= st.inner_steps:
        h = qi[0]
        for j in range(q_u.shape[1]):
            if q_hf[h]:
                st.flux_setpoint[j] = q_f[h, j]
            st.setpoint[j] = q_u[h, j]
        qi[0] = (h + 1) % q_due.shape[0]
        qi[1] -= 1


@numba.njit(cache=True)
def _clip(f, limit):
    """Scale f (3,) to |f| <= limit in place; returns whether it was clipped."""
    nf = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    if nf > limit:
        for a in range(3):
            f[a] = f[a] * (limit / nf)
        return True
    return False


def _split_offset(allocator):
    """(output offsets, inner allocator) of an :class:`OffsetAllocator`, else (None, it)."""
    from ..allocation import OffsetAllocator
    if isinstance(allocator, OffsetAllocator):
        return allocator.offsets, allocator.inner
    return None, allocator


def _allocator_parts(allocator):
    """(OptimalAllocator, its model, affine table or None) of an allocator or tracker,
    or TypeError.  A linearized ConstantConstraints runs as its affine map (the
    OptimalAllocator of its model then only fills the kernel's arguments)."""
    from ..allocation import ConstantConstraints, OptimalAllocator
    if isinstance(allocator, ConstantConstraints) and not allocator.exact:
        u0, g_f, g_p = allocator.affine()
        table = np.ascontiguousarray(np.column_stack([u0, g_f, g_p]), dtype=float)
        return OptimalAllocator(allocator.model), allocator.model, table
    inner = getattr(allocator, "allocator", allocator)
    if not isinstance(inner, OptimalAllocator):
        raise TypeError(f"allocator: the compiled loop runs an OptimalAllocator or its "
                        f"tracker, or a ConstantConstraints with exact=False, got "
                        f"{type(allocator).__name__} (use engine='python')")
    return inner, inner.model, None


def _controller_parts(controller, dt):
    if type(controller) not in (PController, PIController):
        raise TypeError(f"controller: the compiled loop runs a PController or PIController, "
                        f"got {type(controller).__name__} (use engine='python')")
    pi = isinstance(controller, PIController)
    ki = controller.ki if pi else np.zeros(3)
    limit = np.inf if controller.force_limit is None else float(controller.force_limit)
    integral = controller.integral if pi else np.zeros(3)
    return (controller.kp.astype(float), ki.astype(float), limit, pi, float(dt)), integral


def _stop_reason(trip, info, monitor):
    why = []
    if trip & FLAG_LOST:
        why.append("non-finite measured position" if info[2] < 0 else
                   f"{int(info[2])} frames lost in a row")
    if trip & FLAG_ESCAPED:
        if info[0] > 0:
            why.append(f"|P| = {info[0] * 1e6:.1f} µm > {monitor.max_radius * 1e6:g} µm")
        if info[1] > 0:
            why.append(f"the bead moved {info[1] * 1e6:.2f} µm away from its target in one "
                       f"sample (> {monitor.max_step * 1e6:g} µm)")
    if trip & FLAG_DIVERGED:
        why.append(f"|error| > {monitor.max_error * 1e6:g} µm for {int(info[3])} samples")
    if trip & FLAG_HALL_FAULT:
        why.append(f"Hall sensor(s) [{int(info[4])}] gave no value (dropout)")
    return f"{', '.join(describe_flags(trip))}: {'; '.join(why)}"


def run_loop_compiled(plant, controller, allocator, trajectory, duration, *, log=None,
                      safety=None, reverse=None, max_input=None, allocation=None,
                      block=BLOCK) -> LoopResult:
    """Run the closed loop for ``duration`` s in compiled blocks (see the module docstring).

    Same parameters and result as :func:`magprobe.control.loop.run_loop` (no observers,
    progress bar or real-time pacing), plus:

    allocation : {"fast", "certified", "global", "affine"}, optional
        How the exact allocator runs per sample (module docstring).  Default "fast" for
        an ``AllocationTracker`` in mode "fast", "affine" for a ``ConstantConstraints``,
        else "certified".  The result's
        ``extras`` hold, as 0-d int arrays, ``allocation_searches`` (samples that ran
        the global search) and ``allocation_certified`` (warm solutions certified
        global); in mode "fast" the tracker's own ``counts`` are updated instead (and
        ``allocation_searches`` = its full searches in this run).
    block : int
        Samples per kernel call (and per log append).

    Raises ``TypeError`` for a plant without ``compiled_step()``, or a controller or
    allocator the compiled loop does not implement; ``ValueError`` for a plant state
    it cannot run (see the plant's hook).
    """
    hook_fn = getattr(plant, "compiled_step", None)
    if not callable(hook_fn):
        raise TypeError(f"plant: the compiled loop needs a plant with compiled_step() (the "
                        f"twin), got {type(plant).__name__} (use engine='python')")
    u_offset, allocator = _split_offset(allocator)
    fast_tracker = getattr(allocator, "mode", None) == "fast" and hasattr(allocator,
                                                                           "fast_state")
    alloc, model, table = _allocator_parts(allocator)
    if allocation is None:
        allocation = "affine" if table is not None else "fast" if fast_tracker else "certified"
    if (allocation == "affine") != (table is not None):
        raise ValueError("allocation: 'affine' is the mode of a ConstantConstraints "
                         f"(exact=False) and only of it; got {allocation!r} for "
                         f"{type(allocator).__name__}")
    if allocation == "fast" and not fast_tracker:
        raise ValueError("allocation: 'fast' runs an OptimalAllocator's tracker('fast'), "
                         f"got {type(allocator).__name__}")
    if allocation not in ALLOCATION_MODES:
        raise ValueError(f"allocation: expected one of {sorted(ALLOCATION_MODES)}, got "
                         f"{allocation!r}")
    block = int(block)
    if block < 1:
        raise ValueError(f"block: expected an integer >= 1, got {block}")
    hook = hook_fn()
    dt = as_positive(plant.camera_period, "plant.camera_period")
    duration = as_positive(duration, "duration")
    npl = int(plant.n_poles)
    if model.n_poles != npl:
        raise ValueError(f"allocator: expected a model with {npl} inputs (the plant's "
                         f"poles), got {model.n_poles}")
    u_offset = np.zeros(npl) if u_offset is None else np.array(u_offset, dtype=float)
    if u_offset.shape != (npl,):
        raise ValueError(f"allocator: expected {npl} offsets (the plant's poles), got "
                         f"shape {u_offset.shape}")
    ctrl, integral = _controller_parts(controller, dt)
    pos_of_t, sign_of_t = as_trajectory(trajectory)
    vector_traj = hasattr(trajectory, "current_sign") and reverse is None
    fixed_point = None if callable(trajectory) else np.asarray(pos_of_t(0.0), dtype=float)
    if reverse is not None:
        fixed = -1.0 if reverse else 1.0
        sign_of_t = lambda t: fixed  # noqa: E731
    if safety is None:
        safety = SafetyMonitor()
    if max_input is None:
        max_input = getattr(model, "input_limit", np.inf)
    max_input = float(max_input)
    arot = np.ascontiguousarray(model._rot if model.frame == "measurement" else np.eye(3))
    ac = (alloc._charges, alloc._t, float(alloc._alpha), alloc._w, arot,
          float(model.actuator.valid_radius), int(alloc.n_starts), int(alloc._maxit),
          int(alloc.dual_iterations), ALLOCATION_MODES[allocation],
          np.zeros((npl, 7)) if table is None else table)
    if allocation == "fast":
        prime_for_set_point(allocator, trajectory)     # as the Python loop does
    fs = (allocator if fast_tracker else alloc.tracker("fast")).fast_state()
    full0 = int(fs[-1][5])
    prev = allocator.previous if fast_tracker else getattr(allocator, "_u", None)
    lam = None if fast_tracker else getattr(allocator, "_lam", None)
    u_prev = np.zeros(npl) if prev is None else np.array(prev, dtype=float)
    lam_prev = np.zeros(3) if lam is None else np.array(lam, dtype=float)
    mem = np.array([prev is not None, lam is not None], dtype=np.int64)
    counts = np.zeros(2, dtype=np.int64)
    drive = (int(hook.frame_steps), float(hook.inner_period), bool(hook.hall_drive),
             float(hook.current_limit), float(hook.dac_step))
    if bool(safety):
        sp = (float(safety.max_radius), float(safety.max_step), float(safety.max_error),
              int(safety.error_samples), int(safety.max_lost_frames))
        stop_flags = int(safety.stop_flags)
    else:
        sp, stop_flags = (np.inf, np.inf, np.inf, 1 << 62, 1 << 62), 0
    ss = np.zeros(3, dtype=np.int64)
    last_pos = np.zeros(3)
    info = np.zeros(5)
    sat_prev = np.array([bool(getattr(controller, "saturated", False))])
    queue, qi = _take_queue(hook, npl)
    n = int(round(duration / dt))
    nb = n + 1
    t_arr = np.zeros(nb)
    flags = np.zeros(nb, dtype=np.int64)
    buf = {k: np.zeros((nb, 3)) for k in ("position", "true_position", "desired_position",
                                          "desired_force")}
    buf.update({k: np.zeros((nb, npl)) for k in ("inputs", "currents", "hall_voltages")})
    m = int(hook.frame_steps)
    inner_dt = float(hook.inner_period)
    stopped, reason, code, done, reported = False, "", _RUN, 0, 0
    while done < n and code == _RUN:
        k = min(block, n - done)
        n0 = plant.inner_steps
        times = [(n0 + i * m) * inner_dt for i in range(k)]
        if fixed_point is not None:             # a set-point: no Python call per sample
            desired = np.ascontiguousarray(np.broadcast_to(fixed_point, (k, 3)))
            sign = np.full(k, float(sign_of_t(0.0)))
        elif vector_traj:
            desired = np.ascontiguousarray(pos_of_t(np.asarray(times)), dtype=float)
            sign = np.ascontiguousarray(trajectory.current_sign(np.asarray(times)), dtype=float)
        else:
            desired = np.array([np.asarray(pos_of_t(t), dtype=float) for t in times])
            sign = np.array([sign_of_t(t) for t in times], dtype=float)
        adv = hook.prepare(k)
        sl = slice(done, done + k)
        register_plant_kernels(hook.advance, hook.measure, adv, hook.measure_args)
        w, code = block_kernel(
            k, adv, hook.measure_args, drive, ctrl, integral,
            sat_prev, ac, fs, u_prev, lam_prev, mem, counts, max_input,
            sign, desired, queue, qi, bool(safety), sp, stop_flags, ss, last_pos, info, t_arr[sl],
            buf["position"][sl], buf["true_position"][sl], buf["desired_force"][sl],
            buf["inputs"][sl], buf["currents"][sl], buf["hall_voltages"][sl], flags[sl],
            u_offset)
        buf["desired_position"][sl][:w] = desired[:w]
        failure = None
        try:
            hook.finish()
        except (RuntimeError, OSError) as exc:
            failure = exc
        if code != _RUN:
            qi[1] = 0                   # zero_currents drops the queue (a stop)
        if code == _TRIP:
            plant.zero_currents()
            trip = int(flags[done + w - 1]) & stop_flags
            stopped, reason = True, _stop_reason(trip, info, safety)
            safety.tripped, safety.reason = trip, reason
        elif code in (_ALLOC_FAIL, _OUTSIDE):
            plant.zero_currents()
            why = ("the measured position is outside the model's valid region"
                   if code == _OUTSIDE else "the KKT solve did not converge")
            stopped, reason = True, f"allocation failed: {why}"
        _log_rows(log, buf, t_arr, flags, done, done + w)
        done += w
        _progress.advance(w * dt)
        reported += w
        if code == _QUEUE_FULL:
            plant.zero_currents()
            raise ValueError(f"latency: the plant's command latency of {int(qi[2])} inner "
                             f"steps keeps more commands waiting than the command ring "
                             f"holds ({queue[0].shape[0]}); the ring needs "
                             f"{queue_capacity(int(qi[2]), m)} slots")
        if code == _PLANT:
            stopped = True
            bits, reason = _plant_failure(plant, "advance", failure)
            t = t_arr[done - 1] + dt
            _stop_row(buf, {}, t_arr, flags, done, t, bits, np.asarray(pos_of_t(t), dtype=float))
            _log_rows(log, buf, t_arr, flags, done, done + 1)
            done += 1
    _progress.advance((n - reported) * dt)      # the planned duration counts
    _give_queue(hook, queue, qi)
    if isinstance(controller, PIController):
        controller.saturated = bool(sat_prev[0])
    if fast_tracker:
        counts[0] = int(fs[-1][5]) - full0
    elif hasattr(allocator, "_u"):                  # a tracker continues from here
        allocator._u = u_prev.copy() if mem[0] else None
        allocator._lam = lam_prev.copy() if mem[1] else None
    sl = slice(0, done)
    return LoopResult(t=t_arr[sl], flags=flags[sl], rate=1.0 / dt, stopped=stopped,
                      stop_reason=reason, has_truth=True,
                      extras={"allocation_searches": np.array(counts[0]),
                              "allocation_certified": np.array(counts[1])},
                      **{key: v[sl] for key, v in buf.items()})


def queue_capacity(latency, frame_steps, pending=0):
    """Slots the command ring needs: one command per frame waits ``latency`` inner steps.

    At a push at frame i the commands still waiting are those of frames j with
    j·m + latency > i·m (at most ⌈latency/m⌉, the new one included), plus the
    ``pending`` commands handed over by the plant.

    Parameters
    ----------
    latency : int
        Command latency, inner steps (>= 0).
    frame_steps : int
        Inner steps per camera frame m (>= 1).
    pending : int
        Commands already queued when the run starts.
    """
    latency, frame_steps, pending = int(latency), int(frame_steps), int(pending)
    if latency < 0:
        raise ValueError(f"latency: expected an integer number of inner steps >= 0, got "
                         f"{latency}")
    if frame_steps < 1:
        raise ValueError(f"frame_steps: expected an integer >= 1, got {frame_steps}")
    return pending + -(-latency // frame_steps) + 1


def _take_queue(hook, npl, capacity=None):
    """The twin's command queue as the kernel's ring (see :func:`block_kernel`), of
    ``capacity`` slots (default :func:`queue_capacity`; ValueError naming ``latency``
    when the latency needs more)."""
    lat = int(getattr(hook, "latency", 0))
    m = int(hook.frame_steps)
    need = queue_capacity(lat, m)       # validates latency before the queue is taken
    pending = hook.take_pending() if lat else []
    need += len(pending)
    size = need if capacity is None else int(capacity)
    if size < need:
        hook.give_pending(pending)
        raise ValueError(f"latency: a command latency of {lat} inner steps ({m} per frame) "
                         f"with {len(pending)} queued commands needs a command ring of "
                         f"{need} slots, got {size}")
    due = np.zeros(size, dtype=np.int64)
    qu, qf = np.zeros((size, npl)), np.zeros((size, npl))
    hf = np.zeros(size, dtype=np.bool_)
    for i, (d, u, f) in enumerate(pending):
        due[i], qu[i], hf[i] = d, u, f is not None
        if f is not None:
            qf[i] = f
    return (due, qu, qf, hf), np.array([0, len(pending), lat], dtype=np.int64)


def _give_queue(hook, queue, qi):
    """Hand the commands still queued back to the twin."""
    due, qu, qf, hf = queue
    size = due.shape[0]
    rows = [(qi[0] + i) % size for i in range(int(qi[1]))]
    if rows:
        hook.give_pending([(due[r], qu[r], qf[r] if hf[r] else None) for r in rows])


def _log_rows(log, buf, t_arr, flags, start, stop):
    """Append rows start:stop to the log (one ``extend`` when it has one); the twin's
    ``position_true`` only when the log has that field (as in the Python loop)."""
    if log is None or stop <= start:
        return
    truth = LOG_NAMES["true_position"]
    keep = truth in getattr(log, "fields", (truth,))
    cols = {LOG_NAMES[key]: v[start:stop] for key, v in buf.items()
            if key != "true_position" or keep}
    cols |= {"time": t_arr[start:stop], "flags": flags[start:stop]}
    if hasattr(log, "extend"):
        log.extend(**cols)
    else:
        for i in range(stop - start):
            log.append_row({name: v[i] for name, v in cols.items()})
