"""A short, fixed twin scenario whose measurements are stored as a golden file.

``python tests/twin/twin_golden_scenario.py`` (with ``src`` on the path) rewrites
``data/twin_golden.npz``; the stored file was made with the twin of main at commit
b042ba2, before the twin was split into a named layout, kernels, streams and a
wrapper.  It was regenerated once on purpose (issue 12, item 7), when the bead's
Langevin slopes became the values the dissertation prints (227.8 -> 227.8125 1/T
nominal, 244.2 -> 244.234 1/T recalibrated): only the bead-dependent fields moved
(position and true_position by <= 7.1e-5, true_force by <= 1.4e-4 of their largest
value); t, frame_index, flags, hall_voltages, currents, emf and true_flux stayed
byte-identical.  It was regenerated a second time on purpose (2026-12-22, after commit 9191d34):
in current drive the Hall noise is now drawn only for the ADC sample that is read
(counter-based, :func:`magprobe.twin.streams.hall_normals`) instead of one pre-drawn
row per inner step, and Hall drive's table no longer advances during current drive.
Measured before regenerating: with ``hall_noise = 0`` (thermal and camera noise on,
and again with all noise off) all 8 cases gave the same bytes in every field on the
old and new twin; with the noise on, the current-drive rows differ only in
hall_voltages, and the Hall-drive rows (whose set-point is 1.1 × a noisy reading) in
every field.  ``test_twin_golden.py`` replays the same scenario and requires the same
bytes.  Only the public Twin API is used, so the scenario runs on both versions.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from magprobe.actuator import Actuator
from magprobe.twin import DragSteps, SpringForce, StepForce, SurfaceContact, Twin, TwinConfig
from magprobe.twin.magnetics import HysteresisParams

GOLDEN = Path(__file__).with_name("data") / "twin_golden.npz"
FIELDS = ("t", "frame_index", "flags", "position", "hall_voltages", "currents", "emf",
          "true_position", "true_flux", "true_force")
U = np.array([0.12, -0.05, 0.08, -0.02, 0.06, -0.14])      # A


def cases():
    """(name, config, faults) for both presets, fast and full (hysteresis on)."""
    out = []
    for preset in ("seed_1606", "seed_200"):
        for mode in ("fast", "full"):
            for faults in (False, True):
                kw = {"mode": mode, "hysteresis": mode == "full"}
                if faults:
                    kw.update(frame_drop_probability=0.05, dac_bits=12)
                cfg = getattr(TwinConfig, preset)(**kw)
                # the golden file predates the seed's true Hall gains (d_H = 5.99e-8,
                # issue 10): pin the nominal gains it was made with
                cfg = cfg.replace(actuator=cfg.actuator.replace(
                    hall_gains=Actuator.hexapole().hall_gains))
                if mode == "full":
                    # ... and the ideal degauss it was made with (the default became
                    # the seed-like incomplete one, degauss_residual = 1)
                    cfg = cfg.replace(hysteresis_params=HysteresisParams(
                        degauss_residual=0.0))
                out.append((f"{preset}_{mode}{'_faults' if faults else ''}", cfg, faults))
    return out


def _record(m, rows):
    rows["t"].append(m.t)
    rows["frame_index"].append(m.frame_index)
    rows["flags"].append(int(m.flags))
    for name in FIELDS[3:7]:
        rows[name].append(np.array(getattr(m, name), dtype=float))
    for name in FIELDS[7:]:
        rows[name].append(np.array(getattr(m.truth, name[5:]), dtype=float))


def run_case(cfg, faults, seed=11) -> dict[str, np.ndarray]:
    """Current drive, Hall drive, a safety stop and (full mode) a short degauss."""
    plant = Twin(cfg, seed=seed, initial_position=(0.5e-6, -0.3e-6, 0.2e-6))
    force = SpringForce(2e-6)
    if faults:
        force = force + StepForce([0.3e-12, 0.0, -0.2e-12], 0.01) \
            + SurfaceContact.flat(-2.0e-6, stiffness=1e-5)
        base = cfg.true_drag
        plant.set_drag_schedule(DragSteps.every(0.012, [base, 1.5 * base, base]))
    plant.set_external_force(force)
    rows = {name: [] for name in FIELDS}
    for k in range(40):
        plant.apply(U * (1.0 + 0.3 * np.sin(k / 5.0)))
        _record(plant.measure(), rows)
        if k % 2:
            plant.advance(plant.camera_period)
        else:
            plant.step()
    plant.set_drive("hall")
    target = plant.measure().hall_voltages * 1.1
    for _ in range(30):
        plant.apply(target)
        _record(plant.step(), rows)
    plant.zero_currents()
    for _ in range(5):
        _record(plant.step(), rows)
    if cfg.mode == "full":
        plant.degauss(cycles=2, frequency=500.0)
        for _ in range(5):
            _record(plant.step(), rows)
    return {name: np.array(v) for name, v in rows.items()}


def main() -> int:
    data = {}
    for name, cfg, faults in cases():
        for field, arr in run_case(cfg, faults).items():
            data[f"{name}/{field}"] = arr
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, **data)
    print(f"wrote {GOLDEN} ({len(data)} arrays)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
