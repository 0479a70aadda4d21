"""Figures of the force/drag estimates (matplotlib object API; imported lazily)."""

from __future__ import annotations

import numpy as np

AXES = ("x", "y", "z")


#: Font sizes (pt) for a figure shown at the report's content width (≈ 1100 px for
#: 8 in at 100 dpi, 1.4× the print size): ticks, labels, legends, titles.
FONTS = {"xtick.labelsize": 11, "ytick.labelsize": 11, "axes.labelsize": 12,
         "legend.fontsize": 10, "axes.titlesize": 12}


def _figure(rows, height=2.2):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(8, max(height, 2.6) * rows), layout="constrained")
    return fig, fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]


def _styled(fig):
    """``fig`` with the :data:`FONTS` sizes on every axes (ticks, labels, legend, title)."""
    for ax in fig.axes:
        ax.tick_params(labelsize=FONTS["xtick.labelsize"])
        ax.xaxis.label.set_size(FONTS["axes.labelsize"])
        ax.yaxis.label.set_size(FONTS["axes.labelsize"])
        ax.title.set_size(FONTS["axes.titlesize"])
        leg = ax.get_legend()
        if leg is not None:
            for text in leg.get_texts():
                text.set_size(FONTS["legend.fontsize"])
    if fig._suptitle is not None:
        fig._suptitle.set_size(FONTS["axes.titlesize"] + 1)
    return fig


def _force_drag_axes(ax_f, ax_g, t, force, drag, thermal=None, true_force=None,
                     true_drag=None, labels=AXES):
    force = np.atleast_2d(force.T).T
    drag = np.atleast_2d(drag.T).T
    for a in range(force.shape[1]):
        ax_f.plot(t, force[:, a] * 1e12, lw=0.7, label=f"F̂_E {labels[a]}")
        ax_g.plot(t, drag[:, a], lw=0.8, label=f"Kalman γ̂ {labels[a]}")
        if thermal is not None:
            th = np.atleast_2d(thermal.T).T
            ax_g.plot(t, th[:, a], lw=0.6, alpha=0.6, label=f"thermal γ {labels[a]}")
    if true_force is not None:
        ax_f.plot(t, np.atleast_2d(true_force.T).T[:, 0] * 1e12, "k--", lw=1, label="true")
    if true_drag is not None:
        ax_g.plot(t, np.atleast_2d(true_drag.T).T[:, 0], "k--", lw=1, label="true")
    ax_f.set_ylabel("external force (pN)")
    ax_g.set_ylabel("drag (N·s/m)")
    ax_f.legend(fontsize=7, ncol=4)
    ax_g.legend(fontsize=7, ncol=3)


def estimate_figure(est, true_force=None, true_drag=None):
    """External force and drag against time for a :class:`ForceDragEstimate`."""
    fig, (ax_f, ax_g) = _figure(2)
    _force_drag_axes(ax_f, ax_g, est.t, est.force, est.drag, est.thermal_drag,
                     true_force, true_drag)
    ax_g.set_xlabel("time (s)")
    return _styled(fig)


def drag_steps_figure(study):
    """Kalman vs thermal-variance drag for drag steps (Fig. 5.2–5.6)."""
    r = study.run
    fig, (ax_f, ax_g) = _figure(2)
    _force_drag_axes(ax_f, ax_g, r.t, r.force[:, :1], r.drag[:, :1], r.thermal_drag[:, :1],
                     r.twin_force[:, :1], r.twin_drag[:, :1])
    ax_g.set_yscale("log")
    ax_g.set_xlabel("time (s)")
    noise = r.settings["noise"]
    ax_f.set_title(f"{study.liquid}, drag steps every {study.period:g} s, camera noise "
                   f"{np.round(np.asarray(noise) * 1e9, 2).tolist()} nm (x shown)")
    return _styled(fig)


def force_drag_figure(study):
    """Simultaneous drag and 1 pN force step (Fig. 5.7), fixed and adaptive Q."""
    r = study.run
    fig, (ax_f, ax_a, ax_g) = _figure(3)
    _force_drag_axes(ax_f, ax_g, r.t, r.force, r.drag, None, r.twin_force, r.twin_drag)
    ax_a.plot(r.t, np.nanmean(r.force, axis=1) * 1e12, lw=0.8,
              label=f"fixed Q ({study.force_bandwidth:.2f} Hz)")
    ax_a.plot(r.t, np.nanmean(study.adaptive["force"], axis=1) * 1e12, lw=0.8,
              label=f"adaptive ({study.adaptive['force_bandwidth']:.2f} Hz)")
    ax_a.plot(r.t, r.twin_force[:, 0] * 1e12, "k--", lw=1, label="true")
    ax_a.set_ylabel("axis-mean F̂_E (pN)")
    ax_a.legend(fontsize=7)
    ax_f.set_title(f"force bandwidth {study.force_bandwidth:.2f} Hz, drag bandwidth "
                   f"{study.drag_bandwidth:.2f} Hz (first-order fits)")
    ax_g.set_xlabel("time (s)")
    return _styled(fig)


def hall_current_figure(study):
    """Hall-based vs current-based model in the estimator (Fig. 5.10)."""
    r = study.run
    ex = study.extras
    fig, (ax_f, ax_g) = _figure(2)
    for k, ls in (("hall", "-"), ("current", ":")):
        for a in range(3):
            ax_f.plot(r.t, ex[f"{k}_force"][:, a] * 1e12, ls, lw=0.7, label=f"{k} {AXES[a]}")
            ax_g.plot(r.t, ex[f"{k}_drag"][:, a], ls, lw=0.8, label=f"{k} {AXES[a]}")
    ax_g.plot(r.t, r.twin_drag[:, 0], "k--", lw=1, label="true x")
    ax_f.set_ylabel("external force (pN)")
    ax_g.set_ylabel("drag (N·s/m)")
    ax_g.set_xlabel("time (s)")
    ax_f.legend(fontsize=7, ncol=6)
    ax_g.legend(fontsize=7, ncol=4)
    ax_f.set_title("hysteretic poles, steered circle: Hall-based vs current-based model")
    return _styled(fig)
