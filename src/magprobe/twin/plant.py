"""The digital twin of the hexapole: ``Plant`` (apply / advance / measure) and ``Measurement``.

Multi-rate stepping (everything compiled with numba, cache=True):

* **full** mode — at ``inner_rate`` (default 62 × 1606 Hz ≈ 100 kHz): the drive
  (current set-points, or the Hall PI), the first-order amplifiers, the pole
  magnetics (``magnetics_step``: hysteresis + eddy lag, or Φ = T_I I), the
  measurement-coil EMFs and the Hall sensors (first-order, offset, white noise, one
  ADC sample per inner step).  Every ``bead_block`` inner steps the bead takes one
  exact OU step (see :mod:`.dynamics`) under the force of the block-averaged flux.
* **fast** mode — no inner loop: the electronics are first-order in closed form
  over each bead step (``fast_substeps`` per camera frame), Φ = T_I I (no
  hysteresis); in Hall drive the PI loop is replaced by its first-order closed-loop
  response (τ = (1 + k_p g)/(k_i g)).

The magnetic force comes from the TRUE actuator (measured K_I, nonzero bias) and the
TRUE bead (Langevin by default) through :func:`magprobe.field.force_point` in the
actuation frame, rotated to the camera frame {m} (p_m = R p_a).  Time is kept as an
integer count of inner steps (t = N / inner_rate), so runs are bit-reproducible: four
random streams (thermal, camera noise, Hall noise, frame drops) are spawned from one
``SeedSequence(seed)`` and consumed in a fixed order that does not depend on how
``advance`` calls are split (as long as they are whole bead sub-steps).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .._validation import as_array, as_choice, as_positive, check_finite_result
from ..constants import BOLTZMANN
from ..field import force_point
from ..force import ForceModel
from ..plant import Measurement, Truth
from ..schema import Flags
from . import camera as cam
from . import electronics as el
from .config import TwinConfig
from .dynamics import (
    contact_force,
    evaluate_drag_schedule,
    ou_coefficients,
    ou_step,
    pack_external_force,
)

try:
    from .magnetics import PoleMagnetics, degauss_waveform, magnetics_step
    HAVE_MAGNETICS = True
except ImportError:  # pragma: no cover - linear stand-in until magnetics.py lands
    HAVE_MAGNETICS = False
    PoleMagnetics = None
    degauss_waveform = None

    @numba.njit(cache=True)
    def magnetics_step(mstate, mparams, currents, dt, out_flux):
        """Linear stand-in: Φ = T_I I with T_I packed row-major in mparams[:36]."""
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += mparams[6 * i + j] * currents[j]
            out_flux[i] = s

# ----------------------------------------------------------------------------- layouts
# float state
S_P, S_I, S_FLUX, S_HF, S_HV, S_EMF, S_XI, S_FSUM = 0, 3, 9, 15, 21, 27, 33, 39
S_EXPO, S_FACC, S_FLAST, S_SP, S_FHELD, S_CDRAG, S_CH, S_COEF, S_LAST = \
    45, 48, 51, 54, 60, 63, 66, 67, 82
S_FSP = 85          # T_I · current set-point (fast mode), Wb
# contact-step OU coefficients and their cache keys (stiffness, h, drag)
S_CK, S_COEFC, S_CHC, S_CDRAGC = 91, 94, 109, 110
S_SIZE = 113
# float params
P_DT, P_TAUA, P_TAUH, P_LIM, P_DAC, P_KT, P_NM, P_MS, P_LA, P_ALPHA = range(10)
P_CAMSIG, P_PDROP, P_HSIG, P_DH, P_OFF, P_KP, P_KI, P_TAUCL = 10, 13, 14, 15, 21, 27, 33, 39
P_FCONST, P_KSPR, P_ANCH, P_CPAR, P_VALID, P_WINT = 45, 48, 51, 54, 60, 61
P_SIZE = 62
# int params
I_M, I_B, I_W, I_D, I_FAST, I_HYST, I_HALL, I_LANG, I_CONTACT, I_FROZEN, I_WAVE = range(11)
I_SIZE = 11
# int state
J_N, J_NFR, J_PT, J_PH, J_PC, J_PD, J_BLK, J_STATUS, J_DRAG0, J_POSF = range(10)
J_SIZE = 10

STATUS_OK, STATUS_LEFT_REGION, STATUS_NONFINITE = 0, 1, 2


# ----------------------------------------------------------------------------- kernel
@numba.njit(cache=True, inline="always", error_model="numpy")
def _bead_piece(k, fbar, fs, fp, ip, js, charges, rot, drags, steps, hmap, thermal, ring,
                ring_ok, camn, dropu, pa, bb, ff, fc):
    """One bead step of k inner steps under the force of the mean flux ``fbar``."""
    dt = fp[P_DT]
    h = k * dt
    n0 = js[J_N] - k
    t0 = n0 * dt
    m = ip[I_M]
    pos0 = js[J_POSF] - k          # inner steps into the frame at the step's start
    # magnetic force at the step's start position (in {a}, then to {m})
    r2 = 0.0
    for a in range(3):
        s = 0.0
        for b in range(3):
            s += rot[b, a] * fs[S_P + b]
        pa[a] = s
        r2 += s * s
    if not (r2 <= fp[P_VALID] * fp[P_VALID]):
        js[J_STATUS] = STATUS_LEFT_REGION if r2 == r2 else STATUS_NONFINITE
        return
    force_point(pa, charges, fbar, fp[P_ALPHA], fp[P_MS], fp[P_LA], ip[I_LANG] != 0, bb, ff)
    di = js[J_NFR] - js[J_DRAG0]
    if di < 0:
        di = 0
    if di > drags.shape[0] - 1:
        di = drags.shape[0] - 1
    pt = js[J_PT]
    in_window = pos0 >= ip[I_W]
    if h != fs[S_CH] or drags[di, 0] != fs[S_CDRAG] or drags[di, 1] != fs[S_CDRAG + 1] \
            or drags[di, 2] != fs[S_CDRAG + 2]:
        for a in range(3):
            ou_coefficients(drags[di, a], fp[P_KSPR + a], h, fp[P_KT],
                            fs[S_COEF + 5 * a:S_COEF + 5 * a + 5])
            fs[S_CDRAG + a] = drags[di, a]
        fs[S_CH] = h
    frozen = ip[I_FROZEN] != 0
    # free step (magnetic + held external forces, spring exact)
    for a in range(3):
        fmag = 0.0
        for b in range(3):
            fmag += rot[a, b] * ff[b]
        bb[a] = fmag                      # magnetic force in {m}
    for a in range(3):
        fmag = bb[a]
        fext = fp[P_FCONST + a] + fs[S_FHELD + a]
        for q in range(steps.shape[0]):
            if t0 >= steps[q, 0]:
                fext += steps[q, 1 + a]
        p0 = fs[S_P + a]
        ftot = fmag + fext - fp[P_KSPR + a] * (p0 - fp[P_ANCH + a])
        fc[a] = ftot                      # total force at p0 without the contact
        if frozen:
            pa[a] = p0
            ff[a] = p0
        else:
            p1, pbar = ou_step(p0, ftot, 0.0, 0.0, fs, S_COEF + 5 * a, thermal[pt, 2 * a],
                               thermal[pt, 2 * a + 1])
            pa[a] = p1                    # pa, ff reused: end position and step average
            ff[a] = pbar
    if ip[I_CONTACT] != 0 and not frozen:
        # contact: if the bead touches the surface at the start, or would at the end of
        # the free step, redo the step with the penalty force linearized at the start
        # (local stiffness kc·n_a² per axis, integrated exactly by the OU step; the
        # linear extension keeps stiff contacts stable at any step length)
        kc = fp[P_CPAR + 4]
        p_start = np.empty(3)
        f_c = np.empty(3)
        for a in range(3):
            p_start[a] = fs[S_P + a]
        c0, n0_, n1_, n2_, gap0 = contact_force(p_start, hmap, fp[P_CPAR], fp[P_CPAR + 1],
                                                fp[P_CPAR + 2], fp[P_CPAR + 3], kc,
                                                fp[P_CPAR + 5], f_c)
        use = c0 > 0.0
        if not use:
            c1, _, _, _, _ = contact_force(pa, hmap, fp[P_CPAR], fp[P_CPAR + 1], fp[P_CPAR + 2],
                                           fp[P_CPAR + 3], kc, fp[P_CPAR + 5], f_c)
            use = c1 > 0.0
        if use:
            kk0 = fp[P_KSPR] + kc * n0_ * n0_
            kk1 = fp[P_KSPR + 1] + kc * n1_ * n1_
            kk2 = fp[P_KSPR + 2] + kc * n2_ * n2_
            if h != fs[S_CHC] or kk0 != fs[S_CK] or kk1 != fs[S_CK + 1] or \
                    kk2 != fs[S_CK + 2] or drags[di, 0] != fs[S_CDRAGC] or \
                    drags[di, 1] != fs[S_CDRAGC + 1] or drags[di, 2] != fs[S_CDRAGC + 2]:
                fs[S_CK] = kk0
                fs[S_CK + 1] = kk1
                fs[S_CK + 2] = kk2
                for a in range(3):
                    ou_coefficients(drags[di, a], fs[S_CK + a], h, fp[P_KT],
                                    fs[S_COEFC + 5 * a:S_COEFC + 5 * a + 5])
                    fs[S_CDRAGC + a] = drags[di, a]
                fs[S_CHC] = h
            f_c[0] = -kc * gap0 * n0_
            f_c[1] = -kc * gap0 * n1_
            f_c[2] = -kc * gap0 * n2_
            for a in range(3):
                p1, pbar = ou_step(p_start[a], fc[a] + f_c[a], 0.0, 0.0, fs, S_COEFC + 5 * a,
                                   thermal[pt, 2 * a], thermal[pt, 2 * a + 1])
                pa[a] = p1
                ff[a] = pbar
    for a in range(3):
        fs[S_P + a] = pa[a]
        fs[S_FACC + a] += bb[a] * h
        if in_window:
            fs[S_EXPO + a] += ff[a] * h
    js[J_PT] = pt + 1
    if not (math.isfinite(fs[S_P]) and math.isfinite(fs[S_P + 1]) and math.isfinite(fs[S_P + 2])):
        js[J_STATUS] = STATUS_NONFINITE
        return
    if js[J_POSF] == m:
        js[J_POSF] = 0
        pc = js[J_PC]
        if fp[P_PDROP] > 0.0:          # the drop stream is only consumed when drops can occur
            pd = js[J_PD]
            u_drop = dropu[pd]
            js[J_PD] = pd + 1
        else:
            u_drop = 1.0
        cam.finish_frame(js[J_NFR], fs, S_EXPO, S_LAST, fp[P_WINT], fp, P_CAMSIG, camn, pc,
                         u_drop, fp[P_PDROP], ring, ring_ok)
        js[J_PC] = pc + 1
        js[J_NFR] += 1
        period = m * dt
        for a in range(3):
            fs[S_FLAST + a] = fs[S_FACC + a] / period
            fs[S_FACC + a] = 0.0
            fs[S_EXPO + a] = 0.0


@numba.njit(cache=True)
def _cascade_factor(tau_s, tau_h, h, es, eh):
    """A with y(h) = xa + xc·A + (y0 − xa)·e^{−h/τ_h} for the input xa + xc e^{−t/τ_s}."""
    if abs(tau_s - tau_h) < 1e-9 * tau_h:
        return (h / tau_h) * eh
    return tau_s / (tau_s - tau_h) * (es - eh)


@numba.njit(cache=True)
def _fast_coefs(h, tau_a, tau_h, taucl, out):
    """Closed-form factors of the fast mode for a piece of length h (see advance_kernel)."""
    ea = math.exp(-h / tau_a)
    eh = math.exp(-h / tau_h)
    out[0] = ea
    out[1] = tau_a * (-math.expm1(-h / tau_a)) / h
    out[2] = eh
    out[3] = _cascade_factor(tau_a, tau_h, h, ea, eh)
    for i in range(6):
        tc = taucl[i]
        e = math.exp(-h / tc)
        out[4 + 3 * i] = e
        out[5 + 3 * i] = tc * (-math.expm1(-h / tc)) / h
        out[6 + 3 * i] = _cascade_factor(tc, tau_h, h, e, eh)


@numba.njit(cache=True, error_model="numpy")
def advance_kernel(n, fs, fp, ip, js, tmat, tinv, charges, rot, drags, steps, hmap,
                   mstate, mparams, thermal, camn, halln, dropu, ring, ring_ok, wave):
    """Advance the twin by ``n`` inner steps (state arrays updated in place)."""
    dt = fp[P_DT]
    bsz = ip[I_B]
    m = ip[I_M]
    pa = np.empty(3)
    bb = np.empty(3)
    ff = np.empty(3)
    fc = np.empty(3)
    fbar = np.empty(6)
    fnew = np.empty(6)
    cur = np.empty(6)
    if ip[I_FAST] == 0:
        a_amp = -math.expm1(-dt / fp[P_TAUA])
        a_h = -math.expm1(-dt / fp[P_TAUH])
        emf_gain = -fp[P_NM] / dt
        hsig = fp[P_HSIG]
        inv_dh = np.empty(6)
        for i in range(6):
            inv_dh[i] = 1.0 / fp[P_DH + i]
        acc = 0
        for j in range(n):
            # --- drive and amplifiers
            for i in range(6):
                if ip[I_WAVE] != 0:
                    icmd = el.quantize(wave[j, i], fp[P_DAC])
                    if icmd > fp[P_LIM]:
                        icmd = fp[P_LIM]
                    elif icmd < -fp[P_LIM]:
                        icmd = -fp[P_LIM]
                elif ip[I_HALL] != 0:
                    err = fs[S_SP + i] - fs[S_HV + i]
                    u, xi = el.pi_step(err, fs[S_XI + i], fp[P_KP + i], fp[P_KI + i], dt,
                                       fp[P_LIM])
                    fs[S_XI + i] = xi
                    icmd = el.quantize(u, fp[P_DAC])
                else:
                    icmd = fs[S_SP + i]
                fs[S_I + i] += a_amp * (icmd - fs[S_I + i])
                cur[i] = fs[S_I + i]
            # --- pole magnetics
            if ip[I_HYST] != 0:
                magnetics_step(mstate, mparams, cur, dt, fnew)
            else:
                for i in range(6):
                    s = 0.0
                    for q in range(6):
                        s += tmat[i, q] * cur[q]
                    fnew[i] = s
            # --- coils, Hall sensors
            ph = js[J_PH]
            for i in range(6):
                fs[S_EMF + i] = emf_gain * (fnew[i] - fs[S_FLUX + i])
                fs[S_FLUX + i] = fnew[i]
                fs[S_HF + i] += a_h * (fnew[i] * inv_dh[i] - fs[S_HF + i])
                fs[S_HV + i] = fs[S_HF + i] + fp[P_OFF + i] + hsig * halln[ph, i]
                fs[S_FSUM + i] += fnew[i]
            js[J_PH] = ph + 1
            js[J_N] += 1
            js[J_POSF] += 1
            js[J_BLK] += 1
            acc += 1
            end_blk = js[J_BLK] == bsz or js[J_POSF] == m
            if end_blk or j == n - 1:
                if end_blk:
                    js[J_BLK] = 0
                k = acc
                acc = 0
                inv_k = 1.0 / k
                for i in range(6):
                    fbar[i] = fs[S_FSUM + i] * inv_k
                    fs[S_FSUM + i] = 0.0
                _bead_piece(k, fbar, fs, fp, ip, js, charges, rot, drags, steps, hmap,
                            thermal, ring, ring_ok, camn, dropu, pa, bb, ff, fc)
                if js[J_STATUS] != 0:
                    return
        return
    # ------------------------------------------------------------- fast mode
    tau_a = fp[P_TAUA]
    tau_h = fp[P_TAUH]
    lim = fp[P_LIM]
    remaining = n
    inv_tau_a = 1.0 / tau_a
    inv_dh = np.empty(6)
    for i in range(6):
        inv_dh[i] = 1.0 / fp[P_DH + i]
    cfull = np.empty(22)
    cpart = np.empty(22)
    _fast_coefs(bsz * dt, tau_a, tau_h, fp[P_TAUCL:P_TAUCL + 6], cfull)
    while remaining > 0:
        k = bsz - js[J_BLK]
        if k > m - js[J_POSF]:
            k = m - js[J_POSF]
        if k > remaining:
            k = remaining
        h = k * dt
        if k == bsz:
            cf = cfull
        else:
            _fast_coefs(h, tau_a, tau_h, fp[P_TAUCL:P_TAUCL + 6], cpart)
            cf = cpart
        eh = cf[2]
        if ip[I_HALL] == 0:
            e = cf[0]
            g = cf[1]
            aa = cf[3]
            # Φ = T_I I and the amplifiers are diagonal and linear, so every pole's flux
            # relaxes like its current: Φ(t) = Φ_sp + (Φ0 − Φ_sp) e^{−t/τa}
            for i in range(6):
                i0 = fs[S_I + i]
                sp = fs[S_SP + i]
                fs[S_I + i] = sp + (i0 - sp) * e
                phi0 = fs[S_FLUX + i]
                phisp = fs[S_FSP + i]
                dphi = phi0 - phisp
                fnew_ = phisp + dphi * e
                fs[S_FLUX + i] = fnew_
                fbar[i] = phisp + dphi * g
                fs[S_EMF + i] = -fp[P_NM] * (phisp - fnew_) * inv_tau_a
                xa_ = phisp * inv_dh[i]
                fs[S_HF + i] = xa_ + dphi * inv_dh[i] * aa + (fs[S_HF + i] - xa_) * eh
        else:
            for i in range(6):
                tc = fp[P_TAUCL + i]
                e = cf[4 + 3 * i]
                g = cf[5 + 3 * i]
                aa = cf[6 + 3 * i]
                phid = fp[P_DH + i] * (fs[S_SP + i] - fp[P_OFF + i])
                phi0 = fs[S_FLUX + i]
                fnew[i] = phid + (phi0 - phid) * e
                fbar[i] = phid + (phi0 - phid) * g
                fs[S_EMF + i] = -fp[P_NM] * (phid - fnew[i]) / tc
                xa_ = phid * inv_dh[i]
                fs[S_HF + i] = xa_ + (phi0 - phid) * inv_dh[i] * aa + (fs[S_HF + i] - xa_) * eh
            sat = False
            for i in range(6):
                s = 0.0
                for q in range(6):
                    s += tinv[i, q] * fnew[q]
                if s > lim:
                    s = lim
                    sat = True
                elif s < -lim:
                    s = -lim
                    sat = True
                fs[S_I + i] = s
            if sat:
                for i in range(6):
                    s = 0.0
                    for q in range(6):
                        s += tmat[i, q] * fs[S_I + q]
                    fnew[i] = s
            for i in range(6):
                fs[S_FLUX + i] = fnew[i]
        ph = js[J_PH]
        for i in range(6):
            fs[S_HV + i] = fs[S_HF + i] + fp[P_OFF + i] + fp[P_HSIG] * halln[ph, i]
        js[J_PH] = ph + 1
        js[J_N] += k
        js[J_POSF] += k
        js[J_BLK] += k
        if js[J_BLK] == bsz or js[J_POSF] == m:
            js[J_BLK] = 0
        remaining -= k
        _bead_piece(k, fbar, fs, fp, ip, js, charges, rot, drags, steps, hmap, thermal, ring,
                    ring_ok, camn, dropu, pa, bb, ff, fc)
        if js[J_STATUS] != 0:
            return


# ----------------------------------------------------------------------------- Python
@numba.njit(cache=True)
def _fill_normal(rng, out):
    """Standard normals from ``rng`` (the same values as ``rng.standard_normal``)."""
    for i in range(out.shape[0]):
        out[i] = rng.standard_normal()


@numba.njit(cache=True)
def _fill_uniform(rng, out):
    """Uniforms in [0, 1) from ``rng`` (the same values as ``rng.random``)."""
    for i in range(out.shape[0]):
        out[i] = rng.random()


class _Stream:
    """A buffered stream of draws from one Generator (chunk-consistent)."""

    def __init__(self, rng, cols, kind, chunk=4096):
        self.rng = rng
        self.cols = cols
        self.kind = kind
        self.chunk = chunk
        self.buf = np.zeros((0, cols)) if cols else np.zeros(0)
        self.ptr = 0
        self.size = 0

    def _draw(self, n):
        out = np.empty(n * max(self.cols, 1))
        if self.kind == "normal":
            _fill_normal(self.rng, out)
        else:
            _fill_uniform(self.rng, out)
        return out.reshape((n, self.cols) if self.cols else (n,))

    def ensure(self, n):
        """Make at least n unread draws available from ``self.ptr``."""
        have = self.buf.shape[0] - self.ptr
        if have < n:
            self.buf = np.concatenate([self.buf[self.ptr:], self._draw(max(n - have,
                                                                            self.chunk))])
            self.ptr = 0
            self.size = self.buf.shape[0]


_CHUNK_INNER = 1 << 16


class Twin:
    """The digital twin of the hexapole; implements :class:`magprobe.plant.Plant`.

    Parameters
    ----------
    config : TwinConfig, optional
        Parameters (default :meth:`TwinConfig.seed_1606`).
    seed : int or numpy.random.SeedSequence
        Seeds the four random streams (thermal, camera, Hall, frame drops).
    initial_position : array (3,), m in {m}
    """

    def __init__(self, config: TwinConfig | None = None, seed=0,
                 initial_position=(0.0, 0.0, 0.0)):
        cfg = TwinConfig.seed_1606() if config is None else config
        if not isinstance(cfg, TwinConfig):
            raise TypeError(f"config: expected a TwinConfig, got {type(cfg).__name__}")
        self._cfg = cfg
        act = cfg.actuator
        p0 = as_array(initial_position, "initial_position", shape=(3,))
        if np.linalg.norm(p0) > act.valid_radius:
            raise ValueError(f"initial_position: expected |p| <= {act.valid_radius} m, "
                             f"got {np.linalg.norm(p0)} m")
        self._p0 = p0.copy()
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        r_th, r_cam, r_hall, r_drop = (np.random.default_rng(c) for c in ss.spawn(4))
        self._thermal = _Stream(r_th, 6, "normal")
        self._camn = _Stream(r_cam, 3, "normal", chunk=1024)
        self._halln = _Stream(r_hall, 6, "normal")
        self._dropu = _Stream(r_drop, 0, "uniform", chunk=1024)

        m = cfg.inner_per_frame
        self._m = m
        self._bsz = m // cfg.fast_substeps if cfg.mode == "fast" else cfg.bead_block
        nblk = -(-m // self._bsz)                     # bead steps per frame
        self._pieces_per_frame = nblk
        w = cam.exposure_blocks(cfg.exposure, nblk)
        self._window_start = (nblk - w) * self._bsz   # inner steps into the frame
        self._exposure_eff = (m - self._window_start) / m
        dt = cfg.inner_period
        self._dt = dt
        self._tmat = np.ascontiguousarray(act.current_to_flux)
        self._tinv = np.ascontiguousarray(np.linalg.inv(self._tmat))
        self._charges = np.ascontiguousarray(act.charges)
        self._rot = np.ascontiguousarray(act.rotation)
        self._base_drag = cfg.true_drag
        self._drag_schedule = None
        self._drags_const = self._base_drag[None, :].copy()

        if HAVE_MAGNETICS:
            self._magnetics = PoleMagnetics(act, cfg.hysteresis_params, enabled=cfg.hysteresis)
            self._mstate, self._mparams = self._magnetics.pack()
        else:  # pragma: no cover
            self._magnetics = None
            self._mstate = np.zeros(1)
            self._mparams = self._tmat.ravel().copy()

        fs = np.zeros(S_SIZE)
        fs[S_P:S_P + 3] = p0
        fs[S_LAST:S_LAST + 3] = p0
        fs[S_HV:S_HV + 6] = cfg.hall_offsets
        fs[S_CH] = -1.0
        self._fs = fs
        fp = np.zeros(P_SIZE)
        fp[P_DT] = dt
        fp[P_TAUA] = 1.0 / (2 * np.pi * cfg.amplifier_bandwidth)
        fp[P_TAUH] = 1.0 / (2 * np.pi * cfg.hall_bandwidth)
        fp[P_LIM] = cfg.amplifier_limit
        fp[P_DAC] = el.dac_step(cfg.amplifier_limit, cfg.dac_bits)
        fp[P_KT] = BOLTZMANN * cfg.temperature
        fp[P_NM] = cfg.measurement_coil_turns
        bead = cfg.bead
        fp[P_MS] = bead.saturation_moment
        fp[P_LA] = bead.langevin_a
        fp[P_ALPHA] = bead.susceptibility
        fp[P_CAMSIG:P_CAMSIG + 3] = cfg.camera_noise
        fp[P_PDROP] = cfg.frame_drop_probability
        fp[P_HSIG] = cfg.hall_noise
        fp[P_DH:P_DH + 6] = act.hall_gains
        fp[P_OFF:P_OFF + 6] = cfg.hall_offsets
        fp[P_VALID] = act.valid_radius
        fp[P_WINT] = (m - self._window_start) * dt
        self._fp = fp
        ip = np.zeros(I_SIZE, dtype=np.int64)
        ip[I_M] = m
        ip[I_B] = self._bsz
        ip[I_W] = self._window_start
        ip[I_D] = cfg.camera_delay_samples
        ip[I_FAST] = 1 if cfg.mode == "fast" else 0
        ip[I_HYST] = 1 if (cfg.hysteresis and HAVE_MAGNETICS) else 0
        ip[I_LANG] = 1 if cfg.magnetization == "langevin" else 0
        self._ip = ip
        self._js = np.zeros(J_SIZE, dtype=np.int64)
        cap = cam.ring_capacity(cfg.camera_delay_samples)
        self._ring = np.zeros((cap, 3))
        self._ring_ok = np.ones(cap, dtype=np.int64)
        self._no_wave = np.zeros((1, 6))
        self._drive = "current"
        kp, ki = el.default_hall_gains(act, cfg.hall_rise_time)
        self._set_gains(kp, ki)
        self.set_external_force(None)
        self._true_model = None
        self._kernel = advance_kernel
        self._fast = cfg.mode == "fast"
        self._delay = cfg.camera_delay_samples
        self._last_dt, self._last_n = None, 0

    # ------------------------------------------------------------------ properties
    @property
    def config(self) -> TwinConfig:
        return self._cfg

    @property
    def t(self) -> float:
        """Simulated time, s (an integer number of inner periods)."""
        return int(self._js[J_N]) * self._dt

    @property
    def inner_steps(self) -> int:
        """Inner steps simulated so far."""
        return int(self._js[J_N])

    @property
    def n_poles(self) -> int:
        """Number of poles (length of the input vector)."""
        return int(self._cfg.actuator.n_poles) if hasattr(self._cfg.actuator, "n_poles") else 6

    @property
    def camera_period(self) -> float:
        return self._cfg.camera_period

    @property
    def inner_period(self) -> float:
        return self._dt

    @property
    def drive(self) -> str:
        """"current" or "hall"."""
        return self._drive

    @property
    def hall_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp (6,) A/V, ki (6,) A/(V·s)) of the Hall-drive PI."""
        return (self._fp[P_KP:P_KP + 6].copy(), self._fp[P_KI:P_KI + 6].copy())

    @property
    def effective_exposure(self) -> float:
        """The exposure fraction actually simulated (whole bead sub-steps)."""
        return self._exposure_eff

    @property
    def magnetics(self):
        """The :class:`~magprobe.twin.magnetics.PoleMagnetics` (live state) or None."""
        return self._magnetics

    @property
    def true_model(self) -> ForceModel:
        """ForceModel of the TRUE actuator and bead, frame="measurement", current inputs."""
        if self._true_model is None:
            self._true_model = ForceModel(self._cfg.actuator, self._cfg.bead, inputs="current",
                                          magnetization=self._cfg.magnetization,
                                          frame="measurement")
        return self._true_model

    def effective_loop_delay(self) -> float:
        """Total delay from true position to force for a measure→apply→advance loop, s.

        (camera_delay_samples + exposure/2 + 1/2) · T + actuator lag, the lag being the
        amplifier τ_a (current drive) or the Hall loop's closed-loop τ (Hall drive),
        plus the eddy-current lag of the pole magnetics when hysteresis is on.
        """
        cfg = self._cfg
        d = (cfg.camera_delay_samples + self._exposure_eff / 2 + 0.5) * cfg.camera_period
        if self._drive == "hall":
            lag = float(np.mean(self._fp[P_TAUCL:P_TAUCL + 6]))
        else:
            lag = self._fp[P_TAUA]
            if self._ip[I_HYST] and self._magnetics is not None:
                lag += self._magnetics.params.eddy_time_constant
        return d + lag

    # ------------------------------------------------------------------ inputs
    def _set_gains(self, kp, ki):
        kp = np.broadcast_to(as_array(kp, "kp"), (6,)).astype(float)
        ki = np.broadcast_to(as_array(ki, "ki"), (6,)).astype(float)
        if np.any(kp < 0):
            raise ValueError(f"kp: expected non-negative gains, got {kp}")
        if np.any(ki <= 0):
            raise ValueError(f"ki: expected positive gains, got {ki}")
        self._fp[P_KP:P_KP + 6] = kp
        self._fp[P_KI:P_KI + 6] = ki
        self._fp[P_TAUCL:P_TAUCL + 6] = el.hall_closed_loop_tau(self._cfg.actuator, kp, ki)

    def set_drive(self, mode: str, **gains) -> None:
        """Choose the drive: "current" (set-points in A) or "hall" (set-points in V).

        Hall gains: ``kp`` (A/V) and ``ki`` (A/(V·s)), scalars or (6,).  Switching is
        bumpless (the set-point becomes the present current / Hall reading).
        """
        mode = as_choice(mode, "mode", {"current", "hall"})
        unknown = set(gains) - {"kp", "ki"}
        if unknown:
            raise ValueError(f"gains: unknown keys {sorted(unknown)}; expected 'kp', 'ki'")
        kp, ki = self.hall_gains
        self._set_gains(gains.get("kp", kp), gains.get("ki", ki))
        fs = self._fs
        if mode == "hall" and self._drive != "hall":
            fs[S_XI:S_XI + 6] = fs[S_I:S_I + 6]
            fs[S_SP:S_SP + 6] = fs[S_HF:S_HF + 6] + self._fp[P_OFF:P_OFF + 6]
        elif mode == "current" and self._drive != "current":
            fs[S_SP:S_SP + 6] = fs[S_I:S_I + 6]
            fs[S_FSP:S_FSP + 6] = self._tmat @ fs[S_I:S_I + 6]
        self._drive = mode
        self._ip[I_HALL] = 1 if mode == "hall" else 0

    def apply(self, u) -> None:
        """Hold inputs u (6,) until the next apply: currents (A) or Hall voltages (V).

        Currents beyond ±amplifier_limit saturate; with ``dac_bits`` they are quantized.
        """
        try:
            u = np.array(u, dtype=float)
        except (TypeError, ValueError):
            u = as_array(u, "u", shape=(6,))            # raises with the standard message
        if u.shape != (6,) or not np.isfinite(u).all():
            u = as_array(u, "u", shape=(6,))            # raises with the standard message
        fs = self._fs
        if self._drive == "current":
            lim = self._fp[P_LIM]
            if self._fp[P_DAC] > 0:
                u = el.quantize_array(u, self._fp[P_DAC])
            np.clip(u, -lim, lim, out=u)
            fs[S_FSP:S_FSP + 6] = self._tmat @ u
        fs[S_SP:S_SP + 6] = u

    def zero_currents(self) -> None:
        """Safety stop: current drive with zero set-points, immediately."""
        self.set_drive("current")
        self._fs[S_SP:S_SP + 6] = 0.0
        self._fs[S_FSP:S_FSP + 6] = 0.0

    def set_external_force(self, f) -> None:
        """External force (N, {m}): None, a spec (ConstantForce, StepForce, SpringForce,
        SurfaceContact, or their sum) or a callable ``f(t, p) -> (3,)`` (held per frame)."""
        pk = pack_external_force(f, self._cfg.bead.radius)
        self._fp[P_FCONST:P_FCONST + 3] = pk.constant
        self._fp[P_KSPR:P_KSPR + 3] = pk.stiffness
        self._fp[P_ANCH:P_ANCH + 3] = pk.anchor
        self._fp[P_CPAR:P_CPAR + 6] = pk.contact_params
        self._ip[I_CONTACT] = 1 if pk.contact else 0
        self._steps = np.ascontiguousarray(pk.steps)
        self._hmap = np.ascontiguousarray(pk.hmap)
        self._ext_callable = pk.callable_
        m = self._m
        self._frame_chunk = m if pk.callable_ is not None else \
            m * max(1, (_CHUNK_INNER * (self._bsz if self._cfg.mode == "fast" else 1)) // m)
        self._fs[S_FHELD:S_FHELD + 3] = 0.0
        self._fs[S_CH] = -1.0          # stiffness changed: recompute OU coefficients

    def set_drag_schedule(self, schedule) -> None:
        """Drag (3,) N·s/m as a function of time (DragSteps, DragRamp, or a callable t -> (3,));
        held per camera frame.  None: back to the configured drag."""
        if schedule is not None and not callable(schedule):
            raise TypeError(f"schedule: expected a callable t -> drag (3,), got "
                            f"{type(schedule).__name__}")
        if schedule is not None:
            evaluate_drag_schedule(schedule, [self.t])       # validate once
        self._drag_schedule = schedule

    def set_position(self, p) -> None:
        """Move the bead to p (3,) m in {m} (test / experiment set-up; the camera sees it
        only through later frames)."""
        p = as_array(p, "p", shape=(3,))
        if np.linalg.norm(p) > self._cfg.actuator.valid_radius:
            raise ValueError(f"p: expected |p| <= {self._cfg.actuator.valid_radius} m")
        self._fs[S_P:S_P + 3] = p

    # ------------------------------------------------------------------ stepping
    def _n_inner(self, dt) -> int:
        if dt == self._last_dt:
            return self._last_n
        dt = as_positive(dt, "dt")
        ratio = dt / self._dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
            raise ValueError(f"dt: expected a positive integer multiple of the inner period "
                             f"{self._dt:.6g} s, got {dt} s ({ratio:.6g} periods)")
        self._last_dt, self._last_n = dt, n
        return n

    def _run(self, n: int, wave=None) -> None:
        """Advance n inner steps, in chunks aligned to whole frames."""
        fc = self._frame_chunk
        done = 0
        while done < n:
            n0 = int(self._js[J_N])
            k = min(n - done, (n0 // fc + 1) * fc - n0)
            self._run_chunk(n0, k, None if wave is None else wave[done:done + k])
            done += k

    def _run_chunk(self, n0: int, k: int, wave) -> None:
        js = self._js
        m = self._m
        bsz = self._bsz
        n1 = n0 + k
        ppf = self._pieces_per_frame
        # bead-step boundaries: every bsz inner steps from each frame start, and frame ends
        c1 = (n1 // m) * ppf + (n1 % m) // bsz
        c0 = (n0 // m) * ppf + (n0 % m) // bsz
        r1 = n1 % m
        pieces = c1 - c0 + (0 if (r1 == 0 or r1 % bsz == 0) else 1)
        frames = n1 // m - n0 // m
        hall_rows = pieces if self._fast else k
        th, hl, cm, dr = self._thermal, self._halln, self._camn, self._dropu
        if th.ptr + pieces > th.size:
            th.ensure(pieces)
        if hl.ptr + hall_rows > hl.size:
            hl.ensure(hall_rows)
        if cm.ptr + frames > cm.size:
            cm.ensure(frames)
        drops = frames if self._fp[P_PDROP] > 0 else 0
        if dr.ptr + drops > dr.size:
            dr.ensure(drops)
        js[J_PT] = th.ptr
        js[J_PH] = hl.ptr
        js[J_PC] = cm.ptr
        js[J_PD] = dr.ptr
        f0 = n0 // m
        if self._drag_schedule is None:
            drags = self._drags_const
        else:
            f_last = (n1 - 1) // m
            times = np.arange(f0, f_last + 1) * m * self._dt
            drags = np.ascontiguousarray(evaluate_drag_schedule(self._drag_schedule, times))
        js[J_DRAG0] = f0
        if self._ext_callable is not None:
            fe = as_array(self._ext_callable(self.t, self._fs[S_P:S_P + 3].copy()),
                          "external force", shape=(3,))
            self._fs[S_FHELD:S_FHELD + 3] = fe
        if wave is None:
            wave_arr = self._no_wave
        else:
            self._ip[I_WAVE] = 1
            wave_arr = np.ascontiguousarray(wave)
        self._kernel(k, self._fs, self._fp, self._ip, js, self._tmat, self._tinv,
                     self._charges, self._rot, drags, self._steps, self._hmap,
                     self._mstate, self._mparams, th.buf, cm.buf, hl.buf, dr.buf,
                     self._ring, self._ring_ok, wave_arr)
        if wave is not None:
            self._ip[I_WAVE] = 0
        if (js[J_PT] - th.ptr != pieces or js[J_PH] - hl.ptr != hall_rows
                or js[J_PC] - cm.ptr != frames or js[J_PD] - dr.ptr != drops) \
                and not js[J_STATUS]:      # pragma: no cover - an internal consistency check
            raise RuntimeError("Plant: random-stream bookkeeping mismatch (a twin bug)")
        th.ptr = int(js[J_PT])
        hl.ptr = int(js[J_PH])
        cm.ptr = int(js[J_PC])
        dr.ptr = int(js[J_PD])
        if js[J_STATUS]:
            self._raise_status()

    def _raise_status(self):
        js = self._js
        status = int(js[J_STATUS])
        js[J_STATUS] = 0
        if status == STATUS_LEFT_REGION:
            raise RuntimeError(f"the bead left the valid region |p| <= "
                               f"{self._cfg.actuator.valid_radius} m at t = {self.t:.6f} s "
                               f"(position {self._fs[S_P:S_P + 3]} m)")
        check_finite_result(self._fs[S_P:S_P + 3], "Plant.advance (bead position)")
        raise FloatingPointError("Plant.advance: the computation produced non-finite values")

    def advance(self, dt) -> None:
        """Advance by dt (s), a positive integer multiple of the inner period."""
        self._run(self._n_inner(dt))

    def advance_steps(self, n) -> None:
        """Advance by n inner steps (int >= 1)."""
        n = int(n)
        if n < 1:
            raise ValueError(f"n: expected an integer >= 1, got {n}")
        self._run(n)

    def step(self) -> Measurement:
        """Advance one camera period and return :meth:`measure`."""
        self._run(self._m)
        return self.measure()

    def measure(self) -> Measurement:
        """The instruments' readings now (see :class:`Measurement`)."""
        fs = self._fs.copy()
        nfr = int(self._js[J_NFR])
        pos, ok = cam.delivered(nfr, self._delay, self._ring, self._ring_ok, self._p0)
        return Measurement(
            t=int(self._js[J_N]) * self._dt, frame_index=nfr,
            flags=0 if ok else int(Flags.FRAME_DROPPED),
            position=pos, hall_voltages=fs[S_HV:S_HV + 6], currents=fs[S_I:S_I + 6],
            emf=fs[S_EMF:S_EMF + 6],
            truth=Truth(position=fs[S_P:S_P + 3], flux=fs[S_FLUX:S_FLUX + 6],
                        force=fs[S_FLAST:S_FLAST + 3]))

    def degauss(self, **kwargs) -> None:
        """Decaying alternating currents through the amplifiers, then zero set-points.

        Uses :func:`magnetics.degauss_waveform` (amplitude: the amplifier limit; keyword
        arguments are passed on) sampled at the inner rate; the bead is held in place
        while the poles are cycled.  In fast mode (no hysteresis) this only zeroes the
        currents.  Ends in current drive.
        """
        self.zero_currents()
        if self._ip[I_FAST] or degauss_waveform is None:
            return
        kw = dict(amplitude=self._cfg.amplifier_limit, rate=self._cfg.inner_rate)
        kw.update(kwargs)
        wave = degauss_waveform(**kw)
        # pad to whole frames so the camera grid stays aligned
        n = wave.shape[0]
        n_pad = (-(self.inner_steps + n)) % self._m
        wave = np.vstack([wave, np.zeros((n_pad, 6))])
        self._ip[I_FROZEN] = 1
        try:
            self._run(wave.shape[0], wave=wave)
        finally:
            self._ip[I_FROZEN] = 0
        self._fs[S_SP:S_SP + 6] = 0.0


# ----------------------------------------------------------------------------- cache guard
def _guard_stale_cache() -> None:
    """Flush the on-disk numba cache of the stepping kernel when a module it calls changed.

    numba invalidates a cached function only when its own source file changes; the
    kernel inlines/links code from field.py, dynamics.py, electronics.py, camera.py and
    magnetics.py, so a digest of those files is kept next to the cache.
    """
    import hashlib
    from pathlib import Path

    from .. import field as _field
    from . import dynamics as _dyn
    try:
        from . import magnetics as _mag
        mods = (_field, _dyn, el, cam, _mag)
    except ImportError:  # pragma: no cover
        mods = (_field, _dyn, el, cam)
    try:
        digest = hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in mods)).hexdigest()
        stamp = Path(advance_kernel._cache._cache_path) / "plant_kernel_deps.sha256"
        if not stamp.is_file() or stamp.read_text() != digest:
            advance_kernel._cache.flush()
            stamp.write_text(digest)
    except Exception:  # noqa: BLE001 - never fail the import over the cache
        pass


_guard_stale_cache()
