"""The adaptive (gradient) scan against the raster on a stub probe whose heights are the
known surface plus the contact physics (an exponential thermal gap of mean k_BT/F and
Gaussian camera noise): the scan logic alone, fast and seeded (pixel heights by the
Boltzmann estimate ⟨z⟩ − r − k_BT/F, exact for the stub; the twin scans read the gap
from the wall-slowed diffusion, or the lower edge without wall drag)."""

import numpy as np

from magprobe.constants import BOLTZMANN, ROOM_TEMPERATURE
from magprobe.scanning import adaptive_scan, raster_scan, step_heights
from magprobe.scanning.probe import Samples, contact_height
from magprobe.twin.surfaces import Surface

RADIUS = 2.25e-6
HEIGHTS = (20e-9, 50e-9, 100e-9)


class StubProbe:
    """Clamped bead on ``surface``: z = H(x, y) + r + Exp(k_BT/F) + N(0, noise²)."""

    def __init__(self, surface, seed=0, rate=400.0, noise=2e-9):
        self.surface, self.dt, self.noise = surface, 1.0 / rate, noise
        self.rng = np.random.default_rng(seed)
        self.setpoint = np.zeros(3)
        self.position = np.zeros(3)
        self.temperature, self.kz, self.t = ROOM_TEMPERATURE, 1e-12, 0.0   # no z spring
        self.visits = []

    def run(self, duration, force_set=None, move_to=None, speed=None):
        n = int(round(duration / self.dt))
        if move_to is not None:
            self.setpoint[:2] = move_to
        x, y = self.setpoint[:2]
        f = 0.15e-12 if force_set is None else force_set
        gap = self.rng.exponential(BOLTZMANN * self.temperature / f, n)
        z = self.surface.height(x, y) + RADIUS + gap + self.rng.normal(0, self.noise, n)
        pos = np.column_stack([np.full(n, x), np.full(n, y), z])
        force = np.column_stack([np.zeros((n, 2)), f + self.rng.normal(0, 0.02e-12, n)])
        t = self.t + self.dt * np.arange(1, n + 1)
        self.t, self.position = t[-1], pos[-1]
        if move_to is None:
            self.visits.append((x, y))
        return Samples(t, pos, np.tile(self.setpoint, (n, 1)), force, pos, force)

    def height(self, samples, radius, method=None):
        return contact_height(samples.position[:, 2], samples.force[:, 2], radius,
                              self.temperature, self.kz, method=method or "boltzmann")


def _scan(fn, **kw):
    surf = Surface.steps(8e-6, heights=HEIGHTS, base=-3.5e-6)
    probe = StubProbe(surf, seed=4)
    sc = fn(probe, pixels=11, extent=8e-6, dwell=0.2, settle=0.05, speed=4e-6,
            surface=surf, height_method="boltzmann", **kw)
    return sc, probe


def test_adaptive_scan_samples_the_step_edges_and_matches_the_raster():
    ras, _ = _scan(raster_scan)
    ada, probe = _scan(adaptive_scan, threshold=10e-9)
    assert ras.measured.all()
    frac = ada.measured.mean()
    assert 0.3 < frac < 0.65                  # fewer pixels than the raster
    # denser where the surface changes: columns beside an edge vs terrace interiors
    x = ada.x
    edges = -4e-6 + 2e-6 * np.arange(1, 4)
    near = np.min(np.abs(x[:, None] - edges[None, :]), axis=1) < (x[1] - x[0])
    col = ada.measured.mean(axis=0)
    assert col[near].mean() > 1.5 * col[~near].mean()
    assert len(probe.visits) == int(ada.measured.sum())
    # the step map: heights as well as the raster's, full-map RMSE close to it
    e_r = step_heights(ras, HEIGHTS) - np.array(HEIGHTS)
    e_a = step_heights(ada, HEIGHTS) - np.array(HEIGHTS)
    assert np.max(np.abs(e_a)) < 5e-9 and np.max(np.abs(e_r)) < 5e-9
    assert ada.height_rmse() < 1.5 * ras.height_rmse() + 2e-9
    # filled pixels: never averaged across an edge, uncertainty at least a measured one's
    assert np.all(ada.uncertainty[~ada.measured] >= np.min(ada.uncertainty[ada.measured]))
    assert np.max(np.abs(ada.height - ada.truth)[~ada.measured]) < 8e-9
    # longer moves between the scattered pixels, but less instrument time in all
    # (measured: 0.66 vs 0.46 s per measured pixel, 46 vs 56 s)
    assert np.sum(ada.time) < 0.9 * np.sum(ras.time)


def test_adaptive_scan_on_a_flat_sample_stays_coarse():
    surf = Surface.flat(8e-6, base=-3.5e-6)
    probe = StubProbe(surf, seed=5)
    sc = adaptive_scan(probe, pixels=9, extent=8e-6, dwell=0.2, settle=0.05,
                       threshold=15e-9, surface=surf, height_method="boltzmann")
    assert sc.measured.sum() == 25          # the 5 × 5 coarse grid only
    assert sc.height_rmse() < 5e-9
