"""Replay a recorded run as a plant: the recorded measurements in order, commands kept.

:class:`ReplayPlant` implements the plant contract (:class:`magprobe.plant.Plant`) from
a run log (HDF5 or its CSV form, :class:`magprobe.io.RunData`) or a plain CSV recording
(:class:`magprobe.io.Recording`).  ``measure()`` returns recorded sample k (time,
camera position, Hall voltages, coil currents, the plant's own flags, and the true
position when the log has one); ``apply(u)`` stores the command of sample k;
``advance(camera_period)`` moves to sample k + 1.

Replay is **open loop**: the recorded positions do not respond to the replayed
commands.  Replaying a run through the controller, allocator and trajectory that
produced it reproduces the logged commands bit for bit (the loop is deterministic given
its measurements); replaying it through a different controller gives that controller's
commands against the recorded positions — what it *would have commanded* at each
sample, not how the bead would have moved.  This is how a hardware driver or a new
controller is tested against a recorded run before it drives coils.
"""

from __future__ import annotations

import os

import numpy as np

from .._validation import as_choice, as_positive
from ..plant import DRIVES, Measurement, Truth
from ..schema import Flags

#: The flag bits a plant sets itself (the rest are the loop's and are re-derived).
PLANT_FLAGS = int(Flags.FRAME_DROPPED | Flags.HALL_FAULT | Flags.COIL_FAULT)


class ReplayEnded(RuntimeError):
    """``measure()`` past the last recorded sample (the loop stops with this reason)."""


def _load(recording):
    """→ (time, position, hall, currents, flags, true_position|None, logged_cmd|None, attrs)."""
    from ..io import Recording, RunData, RunLog, read_recording
    if isinstance(recording, (str, os.PathLike)):
        path = os.fspath(recording)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"recording: no such file {path!r}")
        try:
            recording = RunLog.load(path)
        except (ValueError, KeyError):      # a plain CSV recording (time_s, x_m, ...)
            recording = read_recording(path)
    if isinstance(recording, RunData):
        d = recording.data
        missing = [k for k in ("time", "position_measured", "current_actual") if k not in d]
        if missing:
            raise ValueError(f"recording: the run log lacks the fields {missing}")
        cur = np.asarray(d["current_actual"], dtype=float)
        n = cur.shape[0]
        hall = np.asarray(d["hall_voltage"], dtype=float) if "hall_voltage" in d else \
            np.full_like(cur, np.nan)
        flags = np.asarray(d.get("flags", np.zeros(n, dtype=np.int64)), dtype=np.int64)
        true = np.asarray(d["position_true"], dtype=float) if "position_true" in d else None
        cmd = np.asarray(d["current_commanded"], dtype=float) if "current_commanded" in d \
            else None
        return (np.asarray(d["time"], dtype=float), np.asarray(d["position_measured"],
                dtype=float), hall, cur, flags, true, cmd, dict(recording.attrs))
    if isinstance(recording, Recording):
        cur = recording.currents
        hall = recording.hall_voltages if recording.hall_voltages is not None else \
            np.full_like(cur, np.nan)
        flags = np.where(np.isnan(recording.position).any(axis=1),
                         int(Flags.FRAME_DROPPED), 0).astype(np.int64)
        return (recording.time, recording.position, hall, cur, flags, None, None,
                dict(recording.attrs))
    raise TypeError(f"recording: expected a path, RunData or Recording, got "
                    f"{type(recording).__name__}")


def _twin_period(attrs):
    """1/camera rate of the twin that made the log (the twin's own expression), or None."""
    twin = (attrs.get("parameters") or {}).get("twin")
    try:
        return 1.0 / float(twin["camera"]["rate"])
    except (TypeError, KeyError, ValueError):
        return None


