"""Figures of the seed's experiments (matplotlib object API, no pyplot state; each
returns a :class:`matplotlib.figure.Figure`, drawn headless)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .style import AXES, AXIS_MARKERS, allocator_color, fmt_vector
from .style import AXIS_COLORS as COLORS

#: Brownian std above which a trapping point is drawn at the top edge, marked clipped (nm).
CLIP_NM = 400.0


def trapping_sweep_figure(sweeps, seed_std_nm=None):
    """Brownian std vs K_p per axis and rate (seed Fig. 3.16–3.17); unstable runs above
    :data:`CLIP_NM` are drawn at the top edge as clipped, labelled with their std."""
    sweeps = list(sweeps)
    fig = Figure(figsize=(6.0 * len(sweeps), 4.8))
    axs = fig.subplots(1, len(sweeps), squeeze=False)
    for ax, sw in zip(axs[0], sweeps, strict=True):
        for a in range(3):
            ok = sw.stable
            ax.plot(sw.kp[ok, a] * 1e6, sw.std[ok, a] * 1e9, AXIS_MARKERS[a], ms=5,
                    color=COLORS[a], mfc="none" if a == 1 else COLORS[a], alpha=0.85,
                    label=f"{AXES[a]} twin")
            kk = np.linspace(0.05, 0.97, 120) * sw.limit_kp[a]
            from ..control.theory import closed_loop_variance
            th = np.sqrt(closed_loop_variance(kk, sw.drag[a], sw.delay)) * 1e9
            ax.plot(kk * 1e6, th, "-", color=COLORS[a], lw=1, alpha=0.7)
            ax.axvline(sw.limit_kp[a] * 1e6, color=COLORS[a], ls=":", lw=1)
            bad = ~ok & np.isfinite(sw.std[:, a])
            if np.any(bad):
                y = sw.std[bad, a] * 1e9
                ax.plot(sw.kp[bad, a] * 1e6, np.minimum(y, CLIP_NM), "x", color=COLORS[a],
                        label=f"{AXES[a]} unstable")
                for kx, v in zip(sw.kp[bad, a] * 1e6, y, strict=True):
                    if v > CLIP_NM:
                        ax.annotate(f"{AXES[a]}: {v:.0f} nm ↑ (clipped)", (kx, CLIP_NM),
                                    fontsize=8, color=COLORS[a], ha="right", va="top",
                                    xytext=(-6, -4 - 12 * a), textcoords="offset points")
        if seed_std_nm and int(round(sw.rate)) in seed_std_nm:
            for a, v in enumerate(seed_std_nm[int(round(sw.rate))]):
                ax.axhline(v, color=COLORS[a], ls="--", lw=0.8)
        ax.set_xlabel("K_p (pN/µm)")
        ax.set_ylabel("Brownian std (nm)")
        ax.set_ylim(0, CLIP_NM * 1.02)
        fig_no = "3.16" if int(round(sw.rate)) == 1606 else "3.17"
        ax.set_title(f"seed Fig. {fig_no} on the twin — {sw.rate:.0f} Hz, τ_D = "
                     f"{sw.delay * 1e3:.2f} ms\n(lines: Eq. 3.8; dashed: seed; dotted: "
                     "πγ/2τ_D)", fontsize=10)
        ax.legend(fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    fig.tight_layout()
    return fig


def tracking_figure(comparison, which=("optimal", "constant")):
    """Path, tracking error and currents per allocator (Fig. 3.12–3.14)."""
    res = comparison.results
    n_poles = res[which[0]].currents.shape[1]
    fig = Figure(figsize=(12, 10))
    outer = fig.add_gridspec(2, 1, height_ratios=(1, 1.15))
    top = outer[0].subgridspec(1, 2)
    ax3 = fig.add_subplot(top[0], projection="3d")
    first = res[which[0]]
    ax3.plot(*(first.desired_position.T * 1e6), "k-", lw=0.6, label="desired")
    for name in which:
        c = allocator_color(name)
        ax3.plot(*(res[name].true_position.T * 1e6), color=c, lw=0.5, alpha=0.8, label=name)
    ax3.set_xlabel("x (µm)")
    ax3.set_ylabel("y (µm)")
    ax3.set_zlabel("z (µm)")
    ax3.legend(fontsize=8)
    ax3.set_title("seed Fig. 3.12: path (true position)", fontsize=10)
    ax = fig.add_subplot(top[1])
    for name in which:
        e = res[name].tracking_error() * 1e9
        std = np.asarray(comparison.error_std[name]) * 1e9
        rms = np.sqrt(np.mean(np.sum(e ** 2, axis=1)))
        ax.plot(res[name].t, np.linalg.norm(e, axis=1), color=allocator_color(name), lw=0.4,
                alpha=0.8, label=f"{name}: RMS |error| {rms:.0f} nm; std (x, y, z) "
                                 f"{fmt_vector(std, 'nm')}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|tracking error| about the path (nm)")
    ax.set_title("seed Fig. 3.13: tracking error (|·| of the 3-D error, offsets included)",
                 fontsize=10)
    ax.legend(fontsize=8)
    # coil currents as small multiples: one strip per coil, allocators side by side
    bottom = outer[1].subgridspec(n_poles, len(which), hspace=0.08)
    lim = max(float(np.max(np.abs(res[name].currents))) for name in which) * 1.05 or 1.0
    for k, name in enumerate(which):
        for i in range(n_poles):
            ax = fig.add_subplot(bottom[i, k])
            ax.plot(res[name].t, res[name].currents[:, i], color=allocator_color(name), lw=0.5)
            ax.axhline(0, color="k", lw=0.3)
            ax.set_ylim(-lim, lim)
            ax.set_ylabel(f"I{i + 1} (A)", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == 0:
                ax.set_title(f"seed Fig. 3.14: {name} coil currents, mean |I| = "
                             f"{comparison.current_norm[name]:.3f} A", fontsize=10)
            if i < n_poles - 1:
                ax.tick_params(labelbottom=False)
            else:
                ax.set_xlabel("t (s)")
    fig.subplots_adjust(left=0.07, right=0.98, top=0.96, bottom=0.05, wspace=0.25)
    return fig


def stabilization_figure(comparison):
    """Brownian std per grid point and currents per allocator (Fig. 3.8–3.9)."""
    pts = np.asarray(comparison.extra["points"])
    std = {k: np.asarray(v) for k, v in comparison.extra["point_std_m"].items()}
    fig = Figure(figsize=(12, 4.4))
    axs = fig.subplots(1, 2)
    idx = np.arange(len(pts))
    for k, name in enumerate(std):
        for a in range(3):
            axs[0].plot(idx + 0.12 * (a - 1), std[name][:, a] * 1e9, AXIS_MARKERS[a], ms=4,
                        color=COLORS[a], mfc=COLORS[a] if k == 0 else "none",
                        label=f"{name} {AXES[a]}: mean "
                              f"{np.mean(std[name][:, a]) * 1e9:.3g} nm")
    axs[0].set_xlabel("grid point")
    axs[0].set_ylabel("Brownian std (nm)")
    axs[0].set_title("seed Fig. 3.8: Brownian std per grid point (filled: optimal, open: "
                     "constant)", fontsize=10)
    axs[0].legend(fontsize=7, ncol=2)
    for name in comparison.results:
        r = comparison.results[name]
        axs[1].plot(r.t, np.linalg.norm(r.currents, axis=1), lw=0.5,
                    color=allocator_color(name),
                    label=f"{name}: mean {comparison.current_norm[name]:.3g} A")
    axs[1].set_xlabel("t (s)")
    axs[1].set_ylabel("|I| (A)")
    axs[1].set_title("seed Fig. 3.9: current norm", fontsize=10)
    axs[1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def hall_figure(comparison):
    """Steady trapping errors under hysteresis: current drive vs the Hall inner loop.

    Left: |error| averaged over 0.25 s inside each dwell's steady window only (the
    averages never straddle a set-point change, so no transit leaks into them); the
    dwells are shaded and labelled P1…Pk.  Right: the steady error of every dwell (the
    means the metrics use), with current drive from the degaussed iron beside them.
    """
    fig = Figure(figsize=(11, 3.8))
    axs = fig.subplots(1, 2)
    k_sp = len(comparison.setpoints)
    dwell, settle = comparison.dwell, comparison.settle
    runs = (("current", "tab:red", "current drive"), ("hall", "tab:blue", "Hall inner loop"))
    top = 0.0
    for name, c, label in runs:
        r = comparison.results.get(name)
        if r is None:
            continue
        e = r.tracking_error() * 1e9
        n = max(1, int(round(0.25 * r.rate)))
        first = True
        for i in range(k_sp):
            lo = i * dwell + settle if dwell else r.t[0]
            hi = (i + 1) * dwell if dwell else r.t[-1]
            w = np.flatnonzero(r.window(lo, hi))
            if w.size < n:
                continue
            avg = np.array([np.convolve(e[w, a], np.ones(n) / n, mode="valid")
                            for a in range(3)]).T
            tt = r.t[w][n // 2: n // 2 + len(avg)]
            y = np.linalg.norm(avg, axis=1)
            top = max(top, float(np.max(y)))
            axs[0].plot(tt, y, color=c, lw=1, label=f"{label} (0.25 s average)" if first
                        else None)
            first = False
    if dwell:
        for i in range(k_sp):
            axs[0].axvspan(i * dwell + settle, (i + 1) * dwell, color="0.93", zorder=0)
            axs[0].text((i + 0.5) * dwell + 0.5 * settle, 1.0, f"P{i + 1}", ha="center",
                        va="bottom", fontsize=9, transform=axs[0].get_xaxis_transform())
    axs[0].set_ylim(0, 1.15 * top if top > 0 else 1.0)
    axs[0].set_xlabel("t (s)")
    axs[0].set_ylabel("|mean P − P_d| (nm)")
    axs[0].set_title("seed Fig. 4.25–4.26: steady window of each dwell\n(transits "
                     "between set-points left out)", fontsize=10, pad=14)
    axs[0].legend(fontsize=7, loc="upper right")
    k = np.arange(k_sp)
    bars = [(comparison.offset_current, "tab:red", "current drive (magnetized iron)"),
            (comparison.offset_hall, "tab:blue", "Hall inner loop")]
    if comparison.offset_model is not None:
        bars.append((comparison.offset_model, "0.6", "current drive, degaussed (model "
                                                      "error alone)"))
    w = 0.8 / len(bars)
    for j, (off, c, label) in enumerate(bars):
        x, h = k + (j - (len(bars) - 1) / 2) * w, np.linalg.norm(off, axis=1) * 1e9
        b = axs[1].bar(x, np.nan_to_num(h), w, color=c, label=label)
        axs[1].bar_label(b, labels=[f"{v:.3g}" if np.isfinite(v) else "" for v in h],
                         fontsize=7)                     # small bars stay readable
        for xi in x[~np.isfinite(h)]:                    # a dwell the run did not reach
            axs[1].text(xi, 0, " run stopped", rotation=90, ha="center", va="bottom",
                        fontsize=7, color=c)
    axs[1].set_xticks(k, [f"P{i + 1}\n({', '.join(f'{v * 1e6:g}' for v in p)}) µm"
                          for i, p in enumerate(comparison.setpoints)], fontsize=8)
    axs[1].set_ylabel("|steady error| (nm)")
    axs[1].set_xlabel(f"set-point (every one of the {k_sp} dwells)")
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
    ax.set_title("seed Fig. 4.24: Hall inner loop, 10–90 % rise (seed ≈ 0.32 ms)",
                 fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
