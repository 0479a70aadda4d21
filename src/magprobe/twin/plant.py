"""The digital twin: :class:`Twin` (apply / advance / measure), a :class:`~magprobe.plant.Plant`.

The wrapper validates inputs, fills the named state and parameter tables
(:mod:`.layout`), keeps the random streams (:mod:`.streams`) and calls the compiled
stepping loop (:mod:`.kernel`) in chunks aligned to camera frames.  Everything is sized
by the number of poles of ``config.actuator``.

The magnetic force comes from the TRUE actuator (measured K_I, nonzero bias) and the
TRUE bead (Langevin by default) through :func:`magprobe.field.force_point` in the
actuation frame, rotated to the camera frame {m} (p_m = R p_a).  Time is kept as an
integer count of inner steps (t = N / inner_rate), so runs are bit-reproducible: the
random streams are spawned from one ``SeedSequence(seed)`` and consumed in a fixed
order that does not depend on how ``advance`` calls are split (as long as they are
whole bead sub-steps).
"""

from __future__ import annotations

import numba
import numpy as np

from .._validation import as_array, as_choice, as_positive, check_finite_result
from ..constants import BOLTZMANN
from ..force import ForceModel
from ..plant import Measurement, Truth
from ..schema import Flags
from . import camera as cam
from . import electronics as el
from .config import TwinConfig
from .dynamics import evaluate_drag_schedule, pack_external_force
from .kernel import advance_kernel
from .layout import STATUS_LEFT_REGION, flat_slices, new_params, new_state, view
from .magnetics import PoleMagnetics, degauss_pattern, degauss_waveform
from .streams import RandomStreams

_CHUNK_INNER = 1 << 16


def flux_to_current(tmat: np.ndarray) -> tuple[np.ndarray, bool]:
    """The map from pole fluxes to the coil currents that carry them, and whether T_I
    is singular.

    For an invertible T_I (the measured K_I) this is T_I⁻¹.  The nominal
    K_I = E − 11ᵀ/n has the common-mode current in its null space (equal currents in
    every coil drive no net mmf around the yoke, so no pole flux); then no current
    reaches a flux with a nonzero sum, and the Moore–Penrose pseudo-inverse T_I⁺ gives
    the minimum-norm currents (no common mode), whose flux T_I T_I⁺ Φ is the projection
    of the target onto the fluxes the poles can carry.

    Parameters
    ----------
    tmat : array (n, n)
        T_I, Wb/A.

    Returns
    -------
    (ndarray (n, n) A/Wb, bool)
    """
    tmat = np.asarray(tmat, dtype=float)
    if np.linalg.matrix_rank(tmat) < tmat.shape[0]:
        return np.linalg.pinv(tmat), True
    return np.linalg.inv(tmat), False


@numba.njit(cache=True)
def measure_kernel(state, ring, ring_ok, initial, delay, position):
    """The camera position a controller sees now (into ``position`` (3,), m {m});
    returns whether the frame is new (the compiled twin of :meth:`Twin.measure`)."""
    idx = state[0].frames - delay - 1
    if idx < 0:
        for a in range(3):
            position[a] = initial[a]
        return True
    slot = idx % ring.shape[0]
    for a in range(3):
        position[a] = ring[slot, a]
    return ring_ok[slot] != 0


