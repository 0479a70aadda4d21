"""Parameter sweeps and Monte Carlo runs: serial or on Dask, byte-identical either way.

:func:`sweep` evaluates ``fn(point, rng)`` over a grid with one seeded random stream per
point, batches points into tasks, streams results into a resumable netCDF-4/HDF5 store
and returns a :class:`SweepResult` (``.records``, ``.to_xarray()``).  The built-in
studies of ``magprobe sweep SPEC.toml`` live in :mod:`magprobe.sweeps.studies`.
Dask and xarray are imported only when used.
"""

from .engine import SweepResult, open_sweep, sweep
from .grid import Grid, make_grid, point_rng, point_seed

__all__ = ["Grid", "SweepResult", "make_grid", "open_sweep", "point_rng", "point_seed", "sweep"]
