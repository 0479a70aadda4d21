"""The compiled multi-rate stepping loop of the twin (numba, cached).

:func:`advance_kernel` advances the twin's state record (see :mod:`.layout`) by a
number of inner steps, in one of two modes:

* **full** — at the inner rate: the drive (current set-points, a waveform table, or
  the Hall PI), the first-order amplifiers, the pole magnetics (hysteresis + eddy lag
  via :func:`.magnetics.magnetics_step`, or Φ = T_I I), the measurement-coil EMFs and
  the Hall sensors (first-order, offset, white noise, one ADC sample per inner step;
  in current drive the noise is added to the sample that is read, the last of the
  call, :func:`.streams.hall_normals`, since nothing reads the ones between).
  Every ``block`` inner steps (and at every frame end) the bead takes one exact OU
  step under the force of the block-averaged flux (:func:`_bead_piece`).
* **fast** — no inner loop: amplifiers and Hall sensors are first order in closed
  form over each bead step, Φ = T_I I; in Hall drive the PI loop is replaced by its
  first-order closed-loop response per pole (τ = (1 + k_p g)/(k_i g)) and the coil
  currents follow from the fluxes.  When T_I is singular (the nominal K_I = E − 11ᵀ/n
  sends the common-mode current to zero flux) the currents are the minimum-norm
  solution T_I⁺ Φ (the PI loops cannot observe the common mode, which therefore stays
  at zero) and the flux is the part of the target the poles can carry, T_I T_I⁺ Φ.

Everything is sized by the number of poles n = ``tmat.shape[0]``.  Random numbers come
in as pre-drawn tables (:mod:`.streams`) whose read positions live in the state, so
results do not depend on how the caller splits the run.
"""

from __future__ import annotations

import math
import warnings

import numba
import numpy as np

from ..field import force_point
from . import camera as cam
from . import electronics as el
from .dynamics import contact_force, ou_coefficients, ou_step, wall_factors
from .layout import STATUS_LEFT_REGION, STATUS_NONFINITE
from .magnetics import magnetics_step
from .streams import hall_normals


