import numpy as np
import pytest

from magprobe.scanning import raster_scan, step_heights, twin_probe
from magprobe.scanning.probe import mean_gap, probe_config
from magprobe.scanning.run import probe_settings
from magprobe.twin.surfaces import Surface

BASE = -3.5e-6


@pytest.fixture(scope="module")
def settings():
    """Truth-blind probe settings: the quick calibration made from the data of the
    twin with the Stokes (bulk) drag that the near-wall factors multiply (the default,
    realistic condition); the idealised runs without wall drag use them too."""
    return probe_settings("quick", probe_config(wall=True), seed=11)


def touch(settings, wall):
    surf = Surface.flat(10e-6, base=BASE)
    probe, _ = twin_probe(surf, settings=settings, seed=3, wall=wall)
    probe.run(0.2)
    td = probe.approach(speed=1e-6, force_set=0.15e-12, dwell=1.5)
    return probe, td


@pytest.fixture(scope="module")
def touched(settings):
    return touch(settings, True)


@pytest.mark.slow
@pytest.mark.parametrize("wall", [True, False])
def test_touchdown_flat_within_uncertainty(settings, touched, wall):
    """Both conditions: near-wall drag (height from the wall-slowed diffusion) and the
    idealised wall (lower edge of the heights, corrected for the exposure blur, which
    lifted it by 1.3 nm against a 0.09 nm statistical error before)."""
    _, td = touched if wall else touch(settings, False)
    assert 0 < td.stderr < 10e-9
    assert abs(td.height - BASE) < 3 * td.stderr, td.report()
    assert td.mean_force == pytest.approx(0.15e-12, rel=0.2)


@pytest.mark.slow
def test_force_clamp_holds_and_steps(touched):
    probe, _ = touched
    fc = probe.force_clamp(0.15e-12, 2.8, step_to=0.3e-12, step_time=0.6)
    mean, std, true = fc.statistics(start=1.0)
    # the set force within the estimate's noise (standard error of the mean of a
    # 4.4 Hz-bandwidth estimate over 1.2 s is about std/4)
    assert abs(mean - 0.3e-12) < std
    # the true push: the bound that the twin's own model met (2 std + 0.03 pN); the
    # quick calibration's vertical gain now comes from drag-referenced descents (before:
    # the tour's fit alone pushed 0.369 pN when 0.3 pN was set, 1.23 ×)
    assert abs(true - 0.3e-12) < 2 * std + 0.03e-12, (true, std)
    s = fc.samples
    before = s.force[(s.t > s.t[0] + 0.2) & (s.t < fc.step_time), 2]
    assert abs(before.mean() - 0.15e-12) < before.std()


def test_mean_gap_limits():
    kt = 1.380649e-23 * 295
    assert mean_gap(0.2e-12, 0.0, 295) == pytest.approx(kt / 0.2e-12)
    # a stiffer push leaves a smaller gap; very stiff: a half-Gaussian, √(2kT/πk)
    assert mean_gap(0.2e-12, 1e-6, 295) < kt / 0.2e-12
    k = 1e-3
    assert mean_gap(np.sqrt(2 * kt * k / np.pi), k, 295) == pytest.approx(
        np.sqrt(2 * kt / (np.pi * k)), rel=1e-3)


def test_bad_scan_options():
    probe, _ = twin_probe(Surface.flat(10e-6, base=BASE), seed=0)
    with pytest.raises(ValueError, match="force_set"):
        probe.force_clamp(10e-12, 0.1)
    with pytest.raises(ValueError, match="pixels"):
        raster_scan(probe, pixels=1)
    with pytest.raises(ValueError, match="extent"):
        raster_scan(probe, pixels=4, extent=-1.0)
    with pytest.raises(ValueError, match="dwell"):
        raster_scan(probe, pixels=4, dwell=0.0)


@pytest.mark.slow
def test_scan_recovers_step_heights_with_wall_drag(settings):
    """The default condition: a 6 × 6 raster of 20/50/100 nm steps with the near-wall
    drag, settle and dwell from the gap's relaxation time (as scan_twin), truth-blind
    (the lower-edge heights at 2.7 s per pixel read 14 nm RMSE, steps 2.2/−0.2/−7.7 nm)."""
    from magprobe.scanning.run import DWELL_TAUS
    heights = (20e-9, 50e-9, 100e-9)
    surf = Surface.steps(8e-6, heights=heights, base=BASE)
    probe, _ = twin_probe(surf, settings=settings, seed=5)
    probe.setpoint[:2] = (-4e-6, -4e-6)
    probe.run(0.2)
    probe.approach(speed=1e-6, force_set=0.15e-12, dwell=0.5)
    tau = probe.relaxation_time(0.15e-12)
    assert 0.4 < tau < 0.9                              # r γ0/F ≈ 0.6 s
    settle, dwell = (k * tau for k in DWELL_TAUS["full"])
    sc = raster_scan(probe, pixels=6, extent=8e-6, dwell=dwell, settle=settle, speed=4e-6,
                     surface=surf)
    err = step_heights(sc, heights) - np.array(heights)
    assert np.all(np.abs(err) < 5e-9), err              # the goal
    assert sc.height_rmse() < 10e-9, sc.report()        # edge pixels included
    assert np.nanmean(sc.force) < 0.16e-12
    assert np.mean(sc.measured) > 0.9


@pytest.mark.slow
def test_scan_recovers_step_heights(settings):
    """The idealised wall (no near-wall drag): the 8 × 8 raster of 20/50/100 nm steps,
    truth-blind (the sticky penalty contact of before read 5/14/22 nm step errors and
    9–28 nm edge pixels)."""
    heights = (20e-9, 50e-9, 100e-9)
    surf = Surface.steps(8e-6, heights=heights, base=BASE)
    probe, _ = twin_probe(surf, settings=settings, seed=5, wall=False)
    probe.setpoint[:2] = (-4e-6, -4e-6)
    probe.run(0.2)
    probe.approach(speed=1e-6, force_set=0.15e-12, dwell=0.5)
    sc = raster_scan(probe, pixels=8, extent=8e-6, dwell=0.4, settle=0.15, speed=4e-6,
                     surface=surf)
    err = step_heights(sc, heights) - np.array(heights)
    assert np.all(np.abs(err) < 5e-9), err              # the goal
    assert sc.height_rmse() < 10e-9, sc.report()        # edge pixels included
    assert np.nanmean(sc.force) < 0.16e-12
    assert np.mean(sc.measured) > 0.9
