"""One complete scan on the twin (the ``magprobe scan`` command and the pipeline stage)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._validation import as_int, as_positive

STEP_HEIGHTS = (20e-9, 50e-9, 100e-9)
BASE = -3.5e-6          # surface base height in {m}, m (the bead starts at z = 0)


def probe_settings(calibration="quick", config=None, seed=0):
    """The probe's drag, loop delay and current model (a
    :class:`~magprobe.experiments.settings.TrapSettings`), never the twin's truth:

    * a :class:`~magprobe.experiments.settings.TrapSettings` (e.g. the pipeline's
      ``ctx.settings(rate)``): used as it is;
    * ``"quick"``: a quick calibration made from the twin's data: drag per axis and
      loop delay from the PSD of 5 s of a bead trapped at a low K_p under nominal priors
      (:func:`magprobe.experiments.calibration_studies.psd_settings`), then the
      ``current-scaled`` force model fitted to a short steered tour (10 µm xy circles in
      three planes and 6 µm yz/xz circles at 10 µm/s,
      :func:`magprobe.calibration.fit_force_model`) — the nominal model delivers only
      ~40 % of a commanded vertical push, which no contact-force loop survives;
    * ``"psd"``: the PSD part only (nominal force model);
    * ``"nominal"``: nominal priors (Stokes drag of the stated fluid, the tracker's
      documented delay, the nominal hexapole model);
    * a path: a calibration file (``magprobe calibrate`` or the ``calibration`` stage).
    """
    from ..experiments.settings import TrapSettings
    from .probe import probe_config
    if isinstance(calibration, TrapSettings):
        return calibration
    cfg = probe_config(config) if config is None else config
    if calibration == "nominal":
        return TrapSettings.nominal(cfg.camera_rate, fluid=cfg.fluid.medium)
    if calibration in ("psd", "quick"):
        from ..experiments.calibration_studies import psd_settings
        st = psd_settings(cfg, seed=seed, duration=5.0)[0]
        return st if calibration == "psd" else _quick_model(cfg, st, seed + 1)
    from ..calibration import Calibration
    return TrapSettings.from_calibration(Calibration.load(Path(calibration)))


def _quick_model(cfg, settings, seed):
    """``settings`` with the current-scaled model fitted to a short steered tour."""
    from ..calibration import fit_force_model
    from ..control import trajectories as tj
    from ..experiments.calibration_studies import TAU, _recording, steer
    from ..experiments.settings import TrapSettings
    path = tj.tracking_tour(speed=10e-6, diameter=10e-6, layer_spacing=2e-6,
                            small_diameter=6e-6, small_centers=[(0, 0, 0)])
    res, t0 = steer(cfg, path, settings, seed=seed, name="scan_calibration")
    fit = fit_force_model([_recording(res, t0)], "current-scaled", drag=settings.drag,
                          delay=settings.delay, tau=TAU)
    return TrapSettings(settings.drag, settings.delay, fit.model, settings.hall_model,
                        source="quick calibration (PSD, steered tour)")


def scan_twin(surface="steps", pixels=12, force_pN=0.15, quick=False, seed=0,
              extent=8e-6, adaptive=False, calibration="quick", wall=False):
    """Approach, touchdown and a raster (or adaptive) scan of ``surface`` on the fast
    twin (hard wall) with the probe settings of :func:`probe_settings`
    (``calibration``).  ``wall``: the twin's near-wall drag (Faxén/Brenner with the Itô
    drift); off by default because the gap then relaxes in about r γ0/F ≈ 0.6 s at
    0.15 pN, longer than these dwells (measured, 20/50/100 nm steps, seed 5, the
    calibration stage's settings: 8 × 8 at 0.15 s settle + 0.4 s dwell, height RMSE
    36 nm and step errors 9/9/49 nm, against 0.4 nm and ≤ 0.1 nm without it; 6 × 6 at
    0.8 s + 1.5 s, 2.7 s per pixel: 14 nm, step errors 2.2/−0.2/−7.7 nm).
    Returns (ScanResult, Touchdown, metrics dict)."""
    from ..twin.surfaces import Surface, surface_by_name
    from .probe import probe_config, twin_probe
    from .raster import adaptive_scan, raster_scan, step_heights
    pixels = as_int(pixels, "pixels", minimum=2)
    f = as_positive(force_pN, "force_pN") * 1e-12
    if surface == "steps":
        surf = Surface.steps(extent, heights=STEP_HEIGHTS, base=BASE)
    else:
        surf = surface_by_name(surface, extent, base=BASE)
    cfg = probe_config(wall=wall)
    settings = probe_settings(calibration, cfg, seed=seed + 1)
    probe, _ = twin_probe(surf, settings=settings, config=cfg, seed=seed, wall=wall)
    probe.setpoint[:2] = (-extent / 2, -extent / 2)
    probe.run(0.3)
    td = probe.approach(speed=1e-6, force_set=f, dwell=0.5)
    dwell, settle = (0.3, 0.15) if quick else (0.6, 0.3)
    fn = adaptive_scan if adaptive else raster_scan
    sc = fn(probe, pixels=pixels, extent=extent, force_set=f, dwell=dwell, settle=settle,
            speed=4e-6, surface=surf)
    d = sc.to_dict()
    metrics = {"scan.height_rmse_nm": round(d["height_rmse"] * 1e9, 2),
               "scan.mean_force_pN": round(d["mean_force"] * 1e12, 4),
               "scan.true_mean_force_pN": round(float(np.nanmean(sc.true_force)) * 1e12, 4),
               "scan.force_std_pN": round(d["force_std"] * 1e12, 4),
               "scan.seconds_per_pixel": round(d["seconds_per_pixel"], 3),
               "scan.touchdown_height_nm": round(td.height * 1e9, 1),
               "scan.touchdown_stderr_nm": round(td.stderr * 1e9, 1),
               "scan.settings": settings.source}
    if surface == "steps":
        err = step_heights(sc, STEP_HEIGHTS) - np.array(STEP_HEIGHTS)
        metrics["scan.step_height_error_nm"] = np.round(err * 1e9, 1).tolist()
    return sc, td, metrics


def write_outputs(out, scan, metrics) -> Path:
    """height.gsf, scan.h5, metrics.json into ``out``."""
    from .output import write_gsf, write_scan_h5
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    e = scan.x[-1] - scan.x[0]
    write_gsf(out / "height.gsf", scan.height, e, e, title="magprobe bead scan")
    write_scan_h5(out / "scan.h5", scan)
    from ..results import write_text_atomic
    write_text_atomic(out / "metrics.json", json.dumps(metrics, indent=2))
    return out
