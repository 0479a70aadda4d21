"""Sweep grids and per-point random streams (no Dask, no xarray: plain data).

A grid is either a dict of value lists (their Cartesian product, the first key varying
slowest, as :func:`itertools.product`) or a list of parameter dicts (one per point).
Point ``i`` of a sweep with seed ``s`` always draws from
``numpy.random.default_rng(SeedSequence(s, spawn_key=(i,)))`` — the ``i``-th child of
``SeedSequence(s).spawn(n)`` — so its numbers do not depend on the backend, the batch
or the order in which points run.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

#: Dimension name of a list grid (one coordinate per point).
POINT_DIM = "point"


def _scalar(value, name):
    """A grid value as a plain Python scalar (bool, int, float or str)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, Integral):
        return int(value)
    if isinstance(value, Real):
        v = float(value)
        if not np.isfinite(v):
            raise ValueError(f"{name}: expected finite grid values, got {v}")
        return v
    raise TypeError(f"{name}: expected grid values that are numbers, bools or strings, "
                    f"got {type(value).__name__}")


def _check_key(key, where):
    if not isinstance(key, str) or not key.isidentifier():
        raise TypeError(f"{where}: expected parameter names that are identifiers (str), "
                        f"got {key!r}")
    if key == POINT_DIM or key.startswith("_"):
        raise ValueError(f"{where}: parameter name {key!r} is reserved")


@dataclass(frozen=True)
class Grid:
    """A validated sweep grid.

    Attributes
    ----------
    names : tuple of str
        Parameter names.
    dims : tuple of str
        Store/xarray dimensions: ``names`` for a product grid, ``("point",)`` for a list.
    shape : tuple of int
        Number of values per dimension.
    axes : tuple of tuple
        The values along each dimension (product grid) or ``()`` (list grid).
    points : tuple of dict
        Every point in grid order.
    product : bool
    """

    names: tuple
    dims: tuple
    shape: tuple
    axes: tuple
    points: tuple
    product: bool

    @property
    def size(self) -> int:
        return len(self.points)

    def index(self, i: int) -> tuple:
        """The store index (one entry per dimension) of flat point ``i``."""
        return tuple(int(k) for k in np.unravel_index(i, self.shape))

    def describe(self) -> dict:
        """Plain data identifying the grid (stored with the results)."""
        if self.product:
            return {"product": {n: list(a) for n, a in zip(self.names, self.axes, strict=True)}}
        return {"points": [dict(p) for p in self.points]}


def make_grid(grid) -> Grid:
    """Validate ``grid`` (dict of value lists or list of parameter dicts) into a :class:`Grid`.

    Raises
    ------
    TypeError
        Not a dict or a list of dicts, a non-string name, a value of the wrong kind.
    ValueError
        An empty grid or value list, repeated values, points with different names.
    """
    if isinstance(grid, Grid):
        return grid
    if isinstance(grid, dict):
        if not grid:
            raise ValueError("grid: expected at least one parameter, got an empty dict")
        names, axes = [], []
        for key, values in grid.items():
            _check_key(key, "grid")
            if isinstance(values, (str, bytes, dict)) or not hasattr(values, "__iter__"):
                raise TypeError(f"grid[{key!r}]: expected a list of values, "
                                f"got {type(values).__name__}")
            vals = tuple(_scalar(v, f"grid[{key!r}]") for v in values)
            if not vals:
                raise ValueError(f"grid[{key!r}]: expected at least one value, got none")
            if len(set(vals)) != len(vals):
                raise ValueError(f"grid[{key!r}]: expected distinct values, got {list(vals)}")
            names.append(key)
            axes.append(vals)
        points = tuple(dict(zip(names, combo, strict=True))
                       for combo in itertools.product(*axes))
        return Grid(tuple(names), tuple(names), tuple(len(a) for a in axes), tuple(axes),
                    points, True)
    if isinstance(grid, (list, tuple)):
        if not grid:
            raise ValueError("grid: expected at least one point, got an empty list")
        points = []
        names = None
        for i, p in enumerate(grid):
            if not isinstance(p, dict):
                raise TypeError(f"grid[{i}]: expected a dict of parameters, "
                                f"got {type(p).__name__}")
            if not p:
                raise ValueError(f"grid[{i}]: expected at least one parameter, got {{}}")
            for key in p:
                _check_key(key, f"grid[{i}]")
            if names is None:
                names = tuple(p)
            elif set(p) != set(names):
                raise ValueError(f"grid[{i}]: expected the parameters {list(names)}, "
                                 f"got {list(p)}")
            points.append({k: _scalar(p[k], f"grid[{i}][{k!r}]") for k in names})
        return Grid(names, (POINT_DIM,), (len(points),), (), tuple(points), False)
    raise TypeError(f"grid: expected a dict of value lists or a list of dicts, "
                    f"got {type(grid).__name__}")


def point_seed(seed: int, index: int) -> np.random.SeedSequence:
    """The SeedSequence of point ``index``: child ``index`` of ``SeedSequence(seed)``."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def point_rng(seed: int, index: int) -> np.random.Generator:
    """The generator handed to ``fn`` for point ``index`` of a sweep seeded ``seed``."""
    return np.random.default_rng(point_seed(seed, index))


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, Integral):
        raise TypeError(f"seed: expected a non-negative int, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed: expected a non-negative int, got {seed}")
    return int(seed)


def normalize_outputs(out, index) -> dict:
    """``fn``'s return value as a dict of numeric numpy arrays (bool, int64 or float64)."""
    if not isinstance(out, dict):
        raise TypeError(f"fn (point {index}): expected a dict of outputs, "
                        f"got {type(out).__name__}")
    if not out:
        raise ValueError(f"fn (point {index}): expected at least one output, got {{}}")
    res = {}
    for key, value in out.items():
        _check_key(key, f"fn (point {index}) output")
        arr = np.asarray(value)
        if arr.dtype.kind == "b":
            arr = arr.astype(bool)
        elif arr.dtype.kind in "iu":
            arr = arr.astype(np.int64)
        elif arr.dtype.kind == "f":
            arr = arr.astype(np.float64)
        else:
            raise TypeError(f"fn (point {index}) output {key!r}: expected numbers or bools, "
                            f"got dtype {arr.dtype}")
        res[key] = arr
    return res
