"""Field-map fit: recovery from the charge model itself, and a fit to an independent
field map computed by magpylib for six magnetized, cone-tipped poles."""

import numpy as np
import pytest

import magprobe as mp
from magprobe import field as fk
from magprobe.calibration.fieldmap import fit_field_map, load_fieldmap_csv, save_fieldmap_csv


def _grid(half=50e-6, n=6):
    g = np.linspace(-half, half, n)
    return np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T


def _rows(act, pole_fields_or_model):
    """One row per (point, coil j at 1 A)."""
    cur, pts, fl = [], [], []
    for j in range(6):
        i = np.zeros(6)
        i[j] = 1.0
        p, b = pole_fields_or_model(i)
        cur.append(np.tile(i, (len(p), 1)))
        pts.append(p)
        fl.append(b)
    return np.vstack(cur), np.vstack(pts), np.vstack(fl)


def test_recovers_known_charge_model_parameters(tmp_path):
    rng = np.random.default_rng(3)
    bias = rng.normal(scale=15e-6, size=(6, 3))
    dirs = mp.Actuator.hexapole().directions
    bias -= np.mean(np.sum(bias * dirs, axis=1)) * dirs    # a common radial shift is ρ
    truth = mp.Actuator.hexapole(rho=850e-6, reluctance=5.0e8, bias=bias)
    pts = _grid()

    def model(i):
        return pts, fk.field(pts, truth.charges, truth.current_to_flux @ i)

    cur, p, b = _rows(truth, model)
    path = save_fieldmap_csv(tmp_path / "map.csv", cur, p, b)
    cur2, p2, b2 = load_fieldmap_csv(path)
    np.testing.assert_allclose(b2, b, rtol=1e-15)
    fit = fit_field_map(cur2, p2, b2, mp.Actuator.hexapole(), fit_bias=True)
    assert fit.rho == pytest.approx(850e-6, rel=1e-6)
    assert fit.reluctance == pytest.approx(5.0e8, rel=1e-6)
    np.testing.assert_allclose(fit.bias, bias, atol=1e-9)
    assert fit.max_relative_error < 1e-6
    assert "rho" in fit.report() and fit.to_dict()["fit_bias"] is True


def _cone_pole(direction, tip=500e-6, half_angle_deg=30.0, r_tip=10e-6, cone_len=1.5e-3,
               steps=30, shaft_len=8e-3):
    """A soft-iron pole as a uniformly magnetized stepped cone plus a cylindrical shaft."""
    magpy = pytest.importorskip("magpylib")
    from scipy.spatial.transform import Rotation

    tan = np.tan(np.deg2rad(half_angle_deg))
    dz = cone_len / steps
    parts = [magpy.magnet.Cylinder(polarization=(0, 0, -1.0),
                                   dimension=(2 * (r_tip + (k + 0.5) * dz * tan), dz),
                                   position=(0, 0, tip + (k + 0.5) * dz)) for k in range(steps)]
    big_r = r_tip + cone_len * tan
    parts.append(magpy.magnet.Cylinder(polarization=(0, 0, -1.0), dimension=(2 * big_r, shaft_len),
                                       position=(0, 0, tip + cone_len + shaft_len / 2)))
    coll = magpy.Collection(*parts)
    coll.rotate(Rotation.align_vectors([direction], [[0, 0, 1]])[0], anchor=(0, 0, 0))
    return coll


def test_charge_model_fits_magpylib_cone_poles():
    """The point-charge model fits the field of six magnetized cone-tipped poles in the
    central 100 µm cube.  Measured (this geometry): mean 0.055 %, max 0.13 % error."""
    magpy = pytest.importorskip("magpylib")
    act = mp.Actuator.hexapole()
    poles = [_cone_pole(d) for d in act.directions]
    pts = _grid()
    per_pole = np.stack([magpy.getB(p, pts) for p in poles])        # (6, n, 3), T

    def field_for(i):                   # pole magnetizations follow the nominal K_I
        return pts, np.einsum("i,inc->nc", act.flux_matrix @ i, per_pole)

    cur, p, b = _rows(act, field_for)
    fit = fit_field_map(cur, p, b, act, flux_per_ampere0=1e-6)
    assert fit.mean_relative_error < 0.01
    assert fit.max_relative_error < 0.01
    # the effective charge sits behind the tip (500 µm), spread back along the cone
    assert 500e-6 < fit.rho < 2.0e-3
    fit_b = fit_field_map(cur, p, b, act, fit_bias=True, flux_per_ampere0=1e-6)
    assert fit_b.mean_relative_error <= fit.mean_relative_error * (1 + 1e-9)


def test_fieldmap_bad_input(tmp_path):
    with pytest.raises(ValueError, match="currents, points, fields"):
        fit_field_map(np.zeros((10, 6)), np.zeros((9, 3)), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="fields: expected finite"):
        fit_field_map(np.zeros((10, 6)), np.zeros((10, 3)), np.full((10, 3), np.nan))
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(ValueError, match="lacks columns"):
        load_fieldmap_csv(bad)
