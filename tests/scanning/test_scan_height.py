"""Height from a clamped dwell: the wall-slowed diffusion and the blur-corrected edge,
checked on gap processes simulated here with numpy (independent of the twin's kernel)."""

import numpy as np
import pytest

from magprobe.constants import BOLTZMANN
from magprobe.scanning.probe import contact_height, gap_from_diffusivity, msd_diffusivity

KT = BOLTZMANN * 295.0
R = 2.25e-6
G0 = 4.06e-8            # bulk drag of the bead in water, N·s/m
DT = 1 / 1606


def frames(gap_fn, n_frames, sub, noise, rng):
    """Exposure-averaged (full frame) heights of sub-stepped paths plus camera noise."""
    g = gap_fn(n_frames * sub)
    z = g.reshape(*g.shape[:-1], n_frames, sub).mean(-1)
    return z + noise * rng.standard_normal(z.shape)


def inv_perp(g):
    """γ0/γ⊥ of Schäffer et al. (2007) and its derivative in the gap (1/m)."""
    e = R / (R + g)
    inv = (1 - 9 / 8 * e + 0.5 * e**3 - 0.57 * e**4 + 0.2 * e**5 + 0.035 * e**11
           - 0.04 * e**12)
    dinv = (-9 / 8 + 1.5 * e**2 - 2.28 * e**3 + e**4 + 0.385 * e**10 - 0.48 * e**11) \
        * (-e**2 / R)
    return inv, dinv


def wall_gap(force, n, sub, rng, paths, floor=1e-8, drag_law=True):
    """Itô–Euler gap paths above a hard wall (reflected) pushed by ``force``, with the
    perpendicular drag floored at ``floor`` and its Itô drift k_BT dD/dg (or a constant
    bulk drag when ``drag_law`` is False); they start in the Boltzmann law."""
    h = DT / sub
    g = rng.exponential(KT / force, paths)
    out = np.empty((paths, n))
    noise = np.sqrt(2 * h) * rng.standard_normal((n, paths))
    d0 = KT / G0
    for i in range(n):
        if drag_law:
            inv, dinv = inv_perp(np.maximum(g, floor))
            d, dd = d0 * inv, np.where(g > floor, d0 * dinv, 0.0)
        else:
            d, dd = d0, 0.0
        g = np.abs(g + (dd - force * d / KT) * h + np.sqrt(d) * noise[i])
        out[:, i] = g
    return out


def test_msd_diffusivity_free_of_noise_and_blur():
    rng = np.random.default_rng(1)
    d = 5e-16
    sub = 16
    steps = np.sqrt(2 * d * DT / sub) * rng.standard_normal((4, 4000 * sub))
    z = frames(lambda n: np.cumsum(steps, axis=1), 4000, sub, 2e-9, rng)
    est = [msd_diffusivity(zi, DT) for zi in z]
    # noise (2 nm) is 3× the step per frame (0.7 nm): the raw MSD(1)/2dt reads 15× D
    assert np.mean((np.diff(z[0]) ** 2)) / (2 * DT) > 5 * d
    assert np.mean(est) == pytest.approx(d, rel=0.1)
    # a slow drift (the force loop re-pressing the bead after a step, 1 µm/s decaying
    # over 0.6 s) is taken out per segment; over the whole dwell it would read 20 % high
    t = DT * np.arange(4000)
    zd = z + 1e-6 * t * np.exp(-t / 0.6)
    assert np.mean([msd_diffusivity(zi, DT) for zi in zd]) == pytest.approx(d, rel=0.1)
    assert np.mean([msd_diffusivity(zi, DT, segment=10**6) for zi in zd]) > 1.15 * d


def test_gap_from_diffusivity_limits():
    # an exponential gap of mean λ: E[1/f⊥] of Brenner's series by the midpoint rule
    # in u = 1 − e^{−g/λ} inverts back to λ, with and without the roughness floor
    from magprobe.fluid import brenner_factor
    u = (np.arange(2000) + 0.5) / 2000
    for lam, m in ((300e-9, 0.0), (25e-9, 10e-9)):
        g = np.maximum(-lam * np.log1p(-u), m)
        psi = np.mean(1.0 / brenner_factor(R + g, R, terms=300))
        assert gap_from_diffusivity(psi * KT / G0, R, G0, 295, roughness=m) == \
            pytest.approx(lam, rel=2e-3)
    assert gap_from_diffusivity(KT / G0, R, G0, 295) == np.inf
    # lubrication limit: D = k_BT g/(r γ0) for g ≪ r (Brenner's next terms add 3 % at
    # 20 nm: 1/f⊥ ≈ (g/r)(1 − (g/5r) ln(r/g) − 0.97 g/r), plus the spread of the gap)
    g = 20e-9
    lam = gap_from_diffusivity(KT * g / (R * G0), R, G0, 295, roughness=0.0)
    assert 1.0 < lam / g < 1.05
    # the floor: a D below that of the floor gap means a mean gap below it
    assert gap_from_diffusivity(KT * 8e-9 / (R * G0), R, G0, 295) < 8e-9
    with pytest.raises(ValueError, match="diffusivity"):
        gap_from_diffusivity(np.nan, R, G0, 295)


