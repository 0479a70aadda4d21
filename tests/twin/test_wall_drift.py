"""Near-wall drag inside the twin's Brownian step: the Itô drift k_BT ∇·D keeps the
height distribution of a bead pushed on a hard wall Boltzmann (exponential, mean = std =
k_BT/F) although its diffusivity falls ~500-fold towards contact; without the term the
bead samples e^{−U/k_BT}/D and sits far closer to the wall."""

import math

import numpy as np
import pytest

from magprobe.constants import BOLTZMANN
from magprobe.fluid import brenner_factor, faxen_factor
from magprobe.twin import ConstantForce, SurfaceContact, Twin, TwinConfig
from magprobe.twin.dynamics import wall_factors

FORCE = 1e-12          # N down: k_BT/F ≈ 4 nm, where γ⊥/γ0 ≈ 200–2000
DRAG = 1e-9            # N·s/m bulk (a thin fluid): the gap relaxes in a few frames


def _gaps(drift, n=8_000, seed=3):
    cfg = TwinConfig.seed_1606(mode="fast", fast_substeps=31, camera_noise=np.zeros(3),
                               drag=np.full(3, DRAG))
    r, z0 = cfg.bead.radius, -3e-6
    plant = Twin(cfg, seed=seed, initial_position=(0, 0, z0 + r + 5e-9))
    plant.set_external_force(SurfaceContact.flat(z0, stiffness=math.inf, wall_drag=True,
                                                 min_gap=1e-9, wall_drift=drift)
                             + ConstantForce([0, 0, -FORCE]))
    z = np.array([plant.step().true_position[2] for _ in range(n + 200)])
    return z[200:] - (z0 + r), BOLTZMANN * cfg.temperature / FORCE


def test_wall_factors_match_faxen_and_brenner_series():
    r = 2.25e-6
    for gap in (2e-9, 1e-8, 1e-7, 1e-6, 1e-5):
        h = r + gap
        fpar, fperp, dinv = wall_factors(gap, r, 1e-10)
        assert fpar == pytest.approx(faxen_factor(h, r), rel=1e-12)
        assert fperp == pytest.approx(brenner_factor(h, r), rel=5e-3)
        eps = gap * 1e-4
        num = (1 / brenner_factor(h + eps, r) - 1 / brenner_factor(h - eps, r)) / (2 * eps)
        assert dinv == pytest.approx(num, rel=5e-3)
    # below the floor the drag is held and has no gradient
    assert wall_factors(1e-9, r, 1e-8)[2] == 0.0
    assert wall_factors(1e-9, r, 1e-8)[1] == wall_factors(1e-8, r, 1e-8)[1]


def test_wall_drag_height_distribution_is_boltzmann_only_with_the_ito_drift():
    """8 000 frames, gap correlation ≈ 0.06 at 10 frames: standard errors ≈ 2 % (8 %
    bound); with the drift 20 000 frames read mean 0.993, std 1.010 k_BT/F, without it
    the mean gap reads 0.46 k_BT/F (measured)."""
    g, ell = _gaps(True)
    assert g.min() >= 0.0
    assert g.mean() == pytest.approx(ell, rel=0.08)
    assert g.std() == pytest.approx(ell, rel=0.08)
    g0, _ = _gaps(False)
    assert g0.mean() < 0.7 * ell          # the naive Itô step piles up near the wall


def test_wall_drag_spec_validates():
    with pytest.raises(ValueError, match="min_gap"):
        SurfaceContact.flat(0.0, wall_drag=True, min_gap=0.0)