@numba.njit(cache=True, inline="always", error_model="numpy")
def _bead_piece(k, fbar, st, par, charges, rot, drags, steps, hmap, thermal, ring, ring_ok,
                camn, dropu, pa, bb, ff, fc):
    """One bead step of k inner steps under the force of the mean flux ``fbar`` (Wb)."""
    dt = par.dt
    h = k * dt
    n0 = st.inner_steps - k
    t0 = n0 * dt
    m = par.frame_steps
    pos0 = st.frame_pos - k          # inner steps into the frame at the step's start
    # magnetic force at the step's start position (in {a}, then to {m})
    r2 = 0.0
    for a in range(3):
        s = 0.0
        for b in range(3):
            s += rot[b, a] * st.position[b]
        pa[a] = s
        r2 += s * s
    if not (r2 <= par.valid_radius * par.valid_radius):
        st.status = STATUS_LEFT_REGION if r2 == r2 else STATUS_NONFINITE
        return
    force_point(pa, charges, fbar, par.susceptibility, par.saturation_moment, par.langevin_a,
                par.langevin != 0, bb, ff)
    di = st.frames - st.drag_frame0
    if di < 0:
        di = 0
    if di > drags.shape[0] - 1:
        di = drags.shape[0] - 1
    pt = st.thermal_row
    in_window = pos0 >= par.window_start
    frozen = par.frozen != 0
    drag = drags[di]
    drift0 = 0.0
    drift1 = 0.0
    drift2 = 0.0
    if par.contact != 0 and par.wall_drag != 0 and not frozen:
        drag, drift0, drift1, drift2 = _wall_drag(st, par, hmap, drags[di])
    if h != st.ou_step or drag[0] != st.ou_drag[0] or drag[1] != st.ou_drag[1] \
            or drag[2] != st.ou_drag[2]:
        _ou_lookup(st, par, drag, h)
    # free step (magnetic + held external forces, spring exact)
    for a in range(3):
        fmag = 0.0
        for b in range(3):
            fmag += rot[a, b] * ff[b]
        bb[a] = fmag                      # magnetic force in {m}
    for a in range(3):
        fmag = bb[a]
        fext = par.force_const[a] + st.force_held[a] + (
            drift0 if a == 0 else (drift1 if a == 1 else drift2))
        for q in range(steps.shape[0]):
            if t0 >= steps[q, 0]:
                fext += steps[q, 1 + a]
        p0 = st.position[a]
        ftot = fmag + fext - par.spring_k[a] * (p0 - par.anchor[a])
        fc[a] = ftot                      # total force at p0 without the contact
        if frozen:
            pa[a] = p0
            ff[a] = p0
        else:
            p1, pbar = ou_step(p0, ftot, 0.0, 0.0, st.ou_coef, 5 * a, thermal[pt, 2 * a],
                               thermal[pt, 2 * a + 1])
            pa[a] = p1                    # pa, ff reused: end position and step average
            ff[a] = pbar
    if par.contact != 0 and not frozen and math.isinf(par.contact_k):
        _hard_wall(st, par, hmap, drag, h, thermal[pt, 5], pa, ff)
    elif par.contact != 0 and not frozen:
        # contact: if the bead touches the surface at the start, or would at the end of
        # the free step, redo the step with the penalty force linearized at the start
        # (local stiffness kc·n_a² per axis, integrated exactly by the OU step; the
        # linear extension keeps stiff contacts stable at any step length)
        kc = par.contact_k
        x0 = par.contact_origin[0]
        y0 = par.contact_origin[1]
        dx = par.contact_spacing[0]
        dy = par.contact_spacing[1]
        p_start = np.empty(3)
        f_c = np.empty(3)
        for a in range(3):
            p_start[a] = st.position[a]
        c0, n0_, n1_, n2_, gap0 = contact_force(p_start, hmap, x0, y0, dx, dy, kc,
                                                par.contact_radius, f_c)
        use = c0 > 0.0
        if not use:
            c1, _, _, _, _ = contact_force(pa, hmap, x0, y0, dx, dy, kc, par.contact_radius,
                                           f_c)
            use = c1 > 0.0
        if use:
            kk0 = par.spring_k[0] + kc * n0_ * n0_
            kk1 = par.spring_k[1] + kc * n1_ * n1_
            kk2 = par.spring_k[2] + kc * n2_ * n2_
            ck = st.contact_stiffness
            cd = st.contact_drag
            if h != st.contact_step or kk0 != ck[0] or kk1 != ck[1] or kk2 != ck[2] or \
                    drag[0] != cd[0] or drag[1] != cd[1] or drag[2] != cd[2]:
                ck[0] = kk0
                ck[1] = kk1
                ck[2] = kk2
                for a in range(3):
                    ou_coefficients(drag[a], ck[a], h, par.kt,
                                    st.contact_coef[5 * a:5 * a + 5])
                    cd[a] = drag[a]
                st.contact_step = h
            f_c[0] = -kc * gap0 * n0_
            f_c[1] = -kc * gap0 * n1_
            f_c[2] = -kc * gap0 * n2_
            for a in range(3):
                p1, pbar = ou_step(p_start[a], fc[a] + f_c[a], 0.0, 0.0, st.contact_coef,
                                   5 * a, thermal[pt, 2 * a], thermal[pt, 2 * a + 1])
                pa[a] = p1
                ff[a] = pbar
    for a in range(3):
        st.position[a] = pa[a]
        st.force_sum[a] += bb[a] * h
        if in_window:
            st.exposure_sum[a] += ff[a] * h
    st.thermal_row = pt + 1
    if not (math.isfinite(st.position[0]) and math.isfinite(st.position[1])
            and math.isfinite(st.position[2])):
        st.status = STATUS_NONFINITE
        return
    if st.frame_pos == m:
        st.frame_pos = 0
        pc = st.camera_row
        if par.drop_probability > 0.0:  # the drop stream is only consumed when drops can occur
            pd = st.drop_row
            u_drop = dropu[pd]
            st.drop_row = pd + 1
        else:
            u_drop = 1.0
        cam.finish_frame(st.frames, st.exposure_sum, st.last_position, par.window_time,
                         par.camera_sigma, camn, pc, u_drop, par.drop_probability, ring,
                         ring_ok)
        st.camera_row = pc + 1
        st.frames += 1
        period = m * dt
        for a in range(3):
            st.force_last[a] = st.force_sum[a] / period
            st.force_sum[a] = 0.0
            st.exposure_sum[a] = 0.0


