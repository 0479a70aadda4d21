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


#: Settle and dwell per pixel in units of the gap's relaxation time r·γ0/F
#: (:meth:`ScanProbe.relaxation_time`): full and ``quick`` scans.
DWELL_TAUS = {"full": (0.5, 1.5), "quick": (0.25, 0.5)}


def scan_twin(surface="steps", pixels=12, force_pN=0.15, quick=False, seed=0,
              extent=8e-6, adaptive=False, calibration="quick", wall=True):
    """Approach, touchdown and a raster (or adaptive) scan of ``surface`` on the fast
    twin (hard wall) with the probe settings of :func:`probe_settings`
    (``calibration``).

    ``wall`` (default, the realistic condition): the twin's near-wall drag
    (Faxén/Brenner with the Itô drift); the probe reads each pixel's gap from the
    wall-slowed vertical diffusion (``contact_height(method="diffusion")``), and the
    settle and dwell per pixel are :data:`DWELL_TAUS` × the gap's relaxation time
    r·γ0/F (γ0 the calibrated drag; ≈ 0.6 s at 0.15 pN).  ``wall=False``: the
    idealised twin without near-wall hydrodynamics, read from the lower edge of the
    height distribution (``method="edge"``) at the same settle and dwell.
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
    tau = probe.relaxation_time(f)
    settle, dwell = (tau * k for k in DWELL_TAUS["quick" if quick else "full"])
    td = probe.approach(speed=1e-6, force_set=f, dwell=max(0.5, 2 * dwell))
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
               "scan.relaxation_time_s": round(tau, 3),
               "scan.wall_drag": bool(wall),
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
