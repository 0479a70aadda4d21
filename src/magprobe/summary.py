"""A physics summary of an actuator: field and force at the centre per unit coil current."""

from __future__ import annotations

import numpy as np

from .actuator import Actuator
from .bead import Bead
from .force import ForceModel


def centre_table(actuator: Actuator | None = None, bead: Bead | None = None,
                 current: float = 1.0) -> list[dict]:
    """One row per coil: |B| (G), B and F (pN) at the centre for ``current`` A in that coil.

    Linear bead and Langevin bead forces are both given.
    """
    act = Actuator.hexapole() if actuator is None else actuator
    lin = ForceModel(act, bead, magnetization="linear")
    lan = ForceModel(act, bead, magnetization="langevin")
    rows = []
    for j in range(act.n_poles):
        u = np.zeros(act.n_poles)
        u[j] = current
        b = lin.field(np.zeros(3), u)
        rows.append({
            "coil": j + 1, "B_G": (b * 1e4).tolist(), "absB_G": float(np.linalg.norm(b) * 1e4),
            "F_linear_pN": (lin.force(np.zeros(3), u) * 1e12).tolist(),
            "F_langevin_pN": (lan.force(np.zeros(3), u) * 1e12).tolist(),
        })
    return rows


def format_centre_table(rows, current=1.0) -> str:
    head = (f"Field and force at the centre, {current:g} A in one coil (actuation frame)\n"
            f"{'coil':>4} {'|B| (G)':>9}   {'F linear (pN)':>27}   {'F Langevin (pN)':>27}")
    lines = [head]
    for r in rows:
        fl = " ".join(f"{v:8.2f}" for v in r["F_linear_pN"])
        fg = " ".join(f"{v:8.2f}" for v in r["F_langevin_pN"])
        lines.append(f"{r['coil']:>4} {r['absB_G']:9.2f}   {fl:>27}   {fg:>27}")
    return "\n".join(lines)
