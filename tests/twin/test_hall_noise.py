"""The Hall noise of current drive (counter-based, drawn only for the sample that is read)
and the cached OU coefficients of the bead step."""

import numba
import numpy as np
import pytest

from magprobe.twin import Twin, TwinConfig
from magprobe.twin.streams import _splitmix64_py, hall_normals, splitmix64


def test_splitmix64_known_answers():
    """Vigna's splitmix64.c: seed 0 starts 0xe220a8397b1dcdaf; seed 1234567 starts
    6457827717110365317, 3203168211198807973 (compiled and Python versions)."""
    assert _splitmix64_py(0, 0) == 0xE220A8397B1DCDAF
    assert [_splitmix64_py(1234567, c) for c in (0, 1)] == [6457827717110365317,
                                                            3203168211198807973]
    for key, c in ((0, 0), (1234567, 1), (2**63 - 1, 2**40 + 3)):
        assert int(splitmix64(np.uint64(key), np.uint64(c))) == _splitmix64_py(key, c)


@numba.njit(cache=True)
def _table(key, samples, n):
    out = np.empty((samples, n))
    row = np.empty(n)
    for s in range(samples):
        hall_normals(key, s, row)
        out[s] = row
    return out


@pytest.mark.parametrize("n", [6, 5])
def test_hall_normals_are_white_standard_normals(n):
    """200k samples × n poles: mean, std, kurtosis, lag-1 and cross-pole correlations
    within 5 standard errors of a white standard normal; a pure function of the sample."""
    z = _table(np.random.SeedSequence(3).generate_state(1, np.uint64)[0] >> 1, 200_000, n)
    m = z.size
    assert abs(z.mean()) < 5 / np.sqrt(m)
    assert abs(z.std() - 1.0) < 5 / np.sqrt(2 * m)
    assert abs(np.mean(z ** 4) - 3.0) < 5 * np.sqrt(96 / m)
    c = np.corrcoef(z.T)
    assert np.max(np.abs(c[~np.eye(n, dtype=bool)])) < 5 / np.sqrt(z.shape[0])
    for i in range(n):
        assert abs(np.corrcoef(z[:-1, i], z[1:, i])[0, 1]) < 5 / np.sqrt(z.shape[0])
    row = np.empty(n)
    hall_normals(np.int64(z.shape[0]), 17, row)        # other key: other values
    again = np.empty(n)
    hall_normals(np.int64(z.shape[0]), 17, again)
    np.testing.assert_array_equal(row, again)
    assert not np.array_equal(row, z[17])


@pytest.mark.parametrize("mode", ["full", "fast"])
def test_read_sample_carries_the_configured_noise(mode):
    """Current drive, hysteresis on: a reading minus the same twin's noise-free reading
    is the noise alone; its std over 1500 frames × 6 poles is hall_noise within 5
    standard errors, and successive frames are uncorrelated."""
    cfg = TwinConfig.seed_1606(mode=mode)
    a, b = Twin(cfg, seed=5), Twin(cfg.replace(hall_noise=0.0), seed=5)
    u = np.array([0.3, -0.2, 0.1, 0.0, -0.1, 0.2])
    r = []
    for q in (a, b):
        q.apply(u)
    for k in range(1500):
        if k % 300 == 0:
            a.set_position(np.zeros(3))
            b.set_position(np.zeros(3))
        a.advance(a.camera_period)
        b.advance(b.camera_period)
        r.append(a.measure().hall_voltages - b.measure().hall_voltages)
        np.testing.assert_array_equal(a.measure().true_position, b.measure().true_position)
    z = np.array(r) / cfg.hall_noise
    assert abs(z.std() - 1.0) < 5 / np.sqrt(2 * z.size)
    lag = np.mean([np.corrcoef(z[:-1, i], z[1:, i])[0, 1] for i in range(6)])
    assert abs(lag) < 5 / np.sqrt(z.size)


def test_noise_free_twin_reads_the_filtered_flux_plus_offset():
    """hall_noise = 0: the reading is the Hall filter plus the offset exactly."""
    cfg = TwinConfig.seed_1606().replace(hall_noise=0.0)
    tw = Twin(cfg, seed=1)
    tw.apply([0.2, 0.0, -0.1, 0.0, 0.1, 0.0])
    tw.advance_steps(37)
    np.testing.assert_array_equal(tw._st.hall_voltage, tw._st.hall_filtered
                                  + np.asarray(cfg.hall_offsets))


@pytest.mark.parametrize("mode", ["full", "fast"])
def test_cached_ou_coefficients_give_the_recomputed_bytes(mode):
    """The bead step's OU coefficients come from a 4-slot cache keyed by (h, drag); a
    twin whose cache is emptied before every frame (so each length is recomputed)
    gives the same bytes, with a command latency cutting the frames into 4 lengths."""
    cfg = TwinConfig.seed_1606(mode=mode)
    a, b = Twin(cfg, seed=2), Twin(cfg, seed=2)
    for k in range(30):
        for q in (a, b):
            q.apply(0.2 * np.sin(np.arange(6) + k / 4.0))
        b._st.ou_step = -1.0
        a.advance(a.camera_period)
        b.advance(b.camera_period)
    for f in ("true_position", "hall_voltages", "currents"):
        np.testing.assert_array_equal(getattr(a.measure(), f), getattr(b.measure(), f))
    if mode == "full":
        steps = np.sort(a._st.ou_cache_step / a._dt)
        np.testing.assert_allclose(steps, [3, 5, 6, 8])
