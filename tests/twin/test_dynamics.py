"""Bead dynamics of the twin: exact OU steps, free diffusion, traps, wall drag, forces."""

import math

import numpy as np
import pytest

from magprobe.fluid import BOLTZMANN, Fluid, brenner_factor, faxen_factor, perpendicular_factor
from magprobe.twin import (
    ConstantForce,
    DragRamp,
    DragSteps,
    SpringForce,
    StepForce,
    SurfaceContact,
    Twin,
    TwinConfig,
)
from magprobe.twin.dynamics import contact_force, ou_coefficients

KT = BOLTZMANN * 295.0


def _fast(**kw):
    kw.setdefault("camera_noise", np.zeros(3))
    return TwinConfig.seed_1606(mode="fast", **kw)


def _record(plant, n):
    """True positions at the end of each of n frames, (n, 3)."""
    out = np.empty((n, 3))
    for k in range(n):
        out[k] = plant.step().true_position
    return out


# ------------------------------------------------------------------ OU coefficients
def test_ou_coefficients_brownian_limit_and_continuity():
    out = np.empty(5)
    gamma, h = 3.7e-8, 1e-3
    ou_coefficients(gamma, 0.0, h, KT, out)
    s2h = 2 * KT / gamma * h
    # exact Brownian increment: Var X = σ²h, Cov = σ²h/2, Var Y = σ²h/3
    assert out[0] == pytest.approx(h / gamma, rel=1e-14)
    assert out[1] == pytest.approx(h / gamma / 2, rel=1e-14)
    assert out[2] ** 2 == pytest.approx(s2h, rel=1e-13)
    assert out[2] * out[3] == pytest.approx(s2h / 2, rel=1e-13)
    assert out[3] ** 2 + out[4] ** 2 == pytest.approx(s2h / 3, rel=1e-13)
    # the series (x < 0.5) and the closed form (x >= 0.5) agree at the switch
    below, above = np.empty(5), np.empty(5)
    k_switch = 0.5 * gamma / h
    ou_coefficients(gamma, k_switch * (1 - 1e-12), h, KT, below)
    ou_coefficients(gamma, k_switch, h, KT, above)
    np.testing.assert_allclose(below, above, rtol=1e-10)
    # stationary variance of the exact OU recursion: L11² / (1 − e^{−2x}) = k_BT/k
    k = 3 * gamma / h
    ou_coefficients(gamma, k, h, KT, out)
    assert out[2] ** 2 / (-math.expm1(-2 * k * h / gamma)) == pytest.approx(KT / k, rel=1e-12)


# ------------------------------------------------------------------ free diffusion
def test_free_diffusion_step_variance_and_msd_slope():
    """Per-frame variance 2k_BTΔt/γ and MSD slope 2D; 20 000 frames per axis give a
    relative standard error sqrt(2/N) = 1 % for the variance; tolerance 5 % (5σ)."""
    plant = Twin(_fast(), seed=11)
    n = 20000
    x = _record(plant, n)
    dt = plant.camera_period
    gamma = plant.config.drag
    dx = np.diff(np.vstack([np.zeros(3), x]), axis=0)
    var = dx.var(axis=0)
    np.testing.assert_allclose(var, 2 * KT * dt / gamma, rtol=0.05)
    lags = np.arange(1, 11)
    msd = np.array([np.mean((x[lag:] - x[:-lag]) ** 2, axis=0) for lag in lags])
    slope = np.array([np.polyfit(lags * dt, msd[:, a], 1)[0] for a in range(3)])
    np.testing.assert_allclose(slope, 2 * KT / gamma, rtol=0.08)


def test_free_diffusion_full_mode():
    """Same variance with the 100 kHz inner loop (bead sub-steps of 2 inner steps):
    2 000 frames, standard error 3.2 %, tolerance 15 % (about 4.7σ)."""
    plant = Twin(TwinConfig.seed_1606(camera_noise=np.zeros(3)), seed=12)
    x = _record(plant, 2000)
    dx = np.diff(x, axis=0)
    np.testing.assert_allclose(dx.var(axis=0), 2 * KT * plant.camera_period / plant.config.drag,
                               rtol=0.15)


def test_camera_sees_exposure_averaged_diffusion():
    """Full-frame exposure: increments of frame averages have variance 2DT(1 − 1/3)
    (motion blur); 20 000 frames, tolerance 5 %."""
    plant = Twin(_fast(), seed=13)
    pos = np.array([plant.step().position for _ in range(20000)])
    d = KT / plant.config.drag
    var = np.diff(pos[10:], axis=0).var(axis=0)
    np.testing.assert_allclose(var, 2 * d * plant.camera_period * (2.0 / 3.0), rtol=0.05)