@numba.njit(cache=True)
def _ou_lookup(st, par, drag, h):
    """Make ``st.ou_coef`` the free-step OU coefficients of step ``h`` and ``drag``.

    A frame has up to four step lengths (whole bead steps, the frame's last piece, the
    two pieces a command latency cuts a bead step into), so the coefficients of the
    last four (h, drag) are kept (``ou_cache_*``) and copied back bit for bit instead of recomputed (24
    series terms per axis when there is no spring).  ``st.ou_step < 0`` (the spring
    changed) empties the cache."""
    cs = st.ou_cache_step
    cd = st.ou_cache_drag
    cc = st.ou_cache_coef
    slots = cs.shape[0]
    if st.ou_step < 0.0:
        for s in range(slots):
            cs[s] = -1.0
    for s in range(slots):
        if cs[s] == h and cd[3 * s] == drag[0] and cd[3 * s + 1] == drag[1] \
                and cd[3 * s + 2] == drag[2]:
            for q in range(15):
                st.ou_coef[q] = cc[15 * s + q]
            break
    else:
        for a in range(3):
            ou_coefficients(drag[a], par.spring_k[a], h, par.kt, st.ou_coef[5 * a:5 * a + 5])
        s = st.ou_cache_next
        st.ou_cache_next = (s + 1) % slots
        cs[s] = h
        for a in range(3):
            cd[3 * s + a] = drag[a]
        for q in range(15):
            cc[15 * s + q] = st.ou_coef[q]
    for a in range(3):
        st.ou_drag[a] = drag[a]
    st.ou_step = h


@numba.njit(cache=True, inline="always")
def _wall_drag(st, par, hmap, bulk):
    """Drag (3,) N·s/m near the contact surface and the Itô drift force (N, {m}).

    At the gap g of the step's start along the local normal n: γ_a = γ_a,bulk
    (f∥ (1 − n_a²) + f⊥ n_a²) (:func:`.dynamics.wall_factors`, the diagonal of the
    wall tensor γ∥(E − nnᵀ) + γ⊥nnᵀ), and the drift velocity ∇·D = (dD⊥/dg) n with
    D⊥ = k_BT/(γ⊥ of the normal) (mode 2: no drift), returned as γ_a times it."""
    dummy = np.empty(3)
    _, n0, n1, n2, gap = contact_force(st.position, hmap, par.contact_origin[0],
                                       par.contact_origin[1], par.contact_spacing[0],
                                       par.contact_spacing[1], 1.0, par.contact_radius,
                                       dummy)
    fpar, fperp, dinv = wall_factors(gap, par.contact_radius, par.wall_min_gap)
    out = np.empty(3)
    g0n = 0.0
    for a in range(3):
        na = n0 if a == 0 else (n1 if a == 1 else n2)
        out[a] = bulk[a] * (fpar * (1.0 - na * na) + fperp * na * na)
        g0n += na * na * bulk[a]
    v = par.kt * dinv / g0n if par.wall_drag == 1 else 0.0
    return out, out[0] * v * n0, out[1] * v * n1, out[2] * v * n2