def test_diffusion_height_recovers_the_wall_on_a_simulated_gap():
    """Gap paths with the wall-slowed diffusion (relaxation r γ0/F ≈ 0.6 s, longer
    than the 1 s dwell): ⟨z⟩ alone misses the wall by up to ±20 nm per dwell; ⟨z⟩ −
    the MSD-read gap finds it within the stated error."""
    rng = np.random.default_rng(7)
    f = 0.15e-12
    sub = 6
    g = wall_gap(f, 1606 * sub, sub, rng, paths=8)
    z = frames(lambda n: g, 1606, sub, 2e-9, rng) + R          # wall at 0
    force = np.full(1606, f)
    res = np.array([contact_height(zi, force, R, 295, method="diffusion", dt=DT,
                                   drag=G0, exposure=1.0) for zi in z])
    err = res[:, 0]
    mean_only = z.mean(axis=1) - R - KT / f
    assert np.std(mean_only) > 1.5 * np.std(err)
    assert np.sqrt(np.mean(err ** 2)) < 6e-9, err
    assert abs(np.mean(err)) < 3 * np.std(err) / np.sqrt(err.size) + 1e-9
    # the stated errors are the right size (within a factor 2 of the spread)
    assert 0.5 < np.median(res[:, 1]) / np.std(err) < 2.0


@pytest.mark.slow
def test_edge_height_corrects_the_exposure_blur():
    """A wall without hydrodynamics: the full-frame exposure lifts the lower edge of
    the height distribution (by ~1 nm here); the blur extrapolation removes it."""
    rng = np.random.default_rng(3)
    f = 0.15e-12
    sub = 8
    n = 1606
    g = wall_gap(f, n * sub, sub, rng, paths=4, drag_law=False)
    z = frames(lambda m: g, n, sub, 1e-9, rng) + R
    force = np.full(n, f)
    raw = [contact_height(zi, force, R, 295, method="edge", exposure=0.0) for zi in z]
    cor = [contact_height(zi, force, R, 295, method="edge", exposure=1.0) for zi in z]
    raw_h = np.array([h for h, _ in raw])
    cor_h = np.array([h for h, _ in cor])
    assert np.mean(raw_h) > 0.5e-9                      # the blur bias is there
    assert abs(np.mean(cor_h)) < 0.5 * np.mean(raw_h)
    for h, e in cor:
        assert abs(h) < 3 * e


def test_push_scale_recovers_a_vertical_force_scale():
    """Drag-referenced descents: a model that under-reads the push by 1/1.16 (the quick
    tour's fit) is scaled back; a window without a descent is an error."""
    from types import SimpleNamespace

    from magprobe.scanning.run import push_scale
    rng = np.random.default_rng(2)
    t = np.arange(0, 4, DT)
    v = -4e-6
    z = np.where(t < 1, 0.0, v * np.clip(t - 1, 0, 2)) + 2e-9 * rng.standard_normal(t.size)
    currents = np.zeros((t.size, 6))
    res = SimpleNamespace(t=t, position=np.column_stack([0 * t, 0 * t, z]), currents=currents)

    class Model:                        # in the descents it reports the drag force / 1.16
        def force(self, p, u):
            f = np.zeros(p.shape)
            f[:, 2] = G0 * v / 1.16
            return f
    assert push_scale(res, [(1.0, 1.0), (2.0, 1.0)], Model(), G0) == pytest.approx(
        1.16, rel=0.01)
    with pytest.raises(ValueError, match="windows"):
        push_scale(res, [(1.0, 0.05)], Model(), G0)


@pytest.mark.parametrize("n", [32, 79])
def test_diffusion_height_on_a_short_dwell_names_z(n):
    # too few samples for blocks × the MSD's lags: one ValueError naming z and the need
    z = -3.5e-6 + 2.25e-6 + 20e-9 + 5e-9 * np.random.default_rng(n).standard_normal(n)
    with pytest.raises(ValueError, match=r"^z: method='diffusion' with blocks=4 expected "
                                         r"at least 80 samples .* got " + str(n)):
        contact_height(z, np.full(n, 0.15e-12), 2.25e-6, method="diffusion", dt=1 / 1606,
                       drag=4.2e-8)
