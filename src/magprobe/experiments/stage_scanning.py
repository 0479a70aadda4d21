"""The ``scanning`` stage of ``magprobe run``: the bead as a force-clamped scanning probe."""

from __future__ import annotations


def scan_settings(base, seed):
    """The calibration stage's settings ``base`` (loop delay, force models) with the
    drag of a 5 s PSD of the bead in the scan's liquid: the gap is read from the
    diffusion relative to that bulk drag, and the calibration stage's twin (the seed's
    drags, measured near its surface) is not the scan's bulk (truth-blind: data only)."""
    from ..scanning.probe import probe_config
    from .calibration_studies import psd_settings
    from .settings import TrapSettings
    psd = psd_settings(probe_config(wall=True), seed=seed, duration=5.0)[0]
    return TrapSettings(psd.drag, base.delay, base.current_model, base.hall_model,
                        source=f"{base.source}; drag from a PSD in the scan's liquid")


def stage_scanning(ctx):
    """Touchdown and a raster scan of 20/50/100 nm steps on the fast twin with the
    near-wall drag at 0.14 pN (the optical probe's contact force)."""
    from ..scanning.run import scan_twin
    from .pipeline import _m
    pixels = 6 if ctx.quick else 12
    settings = scan_settings(ctx.settings(1606), ctx.seed + 42)
    sc, td, raw = scan_twin("steps", pixels=pixels, force_pN=0.14, quick=ctx.quick,
                            seed=ctx.seed + 41, calibration=settings)
    source = raw.pop("scan.settings")
    notes = {
        "scan.height_rmse_nm": ("nm", "rms of measured − truth after the mean offset; goal "
                                "≤ 10 nm; optical probe (Phillips et al. 2012) ~11 nm"),
        "scan.mean_force_pN": ("pN", "mean estimated contact force F̂_z; goal ≤ 0.15 pN; "
                               "optical probe ~0.14 pN"),
        "scan.true_mean_force_pN": ("pN", "truth: mean −F_MT,z (balances the contact)"),
        "scan.force_std_pN": ("pN", "std over pixels of the per-pixel mean F̂_z"),
        "scan.seconds_per_pixel": ("s", "instrument (simulated) time per pixel"),
        "scan.touchdown_height_nm": ("nm", "surface under the bead at touchdown; true "
                                     "−3500 nm"),
        "scan.touchdown_stderr_nm": ("nm", "standard error (block spread)"),
        "scan.relaxation_time_s": ("s", "the gap's relaxation time r·γ0/F (calibrated γ0) "
                                   "that sets the settle and dwell per pixel"),
        "scan.wall_drag": ("", "near-wall drag in the twin (the realistic condition)"),
        "scan.step_height_error_nm": ("nm", "terrace height − truth (20, 50, 100 nm); goal "
                                      "within 5 nm"),
    }
    metrics = {k: _m(v, notes[k][0], note=notes[k][1]) for k, v in raw.items()}
    text = (f"{td.report()}. {sc.report()}. The bead (radius 2.25 µm) is pressed on the "
            "sample by an integral force loop around a soft vertical position loop, "
            "using the joint Kalman estimate of the external force; the twin's drag grows "
            "near the sample (Faxén/Brenner), and each pixel's height is the mean bead "
            "height minus the radius and the mean gap, read from the wall-slowed vertical "
            "diffusion (the MSD slope through Brenner's law), over a dwell set from the "
            "gap's relaxation time r·γ0/F. The probe's drag, loop delay and force "
            f"model: {source} (delay and force model from the calibration stage's files, the "
            "bulk drag from a PSD in the scan's liquid); truth scores only.")
    return metrics, {"title": "Scanning probe: force-clamped topography",
                     "figures": [(sc.plot(), "Truth, measured height, error and contact "
                                             "force of the step sample")],
                     "text": text}
