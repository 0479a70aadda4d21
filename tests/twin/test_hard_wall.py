"""Hard-wall surface contact: a bead pushed against the wall by a constant force has the
one-sided Boltzmann (exponential) height distribution, mean = std = k_BT/F, in both modes."""

import math

import numpy as np
import pytest

from magprobe.constants import BOLTZMANN
from magprobe.twin import ConstantForce, SurfaceContact, Twin, TwinConfig

FORCE = 2e-12          # N, down: decay length k_BT/F ≈ 2.0 nm, relaxation ≪ one frame


def _gaps(mode, n, seed):
    kw = {} if mode == "fast" else dict(inner_rate=8 * 1606.0, bead_block=2)
    cfg = TwinConfig.seed_1606(mode=mode, camera_noise=np.zeros(3), hysteresis=False, **kw)
    r, z0 = cfg.bead.radius, -3e-6
    plant = Twin(cfg, seed=seed, initial_position=(0, 0, z0 + r + 5e-9))
    plant.set_external_force(SurfaceContact.flat(z0, stiffness=math.inf)
                             + ConstantForce([0, 0, -FORCE]))
    z = np.array([plant.step().true_position[2] for _ in range(n + 100)])
    return z[100:] - (z0 + r), BOLTZMANN * cfg.temperature / FORCE


def _check(g, ell, rel):
    assert g.min() >= 0.0                               # never inside the wall
    assert g.mean() == pytest.approx(ell, rel=rel)
    assert g.std() == pytest.approx(ell, rel=rel)
    # one-sided: skewness 2 (a two-sided law of the same std, e.g. Laplace, has 0)
    skew = np.mean((g - g.mean()) ** 3) / g.std() ** 3
    assert skew == pytest.approx(2.0, abs=0.3)


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_hard_wall_height_is_exponential(mode):
    """20 000 nearly independent frames (lag-1 correlation ≈ 0.03): standard errors
    0.7 % (mean) and 1 % (std); 4 % tolerance here, the 1 % test is the slow one."""
    g, ell = _gaps(mode, 20_000, seed=31)
    _check(g, ell, rel=0.04)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["fast", "full"])
def test_hard_wall_height_within_one_percent(mode):
    """200 000 frames: standard errors 0.22 % (mean) and 0.32 % (std)."""
    g, ell = _gaps(mode, 200_000, seed=32)
    _check(g, ell, rel=0.01)


def test_hard_wall_spec():
    wall = SurfaceContact.flat(0.0, stiffness=math.inf, radius=1e-6)
    assert np.all(wall(0.0, np.array([0.0, 0.0, 0.5e-6])) == 0.0)   # a constraint, no force
    with pytest.raises(ValueError, match="stiffness"):
        SurfaceContact.flat(0.0, stiffness=-math.inf)