# ------------------------------------------------------------------ trap
def test_fixed_stiffness_trap_variance():
    """A spring (no magnetics) of K = 1e-5 N/m: variance k_BT/K.  30 000 frames with a
    correlation time γ/K ≈ 4–6 frames: standard error ≈ 2.5 %, tolerance 10 %."""
    k = 1e-5
    plant = Twin(_fast(), seed=21)
    plant.set_external_force(SpringForce(k))
    x = _record(plant, 30000)[200:]
    np.testing.assert_allclose(x.var(axis=0), KT / k, rtol=0.10)
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=4 * math.sqrt(KT / k) / 30)


def test_spring_anchor_and_constant_force_offset():
    """Mean position of a spring trap with an anchor and a constant force: a + F/K."""
    k, anchor, f = 2e-5, np.array([1e-6, -2e-6, 0.5e-6]), np.array([2e-13, 0.0, -1e-13])
    plant = Twin(_fast(), seed=22, initial_position=anchor)
    plant.set_external_force(SpringForce(k, anchor) + ConstantForce(f))
    x = _record(plant, 20000)[200:]
    sem = math.sqrt(KT / k) * 0.05          # generous: correlated samples
    np.testing.assert_allclose(x.mean(axis=0), anchor + f / k, atol=4 * sem)


# ------------------------------------------------------------------ forces
def test_constant_and_step_force_drift():
    f = np.array([1e-12, -0.5e-12, 2e-12])
    plant = Twin(_fast(), seed=23)
    t_on = 200 * plant.camera_period
    plant.set_external_force(StepForce(f, t_on))
    x = _record(plant, 1200)
    gamma = plant.config.drag
    before = x[199] - x[0]
    after = x[1199] - x[199]
    drift = f / gamma * 1000 * plant.camera_period
    sd = np.sqrt(2 * KT / gamma * 1000 * plant.camera_period)
    assert np.all(np.abs(after - drift) < 5 * sd)
    assert np.all(np.abs(before) < 5 * np.sqrt(2 * KT / gamma * 200 * plant.camera_period))
    assert np.all(np.abs(drift) > 8 * sd)


def _boltzmann_contact(force, kc):
    """Mean and std of z (relative to the contact point) for U = F z + kc z²/2 (z < 0)."""
    z = np.linspace(-300e-9, 300e-9, 600001)
    u = force * z + np.where(z < 0, 0.5 * kc * z**2, 0.0)
    w = np.exp(-(u - u.min()) / KT)
    w /= w.sum()
    mean = float((w * z).sum())
    return mean, float(np.sqrt((w * (z - mean) ** 2).sum()))


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_surface_contact_boltzmann(mode):
    """Pushed down by 1 pN onto a flat penalty surface (k_c = 1e-4 N/m): the height
    distribution is Boltzmann's for U = F z + k_c z²/2 below contact (mean ≈ 0.3 nm
    above −F/k_c, std ≈ 6.8 nm).  3 000 frames with correlation time ≈ 1 frame:
    standard error of the mean ≈ 0.2 nm; tolerances 1.2 nm and 12 % on the std."""
    r = 2.25e-6
    z0 = -3e-6
    kc = 1e-4
    cfg = TwinConfig.seed_1606(mode=mode, camera_noise=np.zeros(3), hysteresis=False)
    plant = Twin(cfg, seed=24, initial_position=(0, 0, z0 + r + 0.2e-6))
    plant.set_external_force(SurfaceContact.flat(z0, stiffness=kc) +
                             ConstantForce([0, 0, -1e-12]))
    z = _record(plant, 3300)[300:, 2] - (z0 + r)
    mean, std = _boltzmann_contact(1e-12, kc)
    assert z.mean() == pytest.approx(mean, abs=1.2e-9)
    assert z.std() == pytest.approx(std, rel=0.12)


def test_stiff_surface_contact_is_stable():
    """k_c = 1e-2 N/m (k_c·T/γ ≈ 100 per camera frame): the linearized contact step
    keeps the bead within a few nm of the surface instead of blowing up."""
    r, z0, kc = 2.25e-6, -3e-6, 1e-2
    plant = Twin(_fast(), seed=25, initial_position=(0, 0, z0 + r + 0.05e-6))
    plant.set_external_force(SurfaceContact.flat(z0, stiffness=kc) +
                             ConstantForce([0, 0, -1e-12]))
    z = _record(plant, 2000)[200:, 2] - (z0 + r)
    assert np.all(np.abs(z) < 30e-9) and abs(z.mean()) < 10e-9