@numba.njit(cache=True, inline="always")
def _hard_wall(st, par, hmap, drag, h, z2, pa, ff):
    """Reflect the free step (start ``st.position``, end ``pa``, average ``ff``) at a hard
    wall: the gap g = n·(p − surface) − radius is a Brownian motion with drift whose
    variance rate is σ_n² = Σ n_a² 2k_BT/γ_a; the reflected end is X + max(0, −min g)
    (Skorokhod), with min g the exact minimum of the Brownian bridge between the free
    step's end gaps, min = (g0 + g1 − √((g1 − g0)² − 2σ_n² h ln U))/2, pushed along the
    conormal D n / (n·D n).  U = Φ(z2) reuses the normal of the step average (independent
    of the end point), so the end position's law is exact for a constant force; the
    step average gets half the push (approximate)."""
    x0 = par.contact_origin[0]
    y0 = par.contact_origin[1]
    dx = par.contact_spacing[0]
    dy = par.contact_spacing[1]
    rad = par.contact_radius
    dummy = np.empty(3)
    _, n0, n1, n2, g1 = contact_force(pa, hmap, x0, y0, dx, dy, 1.0, rad, dummy)
    g0 = 0.0
    sn2 = 0.0
    nd = 0.0
    for a in range(3):
        na = n0 if a == 0 else (n1 if a == 1 else n2)
        g0 += na * (st.position[a] - pa[a])
        sn2 += na * na * 2.0 * par.kt / drag[a]
        nd += na * na / drag[a]
    g0 += g1                               # gap at the start, same (local) plane
    if g0 < 0.0:
        g0 = 0.0
    u = 0.5 * math.erfc(-z2 / math.sqrt(2.0))
    if u < 1e-300:
        u = 1e-300
    dg = g1 - g0
    gmin = 0.5 * (g0 + g1 - math.sqrt(dg * dg - 2.0 * sn2 * h * math.log(u)))
    if gmin < 0.0:
        push = -gmin
        for a in range(3):
            na = n0 if a == 0 else (n1 if a == 1 else n2)
            ca = na / drag[a] / nd         # conormal, scaled so that n·c = 1
            pa[a] += push * ca
            ff[a] += 0.5 * push * ca


@numba.njit(cache=True)
def _cascade_factor(tau_s, tau_h, h, es, eh):
    """A with y(h) = xa + xc·A + (y0 − xa)·e^{−h/τ_h} for the input xa + xc e^{−t/τ_s}."""
    if abs(tau_s - tau_h) < 1e-9 * tau_h:
        return (h / tau_h) * eh
    return tau_s / (tau_s - tau_h) * (es - eh)


@numba.njit(cache=True)
def _fast_coefs(h, tau_a, tau_h, taucl, out):
    """Closed-form factors of the fast mode for a piece of length h.

    out[0:4]: amplifier decay, its step average, Hall decay, amplifier→Hall cascade;
    then per pole i, out[4 + 3i : 7 + 3i]: the same three for the Hall closed loop τ_i.
    """
    ea = math.exp(-h / tau_a)
    eh = math.exp(-h / tau_h)
    out[0] = ea
    out[1] = tau_a * (-math.expm1(-h / tau_a)) / h
    out[2] = eh
    out[3] = _cascade_factor(tau_a, tau_h, h, ea, eh)
    for i in range(taucl.shape[0]):
        tc = taucl[i]
        e = math.exp(-h / tc)
        out[4 + 3 * i] = e
        out[5 + 3 * i] = tc * (-math.expm1(-h / tc)) / h
        out[6 + 3 * i] = _cascade_factor(tc, tau_h, h, e, eh)


