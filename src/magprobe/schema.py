"""One schema for the per-sample data: flag bits and run-log field names.

Control (:mod:`magprobe.control`), the run log (:mod:`magprobe.io`), the digital twin
(:mod:`magprobe.twin`) and any hardware backend all import these names from here, so
that a flag set by a plant, the safety monitor or a fault layer means the same bit in
every file.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Flags(enum.IntFlag):
    """Bits of the per-sample ``flags`` field of a run log."""

    FRAME_DROPPED = 1  #: the camera delivered no new frame (position repeats the last one)
    SATURATED = 2  #: the allocation exceeded the input limit and was scaled down
    ESCAPED = 4  #: the bead left the valid region
    STOPPED = 8  #: the loop stopped (currents zeroed)
    LOST = 16  #: too many consecutive dropped frames, or a non-finite measurement
    DIVERGED = 32  #: the tracking error stayed above its limit
    INFEASIBLE = 64  #: the allocator could not produce the force
    OSCILLATING = 128  #: the trap oscillates (std growth / limit cycle)
    HALL_FAULT = 256  #: a Hall sensor dropped out or is stuck
    COIL_FAULT = 512  #: a coil or amplifier does not follow its command (open coil)
    DRAG_JUMP = 1024  #: a sudden change of the drag (innovation or PSD detector)
    INTERRUPTED = 2048  #: the run was interrupted (SIGINT/SIGTERM) at this sample
    DEADLINE_MISSED = 4096  #: real-time pacing missed this sample's deadline
    PLANT_TIMEOUT = 8192  #: the plant did not answer in time (remote plant)


def describe_flags(flags: int) -> list[str]:
    """Lower-case names of the bits set in ``flags``, in bit order."""
    return [m.name.lower() for m in sorted(Flags, key=int) if int(flags) & int(m)]


def flag_bits() -> dict[str, int]:
    """Name → bit value of every flag (stored in each log's ``flag_bits`` attribute)."""
    return {m.name: int(m) for m in Flags}


@dataclass(frozen=True)
class FieldSpec:
    """Per-sample shape (without the time axis), unit, dtype and description of a field.

    ``quantum`` (SI unit of the field, optional): a run log stores the field as integer
    counts of this step (fixed point, ``stored_as`` int32 or int64) instead of float64;
    readers give float64 back.  ``1 / quantum`` must be an integer (1e-11, 2e-16, ...) so
    that a stored count decodes to the float nearest its exact decimal value.
    """

    shape: tuple[int, ...] = ()
    unit: str = ""
    dtype: str = "float64"
    description: str = ""
    quantum: float | None = None
    stored_as: str = "int32"


#: Fixed-point steps of the standard fields (see docs/formats.md, "Storage"): each
#: step's rms rounding error (step/sqrt(12)) is at most 1 % of the channel's noise floor
#: (camera 0.6 nm, Hall sensor 1 mV, the force that 0.6 nm of camera noise commands) or,
#: for the currents, about one least-significant bit of a 16-bit converter over ±3 A.
QUANTA = {"time": 1e-12, "position_measured": 1e-11, "position_true": 1e-11,
          "position_desired": 1e-11, "force_desired": 2e-16, "current_commanded": 1e-4,
          "current_actual": 1e-4, "hall_voltage": 2e-5}


def default_fields(n_poles: int = 6) -> dict[str, FieldSpec]:
    """The standard run-log fields for an actuator of ``n_poles`` poles (with the
    fixed-point steps of :data:`QUANTA`)."""
    n = int(n_poles)
    q = QUANTA
    return {
        "time": FieldSpec((), "s", description="sample time", quantum=q["time"],
                          stored_as="int64"),
        "position_measured": FieldSpec((3,), "m", description="measured bead position",
                                       quantum=q["position_measured"]),
        "position_true": FieldSpec((3,), "m", description="true bead position (simulator only)",
                                   quantum=q["position_true"]),
        "position_desired": FieldSpec((3,), "m", description="desired position (trajectory)",
                                      quantum=q["position_desired"]),
        "force_desired": FieldSpec((3,), "N", description="desired force from the controller",
                                   quantum=q["force_desired"]),
        "current_commanded": FieldSpec((n,), "A", description="commanded pole inputs (A, or V "
                                       "for Hall set-points)", quantum=q["current_commanded"]),
        "current_actual": FieldSpec((n,), "A", description="actual pole currents",
                                    quantum=q["current_actual"]),
        "hall_voltage": FieldSpec((n,), "V", description="Hall sensor voltages",
                                  quantum=q["hall_voltage"]),
        "flags": FieldSpec((), "", "int32", description="bitfield, see flag_bits"),
    }


#: Standard fields of the seed's hexapole (six poles).
DEFAULT_FIELDS: dict[str, FieldSpec] = default_fields(6)

#: Fields present only when the plant reports its truth (a simulator).
TRUTH_FIELDS = ("position_true",)

#: :class:`magprobe.control.loop.LoopResult` attribute → run-log field name.
LOOP_FIELDS = {"t": "time", "position": "position_measured", "true_position": "position_true",
               "desired_position": "position_desired", "desired_force": "force_desired",
               "inputs": "current_commanded", "currents": "current_actual",
               "hall_voltages": "hall_voltage", "flags": "flags"}

__all__ = ["DEFAULT_FIELDS", "FieldSpec", "Flags", "LOOP_FIELDS", "QUANTA", "TRUTH_FIELDS",
           "default_fields", "describe_flags", "flag_bits"]
