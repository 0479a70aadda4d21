"""Figures of the seed's experiments (matplotlib object API, no pyplot state; each
returns a :class:`matplotlib.figure.Figure`, drawn headless)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

AXES = ("x", "y", "z")
COLORS = ("tab:blue", "tab:orange", "tab:green")


def trapping_sweep_figure(sweeps, seed_std_nm=None):
    """Brownian std vs K_p (fraction of the stability limit) per axis and rate (Fig. 3.17)."""
    sweeps = list(sweeps)
    fig = Figure(figsize=(5.2 * len(sweeps), 3.8))
    axs = fig.subplots(1, len(sweeps), squeeze=False)
    for ax, sw in zip(axs[0], sweeps, strict=True):
        for a in range(3):
            ok = sw.stable
            ax.plot(sw.kp[ok, a] * 1e6, sw.std[ok, a] * 1e9, "o", color=COLORS[a],
                    label=f"{AXES[a]} twin")
            kk = np.linspace(0.05, 0.97, 120) * sw.limit_kp[a]
            from ..control.theory import closed_loop_variance
            th = np.sqrt(closed_loop_variance(kk, sw.drag[a], sw.delay)) * 1e9
            ax.plot(kk * 1e6, th, "-", color=COLORS[a], lw=1, alpha=0.7)
            ax.axvline(sw.limit_kp[a] * 1e6, color=COLORS[a], ls=":", lw=1)
            bad = ~ok & np.isfinite(sw.std[:, a])
            if np.any(bad):
                ax.plot(sw.kp[bad, a] * 1e6, np.minimum(sw.std[bad, a] * 1e9, 400), "x",
                        color=COLORS[a])
        if seed_std_nm and int(round(sw.rate)) in seed_std_nm:
            for a, v in enumerate(seed_std_nm[int(round(sw.rate))]):
                ax.axhline(v, color=COLORS[a], ls="--", lw=0.8)
        ax.set_xlabel("K_p (pN/µm)")
        ax.set_ylabel("Brownian std (nm)")
        ax.set_ylim(0, None)
        ax.set_title(f"{sw.rate:.0f} Hz: τ_D = {sw.delay * 1e3:.2f} ms "
                     "(lines: Eq. 3.8; dashed: seed; dotted: πγ/2τ_D)", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def tracking_figure(comparison, which=("optimal", "constant")):
    """Path, tracking error and currents per allocator (Fig. 3.12–3.14)."""
    res = comparison.results
    fig = Figure(figsize=(11, 7))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    first = res[which[0]]
    ax3.plot(*(first.desired_position.T * 1e6), "k-", lw=0.6, label="desired")
    for name, c in zip(which, ("tab:blue", "tab:red"), strict=False):
        ax3.plot(*(res[name].true_position.T * 1e6), color=c, lw=0.5, alpha=0.8, label=name)
    ax3.set_xlabel("x (µm)")
    ax3.set_ylabel("y (µm)")
    ax3.set_zlabel("z (µm)")
    ax3.legend(fontsize=7)
    ax = fig.add_subplot(2, 2, 2)
    for name, c in zip(which, ("tab:blue", "tab:red"), strict=False):
        e = res[name].tracking_error() * 1e9
        ax.plot(res[name].t, np.linalg.norm(e, axis=1), color=c, lw=0.4, alpha=0.8,
                label=f"{name}: std {np.round(comparison.error_std[name] * 1e9, 1)} nm")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|tracking error| (nm)")
    ax.legend(fontsize=7)
    for k, name in enumerate(which):
        ax = fig.add_subplot(2, 2, 3 + k)
        ax.plot(res[name].t, res[name].currents, lw=0.5)
        ax.set_title(f"{name}: mean |I| = {comparison.current_norm[name]:.3f} A", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("coil currents (A)")
        ax.legend([f"I{i + 1}" for i in range(res[name].currents.shape[1])], fontsize=6,
                  ncol=3)
    fig.tight_layout()
    return fig


def stabilization_figure(comparison):
    """Brownian std per grid point and currents per allocator (Fig. 3.8–3.9)."""
    pts = np.asarray(comparison.extra["points"])
    std = {k: np.asarray(v) for k, v in comparison.extra["point_std_m"].items()}
    fig = Figure(figsize=(11, 3.8))
    axs = fig.subplots(1, 2)
    idx = np.arange(len(pts))
    for name, mk in zip(std, ("o", "s"), strict=False):
        for a in range(3):
            axs[0].plot(idx, std[name][:, a] * 1e9, mk, ms=3, color=COLORS[a],
                        alpha=0.8 if name == "optimal" else 0.4,
                        label=f"{name} {AXES[a]}")
    axs[0].set_xlabel("grid point")
    axs[0].set_ylabel("Brownian std (nm)")
    axs[0].legend(fontsize=6, ncol=2)
    for name in comparison.results:
        r = comparison.results[name]
        axs[1].plot(r.t, np.linalg.norm(r.currents, axis=1), lw=0.5, label=name)
    axs[1].set_xlabel("t (s)")
    axs[1].set_ylabel("|I| (A)")
    axs[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def hall_figure(comparison):
    """Steady trapping errors under hysteresis: current drive vs the Hall inner loop."""
    fig = Figure(figsize=(11, 3.8))
    axs = fig.subplots(1, 2)
    for name, c in (("current", "tab:red"), ("hall", "tab:blue")):
        r = comparison.results[name]
        e = r.tracking_error() * 1e9
        # a 1 s moving average shows the steady offset under the Brownian motion
        k = max(1, int(round(r.rate)))
        smooth = np.array([np.convolve(e[:, a], np.ones(k) / k, mode="same") for a in range(3)]).T
        axs[0].plot(r.t, np.linalg.norm(smooth, axis=1), color=c, lw=1,
                    label=f"{name} drive (1 s average)")
    axs[0].set_ylim(0, 60)
    axs[0].set_xlabel("t (s)")
    axs[0].set_ylabel("|mean P − P_d| (nm)")
    axs[0].set_title("set-point changes every dwell (transients clipped)", fontsize=8)
    axs[0].legend(fontsize=7)
    k = np.arange(len(comparison.setpoints))
    w = 0.35
    axs[1].bar(k - w / 2, np.linalg.norm(comparison.offset_current, axis=1) * 1e9, w,
               color="tab:red", label="current drive")
    axs[1].bar(k + w / 2, np.linalg.norm(comparison.offset_hall, axis=1) * 1e9, w,
               color="tab:blue", label="Hall inner loop")
    axs[1].set_xticks(k, [f"P{i + 1}" for i in k])
    axs[1].set_ylabel("|steady error| (nm)")
    axs[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


def hall_step_figure(response):
    """Hall-voltage step responses of the inner loop, normalized (Fig. 4.24)."""
    fig = Figure(figsize=(5.2, 3.6))
    ax = fig.subplots()
    for i in range(len(response.setpoint)):
        if response.setpoint[i]:
            ax.plot(response.t * 1e3, response.hall[:, i] / response.setpoint[i], lw=1,
                    label=f"P{i + 1}: {response.rise_time[i] * 1e3:.2f} ms")
    ax.axhline(0.1, color="k", lw=0.5, ls=":")
    ax.axhline(0.9, color="k", lw=0.5, ls=":")
    ax.set_xlabel("t after the step (ms)")
    ax.set_ylabel("V_H / step")
    ax.set_title("Hall inner loop: 10–90 % rise times (seed ≈ 0.32 ms)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
