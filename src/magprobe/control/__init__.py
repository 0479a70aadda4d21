"""Control: trajectories (desired positions) for the closed loop."""

from .trajectories import (
    Circle,
    Hold,
    Line,
    Sequence,
    Trajectory,
    circle,
    concatenate,
    grid_points,
    point_to_point,
    repeat_reversed,
    setpoints,
    stabilization_grid,
    star_lines,
    tracking_tour,
)

__all__ = [
    "Circle", "Hold", "Line", "Sequence", "Trajectory", "circle", "concatenate", "grid_points",
    "point_to_point", "repeat_reversed", "setpoints", "stabilization_grid", "star_lines",
    "tracking_tour",
]