@numba.njit(cache=True, error_model="numpy")
def _advance_full(n_steps, st, par, tmat, charges, rot, drags, steps, hmap, mstate, mparams,
                  thermal, camn, halln, dropu, ring, ring_ok, wave):
    """Full mode: the inner loop at the inner rate (see the module docstring)."""
    npl = tmat.shape[0]
    dt = par.dt
    bsz = par.block
    m = par.frame_steps
    pa = np.empty(3)
    bb = np.empty(3)
    ff = np.empty(3)
    fc = np.empty(3)
    fbar = np.empty(npl)
    fnew = np.empty(npl)
    cur = np.empty(npl)
    a_amp = -math.expm1(-dt / par.tau_amplifier)
    a_h = -math.expm1(-dt / par.tau_hall)
    emf_gain = -par.coil_turns / dt
    hsig = par.hall_sigma
    lim = par.current_limit
    inv_dh = np.empty(npl)
    for i in range(npl):
        inv_dh[i] = 1.0 / par.hall_gain[i]
    # the per-pole fields as plain arrays (views of the state; one lookup each)
    currents = st.currents
    setpoint = st.setpoint
    integral = st.pi_integral
    flux = st.flux
    emf = st.emf
    hall_f = st.hall_filtered
    hall_v = st.hall_voltage
    flux_sum = st.flux_sum
    kp = par.kp
    ki = par.ki
    offset = par.hall_offset
    dac = par.dac_step
    wave_on = par.wave != 0
    hall_on = par.hall_drive != 0
    hyst_on = par.hysteresis != 0
    acc = 0
    for j in range(n_steps):
        # --- drive and amplifiers
        for i in range(npl):
            if wave_on:
                icmd = el.quantize(wave[j, i], dac)
                if icmd > lim:
                    icmd = lim
                elif icmd < -lim:
                    icmd = -lim
            elif hall_on:
                err = setpoint[i] - hall_v[i]
                u, xi = el.pi_step(err, integral[i], kp[i], ki[i], dt, lim)
                integral[i] = xi
                icmd = el.quantize(u, dac)
            else:
                icmd = setpoint[i]
            currents[i] += a_amp * (icmd - currents[i])
            cur[i] = currents[i]
        # --- pole magnetics
        if hyst_on:
            magnetics_step(mstate, mparams, cur, dt, fnew)
        else:
            for i in range(npl):
                s = 0.0
                for q in range(npl):
                    s += tmat[i, q] * cur[q]
                fnew[i] = s
        # --- coils, Hall sensors (the PI of Hall drive reads every ADC sample; in current
        # drive only the call's last sample is read: its noise is drawn after the loop)
        for i in range(npl):
            emf[i] = emf_gain * (fnew[i] - flux[i])
            flux[i] = fnew[i]
            hall_f[i] += a_h * (fnew[i] * inv_dh[i] - hall_f[i])
            flux_sum[i] += fnew[i]
        if hall_on:
            ph = st.hall_row
            for i in range(npl):
                hall_v[i] = hall_f[i] + offset[i] + hsig * halln[ph, i]
            st.hall_row = ph + 1
        st.inner_steps += 1
        st.frame_pos += 1
        st.block_pos += 1
        acc += 1
        end_blk = st.block_pos == bsz or st.frame_pos == m
        if end_blk or j == n_steps - 1:
            if end_blk:
                st.block_pos = 0
            k = acc
            acc = 0
            inv_k = 1.0 / k
            for i in range(npl):
                fbar[i] = flux_sum[i] * inv_k
                flux_sum[i] = 0.0
            _bead_piece(k, fbar, st, par, charges, rot, drags, steps, hmap, thermal, ring,
                        ring_ok, camn, dropu, pa, bb, ff, fc)
            if st.status != 0:
                break
    if not hall_on and n_steps > 0:
        _hall_read(st, par, fnew)


@numba.njit(cache=True, inline="always")
def _hall_read(st, par, noise):
    """The Hall readings of the present ADC sample (number ``st.inner_steps``) in current
    drive: filtered + offset + noise, the noise from :func:`.streams.hall_normals`
    (``noise`` (n,): scratch)."""
    hall_normals(par.hall_key, st.inner_steps, noise)
    hsig = par.hall_sigma
    for i in range(noise.shape[0]):
        st.hall_voltage[i] = st.hall_filtered[i] + par.hall_offset[i] + hsig * noise[i]


