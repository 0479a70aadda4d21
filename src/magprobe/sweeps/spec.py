"""``magprobe sweep SPEC.toml``: a built-in study, its grid and how to run it.

A spec (TOML)::

    study = "stability_map"          # stability_map | monte_carlo | force_envelope
    seed = 0
    backend = "dask"                 # or "serial"
    # address = "tcp://host:8786"    # an existing Dask scheduler
    # workers = 2                    # LocalCluster size (default: one per CPU)
    # batch = 4                      # points per task (default: from the first point)
    store = "stability_map.h5"       # relative to the spec's folder
    # replicas = 20                  # monte_carlo: grid replica = 0 .. replicas-1

    [grid]                           # value lists: their Cartesian product
    kp_fraction = [0.5, 0.9, 1.1, 1.4]
    delay_samples = [1, 2, 3]
    camera_rate = [400.0, 1606.0]

    [options]                        # the study's options (see magprobe.sweeps.studies)
    duration = 1.0
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .grid import Grid, check_seed, make_grid
from .studies import check_study_grid, make_study

SPEC_KEYS = {"study", "seed", "backend", "address", "workers", "batch", "store", "grid",
             "options", "replicas"}


@dataclass
class SweepSpec:
    """A validated spec (see the module docstring)."""

    study: object
    study_name: str
    grid: Grid
    seed: int = 0
    backend: str = "dask"
    address: str | None = None
    workers: int | None = None
    batch: int | None = None
    store: str | None = None
    extra: dict = field(default_factory=dict)

    def run(self, progress=True, max_points=None):
        """Run the sweep; returns the :class:`~magprobe.sweeps.SweepResult`."""
        from .engine import sweep
        return sweep(self.study, self.grid, backend=self.backend, address=self.address,
                     workers=self.workers, store=self.store, seed=self.seed, batch=self.batch,
                     progress=progress, max_points=max_points)


def _typed(data, key, kinds, what):
    v = data.get(key)
    if v is not None and (isinstance(v, bool) or not isinstance(v, kinds)):
        raise TypeError(f"{key}: expected {what}, got {type(v).__name__} {v!r}")
    return v


def parse_spec(data: dict, base: Path | None = None) -> SweepSpec:
    """A :class:`SweepSpec` from the spec's table; ``base``: folder for a relative store."""
    if not isinstance(data, dict):
        raise TypeError(f"spec: expected a table, got {type(data).__name__}")
    unknown = set(data) - SPEC_KEYS
    if unknown:
        raise ValueError(f"spec: unknown keys {sorted(unknown)}; expected some of "
                         f"{sorted(SPEC_KEYS)}")
    if "study" not in data:
        raise ValueError("spec: expected a 'study' key naming a built-in study")
    study = make_study(data["study"], data.get("options"))
    grid_table = data.get("grid", {})
    if not isinstance(grid_table, dict):
        raise TypeError(f"grid: expected a table of value lists, "
                        f"got {type(grid_table).__name__}")
    grid_table = dict(grid_table)
    replicas = _typed(data, "replicas", int, "an int")
    if replicas is not None:
        if replicas < 1:
            raise ValueError(f"replicas: expected an int >= 1, got {replicas}")
        if "replica" in grid_table:
            raise ValueError("replicas: give either 'replicas' or grid.replica, not both")
        grid_table["replica"] = list(range(replicas))
    grid = make_grid(grid_table)
    check_study_grid(study, grid)
    store = _typed(data, "store", str, "a path (str)")
    if store is not None and base is not None and not Path(store).is_absolute():
        store = str(Path(base) / store)
    backend = _typed(data, "backend", str, '"dask" or "serial"') or "dask"
    if backend not in ("dask", "serial"):
        raise ValueError(f"backend: expected 'dask' or 'serial', got {backend!r}")
    seed = check_seed(data.get("seed", 0))
    return SweepSpec(study=study, study_name=data["study"], grid=grid, seed=seed,
                     backend=backend, address=_typed(data, "address", str, "a str"),
                     workers=_typed(data, "workers", int, "an int"),
                     batch=_typed(data, "batch", int, "an int"), store=store)


def load_spec(path) -> SweepSpec:
    """Read and validate a spec file (TOML)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"spec: expected an existing TOML file, got {str(path)!r}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"spec: {p} is not valid TOML: {exc}") from exc
    return parse_spec(data, base=p.parent)
