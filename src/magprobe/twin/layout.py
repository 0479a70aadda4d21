"""The named layout of the twin's packed state and parameters, sized by the pole count.

The compiled stepping loop keeps everything it carries from one call to the next in
two one-row numpy structured arrays: the state (what evolves) and the parameters
(what the wrapper sets).  Every quantity has a name, a shape (``N`` stands
for the number of poles n) and a unit here, and nowhere else; numba resolves a field
access (``state.flux[i]``) to a fixed offset at compile time, so the named layout costs
nothing against hand-numbered offsets into a flat array.  One layout per n is compiled
(and cached).

Frames: positions and forces are in the camera frame {m}; per-pole quantities are
ordered as the actuator's poles.
"""

from __future__ import annotations

import numpy as np

#: Placeholder for "one entry per pole" in the shapes below.
N = "n"


def _fields(rows: str) -> tuple:
    """Parse rows ``name  shape  kind  meaning`` (shape an int or ``n``) into
    ``(name, shape, kind, meaning)`` tuples."""
    out = []
    for line in rows.strip().splitlines():
        name, shape, kind, meaning = line.split(None, 3)
        out.append((name, N if shape == N else int(shape), kind, meaning))
    return tuple(out)


#: State fields: (name, shape, kind, meaning and unit).  kind "f": float64, "i": int64.
STATE_FIELDS = _fields("""
    position            3  f  true bead position, m {m}
    currents            n  f  coil currents (amplifier outputs), A
    flux                n  f  pole fluxes, Wb
    hall_filtered       n  f  first-order Hall-sensor response to flux/d_H (no offset, noise), V
    hall_voltage        n  f  Hall readings (filtered + offset + noise of the last ADC sample), V
    emf                 n  f  measurement-coil EMFs, V
    pi_integral         n  f  integrator of the Hall-drive PI, A
    flux_sum            n  f  flux summed over the inner steps of the current bead step, Wb
    exposure_sum        3  f  integral of the position over the exposure window, m·s
    force_sum           3  f  integral of the magnetic force over the frame, N·s
    force_last          3  f  mean magnetic force over the last completed frame, N
    setpoint            n  f  held inputs: current set-points (A) or Hall set-points (V)
    force_held          3  f  external force of a callable, held over the frame, N
    ou_drag             3  f  drags the free-step OU coefficients were computed for, N·s/m
    ou_step             0  f  step length of those coefficients, s (< 0: recompute)
    ou_coef            15  f  free-step OU coefficients, 5 per axis (see dynamics.ou_coefficients)
    ou_cache_step       4  f  step lengths of the cached free-step OU coefficients, s (<= 0: empty)
    ou_cache_drag      12  f  drags of the cached coefficients, 3 per slot, N·s/m
    ou_cache_coef      60  f  cached free-step OU coefficients, 15 per slot
    last_position       3  f  last delivered camera position, m {m}
    flux_setpoint       n  f  T_I times the current set-points (fast mode), Wb
    contact_stiffness   3  f  axis stiffness of the contact-step OU coefficients, N/m
    contact_coef       15  f  contact-step OU coefficients, 5 per axis
    contact_step        0  f  step length of the contact coefficients, s
    contact_drag        3  f  drags of the contact coefficients, N·s/m
    inner_steps         0  i  inner steps simulated (time = inner_steps / inner_rate)
    frames              0  i  camera frames completed
    thermal_row         0  i  next row of the thermal stream
    hall_row            0  i  next row of the Hall-noise stream (Hall drive)
    camera_row          0  i  next row of the camera-noise stream
    drop_row            0  i  next draw of the frame-drop stream
    block_pos           0  i  inner steps into the current bead step
    status              0  i  STATUS_* code set by the kernel
    drag_frame0         0  i  frame index of row 0 of the drag table
    frame_pos           0  i  inner steps into the current frame
    ou_cache_next       0  i  the cache slot the next new step length replaces
""")

