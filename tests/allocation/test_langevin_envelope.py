"""Langevin-aware allocation (Eq. 4.19–4.20) and force envelopes (§2.6, §3.3)."""

import numpy as np
import pytest

from magprobe.allocation import (
    ConstantConstraints,
    LangevinAllocator,
    OptimalAllocator,
    force_envelope,
    infinity_norm_envelope,
)


@pytest.mark.parametrize("frame", ["actuation", "measurement"])
def test_langevin_exact(model, frame):
    lm = model.with_(magnetization="langevin", frame=frame, gain=[1.0, 0.9, 1.2])
    alloc = LangevinAllocator(lm)
    rng = np.random.default_rng(0)
    p = rng.uniform(-45e-6, 45e-6, (300, 3))
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for mag in (1e-13, 10e-12, 100e-12, 1e-9):     # linear range to deep saturation
        res = alloc.solve_detailed(p, mag * d)
        assert np.max(res.force_error) <= 1e-9
        # same direction as the quadratic model's solution, larger magnitude when saturating
        u1 = res.extra["linear_inputs"]
        cos = np.sum(res.inputs * u1, 1) / np.linalg.norm(res.inputs, axis=1) / \
            np.linalg.norm(u1, axis=1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-12)
        assert np.all(np.linalg.norm(res.inputs, axis=1) >= np.linalg.norm(u1, axis=1) * (1 - 1e-9))
    assert np.all(alloc.solve(p[0], np.zeros(3)) == 0)
    with pytest.raises(ValueError, match="Langevin"):
        LangevinAllocator(model)


def test_envelopes(model):
    th = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    d = np.stack([np.cos(th), np.sin(th), 0.3 + 0 * th], 1)
    opt, cc = OptimalAllocator(model), ConstantConstraints(model)
    for p in ([0, 0, 0], [20e-6, 0, 0], [40e-6, 0, 0]):
        p = np.array(p, float)
        fo = force_envelope(opt, p, d, 3.0)
        fc = force_envelope(cc, p, d, 3.0)
        fi, ui = infinity_norm_envelope(model, p, d, 3.0, starts=3)
        # ordering: constant constraints <= 2-norm optimal <= ∞-norm optimal
        assert np.all(fc <= fo * (1 + 1e-9)) and np.all(fo <= fi * (1 + 1e-6))
        # the envelope force is reachable within the limit: 2-norm solution at F_max
        u = opt.solve(p, fo[:, None] * d / np.linalg.norm(d, axis=1, keepdims=True))
        np.testing.assert_allclose(np.max(np.abs(u), axis=1), 3.0, rtol=1e-9)
        assert np.max(np.abs(ui)) <= 3.0 + 1e-12
        fa = model.force(p, ui)
        dn = d / np.linalg.norm(d, axis=1, keepdims=True)
        np.testing.assert_allclose(fa, fi[:, None] * dn, atol=1e-6 * fi.max())
        uc = cc.solve(p, fc[:, None] * dn)
        assert np.all(np.max(np.abs(uc), axis=1) <= 3.0 + 1e-12)
        # homogeneity: half the limit, a quarter of the force
        np.testing.assert_allclose(force_envelope(opt, p, d, 1.5), fo / 4, rtol=1e-12)
    with pytest.raises(ValueError, match="directions"):
        force_envelope(opt, np.zeros(3), [0, 0, 0], 3.0)


def test_figures(model):
    from matplotlib.figure import Figure

    from magprobe.allocation import CompactAllocator
    from magprobe.report.allocation_figures import (
        fig_currents_vs_orientation,
        fig_envelopes,
        fig_force_error_vs_radius,
    )
    f1 = fig_currents_vs_orientation(model, n=9)
    comp = CompactAllocator.fit(model, n_theta=5, n_phi=8, n_grid=3, basis="quadratic",
                                flag_tolerance=None)
    f2 = fig_force_error_vs_radius({"LS": comp}, model, n=500, bins=4)
    f3 = fig_envelopes(model, positions=[np.zeros(3)], limits=[3.0], n_directions=8, starts=1)
    for f in (f1, f2, f3):
        assert isinstance(f, Figure) and f.axes