class CompiledStep:
    """What a compiled loop needs to step a :class:`Twin` without Python per sample.

    Made by :meth:`Twin.compiled_step`.  Attributes: ``advance`` (the numba stepping
    kernel :func:`.kernel.advance_kernel`), ``measure`` (:func:`measure_kernel`),
    ``state`` / ``params`` (the twin's live tables, :mod:`.layout`: the loop reads
    ``frames``, ``inner_steps``, ``position``, ``currents``, ``hall_voltage`` and writes
    ``setpoint`` / ``flux_setpoint``), ``frame_steps`` (inner steps per camera frame),
    ``inner_period`` (s), ``tmat`` (T_I, Wb/A), ``current_limit`` (A), ``dac_step`` (A),
    ``hall_drive`` (bool), ``measure_args`` (ring, ring_ok, initial, delay) and
    ``latency`` (the command latency in inner steps: the loop queues each command that
    long, :meth:`take_pending` / :meth:`give_pending` hand the twin's queue over).
    :meth:`prepare` returns the ``advance`` arguments after ``n_steps`` for the next
    ``n_frames`` frames (random streams reserved); :meth:`finish` hands the stream read
    positions back to the twin and raises like :meth:`Twin.advance` on a bad status.
    Making one keeps the compiled loop's cached block kernel in step with these
    kernels' sources (:mod:`.loop_kernel`).
    """

    def __init__(self, twin: Twin):
        if twin._ext_callable is not None:
            raise ValueError("plant: a compiled loop cannot evaluate a callable external "
                             "force (set a ConstantForce/StepForce/SpringForce/SurfaceContact "
                             "spec, or use engine='python')")
        if twin.inner_steps % twin._m:
            raise ValueError(f"plant: expected the twin at a camera-frame boundary, got "
                             f"{twin.inner_steps % twin._m} inner steps into a frame")
        self._twin = twin
        self.advance = advance_kernel
        self.measure = measure_kernel
        self.state = twin._state_arg
        self.params = twin._params_arg
        self.frame_steps = twin._m
        self.inner_period = twin._dt
        self.tmat = twin._tmat
        self.current_limit = twin._limit
        self.dac_step = float(twin._dac_step)
        self.hall_drive = twin._drive == "hall"
        self.measure_args = (twin._ring, twin._ring_ok, twin._p0, int(twin._delay))
        self.latency = int(twin._latency)
        from . import loop_kernel  # noqa: F401  (flushes a stale cached block kernel)

    def take_pending(self) -> list:
        """The twin's queued commands [(due inner step, u, flux set-point or None)],
        oldest first, removed from the twin (the compiled loop queues them itself)."""
        out = list(self._twin._pending)
        self._twin._pending.clear()
        return out

    def give_pending(self, commands) -> None:
        """Queue commands [(due inner step, u, flux set-point or None)] on the twin again
        (after a compiled run, so that Python stepping commits them on time)."""
        self._twin._pending.extend((int(d), np.array(u, dtype=float),
                                    None if f is None else np.array(f, dtype=float))
                                   for d, u, f in commands)

    def prepare(self, n_frames: int) -> tuple:
        """Reserve the random rows of ``n_frames`` whole frames; the ``advance`` arguments."""
        tw = self._twin
        st = tw._st
        ppf = tw._pieces_per_frame
        # a command falling due inside a frame splits it: at most one more bead step
        pieces = n_frames * (ppf + (1 if tw._latency else 0))
        # Hall-noise rows only in Hall drive (current drive draws a read sample's noise
        # itself, streams.hall_normals)
        hall_rows = 0 if not self.hall_drive else pieces if tw._fast else n_frames * tw._m
        drops = n_frames if tw._drops_on else 0
        rs = tw._streams
        rs.reserve(pieces, hall_rows, n_frames, drops)
        st.thermal_row = rs.thermal.ptr
        st.hall_row = rs.hall.ptr
        st.camera_row = rs.camera.ptr
        st.drop_row = rs.drops.ptr
        f0 = tw.inner_steps // tw._m
        if tw._drag_schedule is None:
            drags = tw._drags_const
        else:
            times = np.arange(f0, f0 + n_frames) * tw._m * tw._dt
            drags = np.ascontiguousarray(evaluate_drag_schedule(tw._drag_schedule, times))
        st.drag_frame0 = f0
        return (tw._state_arg, tw._params_arg, tw._tmat, tw._tinv, tw._charges, tw._rot,
                drags, tw._steps, tw._hmap, tw._mstate, tw._mparams, rs.thermal.buf,
                rs.camera.buf, rs.hall.buf, rs.drops.buf, tw._ring, tw._ring_ok,
                tw._no_wave)

    def finish(self) -> None:
        """Hand the read positions back to the streams; raise on a bad kernel status."""
        tw = self._twin
        st = tw._st
        rs = tw._streams
        rs.thermal.ptr, rs.hall.ptr = st.thermal_row, st.hall_row
        rs.camera.ptr, rs.drops.ptr = st.camera_row, st.drop_row
        if st.status:
            tw._raise_status()