class ReplayPlant:
    """A recorded run played back through the plant contract (open loop).

    Parameters
    ----------
    recording : str, PathLike, RunData or Recording
        A run log (``.h5``/``.hdf5``, or its CSV form) or a plain CSV recording
        (columns ``time_s, x_m, ...``, see :func:`magprobe.io.read_recording`).
    camera_period : float, s, optional
        Sample period.  Default: ``1 / camera rate`` of the twin that wrote the log
        (from its ``parameters``), else the median step of the recorded times.
    drive : {"current", "hall"}, optional
        What the commands are.  Default: the log's ``drive`` parameter, else "current".

    Attributes
    ----------
    commands : ndarray (n, n_poles)
        What the controller commanded at each sample (NaN where it commanded nothing).
    zeroed : list of int
        Samples at which ``zero_currents()`` was called.
    logged_commands : ndarray (n, n_poles) or None
        The run log's ``current_commanded`` (None for a plain recording).
    """

    def __init__(self, recording, camera_period=None, drive=None):
        (self._t, self._pos, self._hall, self._cur, flags, self._true, self.logged_commands,
         self.attrs) = _load(recording)
        n = self._t.size
        if n == 0:
            raise ValueError("recording: expected at least one sample, got none")
        if self._pos.shape != (n, 3):
            raise ValueError(f"recording: expected positions of shape ({n}, 3), got "
                             f"{self._pos.shape}")
        self._flags = flags & PLANT_FLAGS
        if camera_period is None:
            camera_period = _twin_period(self.attrs)
        if camera_period is None:
            if n < 2:
                raise ValueError("camera_period: cannot infer it from a one-sample recording; "
                                 "pass camera_period")
            camera_period = float(np.median(np.diff(self._t)))
        self._period = as_positive(camera_period, "camera_period")
        if drive is None:
            drive = (self.attrs.get("parameters") or {}).get("drive", "current")
        self._drive = as_choice(drive, "drive", set(DRIVES))
        self._n_poles = int(self._cur.shape[1])
        self.commands = np.full((n, self._n_poles), np.nan)
        self.zeroed: list[int] = []
        self._k = 0
        self._nan3 = np.full(3, np.nan)
        self._nan_n = np.full(self._n_poles, np.nan)

    # ------------------------------------------------------------------ contract
    @property
    def camera_period(self) -> float:
        """Sample period, s."""
        return self._period

    @property
    def n_poles(self) -> int:
        return self._n_poles

    @property
    def drive(self) -> str:
        return self._drive

    def __len__(self):
        return self._t.size

    @property
    def index(self) -> int:
        """The sample ``measure()`` returns next."""
        return self._k

    @property
    def duration(self) -> float:
        """Length of the recording as a loop duration (samples × period), s."""
        return len(self) * self._period

    def measure(self) -> Measurement:
        """Recorded sample k; :class:`ReplayEnded` (a RuntimeError) past the end."""
        k = self._k
        if k >= len(self):
            raise ReplayEnded(f"replay: the recording ends after {len(self)} samples "
                              f"(t = {self._t[-1]:.6f} s)")
        truth = None
        if self._true is not None:
            truth = Truth(position=self._true[k].copy(), flux=self._nan_n.copy(),
                          force=self._nan3.copy())
        return Measurement(t=float(self._t[k]), position=self._pos[k].copy(),
                           hall_voltages=self._hall[k].copy(), currents=self._cur[k].copy(),
                           flags=int(self._flags[k]), frame_index=k, truth=truth)

    def apply(self, inputs) -> None:
        """Record the command of the current sample (n_poles,)."""
        u = np.asarray(inputs, dtype=float)
        if u.shape != (self._n_poles,):
            raise ValueError(f"inputs: expected shape ({self._n_poles},), got {u.shape}")
        if self._k < len(self):
            self.commands[self._k] = u

    def advance(self, dt) -> None:
        """Move on by ``dt`` (a whole number of camera periods), s."""
        dt = as_positive(dt, "dt")
        steps = int(round(dt / self._period))
        if steps < 1 or abs(steps * self._period - dt) > 1e-9 * dt:
            raise ValueError(f"dt: expected a whole number of camera periods "
                             f"({self._period} s), got {dt} s")
        self._k += steps

    def zero_currents(self) -> None:
        """Record a safe stop at the current sample (command zero)."""
        if self._k < len(self):
            self.commands[self._k] = 0.0
        self.zeroed.append(self._k)

    # ------------------------------------------------------------------ comparison
    def command_difference(self) -> float:
        """Largest |replayed − logged| command over the replayed samples (A or V).

        0.0 for a faithful replay.  NaN in both (no command) counts as equal; a command
        present on one side only counts as ``inf``.  ValueError for a plain recording
        (no logged commands) or before any sample was replayed.
        """
        if self.logged_commands is None:
            raise ValueError("recording: has no logged commands (current_commanded) to "
                             "compare with")
        k = min(self._k + 1, len(self))
        a, b = self.commands[:k], self.logged_commands[:k]
        if k == 0 or not np.isfinite(a).any():
            raise ValueError("command_difference: no sample has been replayed yet")
        both_nan = np.isnan(a) & np.isnan(b)
        one_nan = np.isnan(a) ^ np.isnan(b)
        if one_nan.any():
            return float("inf")
        d = np.abs(np.where(both_nan, 0.0, a - b))
        return float(d.max())


__all__ = ["PLANT_FLAGS", "ReplayEnded", "ReplayPlant"]