@numba.njit(cache=True, error_model="numpy")
def _advance_fast(n_steps, st, par, tmat, tinv, charges, rot, drags, steps, hmap, thermal,
                  camn, halln, dropu, ring, ring_ok):
    """Fast mode: closed-form electronics per bead step (see the module docstring)."""
    npl = tmat.shape[0]
    dt = par.dt
    bsz = par.block
    m = par.frame_steps
    pa = np.empty(3)
    bb = np.empty(3)
    ff = np.empty(3)
    fc = np.empty(3)
    fbar = np.empty(npl)
    fnew = np.empty(npl)
    tau_a = par.tau_amplifier
    tau_h = par.tau_hall
    lim = par.current_limit
    remaining = n_steps
    inv_tau_a = 1.0 / tau_a
    inv_dh = np.empty(npl)
    for i in range(npl):
        inv_dh[i] = 1.0 / par.hall_gain[i]
    cfull = np.empty(4 + 3 * npl)
    cpart = np.empty(4 + 3 * npl)
    _fast_coefs(bsz * dt, tau_a, tau_h, par.tau_closed, cfull)
    while remaining > 0:
        k = bsz - st.block_pos
        if k > m - st.frame_pos:
            k = m - st.frame_pos
        if k > remaining:
            k = remaining
        h = k * dt
        if k == bsz:
            cf = cfull
        else:
            _fast_coefs(h, tau_a, tau_h, par.tau_closed, cpart)
            cf = cpart
        eh = cf[2]
        if par.hall_drive == 0:
            e = cf[0]
            g = cf[1]
            aa = cf[3]
            # Φ = T_I I and the amplifiers are diagonal and linear, so every pole's flux
            # relaxes like its current: Φ(t) = Φ_sp + (Φ0 − Φ_sp) e^{−t/τa}
            for i in range(npl):
                i0 = st.currents[i]
                sp = st.setpoint[i]
                st.currents[i] = sp + (i0 - sp) * e
                phi0 = st.flux[i]
                phisp = st.flux_setpoint[i]
                dphi = phi0 - phisp
                fnew_ = phisp + dphi * e
                st.flux[i] = fnew_
                fbar[i] = phisp + dphi * g
                st.emf[i] = -par.coil_turns * (phisp - fnew_) * inv_tau_a
                xa_ = phisp * inv_dh[i]
                st.hall_filtered[i] = xa_ + dphi * inv_dh[i] * aa \
                    + (st.hall_filtered[i] - xa_) * eh
        else:
            for i in range(npl):
                tc = par.tau_closed[i]
                e = cf[4 + 3 * i]
                g = cf[5 + 3 * i]
                aa = cf[6 + 3 * i]
                phid = par.hall_gain[i] * (st.setpoint[i] - par.hall_offset[i])
                phi0 = st.flux[i]
                fnew[i] = phid + (phi0 - phid) * e
                fbar[i] = phid + (phi0 - phid) * g
                st.emf[i] = -par.coil_turns * (phid - fnew[i]) / tc
                xa_ = phid * inv_dh[i]
                st.hall_filtered[i] = xa_ + (phi0 - phid) * inv_dh[i] * aa \
                    + (st.hall_filtered[i] - xa_) * eh
            # coil currents that carry these fluxes (T_I⁻¹, or T_I⁺ when singular)
            sat = False
            for i in range(npl):
                s = 0.0
                for q in range(npl):
                    s += tinv[i, q] * fnew[q]
                if s > lim:
                    s = lim
                    sat = True
                elif s < -lim:
                    s = -lim
                    sat = True
                st.currents[i] = s
            if sat or par.project != 0:
                # the flux the (saturated or singular) poles actually carry
                for i in range(npl):
                    s = 0.0
                    for q in range(npl):
                        s += tmat[i, q] * st.currents[q]
                    fnew[i] = s
            for i in range(npl):
                st.flux[i] = fnew[i]
        if par.hall_drive != 0:
            ph = st.hall_row
            for i in range(npl):
                st.hall_voltage[i] = st.hall_filtered[i] + par.hall_offset[i] \
                    + par.hall_sigma * halln[ph, i]
            st.hall_row = ph + 1
        st.inner_steps += k
        st.frame_pos += k
        st.block_pos += k
        if st.block_pos == bsz or st.frame_pos == m:
            st.block_pos = 0
        remaining -= k
        _bead_piece(k, fbar, st, par, charges, rot, drags, steps, hmap, thermal, ring,
                    ring_ok, camn, dropu, pa, bb, ff, fc)
        if st.status != 0:
            break
    if par.hall_drive == 0 and n_steps > 0:
        _hall_read(st, par, fnew)


