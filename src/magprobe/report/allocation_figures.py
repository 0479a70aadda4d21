"""Figures of the allocation part (return matplotlib Figures; nothing is shown).

* :func:`fig_currents_vs_orientation` — optimal vs constant constraints, the six inputs
  per force orientation at the centre (the seed's Fig. 2.8/2.9);
* :func:`fig_force_error_vs_radius` — compact-model force error vs radius (Fig. 3.3);
* :func:`fig_envelopes` — force envelopes: constant constraints, 2-norm optimal and
  ∞-norm optimal, at several positions and limits (Fig. 2.21, 3.6).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .._validation import as_array, as_int, as_positive
from ..allocation._base import check_model, relative_force_error
from ..allocation.compact import orientation_vectors
from ..allocation.constant import ConstantConstraints
from ..allocation.envelope import force_envelope, infinity_norm_envelope
from ..allocation.optimal import OptimalAllocator
from ..allocation.wrappers import solve_along
from .style import allocator_color


def _color(i: int) -> str:
    """Matplotlib cycle colour of input i (C0…C9, repeating)."""
    return f"C{i % 10}"


def _constant_or_none(model, c0=None):
    """ConstantConstraints of the model, or None when its poles have no such
    parametrization (not in opposite pairs, or fewer than three pairs)."""
    try:
        return ConstantConstraints(model, c0=c0)
    except ValueError:
        if c0 is not None:
            raise
        return None


def fig_currents_vs_orientation(model, magnitude: float = 10e-12, n: int = 73, c0=None):
    """Inputs per orientation at the centre: optimal (solid) vs constant constraints
    (dashed; when the poles come in ≥ 3 opposite pairs); left: θ from −90° to 90° at
    φ = 0; right: φ from −180° to 180° at θ = 0.

    Parameters
    ----------
    model : ForceModel (linear bead)
    magnitude : float
        Force magnitude, N (default 10 pN).
    n : int
        Orientations per sweep.
    c0 : array (3,), optional
        Constant constraints (default :func:`default_c0`).
    """
    model = check_model(model)
    magnitude = as_positive(magnitude, "magnitude")
    n = as_int(n, "n", minimum=3)
    opt = OptimalAllocator(model)
    cc = _constant_or_none(model, c0)
    sweeps = {"θ (deg), φ = 0": (np.linspace(-90, 90, n), lambda a: orientation_vectors(
        np.radians(a), 0.0)),
              "φ (deg), θ = 0": (np.linspace(-180, 180, n), lambda a: orientation_vectors(
                  0.0, np.radians(a)))}
    fig = Figure(figsize=(11, 7), constrained_layout=True)
    axes = fig.subplots(2, 2, sharex="col")
    unit = model.input_unit
    for col, (label, (ang, dirs)) in enumerate(sweeps.items()):
        f = magnitude * dirs(ang)
        uo = solve_along(opt, np.zeros(3), f)
        uc = None if cc is None else cc.solve(np.zeros(3), f)
        ax = axes[0, col]
        for i in range(model.n_poles):
            ax.plot(ang, uo[:, i], color=_color(i), label=f"u{i + 1}")
            if uc is not None:
                ax.plot(ang, uc[:, i], color=_color(i), ls="--")
        ax.set_ylabel(f"input ({unit}); solid optimal" + ("" if uc is None
                                                          else ", dashed constant"))
        ax.legend(ncol=3, fontsize=8)
        ax2 = axes[1, col]
        ax2.plot(ang, np.linalg.norm(uo, axis=1), color=allocator_color("optimal"),
                 label="optimal |u|")
        if uc is not None:
            ax2.plot(ang, np.linalg.norm(uc, axis=1), "--", color=allocator_color("constant"),
                     label="constant constraints |u|")
        ax2.set_xlabel(label)
        ax2.set_ylabel(f"|u| ({unit})")
        ax2.legend(fontsize=8)
    fig.suptitle(f"Inputs for {magnitude * 1e12:g} pN at the centre ({model.n_poles} poles)"
                 + ("" if cc is None else f", c0 = {np.round(cc.c0, 3).tolist()} {unit}"))
    return fig


def fig_force_error_vs_radius(compacts: dict, model, n: int = 20000, seed: int = 0,
                              magnitude: float = 10e-12, bins: int = 12):
    """Relative force error of compact models vs distance from the centre.

    Parameters
    ----------
    compacts : dict of name -> CompactAllocator
    model : ForceModel
        The model the errors are measured with.
    n, seed : int
        Random cases (positions uniform in the smallest fitted cube, directions uniform).
    """
    model = check_model(model)
    if not compacts:
        raise ValueError("compacts: expected at least one CompactAllocator")
    h = min(c.half_width for c in compacts.values())
    rng = np.random.default_rng(seed)
    p = rng.uniform(-h, h, (n, 3))
    d = rng.normal(size=(n, 3))
    f = magnitude * d / np.linalg.norm(d, axis=1, keepdims=True)
    r = np.linalg.norm(p, axis=1) * 1e6
    edges = np.linspace(0, r.max() + 1e-9, bins + 1)
    mids = 0.5 * (edges[1:] + edges[:-1])
    idx = np.digitize(r, edges) - 1
    fig = Figure(figsize=(7, 4.5), constrained_layout=True)
    ax = fig.subplots()
    for k, (name, comp) in enumerate(compacts.items()):
        err = relative_force_error(model.force(p, comp.solve(p, f)), f) * 100
        med = [np.median(err[idx == b]) if np.any(idx == b) else np.nan for b in range(bins)]
        p99 = [np.quantile(err[idx == b], 0.99) if np.any(idx == b) else np.nan
               for b in range(bins)]
        ax.semilogy(mids, p99, "-", color=f"C{k}", label=f"{name} (99th pct)")
        ax.semilogy(mids, med, ":", color=f"C{k}", label=f"{name} (median)")
    ax.set_xlabel("distance from the centre (µm)")
    ax.set_ylabel("force error |F − F_d|/|F_d| (%)")
    ax.legend(fontsize=8)
    ax.set_title("Compact allocation: force error vs radius")
    return fig


def _clear_radial_labels(fig, label_angle=67.5, fontsize=8):
    """Radial tick labels of every polar axes of ``fig`` along ``label_angle`` (deg) on a
    white box, hiding each label whose box a curve crosses on the drawn figure (its
    pixel path against the label's extent), so no label and curve overlap."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    polar = [ax for ax in fig.axes if ax.name == "polar"]
    for ax in polar:
        ax.set_rlabel_position(label_angle)
        ax.tick_params(labelsize=fontsize)
        for lab in ax.get_yticklabels():
            lab.set_bbox({"facecolor": "white", "edgecolor": "none", "pad": 0.6,
                          "alpha": 0.85})
    canvas = fig.canvas if hasattr(fig.canvas, "get_renderer") else FigureCanvasAgg(fig)
    canvas.draw()
    for ax in polar:
        for lab in ax.get_yticklabels():
            box = lab.get_window_extent().padded(2)
            if any(line.get_transform().transform_path(line.get_path()).intersects_bbox(
                    box, filled=False) for line in ax.lines):
                lab.set_visible(False)


def fig_envelopes(model, positions=((0, 0, 0), (20e-6, 0, 0), (40e-6, 0, 0)),
                  limits=(3.0, 1.5), n_directions: int = 72, plane: str = "xy",
                  infinity: bool = True, starts: int = 4):
    """Force envelopes (largest force per direction in a plane through the origin of
    force space) for constant constraints, the 2-norm optimal and (optionally) the
    ∞-norm optimal allocation; one polar panel per (limit, position).

    Parameters
    ----------
    model : ForceModel
    positions : sequence of (3,) arrays, m
    limits : sequence of float, A (or V)
    n_directions : int
    plane : {"xy", "xz", "yz"}
        Plane of the force directions (model frame).
    infinity : bool
        Add the ∞-norm-optimal curve (SLSQP, slower).
    """
    model = check_model(model)
    n_directions = as_int(n_directions, "n_directions", minimum=4)
    if plane not in ("xy", "xz", "yz"):
        raise ValueError(f"plane: expected 'xy', 'xz' or 'yz', got {plane!r}")
    ax_a, ax_b = ("xyz".index(plane[0]), "xyz".index(plane[1]))
    ang = np.linspace(0, 2 * np.pi, n_directions, endpoint=False)
    d = np.zeros((n_directions, 3))
    d[:, ax_a], d[:, ax_b] = np.cos(ang), np.sin(ang)
    opt = OptimalAllocator(model)
    cc = _constant_or_none(model)
    positions = [as_array(p, "positions", shape=(3,)) for p in positions]
    fig = Figure(figsize=(4 * len(positions), 4 * len(limits)), constrained_layout=True)
    axes = np.atleast_2d(fig.subplots(len(limits), len(positions),
                                      subplot_kw={"projection": "polar"}))
    closed = np.append(ang, ang[0])
    for i, lim in enumerate(limits):
        for j, p in enumerate(positions):
            ax = axes[i, j]
            curves = {} if cc is None else {"constant constraints":
                                            force_envelope(cc, p, d, lim)}
            curves["2-norm optimal"] = force_envelope(opt, p, d, lim)
            if infinity:
                curves["∞-norm optimal"] = infinity_norm_envelope(model, p, d, lim,
                                                                  starts=starts)[0]
            for name, fm in curves.items():
                ax.plot(closed, np.append(fm, fm[0]) * 1e12, color=allocator_color(name),
                        label=name)
            ax.set_title(f"p = ({', '.join(f'{v:g}' for v in p * 1e6)}) µm, limit {lim:g} "
                         f"{model.input_unit}\n(|F| in pN, directions in the {plane} plane)",
                         fontsize=9)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle("seed Fig. 2.21/3.6 on the twin's model: force envelopes under the current "
                 "limit", fontsize=11)
    _clear_radial_labels(fig)
    return fig