def test_contact_force_kernel():
    r, kc = 2.25e-6, 1e-4
    # the penalty force points along the normal of a tilted surface
    hm = np.array([[0.0, 0.0], [1e-6, 1e-6]])          # slope +1 along x
    out = np.empty(3)
    flag, *normal = contact_force(np.array([0.5e-6, 0.0, 0.4e-6 + r]), hm, 0.0, 0.0, 1e-6,
                                  1e-6, kc, r, out)
    assert flag == 1.0 and out[0] < 0 and out[2] > 0
    assert out[0] == pytest.approx(-out[2], rel=1e-12)
    np.testing.assert_allclose(normal[:3], [-1 / math.sqrt(2), 0.0, 1 / math.sqrt(2)])
    assert normal[3] < 0
    flag, *_ = contact_force(np.array([0.5e-6, 0.0, 5e-6]), hm, 0.0, 0.0, 1e-6, 1e-6, kc, r,
                             out)
    assert flag == 0.0 and np.all(out == 0)


def test_callable_external_force_is_held_per_frame():
    plant = Twin(_fast(), seed=25)
    calls = []

    def f(t, p):
        calls.append(t)
        return np.array([1e-12, 0, 0])

    plant.set_external_force(f)
    plant.advance(10 * plant.camera_period)
    assert len(calls) == 10
    np.testing.assert_allclose(np.diff(calls), plant.camera_period, rtol=1e-9)


# ------------------------------------------------------------------ drag
def test_wall_correction_tables():
    """Brenner (1961) exact series: λ(α) at h/r = cosh α (published to 4 decimals)."""
    r = 1.0
    for alpha, lam in ((1.0, 3.0361), (2.0, 1.4129), (3.0, 1.1252)):
        h = math.cosh(alpha) * r
        assert float(brenner_factor(h, r)) == pytest.approx(lam, abs=6e-5)
        # Schäffer et al. (2007) closed form: within 0.1 % of the exact series
        assert float(perpendicular_factor(h, r)) == pytest.approx(lam, rel=1e-3)
    # Faxén: parallel drag grows toward the wall but less than perpendicular drag
    h = np.array([1.5, 2.0, 5.0, 50.0])
    fx = faxen_factor(h, 1.0)
    assert np.all(np.diff(fx) < 0) and np.all(fx > 1) and fx[-1] == pytest.approx(1.0, abs=0.02)
    assert np.all(perpendicular_factor(h, 1.0) > fx)


def test_drag_from_fluid_and_height():
    cfg = _fast(drag=None, fluid=Fluid.water(295.0), height=5e-6)
    d = cfg.true_drag
    g0 = 6 * math.pi * Fluid.water(295.0).viscosity * cfg.bead.radius
    assert d[0] == d[1] == pytest.approx(g0 * float(faxen_factor(5e-6, cfg.bead.radius)))
    assert d[2] == pytest.approx(g0 * float(perpendicular_factor(5e-6, cfg.bead.radius)))
    assert d[2] > d[0]


def test_drag_schedule_changes_diffusion():
    """Drag ×4 after t1: per-frame variance drops 4×; 6 000 frames per half (tol. 10 %)."""
    plant = Twin(_fast(), seed=26)
    base = plant.config.drag
    n = 6000
    t1 = n * plant.camera_period
    plant.set_drag_schedule(DragSteps([0.0, t1], [base, 4 * base]))
    x = _record(plant, 2 * n)
    v1 = np.diff(x[:n], axis=0).var(axis=0)
    v2 = np.diff(x[n:], axis=0).var(axis=0)
    np.testing.assert_allclose(v1, 2 * KT * plant.camera_period / base, rtol=0.1)
    np.testing.assert_allclose(v2, 2 * KT * plant.camera_period / (4 * base), rtol=0.1)


def test_drag_schedule_specs():
    s = DragSteps.every(10.0, [1e-8, 2e-8, 3e-8])
    np.testing.assert_allclose(s([0.0, 9.99, 10.0, 25.0, 100.0])[:, 0],
                               [1e-8, 1e-8, 2e-8, 3e-8, 3e-8])
    r = DragRamp(1.0, 3.0, 1e-8, [3e-8, 3e-8, 5e-8])
    np.testing.assert_allclose(r([0.0, 2.0, 4.0])[:, 2], [1e-8, 3e-8, 5e-8])
    with pytest.raises(ValueError, match="times"):
        DragSteps([1.0, 0.5], [1e-8, 2e-8])
    with pytest.raises(ValueError, match="values"):
        DragSteps([0.0, 1.0], [1e-8, -2e-8])
    with pytest.raises(ValueError, match="t1"):
        DragRamp(2.0, 1.0, 1e-8, 2e-8)
    with pytest.raises(ValueError, match="stiffness"):
        SpringForce(-1.0)