@numba.njit(cache=True, error_model="numpy")
def advance_kernel(n_steps, state, params, tmat, tinv, charges, rot, drags, steps, hmap,
                   mstate, mparams, thermal, camn, halln, dropu, ring, ring_ok, wave):
    """Advance the twin by ``n_steps`` inner steps (``state`` updated in place).

    Parameters
    ----------
    n_steps : int
        Inner steps.
    state, params : structured ndarray (1,)
        State and parameters (:mod:`.layout`, sized by n = ``tmat.shape[0]``).
    tmat : ndarray (n, n)
        T_I, Wb/A.
    tinv : ndarray (n, n)
        T_I⁻¹ (or T_I⁺ when singular), A/Wb; used by the fast Hall drive.
    charges : ndarray (n, 3)
        Charge positions of the true actuator, m {a}.
    rot : ndarray (3, 3)
        p_m = rot p_a.
    drags : ndarray (frames, 3)
        Drag per frame from ``st.drag_frame0`` on (the last row is held), N·s/m.
    steps : ndarray (k, 4)
        Step forces (time s, force N {m}).
    hmap : ndarray (nx, ny)
        Surface height map, m.
    mstate, mparams : ndarray
        Packed pole magnetics (:meth:`.magnetics.PoleMagnetics.pack`).
    thermal, camn, halln, dropu : ndarray
        Pre-drawn random tables: (rows, 6), (rows, 3), (rows, n) normals (the Hall
        noise of Hall drive; current drive draws its own, :func:`.streams.hall_normals`),
        (rows,) uniforms.
    ring, ring_ok : ndarray
        Camera delivery ring (positions, m; ok flags).
    wave : ndarray (n_steps, n)
        Coil-current waveform, A (read when ``par.wave`` is set).
    """
    st = state[0]
    par = params[0]
    if par.fast == 0:
        _advance_full(n_steps, st, par, tmat, charges, rot, drags, steps, hmap, mstate,
                      mparams, thermal, camn, halln, dropu, ring, ring_ok, wave)
    else:
        _advance_fast(n_steps, st, par, tmat, tinv, charges, rot, drags, steps, hmap,
                      thermal, camn, halln, dropu, ring, ring_ok)


def _guard_stale_cache(kernels=None, cache_dir=None, modules=None,
                       stamp_name="twin_kernel_deps.sha256") -> bool:
    """Flush the on-disk numba cache of the stepping kernels when a module they call changed.

    numba invalidates a cached function only when its own source file changes; the
    kernels inline code from field.py, dynamics.py, electronics.py, camera.py,
    magnetics.py, streams.py and layout.py, so a digest of those files is kept next to the cache.
    When the cache directory cannot be read or written, a ``RuntimeWarning`` says so
    (a kernel compiled from older sources could then run).  Returns True when the
    caches were flushed.

    Parameters
    ----------
    kernels : sequence of numba dispatchers, optional
        Default: the three stepping kernels of this module.
    cache_dir : path, optional
        Where the digest is kept (default: numba's cache directory of this module).
    modules : sequence of modules, optional
        The sources whose digest is kept (default: the modules the stepping kernels
        inline: field, dynamics, electronics, camera, magnetics, streams, layout).
    stamp_name : str
        File name of the digest in ``cache_dir`` (one per set of kernels).
    """
    import hashlib
    from pathlib import Path

    from .. import field as _field
    from . import dynamics as _dyn
    from . import layout as _layout
    from . import magnetics as _mag
    from . import streams as _streams
    mods = ((_field, _dyn, el, cam, _mag, _streams, _layout) if modules is None
            else tuple(modules))
    digest = hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in mods)).hexdigest()
    if kernels is None:
        kernels = (advance_kernel, _advance_full, _advance_fast)
    cache_dir = Path(advance_kernel._cache._cache_path if cache_dir is None else cache_dir)
    stamp = cache_dir / stamp_name
    try:
        if stamp.is_file() and stamp.read_text() == digest:
            return False
        for k in kernels:
            k._cache.flush()
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError as exc:
        warnings.warn(f"magprobe.twin: could not check the numba cache of the twin kernel in "
                      f"{cache_dir} ({exc}); a kernel compiled from older sources may be "
                      f"used. Delete that cache directory to be sure.", RuntimeWarning,
                      stacklevel=2)
    return True


_guard_stale_cache()