#: Parameter fields, same conventions.
PARAM_FIELDS = _fields("""
    dt                  0  f  inner period, s
    tau_amplifier       0  f  current-amplifier time constant, s
    tau_hall            0  f  Hall-sensor time constant, s
    current_limit       0  f  amplifier saturation, A
    dac_step            0  f  DAC quantization step, A (0: none)
    kt                  0  f  k_B T, J
    coil_turns          0  f  measurement-coil turns N_m
    saturation_moment   0  f  bead m_s, A·m²
    langevin_a          0  f  bead Langevin slope a, 1/T
    susceptibility      0  f  linear bead α, A·m²/T
    camera_sigma        3  f  camera noise per axis, m
    drop_probability    0  f  frame-drop probability
    hall_sigma          0  f  Hall noise per ADC sample, V
    hall_gain           n  f  Hall flux gains d_H, Wb/V
    hall_offset         n  f  Hall offsets, V
    kp                  n  f  Hall-drive proportional gains, A/V
    ki                  n  f  Hall-drive integral gains, A/(V·s)
    tau_closed          n  f  first-order closed-loop time constants of the Hall drive, s
    force_const         3  f  constant external force, N {m}
    spring_k            3  f  external spring stiffness per axis, N/m
    anchor              3  f  external spring anchor, m {m}
    contact_origin      2  f  height-map origin (x0, y0), m
    contact_spacing     2  f  height-map spacing (dx, dy), m
    contact_k           0  f  contact penalty stiffness, N/m
    contact_radius      0  f  contact radius, m
    wall_min_gap        0  f  gap floor of the wall drag factors, m
    valid_radius        0  f  radius of the valid region of the field model, m
    window_time         0  f  length of the exposure window, s
    frame_steps         0  i  inner steps per camera frame
    block               0  i  inner steps per bead step
    window_start        0  i  inner steps into the frame where the exposure starts
    delay               0  i  camera delay, frames
    fast                0  i  1: fast (camera-rate) mode
    hysteresis          0  i  1: hysteretic pole magnetics
    hall_drive          0  i  1: Hall drive (PI on the Hall voltages)
    langevin            0  i  1: Langevin bead, 0: linear
    contact             0  i  1: a surface contact is active
    wall_drag           0  i  1: near-wall drag with the Ito drift, 2: without it, 0: off
    frozen              0  i  1: the bead is held in place (degauss)
    wave                0  i  1: coil currents come from a waveform table
    project             0  i  1: T_I is singular; fast Hall drive uses its pseudo-inverse
    hall_key            0  i  key of the counter-based Hall noise of current drive (streams.hall_normals)
""")

STATUS_OK, STATUS_LEFT_REGION, STATUS_NONFINITE = 0, 1, 2


def _dtype(fields, n_poles: int) -> np.dtype:
    out = []
    for name, shape, kind, _ in fields:
        size = n_poles if shape == N else shape
        base = np.float64 if kind == "f" else np.int64
        out.append((name, base) if size == 0 else (name, base, (size,)))
    return np.dtype(out)


def state_dtype(n_poles: int) -> np.dtype:
    """The structured dtype of the twin state for ``n_poles`` poles."""
    return _dtype(STATE_FIELDS, int(n_poles))


def params_dtype(n_poles: int) -> np.dtype:
    """The structured dtype of the twin parameters for ``n_poles`` poles."""
    return _dtype(PARAM_FIELDS, int(n_poles))


def new_table(dtype: np.dtype) -> np.ndarray:
    """A zeroed one-row structured array of ``dtype`` (what the compiled kernel takes:
    numba types a plain structured array much faster than a record or a recarray)."""
    return np.zeros(1, dtype=dtype)


def flat_slices(dtype: np.dtype) -> dict[str, slice]:
    """Where each field lies in ``table.view(np.float64)`` (every field is 8 bytes wide):
    name -> slice (int fields read as raw bits there; use them only for float fields)."""
    out = {}
    for name in dtype.names:
        sub, offset = dtype.fields[name][:2]
        out[name] = slice(offset // 8, offset // 8 + max(1, sub.itemsize // 8))
    return out


_VIEW_CLASSES: dict = {}


def _view_class(dtype: np.dtype) -> type:
    cls = _VIEW_CLASSES.get(dtype)
    if cls is not None:
        return cls
    ns = {"__slots__": ("_cols",), "__doc__": "Named fields of row 0 of a twin table."}
    for name in dtype.names:
        if dtype[name].shape == ():
            def get(self, _n=name):
                return self._cols[_n].item()         # a Python float / int (fast to use)

            def put(self, value, _n=name):
                self._cols[_n][0] = value
            ns[name] = property(get, put)
        else:
            ns[name] = property(lambda self, _n=name: self._cols[_n])
    ns["__getitem__"] = lambda self, i: self
    cls = type("TableView", (), ns)
    _VIEW_CLASSES[dtype] = cls
    return cls


def view(table: np.ndarray):
    """Fast attribute access to row 0 of ``table`` from Python.

    Array fields are ndarray views of the row (writes go to the table); scalar fields
    read (as Python numbers) and write row 0.  ``view(t)[0]`` is the view itself, so
    interpreted kernel code (``st = state[0]``) can run on it.
    """
    cls = _view_class(table.dtype)
    obj = cls.__new__(cls)
    cols = {}
    for name in table.dtype.names:
        col = table[name]
        cols[name] = col if table.dtype[name].shape == () else col[0]
    obj._cols = cols
    return obj


def new_state(n_poles: int) -> np.ndarray:
    """A zeroed state table (see :data:`STATE_FIELDS`)."""
    return new_table(state_dtype(n_poles))


def new_params(n_poles: int) -> np.ndarray:
    """A zeroed parameter table (see :data:`PARAM_FIELDS`)."""
    return new_table(params_dtype(n_poles))
