"""Run-time safety: detect faults in the loop, flag them, and stop when it is unsafe.

The monitor looks at every camera sample (:meth:`SafetyMonitor.check`) and returns the
:class:`magprobe.schema.Flags` bits it detects.  Bits in :attr:`SafetyMonitor.stop_flags`
*trip* it: the loop zeroes the currents within the same sample (the plant's safe state)
and stops with :attr:`SafetyMonitor.reason`.  The others are flagged in the log and the
run goes on (it recovers).

=================  ==============================================  ====  ==============
fault              detector                                        stop  samples to
                                                                         detection
=================  ==============================================  ====  ==============
escape             |P_m| > ``max_radius``, or the bead moves        yes   1 after the
                   more than ``max_step`` away from its target in         camera sees it
                   one sample (``ESCAPED``)
diverging loop     |error| > ``max_error`` for ``error_samples``    yes   ``error_samples``
                   samples (``DIVERGED``)
frame loss         a dropped frame (``FRAME_DROPPED``); more than   only  1 (``LOST``
                   ``max_lost_frames`` in a row: ``LOST``           LOST  after
                                                                         ``max_lost_frames``)
Hall dropout       a non-finite Hall voltage (``HALL_FAULT``)       yes   1
Hall stuck         a Hall voltage that varied before is             yes   ``stuck_samples``
                   bit-identical for ``stuck_samples`` samples
                   (``HALL_FAULT``)
open coil          a coil commanded above ``coil_min`` A gives      yes   ``coil_samples``
                   less than ``coil_open_fraction`` of it, for           (+1: the current
                   ``coil_samples`` such samples (``COIL_FAULT``)        follows a command
amplifier          a coil gives clearly less than commanded (not    yes   one sample later)
saturation         ~0) for ``coil_samples`` samples
                   (``COIL_FAULT | SATURATED``)
open coil,         a CUSUM per pole of the log-likelihood ratio     yes   ``coil_samples``
Hall drive         "reads no flux" against "follows its set-point"       for a set-point
                   (Hall noise ``hall_noise`` V, gain error              ≥ ~6·``hall_noise``,
                   ``hall_gain_error``; each sample's term capped at     more for smaller
                   ``hall_cusum / coil_samples``) reaches                ones (+1, as
                   ``hall_cusum`` (``COIL_FAULT``; ``COIL_FAULT |        above)
                   SATURATED`` when the pole reads some but too
                   little flux: saturation or a failing coil)
drag jump          the mean square of the error increments          no    ~``drag_window``
                   (EWMA over ``drag_window`` samples) leaves                (≈ 1.4 windows
                   [1/``drag_ratio``, ``drag_ratio``] × its                  for a ×3 jump)
                   reference (``DRAG_JUMP``; then re-referenced)
oscillating trap   the error std (a first ``osc_window``-sample     no    ``osc_window``
                   mean, then an EWMA over ``osc_window``                 at the earliest,
                   samples) above ``max_std`` (``OSCILLATING``)           then as the
                                                                         cycle grows
non-finite         a NaN/inf position or error (``LOST``)           yes   1
=================  ==============================================  ====  ==============

A set-point jump (the target moves more than ``max_step`` in one sample) restarts the
drag and oscillation statistics, so that the approach transient is not taken for a
fault; a turn of the target (its per-sample step changes by more than ``turn_step``: a
steered line's end) holds the drag statistics for ``drag_window`` samples, because the
error's transient after it changes the error increments as a drag change would (the
quick run's glycerol lines were flagged after every turn).  A target that turns all the
time is not judged for drag.

The coil check compares the measured currents with the commanded ones in current drive,
and the Hall voltages with their set-points in Hall drive; it judges only once some coil
has followed a command (a plant that measures nothing is not judged); a Hall
sensor is judged stuck only after it varied.

In Hall drive each Hall reading answers the set-point of the sample before while the
inner loop is still settling from the one before that, so a live pole reads about the
one of the two nearer zero, m (nothing is judged when they differ in sign), within its
noise and a gain error: σ² = ``hall_noise``² + (``hall_gain_error``·m)².  An open coil
reads ~0.  The per-sample log-likelihood ratio of the two, m(m − 2h)/(2σ²) (> 0 when
h < m/2: ``hall_follow`` = 1/2), is capped at ``hall_cusum / coil_samples`` (one
outlier cannot trip it; a large set-point trips in ``coil_samples`` samples) and summed
in a CUSUM (floored at 0); it trips at ``hall_cusum``.  Small set-points add evidence
slowly instead of not at all: the former rule (|set-point| ≥ 0.04 V read below half of
it for 3 samples) took up to 182 samples when a pole's set-points stayed small.
The monitor imports nothing from the twin: it works on any plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_int, as_positive
from ..schema import Flags, describe_flags  # noqa: F401

# Bits of the per-sample ``flags`` field (one definition: :class:`magprobe.schema.Flags`).
FLAG_FRAME_DROPPED = int(Flags.FRAME_DROPPED)
FLAG_SATURATED = int(Flags.SATURATED)
FLAG_ESCAPED = int(Flags.ESCAPED)
FLAG_LOST = int(Flags.LOST)
FLAG_DIVERGED = int(Flags.DIVERGED)
FLAG_STOPPED = int(Flags.STOPPED)
FLAG_INFEASIBLE = int(Flags.INFEASIBLE)
FLAG_OSCILLATING = int(Flags.OSCILLATING)
FLAG_HALL_FAULT = int(Flags.HALL_FAULT)
FLAG_COIL_FAULT = int(Flags.COIL_FAULT)
FLAG_DRAG_JUMP = int(Flags.DRAG_JUMP)

#: Flags that stop the run by default.
DEFAULT_STOP_FLAGS = (FLAG_ESCAPED | FLAG_LOST | FLAG_DIVERGED | FLAG_HALL_FAULT
                      | FLAG_COIL_FAULT)


@dataclass
class SafetyMonitor:
    """Fault detectors and trip conditions for a running loop (see the module table).

    Parameters
    ----------
    max_radius : float, m
        Largest allowed |P_m| (default 60 µm; the experiments stay within ~50 µm).
    max_error : float, m
        Tracking-error magnitude that counts as diverging.
    error_samples : int
        Consecutive samples above ``max_error`` before tripping.
    max_lost_frames : int
        Consecutive dropped frames before the bead counts as lost.
    max_step : float, m
        Largest plausible motion of the bead away from its target between two delivered
        frames (default 1 µm: a Brownian step at 1606 Hz is ~12 nm, a 5 µm/s path 3 nm;
        the loop only ever pulls the bead toward its target).
    stuck_samples : int
        Samples a Hall voltage may repeat bit for bit before it counts as stuck.
    coil_min : float, A
        Commands below this are not used to judge a coil.
    coil_open_fraction : float
        A coil giving less than this fraction of its command counts as open.
    coil_tolerance : float
        Relative shortfall |I| < (1 − tolerance)·|I_cmd| that counts as saturation.
    coil_samples : int
        Faulty coil samples (without a good one in between) before tripping.
    hall_min : float, V
        Hall drive: a pole reading at least ``hall_follow`` of a set-point this large
        shows that the plant measures its flux (before that no coil is judged).
    hall_follow : float
        Hall drive: a pole reading at least this fraction of its set-point follows it.
    hall_noise : float, V
        Hall drive: the Hall noise the CUSUM assumes (default 1e-3 V; the seed twin's is
        0.7e-3 V).
    hall_gain_error : float
        Hall drive: relative shortfall of a live pole's reading the CUSUM allows for
        (default 0.15; the seed twin's inner loop reads ≥ 0.83 of a settled set-point).
    hall_cusum : float
        Hall drive: CUSUM threshold (log-likelihood ratio) that trips the coil check.
    drag_window, drag_settle, drag_reference : int
        EWMA length of the drag detector, samples ignored at the start, and samples
        that form its reference level (also after each detected jump).
    drag_ratio : float
        Factor of change of the mean square error increment that counts as a jump.
    turn_step : float, m
        Largest change of the target's per-sample step that is not a turn (default
        0.1 nm: 0.16 µm/s of speed at 1606 Hz).  A larger one — a steered line's end, a
        start from rest — changes the error increments for a few trap times; it holds the
        drag statistics for ``drag_window`` samples (and restarts a reference that was
        still being formed).
    osc_window : int
        EWMA length of the oscillation detector, samples.
    max_std : float, m
        Error std (any axis) above which the trap counts as oscillating.
    stop_flags : int
        Flags that trip the monitor (default :data:`DEFAULT_STOP_FLAGS`).
    """

    max_radius: float = 60e-6
    max_error: float = 5e-6
    error_samples: int = 20
    max_lost_frames: int = 10
    max_step: float = 1e-6
    stuck_samples: int = 20
    coil_min: float = 0.02
    coil_open_fraction: float = 0.1
    coil_tolerance: float = 0.2
    coil_samples: int = 3
    hall_min: float = 0.04
    hall_follow: float = 0.5
    hall_noise: float = 1e-3
    hall_gain_error: float = 0.15
    hall_cusum: float = 30.0
    drag_window: int = 100
    drag_settle: int = 400
    drag_reference: int = 400
    drag_ratio: float = 2.0
    turn_step: float = 0.1e-9
    osc_window: int = 256
    max_std: float = 250e-9
    stop_flags: int = DEFAULT_STOP_FLAGS

    def __post_init__(self):
        for name in ("max_radius", "max_error", "max_step", "coil_min", "max_std",
                     "turn_step", "hall_min", "hall_noise", "hall_gain_error", "hall_cusum"):
            setattr(self, name, as_positive(getattr(self, name), name))
        for name in ("error_samples", "max_lost_frames", "stuck_samples", "coil_samples",
                     "drag_window", "drag_reference", "osc_window"):
            setattr(self, name, as_int(getattr(self, name), name, minimum=1))
        self.drag_settle = as_int(self.drag_settle, "drag_settle", minimum=0)
        for name in ("coil_open_fraction", "coil_tolerance", "hall_follow"):
            v = as_positive(getattr(self, name), name)
            if v >= 1:
                raise ValueError(f"{name}: expected a fraction in (0, 1), got {v}")
            setattr(self, name, v)
        self.drag_ratio = as_positive(self.drag_ratio, "drag_ratio")
        if self.drag_ratio <= 1:
            raise ValueError(f"drag_ratio: expected a factor > 1, got {self.drag_ratio}")
        self.stop_flags = as_int(self.stop_flags, "stop_flags", minimum=0)
        self.reset()

    def reset(self):
        """Forget every history (a new run)."""
        self._err_count = 0
        self._lost_count = 0
        self._last_pos = None
        self._hall_last = None
        self._hall_same = None
        self._hall_alive = None
        self._coil_alive = False
        self._coil_bad = None
        self._hall_prev_sp = None
        self._cusum = None
        self._cusum_hm = None
        self._cusum_mm = None
        self._k = 0
        self._last_err = None
        self._drag_ref_sum, self._drag_ref_n = 0.0, 0
        self._drag_ref = None
        self._drag_ewma = None
        self._drag_skip = self.drag_settle
        self._osc_m1 = None
        self._osc_m2 = None
        self._osc_restart(0)
        self._last_target = None
        self._last_step = None
        self.tripped = 0
        self.reason = ""
        self.detected = {}

    # ------------------------------------------------------------------ detectors
    def _hall(self, hall):
        h = np.asarray(hall, dtype=float)
        if not np.all(np.isfinite(h)):
            poles = np.flatnonzero(~np.isfinite(h)).tolist()
            return FLAG_HALL_FAULT, f"Hall sensor(s) {poles} gave no value (dropout)"
        if self._hall_last is None or self._hall_last.shape != h.shape:
            self._hall_last, self._hall_same = h.copy(), np.zeros(h.shape, dtype=int)
            self._hall_alive = np.zeros(h.shape, dtype=bool)
            return 0, ""
        same = h == self._hall_last
        self._hall_alive |= ~same           # a sensor that never changed is not judged
        self._hall_same = np.where(same, self._hall_same + 1, 0)
        self._hall_last = h.copy()
        stuck = self._hall_alive & (self._hall_same >= self.stuck_samples)
        if np.any(stuck):
            poles = np.flatnonzero(stuck).tolist()
            return FLAG_HALL_FAULT, (f"Hall sensor(s) {poles} stuck (the same value for "
                                     f"{self.stuck_samples} samples)")
        return 0, ""

    def _coils(self, commanded, currents):
        u = np.abs(np.asarray(commanded, dtype=float))
        i = np.asarray(currents, dtype=float)
        if not np.all(np.isfinite(i)):
            return FLAG_COIL_FAULT, "non-finite measured coil currents"
        judged = u >= self.coil_min
        ia = np.abs(i)
        short = judged & (ia < (1 - self.coil_tolerance) * u)
        bad = self._count_bad(judged, short)
        if bad is None:
            return 0, ""
        poles = np.flatnonzero(bad).tolist()
        open_ = bad & (ia < self.coil_open_fraction * np.maximum(u, self.coil_min))
        if np.any(open_):
            return FLAG_COIL_FAULT, (f"coil(s) {np.flatnonzero(open_).tolist()} give no "
                                     f"current (open coil or dead amplifier)")
        return FLAG_COIL_FAULT | FLAG_SATURATED, (f"coil(s) {poles} give less current than "
                                                  f"commanded (amplifier saturation)")

    def _count_bad(self, judged, short):
        """Count faulty samples per coil (a good judged sample resets it) → the coils at
        ``coil_samples``, or None when none is (or nothing followed a command yet)."""
        if self._coil_bad is None or self._coil_bad.shape != judged.shape:
            self._coil_bad = np.zeros(judged.shape, dtype=int)
            self._coil_alive = False
        good = judged & ~short
        # a plant whose coils never followed a command measures nothing: not judged
        self._coil_alive = self._coil_alive or bool(np.any(good))
        if not self._coil_alive:
            return None
        self._coil_bad = np.where(short, self._coil_bad + 1, np.where(good, 0,
                                                                      self._coil_bad))
        bad = self._coil_bad >= self.coil_samples
        return bad if np.any(bad) else None

    def _hall_coils(self, setpoints, hall):
        """Hall drive: each pole's Hall voltage must follow its set-point (a CUSUM of
        the log-likelihood ratio "no flux" : "follows", see the module docstring)."""
        v = np.asarray(setpoints, dtype=float)
        h = np.asarray(hall, dtype=float)
        prev, self._hall_prev_sp = self._hall_prev_sp, v.copy()
        if v.shape != h.shape or not np.all(np.isfinite(h)) or not np.all(np.isfinite(v)):
            return 0, ""                        # a Hall dropout is the Hall check's
        if self._cusum is None or self._cusum.shape != v.shape:
            self._cusum = np.zeros(v.shape)
            self._cusum_hm = np.zeros(v.shape)
            self._cusum_mm = np.zeros(v.shape)
            self._coil_alive = False
        if not self._coil_alive:
            # a plant whose Hall voltages never followed a set-point measures nothing
            judged = np.abs(v) >= self.hall_min
            self._coil_alive = bool(np.any(judged & (h * np.sign(v)
                                                     >= self.hall_follow * np.abs(v))))
            if not self._coil_alive:
                return 0, ""
        if prev is None or prev.shape != v.shape:
            return 0, ""
        # the expected live reading: the set-point of the two nearer zero (0: not judged)
        m = np.where(np.sign(v) == np.sign(prev),
                     np.sign(v) * np.minimum(np.abs(v), np.abs(prev)), 0.0)
        var = self.hall_noise ** 2 + (self.hall_gain_error * m) ** 2
        cap = self.hall_cusum / self.coil_samples
        llr = np.clip(m * (m - 2.0 * h) / (2.0 * var), -cap, cap)
        fresh = self._cusum <= 0                 # a new run of evidence: restart the ratio
        self._cusum_hm = np.where(fresh, 0.0, self._cusum_hm) + h * m
        self._cusum_mm = np.where(fresh, 0.0, self._cusum_mm) + m * m
        self._cusum = np.maximum(self._cusum + llr, 0.0)
        bad = self._cusum >= self.hall_cusum
        if not np.any(bad):
            return 0, ""
        follow = np.divide(self._cusum_hm, self._cusum_mm, out=np.zeros_like(m),
                           where=self._cusum_mm > 0)
        # open: the ratio is within coil_open_fraction, or 3 of its noise σ, of zero
        noise = 3.0 * self.hall_noise / np.sqrt(np.maximum(self._cusum_mm, 1e-300))
        open_ = bad & (np.abs(follow) < np.maximum(self.coil_open_fraction, noise))
        if np.any(open_):
            return FLAG_COIL_FAULT, (f"coil(s) {np.flatnonzero(open_).tolist()} give no "
                                     f"flux for their Hall set-point (open coil or dead "
                                     f"amplifier)")
        return FLAG_COIL_FAULT | FLAG_SATURATED, (
            f"coil(s) {np.flatnonzero(bad).tolist()} do not follow their Hall set-points "
            f"(amplifier saturation or a failing coil; they read "
            f"{np.round(follow[bad], 2).tolist()} of them)")

    def _drag(self, err, frame_ok):
        last = self._last_err
        self._last_err = err.copy() if frame_ok else None
        if last is None or not frame_ok:
            return 0
        if self._drag_skip > 0:
            self._drag_skip -= 1
            return 0
        s = float(np.sum((err - last) ** 2))
        if self._drag_ref is None:
            self._drag_ref_sum += s
            self._drag_ref_n += 1
            if self._drag_ref_n >= self.drag_reference:
                self._drag_ref = self._drag_ref_sum / self._drag_ref_n
                self._drag_ewma = self._drag_ref
            return 0
        a = 1.0 / self.drag_window
        self._drag_ewma += a * (s - self._drag_ewma)
        r = self._drag_ewma / self._drag_ref if self._drag_ref > 0 else 1.0
        if r > self.drag_ratio or r < 1.0 / self.drag_ratio:
            self._drag_ref, self._drag_ref_sum, self._drag_ref_n = None, 0.0, 0
            self._drag_skip = self.drag_window      # let the loop settle, then re-reference
            return FLAG_DRAG_JUMP
        return 0

    def _settle(self):
        """After a set-point jump: skip the transient in the drag and oscillation
        statistics (drag: ``drag_window`` samples; oscillation: ``osc_window // 4``
        samples, then a fresh ``osc_window``-sample reference)."""
        self._drag_skip = max(self._drag_skip, self.drag_window)
        self._last_err = None
        self._osc_restart(self.osc_window // 4)

    def _drag_hold(self):
        """After a turn of the target: skip ``drag_window`` samples of the drag statistics
        (a reference still being formed starts again)."""
        self._drag_skip = max(self._drag_skip, self.drag_window)
        self._last_err = None
        if self._drag_ref is None:
            self._drag_ref_sum, self._drag_ref_n = 0.0, 0

    def _osc_restart(self, hold):
        self._osc_hold, self._osc_n = hold, 0
        self._osc_s1 = np.zeros(3)
        self._osc_s2 = np.zeros(3)

    def _oscillation(self, err):
        if self._osc_hold > 0:
            self._osc_hold -= 1
            return 0
        if self._osc_n < self.osc_window:          # block mean first, then the EWMA
            self._osc_s1 += err
            self._osc_s2 += err * err
            self._osc_n += 1
            if self._osc_n < self.osc_window:
                return 0
            self._osc_m1 = self._osc_s1 / self._osc_n
            self._osc_m2 = self._osc_s2 / self._osc_n
        else:
            a = 1.0 / self.osc_window
            self._osc_m1 += a * (err - self._osc_m1)
            self._osc_m2 += a * (err * err - self._osc_m2)
        var = np.max(self._osc_m2 - self._osc_m1 ** 2)
        return FLAG_OSCILLATING if var > self.max_std ** 2 else 0

    # ------------------------------------------------------------------ the check
    def check(self, position, error, frame_ok=True, *, hall_voltages=None, currents=None,
              commanded=None, setpoints=None) -> int:
        """Flags detected in one sample (0 when all is well).

        Parameters
        ----------
        position, error : (3,) m
            Measured position and tracking error (desired − measured).
        frame_ok : bool
            False when the camera delivered no new frame.
        hall_voltages : (n_poles,) V, optional
            Hall readings of this sample (Hall checks skipped when None).
        currents, commanded : (n_poles,) A, optional
            Measured coil currents and the currents commanded one sample before (the
            ones these currents answer); coil checks skipped when either is None.
        setpoints : (n_poles,) V, optional
            Hall drive: the Hall set-points commanded one sample before; with
            ``hall_voltages``, the coils are judged by whether their flux follows.

        Bits in :attr:`stop_flags` trip the monitor (:attr:`tripped`, :attr:`reason`);
        :attr:`detected` maps each flag seen to the first sample index it was seen at.
        """
        flags, reasons = 0, []
        p = np.asarray(position, dtype=float)
        e = np.asarray(error, dtype=float)
        finite = bool(np.all(np.isfinite(p)) and np.all(np.isfinite(e)))
        if not frame_ok:
            flags |= FLAG_FRAME_DROPPED
            self._lost_count += 1
            if self._lost_count >= self.max_lost_frames:
                flags |= FLAG_LOST
                reasons.append(f"{self._lost_count} frames lost in a row")
        else:
            self._lost_count = 0
        if not finite:
            flags |= FLAG_LOST
            reasons.append("non-finite measured position")
        else:
            if np.linalg.norm(p) > self.max_radius:
                flags |= FLAG_ESCAPED
                reasons.append(f"|P| = {np.linalg.norm(p) * 1e6:.1f} µm > "
                               f"{self.max_radius * 1e6:g} µm")
            target = p + e
            if frame_ok and self._last_pos is not None:
                away = float(np.linalg.norm(e) - np.linalg.norm(target - self._last_pos))
                if away > self.max_step:
                    flags |= FLAG_ESCAPED
                    reasons.append(f"the bead moved {away * 1e6:.2f} µm away from its "
                                   f"target in one sample (> {self.max_step * 1e6:g} µm)")
            step = None if self._last_target is None else target - self._last_target
            if step is not None and np.linalg.norm(step) > self.max_step:
                self._settle()                  # a set-point jump: re-arm the statistics
                step = None
            elif (step is not None and self._last_step is not None
                  and np.linalg.norm(step - self._last_step) > self.turn_step):
                self._drag_hold()               # the target turned: its transient is no jump
            self._last_target, self._last_step = target, step
            if frame_ok:
                self._last_pos = p.copy()
            if np.linalg.norm(e) > self.max_error:
                self._err_count += 1
                if self._err_count >= self.error_samples:
                    flags |= FLAG_DIVERGED
                    reasons.append(f"|error| > {self.max_error * 1e6:g} µm for "
                                   f"{self._err_count} samples")
            else:
                self._err_count = 0
            flags |= self._drag(e, frame_ok)
            flags |= self._oscillation(e)
        if hall_voltages is not None:
            f, r = self._hall(hall_voltages)
            flags |= f
            if r:
                reasons.append(r)
        if currents is not None and commanded is not None:
            f, r = self._coils(commanded, currents)
        elif setpoints is not None and hall_voltages is not None:
            f, r = self._hall_coils(setpoints, hall_voltages)
        else:
            f, r = 0, ""
        flags |= f
        if r:
            reasons.append(r)
        for bit in Flags:
            if flags & int(bit) and bit.name not in self.detected:
                self.detected[bit.name] = self._k
        self._k += 1
        trip = flags & self.stop_flags
        if trip and not self.tripped:
            self.tripped = trip
            self.reason = "; ".join(reasons) or ", ".join(describe_flags(trip))
            self.reason = f"{', '.join(describe_flags(trip))}: {self.reason}"
        return flags
