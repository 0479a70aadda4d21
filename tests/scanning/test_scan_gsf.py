import struct

import numpy as np
import pytest

from magprobe.scanning import align_rows, plane_fit, write_gsf
from magprobe.twin.surfaces import Surface, surface_by_name, wall_drag


def _read_gsf(path):
    """Independent GSF reader: header lines, NUL padding to 4 bytes, float32 LE."""
    raw = open(path, "rb").read()
    end = raw.index(b"\0")
    head = raw[:end].decode()
    lines = head.strip("\n").split("\n")
    assert lines[0] == "Gwyddion Simple Field 1.0"
    meta = dict(line.split(" = ", 1) for line in lines[1:])
    start = end
    while raw[start] == 0:
        start += 1
    assert start % 4 == 0 and 1 <= start - end <= 4
    nx, ny = int(meta["XRes"]), int(meta["YRes"])
    data = struct.unpack(f"<{nx * ny}f", raw[start:])
    return meta, np.array(data).reshape(ny, nx)


@pytest.mark.parametrize("shape", [(3, 5), (4, 4), (7, 2)])
def test_gsf_roundtrip(tmp_path, shape):
    h = np.random.default_rng(1).normal(size=shape) * 1e-8
    write_gsf(tmp_path / "a.gsf", h, 8e-6, 6e-6, title="t")
    meta, data = _read_gsf(tmp_path / "a.gsf")
    assert meta["XRes"] == str(shape[1]) and meta["YRes"] == str(shape[0])
    assert float(meta["XReal"]) == 8e-6 and float(meta["YReal"]) == 6e-6
    assert meta["XYUnits"] == "m" and meta["ZUnits"] == "m"
    np.testing.assert_allclose(data, h.astype(np.float32))


def test_surfaces_and_leveling():
    s = Surface.steps(8e-6, heights=(20e-9, 50e-9), base=-1e-6)
    assert s.height(-3.5e-6, 0.0) == pytest.approx(-1e-6, abs=1e-12)
    assert s.height(3.5e-6, 1e-6) == pytest.approx(-1e-6 + 50e-9, abs=1e-12)
    t = Surface.tilted(8e-6, slope=(0.01, -0.02))
    x = np.linspace(-3e-6, 3e-6, 7)
    xx, yy = np.meshgrid(x, x)
    img = t.height(xx, yy)
    lev, coef = plane_fit(img)
    assert np.max(np.abs(lev)) < 1e-15
    drift = img * 0 + np.arange(7)[:, None] * 1e-9
    al, off = align_rows(drift)
    assert np.ptp(al) < 1e-18 and np.ptp(off) == pytest.approx(6e-9)
    # wall drag: bulk far away, Brenner growth near contact
    g = wall_drag([1e-3, 10e-9], 2.25e-6, 4e-8)
    assert g[0] == pytest.approx([4e-8] * 3, rel=1e-2)
    assert g[1, 2] > 50 * 4e-8 and g[1, 0] < g[1, 2]


def test_bad_surface_options(tmp_path):
    with pytest.raises(ValueError, match="surface"):
        surface_by_name("cheese", 8e-6)
    with pytest.raises(ValueError, match="npy"):
        Surface.from_file(tmp_path / "x.txt", 8e-6)
    with pytest.raises(ValueError, match="height_map"):
        Surface(np.zeros(3))
    np.save(tmp_path / "img.npy", np.zeros((4, 4)))
    assert surface_by_name(str(tmp_path / "img.npy"), 8e-6).height_map.shape == (4, 4)
