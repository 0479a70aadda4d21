"""The twin for any pole count: an octupole trapped under the loop, the nominal
(singular) flux matrix as truth, sizes that follow n."""

import numpy as np
import pytest

from magprobe.actuator import Actuator
from magprobe.allocation import OptimalAllocator
from magprobe.bead import Bead
from magprobe.calibration.psd import closed_loop_variance
from magprobe.control.controllers import PController, stability_limit
from magprobe.control.loop import run_loop
from magprobe.force import ForceModel
from magprobe.twin import HysteresisParams, Twin, TwinConfig
from magprobe.twin.plant import flux_to_current

P0 = np.array([1.5e-6, -1.0e-6, 0.8e-6])     # m {m}, start away from the set-point


@pytest.mark.parametrize("mode", ["fast", "full"])
def test_octupole_twin_traps_a_bead_under_the_loop(mode):
    """8 poles: the exact allocator on the nominal octupole model pulls the bead from
    1.9 µm away to the centre and holds it there, in both twin modes (hysteresis on in
    full mode), with the Brownian spread of a delayed P loop (Eq. 3.8 integrated)."""
    act = Actuator.octupole()
    cfg = TwinConfig.seed_1606(mode=mode, actuator=act, hysteresis=mode == "full")
    plant = Twin(cfg, seed=5, initial_position=P0)
    assert plant.n_poles == 8 and plant.measure().hall_voltages.shape == (8,)
    model = ForceModel(act, Bead.m450(), magnetization="linear", frame="measurement")
    delay = plant.effective_loop_delay()
    kp = 0.3 * stability_limit(cfg.true_drag, delay)
    res = run_loop(plant, PController(kp), OptimalAllocator(model).tracker(), np.zeros(3),
                   0.5, max_input=model.input_limit)
    assert not res.stopped, res.stop_reason
    assert res.currents.shape[1] == 8
    late = res.true_position[res.window(0.15)]
    # without the loop the bead would stay near P0 (no spring): it is at the centre now
    assert np.all(np.abs(late.mean(axis=0)) < 30e-9), late.mean(axis=0)
    theory = np.sqrt(closed_loop_variance(kp, cfg.true_drag, delay, cfg.temperature))
    ratio = late.std(axis=0) / theory            # measured 0.91–1.00 (seed 5)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


def test_flux_to_current_pseudo_inverse_for_the_nominal_matrix():
    """Nominal K_I = E − 11ᵀ/n is singular (common mode → no flux): T_I⁺ is used."""
    for act in (Actuator.hexapole(), Actuator.octupole()):
        t = act.current_to_flux
        n = act.n_poles
        tinv, singular = flux_to_current(t)
        assert singular
        # for this symmetric projector-shaped T_I, T_I⁺ = (E − 11ᵀ/n) / (N_c/ℜ_a)
        np.testing.assert_allclose(tinv, (np.eye(n) - 1.0 / n) / act.mmf_gain, rtol=1e-10)
    tinv, singular = flux_to_current(Actuator.hexapole(flux_matrix="measured").current_to_flux)
    assert not singular


@pytest.mark.parametrize("act", [Actuator.hexapole(), Actuator.octupole()],
                         ids=["hexapole", "octupole"])
def test_nominal_flux_matrix_twin_hall_drive_fast_matches_full(act):
    """With the nominal (singular) K_I as truth, the fast mode's closed-form Hall drive
    (T_I⁺) and the full mode's PI inner loop reach the same zero-sum target flux with
    the same currents (no common mode); a target with a nonzero sum ends at its
    projection onto the fluxes the poles can carry."""
    n = act.n_poles
    rng = np.random.default_rng(3)
    phi = rng.normal(size=n) * 4e-8                    # Wb, well below saturation
    phi -= phi.mean()                                   # reachable: zero total flux
    out = {}
    for mode in ("fast", "full"):
        cfg = TwinConfig.seed_1606(mode=mode, actuator=act, hysteresis=False, hall_noise=0.0,
                                   drag=np.full(3, 1e-3))
        plant = Twin(cfg, seed=1)
        plant.set_drive("hall")
        v = phi / act.hall_gains + cfg.hall_offsets
        plant.apply(v)
        plant.advance(20 * plant.camera_period)
        out[mode] = plant.measure()
    for mode, m in out.items():
        np.testing.assert_allclose(m.truth.flux, phi, rtol=1e-4, atol=1e-12, err_msg=mode)
        assert abs(m.currents.sum()) < 1e-6 * np.abs(m.currents).max(), mode
    np.testing.assert_allclose(out["fast"].currents, out["full"].currents, rtol=1e-3,
                               atol=1e-9)
    # unreachable common mode: the fast twin delivers the projection
    cfg = TwinConfig.seed_1606(mode="fast", actuator=act, hall_noise=0.0)
    plant = Twin(cfg, seed=1)
    plant.set_drive("hall")
    target = phi + 2e-8
    plant.apply(target / act.hall_gains + cfg.hall_offsets)
    plant.advance(20 * plant.camera_period)
    m = plant.measure()
    np.testing.assert_allclose(m.truth.flux, target - target.mean(), rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(m.truth.flux, act.current_to_flux @ m.currents, rtol=1e-9,
                               atol=1e-15)


def test_nominal_flux_matrix_twin_runs_full_with_hysteresis():
    cfg = TwinConfig.seed_1606(mode="full", actuator=Actuator.hexapole())
    plant = Twin(cfg, seed=2)
    u = np.array([0.3, -0.2, 0.1, 0.0, -0.1, 0.2])
    plant.apply(u)
    plant.advance(10 * plant.camera_period)
    m = plant.measure()
    assert np.all(np.isfinite(m.truth.position))
    # hysteresis moves the flux a few % of full scale away from T_I I, not more
    lin = cfg.actuator.current_to_flux @ m.currents
    assert np.max(np.abs(m.truth.flux - lin)) < 0.1 * np.max(np.abs(lin))


def test_sizes_follow_the_pole_count():
    cfg = TwinConfig.seed_1606(mode="fast", actuator=Actuator.octupole())
    assert cfg.n_poles == 8 and cfg.hall_offsets.shape == (8,)
    plant = Twin(cfg, seed=0)
    with pytest.raises(ValueError, match="u"):
        plant.apply(np.zeros(6))
    with pytest.raises(ValueError, match="hall_offsets"):
        TwinConfig(actuator=Actuator.octupole(), hall_offsets=np.zeros(6))
    with pytest.raises(ValueError, match="weight: expected a float or 8 values"):
        TwinConfig(actuator=Actuator.octupole(),
                   hysteresis_params=HysteresisParams(weight=[0.05] * 6))
    kp, ki = plant.hall_gains
    assert kp.shape == ki.shape == (8,)
