"""Simulated-time progress: loops report the simulated seconds they cover to a
process-wide sink, so that a caller several layers up (``magprobe run``'s stage bars)
can show progress inside a stage without threading a callback through every
experiment.  No sink (the default): reporting costs one global lookup."""

from __future__ import annotations

_SINK = [None]


def set_sink(sink):
    """Install ``sink(seconds)`` (called with each increment of simulated time, s);
    ``None`` removes it.  Returns the previous sink."""
    if sink is not None and not callable(sink):
        raise TypeError(f"sink: expected a callable or None, got {type(sink).__name__}")
    old, _SINK[0] = _SINK[0], sink
    return old


def active() -> bool:
    """Whether a sink is installed."""
    return _SINK[0] is not None


def advance(seconds) -> None:
    """Report ``seconds`` (s) of simulated time covered (no-op without a sink)."""
    sink = _SINK[0]
    if sink is not None and seconds > 0:
        sink(float(seconds))
