"""N-pole actuators: presets, shapes validated against n, TOML round trip for any n."""

import numpy as np
import pytest

import magprobe as mp
from magprobe import actuator as am

PRESETS = {"quadrupole": 4, "hexapole": 6, "octupole": 8}


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_shapes_and_zero_total_charge(name):
    a = mp.Actuator.preset(name)
    n = PRESETS[name]
    assert a.n_poles == n
    assert a.charges.shape == (n, 3) and a.bias.shape == (n, 3)
    assert a.flux_matrix.shape == a.current_to_flux.shape == a.hall_to_flux.shape == (n, n)
    assert a.hall_gains.shape == (n,)
    np.testing.assert_allclose(np.linalg.norm(a.charges, axis=1), 900e-6, rtol=1e-15)
    np.testing.assert_allclose(a.flux_matrix.sum(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.diag(a.flux_matrix), 1 - 1 / n, rtol=1e-15)
    assert (a.turns, a.reluctance, a.current_limit) == (70.0, 6.3e8, 3.0)


def test_octupole_geometry():
    a = mp.Actuator.octupole()
    d = a.directions * np.sqrt(3.0)
    # the eight cube corners, each once; antipodal pairs (P1, P2), (P3, P4), …
    corners = {tuple(np.round(v).astype(int)) for v in d}
    assert len(corners) == 8 and all(set(map(abs, c)) == {1} for c in corners)
    np.testing.assert_allclose(d[0::2], -d[1::2], atol=1e-15)
    np.testing.assert_array_equal(a.rotation, np.eye(3))
    # two horizontal layers of four poles in the measurement frame
    zm = a.to_measurement(a.charges)[:, 2]
    assert np.sum(zm > 0) == 4 and np.sum(zm < 0) == 4


def test_quadrupole_is_planar():
    a = mp.Actuator.quadrupole()
    np.testing.assert_array_equal(a.charges[:, 2], 0.0)
    np.testing.assert_array_equal(a.directions, am.HEXAPOLE_DIRECTIONS[:4])


def test_hexapole_unchanged():
    a = mp.Actuator.hexapole()
    np.testing.assert_array_equal(a.directions, am.HEXAPOLE_DIRECTIONS)
    np.testing.assert_array_equal(a.hall_gains, am.DEFAULT_HALL_GAINS)
    np.testing.assert_array_equal(a.rotation, am.measurement_rotation())
    np.testing.assert_array_equal(mp.Actuator().flux_matrix, a.flux_matrix)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_toml_round_trip_any_n(tmp_path, name):
    n = PRESETS[name]
    rng = np.random.default_rng(n)
    a = mp.Actuator.preset(name, bias=rng.uniform(-3e-6, 3e-6, (n, 3)),
                           hall_gains=rng.uniform(1.4e-7, 1.6e-7, n), current_limit=2.5)
    a2 = mp.Actuator.load(a.save(tmp_path / f"{name}.toml"))
    assert a2.n_poles == n
    for f in ("rho", "turns", "reluctance", "current_limit", "flux_matrix_kind"):
        assert getattr(a2, f) == getattr(a, f)
    for f in ("bias", "flux_matrix", "hall_gains", "rotation", "directions"):
        np.testing.assert_array_equal(getattr(a2, f), getattr(a, f))


def test_toml_preset_key_and_inference(tmp_path):
    p = tmp_path / "o.toml"
    p.write_text('[actuator]\npreset = "octupole"\ncurrent_limit = 2.0\n')
    a = mp.Actuator.load(p)
    assert a.n_poles == 8 and a.current_limit == 2.0
    np.testing.assert_array_equal(a.rotation, np.eye(3))
    # without a preset key the number of directions picks the base preset
    d = am.QUADRUPOLE_DIRECTIONS.tolist()
    a = mp.Actuator.from_dict({"directions": d})
    assert a.n_poles == 4
    np.testing.assert_array_equal(a.rotation, np.eye(3))
    p.write_text('[actuator]\npreset = "octupole"\nn_poles = 6\n')
    with pytest.raises(ValueError, match="n_poles"):
        mp.Actuator.load(p)
    with pytest.raises(ValueError, match="preset"):
        mp.Actuator.from_dict({"preset": "dodecapole"})


def test_shapes_validated_against_n():
    with pytest.raises(ValueError, match=r"bias: expected shape \(8, 3\)"):
        mp.Actuator.octupole(bias=np.zeros((6, 3)))
    with pytest.raises(ValueError, match=r"flux_matrix.*8x8"):
        mp.Actuator.octupole(flux_matrix="measured")       # measured K_I is the hexapole's
    with pytest.raises(ValueError, match=r"flux_matrix: expected shape \(4, 4\)"):
        mp.Actuator.quadrupole(flux_matrix=np.eye(6))
    with pytest.raises(ValueError, match=r"hall_gains: expected shape \(4,\)"):
        mp.Actuator.quadrupole(hall_gains=np.ones(6))
    with pytest.raises(ValueError, match="directions"):
        mp.Actuator(directions=np.ones((1, 3)))
    with pytest.raises(ValueError, match="directions"):
        mp.Actuator(directions=np.ones((5, 2)))
    # a five-pole custom actuator takes the defaults for n = 5
    a = mp.Actuator(directions=np.vstack([am.QUADRUPOLE_DIRECTIONS, [0, 0, 1]]))
    assert a.n_poles == 5 and a.flux_matrix.shape == (5, 5)
    np.testing.assert_allclose(a.flux_matrix.sum(axis=0), 0.0, atol=1e-15)
