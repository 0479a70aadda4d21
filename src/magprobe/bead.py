"""The superparamagnetic bead (docs/physics.md §4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import as_positive
from .field import langevin


@dataclass(frozen=True)
class Bead:
    """A superparamagnetic bead.

    Parameters
    ----------
    radius : float
        Bead radius, m.
    saturation_moment : float
        Saturation magnetic moment m_s, A·m².
    langevin_a : float
        Langevin slope a, 1/T (m = m_s L(a|B|) B̂).
    name : str
        Label.
    """

    radius: float = 2.25e-6
    saturation_moment: float = 1.50e-12
    langevin_a: float = 227.8125
    name: str = "Dynabeads M-450 Epoxy"

    def __post_init__(self):
        object.__setattr__(self, "radius", as_positive(self.radius, "radius"))
        object.__setattr__(self, "saturation_moment",
                           as_positive(self.saturation_moment, "saturation_moment"))
        object.__setattr__(self, "langevin_a", as_positive(self.langevin_a, "langevin_a"))

    @classmethod
    def m450(cls) -> Bead:
        """Nominal M-450: r = 2.25 µm, m_s = 1.50e-12 A·m², a = 227.8125 1/T.

        The slope as printed in F. Long (2016), Ch. 4.6.1.
        """
        return cls()

    @classmethod
    def m450_recalibrated(cls) -> Bead:
        """The dissertation's recalibrated M-450: m_s = 1.40e-12 A·m², a = 244.234 1/T.

        As printed in F. Long (2016), Ch. 4.6.4 (recalculated from the calibrated
        Langevin gain; the same section gives the Hall-sensor coefficient d_H = 5.99e-8).
        """
        return cls(saturation_moment=1.40e-12, langevin_a=244.234,
                   name="Dynabeads M-450 Epoxy (recalibrated)")

    @property
    def susceptibility(self) -> float:
        """Small-field slope α = m_s a/3, A·m²/T (m = α B for a linear bead)."""
        return self.saturation_moment * self.langevin_a / 3.0

    @property
    def volume(self) -> float:
        """Bead volume, m³."""
        return 4.0 / 3.0 * np.pi * self.radius**3

    def moment(self, b, magnetization: str = "langevin"):
        """Magnetic moment (..., 3), A·m², in the flux density b (..., 3), T."""
        b = np.asarray(b, dtype=float)
        if magnetization == "linear":
            return self.susceptibility * b
        if magnetization != "langevin":
            raise ValueError(f"magnetization: expected 'linear' or 'langevin', "
                             f"got {magnetization!r}")
        bm = np.linalg.norm(b, axis=-1, keepdims=True)
        # m_s L(a|B|) B/|B| written through L(x)/x to stay finite at B = 0
        from .field import langevin_ratio
        return self.saturation_moment * self.langevin_a * langevin_ratio(
            self.langevin_a * bm) * b

    def magnetization_curve(self, bmag):
        """|m|(|B|) = m_s L(a|B|), A·m², for |B| in T."""
        return self.saturation_moment * langevin(self.langevin_a * np.asarray(bmag, float))
