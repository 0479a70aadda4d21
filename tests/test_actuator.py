"""Actuator, bead and fluid descriptions."""

import numpy as np
import pytest

import magprobe as mp
from magprobe import actuator as am
from magprobe import fluid


def test_hexapole_defaults():
    a = mp.Actuator.hexapole()
    assert a.rho == 900e-6 and a.turns == 70 and a.reluctance == 6.3e8
    assert a.current_limit == 3.0
    k = a.flux_matrix
    np.testing.assert_allclose(np.diag(k), 5 / 6)
    np.testing.assert_allclose(k[~np.eye(6, dtype=bool)], -1 / 6)
    np.testing.assert_allclose(k.sum(axis=0), 0.0, atol=1e-15)   # zero total charge


def test_measured_flux_matrix_structure():
    a = mp.Actuator.hexapole(flux_matrix="measured")
    k = a.flux_matrix
    assert a.flux_matrix_kind == "measured"
    off = k[~np.eye(6, dtype=bool)]
    assert np.all(off < 0)                                     # flux returns through the others
    assert np.all(np.diag(k)[[0, 2, 5]] < np.diag(k)[[1, 3, 4]])  # lower poles weaker
    # ring neighbours couple more strongly than same-layer pairs, which beat opposite pairs
    cls = am.coupling_classes()
    mean = {c: np.mean([abs(k[i, j]) + abs(k[j, i]) for i, j in v]) / 2 for c, v in cls.items()}
    assert mean["ring"] > mean["layer"] > mean["opposite"]


def test_parametric_flux_matrix():
    k = mp.parametric_flux_matrix(np.full(6, 0.8), m=0.15, s=0.03, delta=0.01)
    np.testing.assert_allclose(k, k.T)
    assert k[0, 3] == -0.15 and k[0, 4] == -0.15      # ring 1-4, 5-1
    assert k[0, 2] == -0.03 and k[1, 3] == -0.03      # same layer
    assert k[0, 1] == -0.01 and k[4, 5] == -0.01      # opposite
    cls = am.coupling_classes()
    pairs = {tuple(sorted(p)) for v in cls.values() for p in v}
    assert len(pairs) == 15                           # every pair has exactly one level


def test_toml_round_trip(tmp_path):
    b = np.arange(18).reshape(6, 3) * 1e-6
    a = mp.Actuator.hexapole(flux_matrix="measured", bias=b, current_limit=2.5)
    path = a.save(tmp_path / "act.toml")
    a2 = mp.Actuator.load(path)
    for f in ("rho", "turns", "reluctance", "current_limit", "flux_matrix_kind"):
        assert getattr(a2, f) == getattr(a, f)
    for f in ("bias", "flux_matrix", "hall_gains", "rotation", "directions"):
        np.testing.assert_array_equal(getattr(a2, f), getattr(a, f))


def test_toml_named_flux_matrix(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text('[actuator]\nflux_matrix = "measured"\nrho = 8.5e-4\n')
    a = mp.Actuator.load(p)
    assert a.rho == 8.5e-4 and a.flux_matrix_kind == "measured"


def test_actuator_bad_input(tmp_path):
    with pytest.raises(ValueError, match="rho"):
        mp.Actuator.hexapole(rho=-1e-4)
    with pytest.raises(ValueError, match="flux_matrix"):
        mp.Actuator.hexapole(flux_matrix=np.eye(5))
    with pytest.raises(ValueError, match="flux_matrix"):
        mp.Actuator.hexapole(flux_matrix="guessed")
    with pytest.raises(ValueError, match="bias"):
        mp.Actuator.hexapole(bias=np.full((6, 3), np.nan))
    with pytest.raises(ValueError, match="rotation"):
        mp.Actuator.hexapole(rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="hall_gains"):
        mp.Actuator.hexapole(hall_gains=-np.ones(6))
    with pytest.raises(ValueError, match="unknown keys"):
        mp.Actuator.from_dict({"rhoo": 1.0})
    bad = tmp_path / "bad.toml"
    bad.write_text("[actuator\nrho=")
    with pytest.raises(ValueError, match="not valid TOML"):
        mp.Actuator.load(bad)
    with pytest.raises(ValueError, match="existing TOML"):
        mp.Actuator.load(tmp_path / "missing.toml")


def test_bead():
    b = mp.Bead.m450()
    assert b.susceptibility == pytest.approx(1.50e-12 * 227.8125 / 3)
    r = mp.Bead.m450_recalibrated()
    assert (r.saturation_moment, r.langevin_a) == (1.40e-12, 244.234)
    bb = np.array([[1e-6, 0, 0], [0, 0.026, 0], [0, 0, 0]])
    m = b.moment(bb)
    x = b.langevin_a * 1e-6          # m = α B (1 − x²/15 + …) at small x = a|B|
    np.testing.assert_allclose(m[0], b.susceptibility * bb[0] * (1 - x**2 / 15), rtol=1e-12)
    assert np.linalg.norm(m[1]) < b.susceptibility * 0.026       # saturating
    np.testing.assert_array_equal(m[2], 0.0)
    with pytest.raises(ValueError, match="radius"):
        mp.Bead(radius=0)


def test_fluid_viscosity_and_drag():
    w = mp.Fluid.water(293.15)
    assert w.viscosity == pytest.approx(1.002e-3, rel=5e-3)        # CRC: 1.0016 mPa·s
    g = mp.Fluid.glycerol(293.15)
    assert g.viscosity == pytest.approx(1.412, rel=0.03)           # CRC: 1.412 Pa·s
    assert fluid.glycerol_viscosity(293.15, 0.0) == pytest.approx(1.002e-3, rel=0.01)
    d = w.drag(2.25e-6)
    np.testing.assert_allclose(d, 6 * np.pi * w.viscosity * 2.25e-6)
    dn = w.drag(2.25e-6, height=2.25e-6 * 2.0)
    assert dn[2] > dn[0] > d[0]
    with pytest.raises(ValueError, match="viscosity"):
        mp.Fluid(viscosity=-1.0)
    with pytest.raises(ValueError, match="height"):
        w.drag(2.25e-6, height=1e-6)


def test_wall_corrections_against_brenner_table():
    """Brenner (1961) exact values of γ⊥/γ0 at h/r = cosh α (published table)."""
    alpha = np.array([0.5, 1.0, 2.0, 3.0])
    table = np.array([9.2518, 3.0361, 1.4129, 1.1252])
    h = np.cosh(alpha)
    np.testing.assert_allclose(fluid.brenner_factor(h, 1.0), table, rtol=2e-4)
    # the closed form of Schäffer et al. is within 0.1 % of the series for h/r >= 1.1
    hh = np.linspace(1.1, 20, 50)
    np.testing.assert_allclose(fluid.perpendicular_factor(hh, 1.0),
                               fluid.brenner_factor(hh, 1.0), rtol=1e-3)


def test_faxen_far_field_limit():
    h = np.array([100.0, 1000.0])
    # leading order: γ/γ0 = 1/(1 − c r/h) + O((r/h)³), c = 9/16 (parallel), 9/8 (perpendicular)
    np.testing.assert_allclose(fluid.faxen_factor(h, 1.0), 1 / (1 - 9 / 16 / h), rtol=2e-7)
    np.testing.assert_allclose(fluid.perpendicular_factor(h, 1.0), 1 / (1 - 9 / 8 / h),
                               rtol=6e-7)
    np.testing.assert_allclose(fluid.brenner_factor(h, 1.0), 1 / (1 - 9 / 8 / h), rtol=6e-7)
