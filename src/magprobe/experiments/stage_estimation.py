"""The ``estimation`` stage of ``magprobe run``: the seed's Chapter 5 studies on the twin."""

from __future__ import annotations

import numpy as np


def _r(a, nd=4):
    return np.round(np.asarray(a, dtype=float), nd).tolist()


def stage_estimation(ctx):
    """Joint Kalman force/drag estimation: bandwidths, errors, thermal limit, NIS."""
    from ..estimation import studies as st
    from .pipeline import _m
    quick = ctx.quick
    fast = ctx.twin(1606).replace(mode="fast")
    # truth-blind: the calibration stage's drag, delay and force models; the tracking
    # noise of a stuck bead; in glycerol the drag re-measured by a PSD fit
    cal = ctx.settings(1606)
    noise = st.tracking_noise(fast, seed=ctx.seed + 36)
    gly_cfg = fast.replace(drag=np.full(3, st.GLYCEROL_DRAG))
    cal_gly = st.liquid_settings(gly_cfg, cal, seed=ctx.seed + 37,
                                 duration=5.0 if quick else 10.0)
    noise_gly0 = st.tracking_noise(gly_cfg.replace(camera_noise=np.zeros(3)),
                                   seed=ctx.seed + 38)
    # quick: shorter runs than the seed's (steps at 3 s, drag steps every 1.5 s)
    dur, t_step = (6.0, 3.0) if quick else (20.0, 10.0)
    period = 1.5 if quick else 10.0
    fd = st.force_drag_step_study(fast, settings=cal, tracking_noise_m=noise, duration=dur,
                                  step_time=t_step, seed=ctx.seed + 31)
    water = st.drag_step_study(fast, settings=cal, tracking_noise_m=noise, liquid="water",
                               period=period, seed=ctx.seed + 32)
    gly = st.drag_step_study(fast, settings=cal_gly, tracking_noise_m=noise,
                             liquid="glycerol", period=period, seed=ctx.seed + 33)
    gly0 = st.drag_step_study(fast, settings=cal_gly, tracking_noise_m=noise_gly0,
                              liquid="glycerol", period=period, noise=0.0,
                              seed=ctx.seed + 34)
    hc = st.hall_vs_current_study(ctx.twin(1606), settings=cal,
                                  tracking_noise_m=st.tracking_noise(ctx.twin(1606),
                                                                     seed=ctx.seed + 39),
                                  duration=3.0 if quick else 8.0,
                                  settle=1.0 if quick else 2.0, seed=ctx.seed + 35)
    ad = fd.adaptive

    def mean_rel(study, k):
        return _r(np.mean(study.relative[k], axis=0), 3)

    # windows whose Kalman γ̂ made the closed-loop bias simulation fail (NaN there)
    failures = {name: study.bias_failures for name, study in
                (("force_step", fd), ("water", water), ("glycerol", gly),
                 ("glycerol_no_noise", gly0)) if study.bias_failures}
    metrics = {
        "estimation.drag_bias_failures": _m(
            int(sum(len(v) for v in failures.values())), "windows",
            note="closed-loop bias not predicted (NaN) for these windows: "
                 + ("; ".join(f"{k} {f['window']}: {f['error']}" for k, v in failures.items()
                              for f in v) if failures else "none")),
        "estimation.drag_rel_error": _m(_r(fd.drag_rel_error, 4), "",
                                        note="Kalman γ̂/γ − 1 per axis, ≥ 3 s after the "
                                             "drag step (calibrated current model, "
                                             "saturating bead)"),
        "estimation.drag_bias_predicted": _m(_r(fd.drag_bias_predicted, 4), "",
                                             note="closed-loop bias of γ̂ expected for this "
                                                  "trap (simulated, no model error): the "
                                                  "cause, see estimation.joint"),
        "estimation.drag_rel_error_corrected": _m(_r(fd.drag_rel_error_corrected, 4), "",
                                                  note="γ̂/(1 + predicted bias)/γ − 1"),
        "estimation.force_step_error_pN": _m(_r(fd.force_step_error * 1e12), "pN",
                                             note="mean F̂_E − 1 pN per axis, ≥ 1 s after "
                                                  "the step; seed: free-moving F̂_E < 0.2 pN"),
        "estimation.force_bandwidth_Hz": _m(round(fd.force_bandwidth, 3), "Hz",
                                            seed=st.SEED_FORCE_BANDWIDTH,
                                            stderr=round(fd.bandwidth_stderr[0], 3),
                                            note="first-order fit of the axis-mean step "
                                                 "response"),
        "estimation.drag_bandwidth_Hz": _m(round(water.bandwidth, 3), "Hz",
                                           seed=st.SEED_DRAG_BANDWIDTH,
                                           stderr=round(water.bandwidth_stderr, 3),
                                           note="first-order fit of the axis-mean γ̂/γ "
                                                "after the first 2× drag step in water"),
        "estimation.noise_to_thermal_limit": _m(_r(fd.noise_to_thermal_limit, 3), "",
                                                note="std of F̂_E before the step over "
                                                     "√(4k_BTγB), B the force bandwidth; "
                                                     "goal ≤ 1.5"),
        "estimation.nis_in_band_fraction": _m(_r(fd.nis_in_band_fraction, 3), "",
                                              note="100-sample blocks whose mean NIS is "
                                                   "in its 95 % χ² band (0.95 if "
                                                   "consistent)"),
        "estimation.nis_in_band_fraction_steady": _m(
            _r(fd.nis_steady, 3), "", note="the same before the steps (stationary); 0.93 "
                                           "on simulated data without modelling error"),
        "estimation.innovation_lag1": _m(_r(fd.innovation_lag1, 3), "",
                                         note="lag-1 autocorrelation of the innovations "
                                              "before the step: 0 for a consistent filter; "
                                              "full-frame exposure averaging alone "
                                              "correlates the thermal increments by 0.25"),
        "estimation.adaptive_bandwidth_gain": _m(round(ad["bandwidth_gain"], 3), "",
                                                 note=f"adaptive q_E (α = {ad['factor']}) "
                                                      "force bandwidth / fixed"),
        "estimation.adaptive_noise_paid": _m(_r(ad["noise_paid"], 3), "",
                                             note="force-noise std adaptive / fixed"),
        "estimation.water_drag_rel": _m({k: mean_rel(water, k) for k in water.relative},
                                        "", note="mean over the drag steps of est/true − 1"),
        "estimation.glycerol_drag_rel": _m({k: mean_rel(gly, k) for k in gly.relative}, "",
                                           note="thermal variance biased low (seed)"),
        "estimation.glycerol_no_noise_drag_rel": _m({k: mean_rel(gly0, k)
                                                     for k in gly0.relative}, "",
                                                    note="zero camera noise: unbiased"),
        "estimation.hall_vs_current_drag_rel": _m({k: _r(v, 3) for k, v in hc.drag_rel.items()},
                                                  "", note="magnetized hysteretic poles, "
                                                           "steered circle; the current "
                                                           "model biases γ (seed)"),
        "estimation.hall_vs_current_force_rms_pN": _m(
            {k: _r(v * 1e12, 3) for k, v in hc.force_rms.items()}, "pN",
            note="rms F̂_E of the free bead (true F_E = 0); seed: < 0.2 pN with the Hall "
                 "model"),
    }
    figures = [
        (fd.plot(), "Simultaneous drag change and 1 pN external-force step (Fig. 5.7), fixed "
                    "and adaptive process noise"),
        (water.plot(), "Drag steps in water: Kalman and thermal-variance drag (Fig. 5.2–5.3)"),
        (gly.plot(), "Drag steps in glycerol: the thermal-variance drag is biased low by the "
                     "camera noise (Fig. 5.4–5.5)"),
        (gly0.plot(), "Glycerol without camera noise: both unbiased (Fig. 5.6)"),
        (hc.plot(), "Hall-based vs current-based model inside the estimator (Fig. 5.10)"),
    ]
    text = ("The joint state–parameter Kalman estimator runs online in the loop as an "
            "observer (state [Δx_E[k], Δx_E[k−1], 1/γ], Joseph form, R from the thermal "
            "step and the tracking noise). It uses only calibrated quantities "
            f"({cal.source}): the force model of the measured currents or Hall voltages, "
            f"the initial drag γ̂ and the delay from τ̂_D = {cal.delay * 1e3:.3f} ms; the "
            "tracking noise of a stuck bead "
            f"({np.round(noise * 1e9, 2).tolist()} nm); in glycerol the drag from a PSD "
            f"fit ({np.round(cal_gly.drag, 9).tolist()} N·s/m). The twin's truth only "
            "scores.")
    return metrics, {"title": "Force sensing: joint Kalman estimator (Ch. 5)",
                     "figures": figures, "text": text}