class Twin:
    """The digital twin of an n-pole actuator (the seed's hexapole by default).

    Implements :class:`magprobe.plant.Plant`.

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
        n = cfg.n_poles
        self._n = n
        p0 = as_array(initial_position, "initial_position", shape=(3,))
        if np.linalg.norm(p0) > act.valid_radius:
            raise ValueError(f"initial_position: expected |p| <= {act.valid_radius} m, "
                             f"got {np.linalg.norm(p0)} m")
        self._p0 = p0.copy()
        self._streams = RandomStreams(seed, n)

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
        tinv, singular = flux_to_current(self._tmat)
        self._tinv = np.ascontiguousarray(tinv)
        self._charges = np.ascontiguousarray(act.charges)
        self._rot = np.ascontiguousarray(act.rotation)
        self._drag_schedule = None
        self._drags_const = cfg.true_drag[None, :].copy()
        self._magnetics = PoleMagnetics(act, cfg.hysteresis_params, enabled=cfg.hysteresis)
        self._mstate, self._mparams = self._magnetics.pack()

        self._state = new_state(n)
        self._params = new_params(n)
        self._flat = self._state.view(np.float64)       # for one-copy snapshots
        self._slices = flat_slices(self._state.dtype)
        self._state_arg = self._state        # what the kernel gets (see ReferencePlant)
        self._params_arg = self._params
        st = self._st = view(self._state)
        par = self._par = view(self._params)
        st.position[:] = p0
        st.last_position[:] = p0
        st.hall_voltage[:] = cfg.hall_offsets
        st.ou_step = -1.0
        bead = cfg.bead
        par.dt = dt
        par.tau_amplifier = 1.0 / (2 * np.pi * cfg.amplifier_bandwidth)
        par.tau_hall = 1.0 / (2 * np.pi * cfg.hall_bandwidth)
        self._limit = float(cfg.amplifier_limit)
        self._dac_step = el.dac_step(cfg.amplifier_limit, cfg.dac_bits)
        par.current_limit = self._limit
        par.dac_step = self._dac_step
        par.kt = BOLTZMANN * cfg.temperature
        par.coil_turns = cfg.measurement_coil_turns
        par.saturation_moment = bead.saturation_moment
        par.langevin_a = bead.langevin_a
        par.susceptibility = bead.susceptibility
        par.camera_sigma[:] = cfg.camera_noise
        par.drop_probability = cfg.frame_drop_probability
        self._drops_on = cfg.frame_drop_probability > 0
        par.hall_sigma = cfg.hall_noise
        par.hall_key = self._streams.hall_key
        par.hall_gain[:] = act.hall_gains
        par.hall_offset[:] = cfg.hall_offsets
        par.valid_radius = act.valid_radius
        par.window_time = (m - self._window_start) * dt
        par.frame_steps = m
        par.block = self._bsz
        par.window_start = self._window_start
        par.delay = cfg.camera_delay_samples
        par.fast = 1 if cfg.mode == "fast" else 0
        par.hysteresis = 1 if cfg.hysteresis else 0
        par.langevin = 1 if cfg.magnetization == "langevin" else 0
        par.project = 1 if singular else 0
        cap = cam.ring_capacity(cfg.camera_delay_samples)
        self._ring = np.zeros((cap, 3))
        self._ring_ok = np.ones(cap, dtype=np.int64)
        self._no_wave = np.zeros((1, n))
        self._drive = "current"
        kp, ki = el.default_hall_gains(act, cfg.hall_rise_time)
        self._set_gains(kp, ki)
        self.set_external_force(None)
        self._true_model = None
        self._kernel = advance_kernel
        self._fast = cfg.mode == "fast"
        self._delay = cfg.camera_delay_samples
        self._last_dt, self._last_n = None, 0
        # processing + magnetization lag: each command takes effect this many inner
        # steps after apply(); queued as (inner step, setpoint, flux setpoint)
        self._latency = int(round((cfg.camera.processing + cfg.magnetics.lag) / dt))
        self._pending = []

    # ------------------------------------------------------------------ properties
    @property
    def config(self) -> TwinConfig:
        return self._cfg

    @property
    def t(self) -> float:
        """Simulated time, s (an integer number of inner periods)."""
        return int(self._st.inner_steps) * self._dt

    @property
    def inner_steps(self) -> int:
        """Inner steps simulated so far."""
        return int(self._st.inner_steps)

    @property
    def n_poles(self) -> int:
        """Number of poles (length of the input vector)."""
        return self._n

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
        """(kp (n,) A/V, ki (n,) A/(V·s)) of the Hall-drive PI."""
        return (self._par.kp.copy(), self._par.ki.copy())

    @property
    def effective_exposure(self) -> float:
        """The exposure fraction actually simulated (whole bead sub-steps)."""
        return self._exposure_eff

    @property
    def magnetics(self) -> PoleMagnetics:
        """The :class:`~magprobe.twin.magnetics.PoleMagnetics` (live state)."""
        return self._magnetics

    @property
    def true_model(self) -> ForceModel:
        """ForceModel of the TRUE actuator and bead, frame="measurement", current inputs."""
        if self._true_model is None:
            self._true_model = ForceModel(self._cfg.actuator, self._cfg.bead, inputs="current",
                                          magnetization=self._cfg.magnetization,
                                          frame="measurement")
        return self._true_model

    @property
    def command_latency(self) -> float:
        """Delay from :meth:`apply` to the command taking effect, s: processing +
        magnetization lag (``camera.processing + magnetics.lag``) in whole inner steps."""
        return self._latency * self._dt

    def effective_loop_delay(self) -> float:
        """Total delay from true position to force for a measure→apply→advance loop, s.

        (camera_delay_samples + exposure/2 + 1/2) · T + command latency + actuator lag:
        the command latency is processing + magnetization lag (``camera.processing`` +
        ``magnetics.lag``, rounded to whole inner steps), the actuator lag the amplifier
        τ_a (current drive) or the Hall loop's closed-loop τ (Hall drive), plus the
        eddy-current lag of the pole magnetics when hysteresis is on.
        """
        cfg = self._cfg
        d = (cfg.camera_delay_samples + self._exposure_eff / 2 + 0.5) * cfg.camera_period \
            + self.command_latency
        if self._drive == "hall":
            lag = float(np.mean(self._par.tau_closed))
        else:
            lag = float(self._par.tau_amplifier)
            if self._par.hysteresis:
                lag += self._magnetics.params.eddy_time_constant
        return d + lag

    # ------------------------------------------------------------------ inputs
    def _set_gains(self, kp, ki):
        n = self._n
        kp = np.broadcast_to(as_array(kp, "kp"), (n,)).astype(float)
        ki = np.broadcast_to(as_array(ki, "ki"), (n,)).astype(float)
        if np.any(kp < 0):
            raise ValueError(f"kp: expected non-negative gains, got {kp}")
        if np.any(ki <= 0):
            raise ValueError(f"ki: expected positive gains, got {ki}")
        self._par.kp[:] = kp
        self._par.ki[:] = ki
        self._par.tau_closed[:] = el.hall_closed_loop_tau(self._cfg.actuator, kp, ki)

    def set_drive(self, mode: str, **gains) -> None:
        """Choose the drive: "current" (set-points in A) or "hall" (set-points in V).

        Hall gains: ``kp`` (A/V) and ``ki`` (A/(V·s)), scalars or (n,).  Switching is
        bumpless (the set-point becomes the present current / Hall reading); commands
        still waiting out the latency are dropped.
        """
        mode = as_choice(mode, "mode", {"current", "hall"})
        unknown = set(gains) - {"kp", "ki"}
        if unknown:
            raise ValueError(f"gains: unknown keys {sorted(unknown)}; expected 'kp', 'ki'")
        kp, ki = self.hall_gains
        self._set_gains(gains.get("kp", kp), gains.get("ki", ki))
        st = self._st
        if mode != self._drive:
            self._pending.clear()
        if mode == "hall" and self._drive != "hall":
            st.pi_integral[:] = st.currents
            st.setpoint[:] = st.hall_filtered + self._par.hall_offset
        elif mode == "current" and self._drive != "current":
            st.setpoint[:] = st.currents
            st.flux_setpoint[:] = self._tmat @ st.currents
        self._drive = mode
        self._par.hall_drive = 1 if mode == "hall" else 0

    def apply(self, u) -> None:
        """Hold inputs u (n,) until the next apply: currents (A) or Hall voltages (V).

        Currents beyond ±amplifier_limit saturate; with ``dac_bits`` they are quantized.
        With a command latency (processing + magnetization lag) the inputs take effect
        that many inner steps later.
        """
        n = self._n
        try:
            u = np.array(u, dtype=float)
        except (TypeError, ValueError):
            u = as_array(u, "u", shape=(n,))            # raises with the standard message
        if u.shape != (n,) or not np.isfinite(u).all():
            u = as_array(u, "u", shape=(n,))            # raises with the standard message
        st = self._st
        if self._drive == "current":
            lim = self._limit
            if self._dac_step > 0:
                u = el.quantize_array(u, self._dac_step)
            np.minimum(np.maximum(u, -lim, out=u), lim, out=u)     # = np.clip, faster
            fsp = self._tmat @ u
        else:
            fsp = None
        if self._latency:
            self._pending.append((int(st.inner_steps) + self._latency, u, fsp))
            return
        if fsp is not None:
            st.flux_setpoint[:] = fsp
        st.setpoint[:] = u

    def _commit(self) -> None:
        _, u, fsp = self._pending.pop(0)
        if fsp is not None:
            self._st.flux_setpoint[:] = fsp
        self._st.setpoint[:] = u

    def zero_currents(self) -> None:
        """Safety stop: current drive with zero set-points, immediately."""
        self._pending.clear()
        self.set_drive("current")
        self._st.setpoint[:] = 0.0
        self._st.flux_setpoint[:] = 0.0

    def set_external_force(self, f) -> None:
        """External force (N, {m}): None, a spec (ConstantForce, StepForce, SpringForce,
        SurfaceContact, or their sum) or a callable ``f(t, p) -> (3,)`` (held per frame)."""
        pk = pack_external_force(f, self._cfg.bead.radius)
        par = self._par
        par.force_const[:] = pk.constant
        par.spring_k[:] = pk.stiffness
        par.anchor[:] = pk.anchor
        x0, y0, dx, dy, kc, radius, wall, min_gap = pk.contact_params
        par.contact_origin[:] = (x0, y0)
        par.contact_spacing[:] = (dx, dy)
        par.contact_k = kc
        par.contact_radius = radius
        par.wall_drag = int(wall)
        par.wall_min_gap = min_gap
        par.contact = 1 if pk.contact else 0
        self._steps = np.ascontiguousarray(pk.steps)
        self._hmap = np.ascontiguousarray(pk.hmap)
        self._ext_callable = pk.callable_
        m = self._m
        self._frame_chunk = m if pk.callable_ is not None else \
            m * max(1, (_CHUNK_INNER * (self._bsz if self._cfg.mode == "fast" else 1)) // m)
        self._st.force_held[:] = 0.0
        self._st.ou_step = -1.0          # stiffness changed: recompute OU coefficients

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
        self._st.position[:] = p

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
        """Advance n inner steps, committing latency-delayed commands on time."""
        done = 0
        pend = self._pending
        while done < n:
            while pend and pend[0][0] <= self._st.inner_steps:
                self._commit()
            k = n - done if not pend else min(n - done, pend[0][0] - int(self._st.inner_steps))
            self._run_frames(k, None if wave is None else wave[done:done + k])
            done += k
        while pend and pend[0][0] <= self._st.inner_steps:
            self._commit()

    def _run_frames(self, n: int, wave=None) -> None:
        """Advance n inner steps, in chunks aligned to whole frames."""
        fc = self._frame_chunk
        done = 0
        while done < n:
            n0 = self._st.inner_steps
            k = min(n - done, (n0 // fc + 1) * fc - n0)
            self._run_chunk(n0, k, None if wave is None else wave[done:done + k])
            done += k

    def _run_chunk(self, n0: int, k: int, wave) -> None:
        st = self._st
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
        hall_rows = 0 if self._par.hall_drive == 0 else pieces if self._fast else k
        drops = frames if self._drops_on else 0
        rs = self._streams
        th, hl, cm, dr = rs.thermal, rs.hall, rs.camera, rs.drops
        rs.reserve(pieces, hall_rows, frames, drops)
        st.thermal_row = th.ptr
        st.hall_row = hl.ptr
        st.camera_row = cm.ptr
        st.drop_row = dr.ptr
        f0 = n0 // m
        if self._drag_schedule is None:
            drags = self._drags_const
        else:
            f_last = (n1 - 1) // m
            times = np.arange(f0, f_last + 1) * m * self._dt
            drags = np.ascontiguousarray(evaluate_drag_schedule(self._drag_schedule, times))
        st.drag_frame0 = f0
        if self._ext_callable is not None:
            fe = as_array(self._ext_callable(self.t, st.position.copy()),
                          "external force", shape=(3,))
            st.force_held[:] = fe
        if wave is None:
            wave_arr = self._no_wave
        else:
            self._par.wave = 1
            wave_arr = np.ascontiguousarray(wave)
        self._kernel(k, self._state_arg, self._params_arg, self._tmat, self._tinv,
                     self._charges, self._rot, drags, self._steps, self._hmap,
                     self._mstate, self._mparams, th.buf, cm.buf, hl.buf, dr.buf,
                     self._ring, self._ring_ok, wave_arr)
        if wave is not None:
            self._par.wave = 0
        pt, ph, pc, pd, status = (st.thermal_row, st.hall_row, st.camera_row, st.drop_row,
                                  st.status)
        if (pt - th.ptr != pieces or ph - hl.ptr != hall_rows or pc - cm.ptr != frames
                or pd - dr.ptr != drops) and not status:  # pragma: no cover - a twin bug
            raise RuntimeError("Twin: random-stream bookkeeping mismatch (a twin bug)")
        th.ptr, hl.ptr, cm.ptr, dr.ptr = pt, ph, pc, pd
        if status:
            self._raise_status()

    def _raise_status(self):
        st = self._st
        status = int(st.status)
        st.status = 0
        if status == STATUS_LEFT_REGION:
            raise RuntimeError(f"the bead left the valid region |p| <= "
                               f"{self._cfg.actuator.valid_radius} m at t = {self.t:.6f} s "
                               f"(position {st.position} m)")
        check_finite_result(st.position.copy(), "Twin.advance (bead position)")
        raise FloatingPointError("Twin.advance: the computation produced non-finite values")

    def advance(self, dt) -> None:
        """Advance by dt (s), a positive integer multiple of the inner period."""
        self._run(self._n_inner(dt))

    def advance_steps(self, n) -> None:
        """Advance by n inner steps (int >= 1)."""
        n = int(n)
        if n < 1:
            raise ValueError(f"n: expected an integer >= 1, got {n}")
        self._run(n)

    def play_currents(self, wave) -> np.ndarray:
        """Play current commands ``wave`` (k, n) A, one row per inner step, straight into
        the amplifiers (the inner loop's own actuator path: no command latency, no Hall
        PI); return the Hall voltages (k, n) V read after each step (full mode only).

        For identifying the amplifier + coil + Hall response; the set-points are left as
        they were (the amplifiers return to them afterwards)."""
        if self._fast:
            raise ValueError("mode: play_currents expected a full-mode twin (the fast mode "
                             "has no inner loop), got 'fast'")
        w = as_array(wave, "wave")
        if w.ndim != 2 or w.shape[1] != self._n:
            raise ValueError(f"wave: expected shape (k, {self._n}), got {w.shape}")
        out = np.empty_like(w)
        for k in range(w.shape[0]):
            self._run(1, wave=w[k:k + 1])
            out[k] = self._st.hall_voltage
        return out

    def step(self) -> Measurement:
        """Advance one camera period and return :meth:`measure`."""
        self._run(self._m)
        return self.measure()

    def measure(self) -> Measurement:
        """The instruments' readings now (see :class:`~magprobe.plant.Measurement`)."""
        st = self._st
        nfr = int(st.frames)
        pos, ok = cam.delivered(nfr, self._delay, self._ring, self._ring_ok, self._p0)
        f = self._flat.copy()                  # one snapshot; the fields are views of it
        o = self._slices
        return Measurement(
            t=int(st.inner_steps) * self._dt, frame_index=nfr,
            flags=0 if ok else int(Flags.FRAME_DROPPED),
            position=pos, hall_voltages=f[o["hall_voltage"]], currents=f[o["currents"]],
            emf=f[o["emf"]],
            truth=Truth(position=f[o["position"]], flux=f[o["flux"]],
                        force=f[o["force_last"]]))

    def compiled_step(self) -> CompiledStep:
        """The kernels and live tables for a compiled closed loop
        (:func:`magprobe.control.fastloop.run_loop_compiled`); see :class:`CompiledStep`.
        Raises ``ValueError`` for what a compiled loop cannot run (a callable external
        force, a twin stopped inside a frame)."""
        return CompiledStep(self)

    def degauss(self, **kwargs) -> None:
        """Decaying alternating currents through the amplifiers, then zero set-points.

        Uses :func:`magnetics.degauss_waveform` (amplitude: the amplifier limit; pattern:
        alternating signs over the poles; residual pulse: the hysteresis parameters'
        ``degauss_residual``; keyword arguments are passed on) sampled at the inner
        rate; the bead is held in place while the poles are cycled.  In fast mode
        (no hysteresis) this only zeroes the currents.  Ends in current drive.
        """
        self.zero_currents()
        if self._par.fast:
            return
        kw = dict(amplitude=self._cfg.amplifier_limit, rate=self._cfg.inner_rate,
                  pattern=degauss_pattern(self._n),
                  residual=self._magnetics.params.degauss_residual)
        kw.update(kwargs)
        wave = degauss_waveform(**kw)
        # pad to whole frames so the camera grid stays aligned
        n = wave.shape[0]
        n_pad = (-(self.inner_steps + n)) % self._m
        wave = np.vstack([wave, np.zeros((n_pad, self._n))])
        self._par.frozen = 1
        try:
            self._run(wave.shape[0], wave=wave)
        finally:
            self._par.frozen = 0
        self._st.setpoint[:] = 0.0
