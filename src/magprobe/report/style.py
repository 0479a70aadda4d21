"""Colours and label formatting shared by the report's figures, so that an allocator or
an axis has the same colour in every figure."""

from __future__ import annotations

#: Camera axes x, y, z.
AXES = ("x", "y", "z")
AXIS_COLORS = ("tab:blue", "tab:orange", "tab:green")
#: Markers per axis (x, y and z points stay visible where they coincide).
AXIS_MARKERS = ("o", "s", "^")

#: One colour per allocator, whatever a figure calls it.
ALLOCATOR_COLORS = {"optimal": "tab:blue", "2-norm optimal": "tab:blue",
                    "constant": "tab:red", "constant constraints": "tab:red",
                    "∞-norm optimal": "tab:purple"}


def allocator_color(name, default="tab:gray") -> str:
    """The colour of allocator ``name`` (``default`` for one not listed)."""
    return ALLOCATOR_COLORS.get(name, default)


def fmt_vector(values, unit="", digits=3) -> str:
    """``(a, b, c) unit`` with :func:`magprobe.report.html.format_number` entries."""
    from .html import format_quantity
    return format_quantity(list(values), unit, digits)
