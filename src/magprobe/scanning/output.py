"""Scan output: Gwyddion Simple Field (GSF) files, HDF5, and figures.

GSF (Gwyddion user guide, "Gwyddion Simple Field"): the magic line
``Gwyddion Simple Field 1.0``, then ``Key = Value`` lines (XRes, YRes required; XReal,
YReal, XYUnits, ZUnits, Title optional), then 1–4 NUL bytes so that the header length
is a multiple of 4, then XRes × YRes IEEE float32 little-endian values, row by row
(each row along x).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

GSF_MAGIC = "Gwyddion Simple Field 1.0"


def write_gsf(path, height, xreal, yreal, *, xyunits="m", zunits="m", title=None) -> Path:
    """Write a (ny, nx) map (z in ``zunits``) as GSF; ``xreal``/``yreal`` in ``xyunits``."""
    h = np.asarray(height, dtype=float)
    if h.ndim != 2:
        raise ValueError(f"height: expected a 2-D map (ny, nx), got shape {h.shape}")
    lines = [GSF_MAGIC, f"XRes = {h.shape[1]}", f"YRes = {h.shape[0]}",
             f"XReal = {float(xreal):.9g}", f"YReal = {float(yreal):.9g}",
             f"XYUnits = {xyunits}", f"ZUnits = {zunits}"]
    if title:
        lines.append(f"Title = {title}")
    head = ("\n".join(lines) + "\n").encode("utf-8")
    head += b"\0" * (4 - len(head) % 4)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(head + h.astype("<f4").tobytes())
    os.replace(tmp, path)
    return path


def write_scan_h5(path, scan) -> Path:
    """HDF5 of a :class:`magprobe.scanning.ScanResult`: height, uncertainty, force,
    time per pixel (datasets, SI units in attributes) and the truth when known."""
    import h5py
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        for name, unit in (("height", "m"), ("uncertainty", "m"), ("force", "N"),
                           ("time", "s"), ("truth", "m"), ("x", "m"), ("y", "m")):
            v = getattr(scan, name)
            if v is not None:
                d = f.create_dataset(name, data=np.asarray(v, dtype=float))
                d.attrs["unit"] = unit
        f.attrs["mode"] = scan.mode
        f.attrs["force_set"] = scan.force_set
    os.replace(tmp, path)
    return path


def scan_figure(scan):
    """2 × 2 images: truth, measured, error (nm) and the contact force (pN)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9, 7.5), layout="constrained")
    ext = [scan.x[0] * 1e6, scan.x[-1] * 1e6, scan.y[0] * 1e6, scan.y[-1] * 1e6]
    rel = scan.height - np.nanmean(scan.height)
    panels = [("measured height (nm)", rel * 1e9),
              ("contact force F̂ (pN)", scan.force * 1e12)]
    if scan.truth is not None:
        tr = scan.truth - np.nanmean(scan.truth)
        panels = [("truth (nm)", tr * 1e9), panels[0],
                  ("error (nm)", (rel - tr) * 1e9), panels[1]]
    for i, (title, img) in enumerate(panels):
        ax = fig.add_subplot(2, 2, i + 1)
        im = ax.imshow(img, origin="lower", extent=ext, aspect="equal")
        ax.set_title(title)
        ax.set_xlabel("x (µm)")
        ax.set_ylabel("y (µm)")
        fig.colorbar(im, ax=ax)
    return fig
