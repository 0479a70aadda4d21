"""Pieces shared by the seed's experiments: the controller's model, allocators, logs.

The controller never sees the twin's truth: it uses the *nominal* hexapole model
(nominal K_I, zero bias, linear M-450 bead) in the camera frame {m}, as the seed's
controllers did, while the twin runs the measured-like K_I, a nonzero charge bias,
a Langevin bead and hysteretic poles.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from ..actuator import Actuator
from ..bead import Bead
from ..force import ForceModel

ALLOCATORS = ("optimal", "constant")


def controller_model(actuator: Actuator | None = None, inputs: str = "current",
                     bead: Bead | None = None) -> ForceModel:
    """The model a controller uses: linear bead, camera frame {m}, and the given
    actuator (default the nominal hexapole; any number of poles)."""
    act = Actuator.hexapole() if actuator is None else actuator
    return ForceModel(act, Bead.m450() if bead is None else bead, inputs=inputs,
                      magnetization="linear", frame="measurement")


def make_allocator(kind: str, model: ForceModel, offset=None):
    """An allocator answering ``solve(p, F_d)`` for the loop.

    ``offset`` (n_poles,), optional: added to the inputs
    (:class:`~magprobe.allocation.OffsetAllocator`), e.g.
    :meth:`TrapSettings.input_offset <magprobe.experiments.settings.TrapSettings.input_offset>`
    (minus the calibrated remanence as equivalent currents, for current drive).

    ``"optimal"``: the exact minimum-norm allocator's fast tracker (``tracker("fast")``:
    warm-started along the run, checked against a global certificate, the full search
    when needed; the same inputs as the global search in every sample; the compiled
    loop runs its decision); for a Langevin model the Langevin-aware inverse, kept on
    one ± branch; ``"constant"``: the seed's constant-constraint baseline.
    """
    from ..allocation import (
        BranchTracker,
        ConstantConstraints,
        LangevinAllocator,
        OffsetAllocator,
        OptimalAllocator,
    )
    if kind == "optimal":
        alloc = (BranchTracker(LangevinAllocator(model)) if not model.linear
                 else OptimalAllocator(model).tracker("fast"))
    elif kind == "constant":
        alloc = ConstantConstraints(model)
    else:
        raise ValueError(f"allocator: expected one of {ALLOCATORS}, got {kind!r}")
    if offset is None:
        return alloc
    wrapped = OffsetAllocator(alloc, offset)
    if wrapped.offsets.shape != (model.n_poles,):
        raise ValueError(f"offset: expected shape ({model.n_poles},), got "
                         f"{wrapped.offsets.shape}")
    return wrapped


#: Environment variable overriding :func:`loop_engine` (``auto`` or ``python``).
ENGINE_ENV = "MAGPROBE_LOOP_ENGINE"


def loop_engine(plant, controller, allocator, observers=(), progress=False) -> str:
    """``"compiled"`` when :func:`magprobe.control.fastloop.run_loop_compiled` runs these
    pieces (a plant with ``compiled_step()``, i.e. the twin; a P or PI controller; an
    optimal allocator or its tracker, or the linearized constant constraints, either
    optionally inside an :class:`~magprobe.allocation.OffsetAllocator`; no
    observers and no per-run progress bar), else ``"python"``.

    The engines give the same samples to rounding (tests/control/test_fastloop.py); the
    compiled safety runs only the stopping detectors (escape, lost frames, divergence,
    Hall dropout), not the stuck-Hall, coil, drag-jump and oscillation flags.

    The environment variable ``MAGPROBE_LOOP_ENGINE`` = ``python`` keeps every run on
    the Python loop (the default test suite sets it: the first compile of the loop
    kernel on a fresh machine takes tens of seconds; later processes load it from
    numba's cache); ``auto`` (or unset) is the choice above."""
    from ..allocation import ConstantConstraints, OptimalAllocator
    from ..control.controllers import PController, PIController
    choice = os.environ.get(ENGINE_ENV, "auto")
    if choice not in ("auto", "python"):
        raise ValueError(f"{ENGINE_ENV}: expected 'auto' or 'python', got {choice!r}")
    if choice == "python":
        return "python"
    from ..allocation import OffsetAllocator
    if isinstance(allocator, OffsetAllocator):      # the compiled loop adds the offsets
        allocator = allocator.inner
    inner = getattr(allocator, "allocator", allocator)
    standard = (isinstance(inner, OptimalAllocator)
                or (isinstance(allocator, ConstantConstraints) and not allocator.exact))
    if (callable(getattr(plant, "compiled_step", None)) and standard and not observers
            and not progress and type(controller) in (PController, PIController)):
        return "compiled"
    return "python"


def run_standard_loop(plant, controller, allocator, trajectory, duration, *, observers=(),
                      progress=False, **kwargs):
    """:func:`magprobe.control.loop.run_loop` on the engine :func:`loop_engine` picks
    (same parameters; ``desc`` is dropped on the compiled engine, which has no bar)."""
    from ..control.loop import run_loop
    engine = loop_engine(plant, controller, allocator, observers, progress)
    if engine == "compiled":
        kwargs.pop("desc", None)
        return run_loop(plant, controller, allocator, trajectory, duration, engine=engine,
                        **kwargs)
    return run_loop(plant, controller, allocator, trajectory, duration, observers=observers,
                    progress=progress, **kwargs)


@contextlib.contextmanager
def maybe_log(log_dir, name, attrs, seed, fields=None):
    """Open a RunLog at ``log_dir/name.h5`` (or yield None when log_dir is None).

    ``fields``: the log's field specs (default the hexapole's standard fields without
    the twin's truth ``position_true``: every stage scores the truth in memory, so the
    pipeline's logs do not store it; pass ``loop_fields(n_poles, observers)`` for
    another number of poles, or with truth)."""
    if log_dir is None:
        yield None
        return
    from ..io import RunLog
    if fields is None:
        from ..control.loop import loop_fields
        fields = loop_fields(6, truth=False)
    path = Path(log_dir)
    path.mkdir(parents=True, exist_ok=True)
    with RunLog.create(path / f"{name}.h5", fields=fields, attrs=attrs, seed=seed) as log:
        yield log


def config_attrs(config, **extra) -> dict:
    """Every parameter of a run as plain data for the log's attributes."""
    out = {"twin": config.to_dict() if hasattr(config, "to_dict") else repr(config)}
    out.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in extra.items()})
    return out


def spawn_seeds(seed, n):
    """``n`` independent integer seeds derived from ``seed`` (reproducible)."""
    ss = np.random.SeedSequence(seed)
    return [int(s.generate_state(1)[0]) for s in ss.spawn(n)]
