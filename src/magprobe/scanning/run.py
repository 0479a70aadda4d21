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
      ~40 % of a commanded vertical push, which no contact-force loop survives — and
      its vertical gain set from three drag-referenced 4 µm/s descents
      (:func:`push_scale`; the tour's fit alone pushed 1.16 × the set contact force);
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


#: Vertical descents of the quick calibration: (top, bottom) z (m) about the tour's
#: centre, descent speed (m/s; γ0·v ≈ 0.16 pN, the contact push), return speed, count.
DESCENTS = ((2e-6, -2e-6), 4e-6, 10e-6, 3)


def _quick_model(cfg, settings, seed):
    """``settings`` with the current-scaled model fitted to a short steered tour, its
    vertical gain then set by drag-referenced descents (:func:`push_scale`)."""
    from ..calibration import fit_force_model
    from ..control import trajectories as tj
    from ..experiments.calibration_studies import TAU, _recording, steer
    from ..experiments.settings import TrapSettings
    from ..force import ForceModel
    tour = tj.tracking_tour(speed=10e-6, diameter=10e-6, layer_spacing=2e-6,
                            small_diameter=6e-6, small_centers=[(0, 0, 0)])
    (top, bottom), v_down, v_up, count = DESCENTS
    pts = [tour.end]
    for _ in range(count):
        pts += [(0.0, 0.0, top), (0.0, 0.0, bottom)]
    speeds = [v_up] + [v_down, v_up] * count
    legs = [tj.Line(a, b, v) for a, b, v in zip(pts[:-1], pts[1:], speeds[:-1], strict=True)]
    path = tj.Sequence([tour, *legs])
    res, t0 = steer(cfg, path, settings, seed=seed, name="scan_calibration")
    fit = fit_force_model([_recording(res, t0)], "current-scaled", drag=settings.drag,
                          delay=settings.delay, tau=TAU)
    start = t0 + tour.duration + legs[0].duration
    windows = [(start + k * (legs[1].duration + legs[2].duration), legs[1].duration)
               for k in range(count)]
    scale = push_scale(res, windows, fit.model, float(np.atleast_1d(settings.drag)[-1]))
    m = fit.model
    gain = m.gain * np.array([1.0, 1.0, scale])
    model = ForceModel(m.actuator, m.bead, m.inputs, m.magnetization, gain=gain, frame=m.frame)
    return TrapSettings(settings.drag, settings.delay, model, settings.hall_model,
                        source="quick calibration (PSD, steered tour, drag-referenced "
                               "descents)")


def push_scale(res, windows, model, drag, skip=0.1) -> float:
    """Vertical force scale of ``model`` from steady descents of a steered run ``res``
    (a :class:`~magprobe.control.loop.LoopResult`) in bulk liquid: in each window
    (start s, length s; the first ``skip`` s dropped) the bead moves at a constant
    velocity v (a line fitted to the measured z), so the magnetic push is the drag γ0 v
    (``drag`` γ0: the PSD fit, N·s/m); returns γ0 v / ⟨F_model,z⟩ over the windows.

    Why: the current-scaled model (linear bead, lower-pole rows × c) does not hold the
    twin's vertical force in both directions (its Langevin bead and shifted poles): the
    tour's fit, dominated by the lateral circles, gave the downward push 1.16 × the
    model's and the upward 1.06 ×; the scan presses down at about this force level.
    """
    num, den = 0.0, 0.0
    for a, length in windows:
        w = (res.t >= a + skip) & (res.t <= a + length)
        if np.count_nonzero(w) < 20:
            raise ValueError(f"windows: expected a descent of at least 20 samples, got "
                             f"{np.count_nonzero(w)} in [{a}, {a + length}] s")
        t, z = res.t[w], res.position[w, 2]
        ok = np.isfinite(z)
        v = np.polyfit(t[ok], z[ok], 1)[0]
        f = np.asarray(model.force(res.position[w], res.currents[w]), dtype=float)[..., 2]
        num += drag * v * np.count_nonzero(w)
        den += float(np.nansum(f))
    scale = num / den
    if not 0.5 < scale < 2.0:
        raise ValueError(f"push_scale: the descents give a vertical force scale {scale:.3g}, "
                         f"expected within 0.5..2 (a failed descent?)")
    return float(scale)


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
    Measured with wall drag (20/50/100 nm steps, 6 × 6, seed 5, quick calibration,
    0.15 pN): full dwell 3.8 nm RMSE, step errors 0.7/−2.8/−1.5 nm, 1.75 s per pixel;
    ``quick`` 7.5 nm, −0.8/−3.2/2.0 nm, 1.0 s per pixel (the lower-edge heights read
    36 nm at 0.55 s and 14 nm at 2.7 s per pixel).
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
