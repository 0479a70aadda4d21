"""Fluids and drag: viscosity, Stokes drag, wall corrections (docs/physics.md §7).

Viscosity correlations:

* water — Vogel equation η = A·10^(B/(T − C)), A = 2.414e-5 Pa·s, B = 247.8 K,
  C = 140 K (within ~1 % over 0–100 °C);
* glycerol and glycerol–water mixtures — Cheng (2008), Ind. Eng. Chem. Res. 47, 3285.

Wall corrections for a sphere of radius r whose centre is a height h above a plane:

* parallel motion — Faxén's series,
  γ∥/γ0 = 1/(1 − 9/16 ε + 1/8 ε³ − 45/256 ε⁴ − 1/16 ε⁵), ε = r/h;
* perpendicular motion — Brenner's exact series (1961) or the closed-form
  approximation of Schäffer, Nørrelykke & Howard (2007), within 0.1 % of the series
  for h/r >= 1.1 (0.3 % at h/r = 1.05).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import as_array, as_positive
from .constants import BOLTZMANN  #  J/K


def water_viscosity(temperature=295.0):
    """Dynamic viscosity of water, Pa·s, at ``temperature`` (K), Vogel equation."""
    t = as_array(temperature, "temperature")
    if np.any(t <= 273.0) or np.any(t >= 373.0):
        raise ValueError(f"temperature: expected 273 K < T < 373 K for water, got {t}")
    return 2.414e-5 * 10.0 ** (247.8 / (t - 140.0))


def glycerol_viscosity(temperature=295.0, mass_fraction=1.0):
    """Viscosity of a glycerol–water mixture, Pa·s (Cheng 2008).

    Parameters
    ----------
    temperature : float, K
    mass_fraction : float
        Glycerol mass fraction in [0, 1] (1 = pure glycerol).
    """
    t = as_array(temperature, "temperature")
    cm = as_array(mass_fraction, "mass_fraction")
    if np.any(cm < 0) or np.any(cm > 1):
        raise ValueError(f"mass_fraction: expected a value in [0, 1], got {cm}")
    if np.any(t <= 273.0) or np.any(t >= 373.0):
        raise ValueError(f"temperature: expected 273 K < T < 373 K, got {t}")
    tc = t - 273.15
    mu_w = 1.790 * np.exp((-1230.0 - tc) * tc / (36100.0 + 360.0 * tc))
    mu_g = 12100.0 * np.exp((-1233.0 + tc) * tc / (9900.0 + 70.0 * tc))
    a = 0.705 - 0.0017 * tc
    b = (4.9 + 0.036 * tc) * a**2.5
    alpha = 1.0 - cm + a * b * cm * (1.0 - cm) / (a * cm + b * (1.0 - cm))
    return 1e-3 * mu_w**alpha * mu_g ** (1.0 - alpha)


def stokes_drag(viscosity, radius):
    """Bulk Stokes drag γ0 = 6πηr, N·s/m."""
    return 6.0 * np.pi * as_positive(viscosity, "viscosity") * as_positive(radius, "radius")


def _check_height(height, radius):
    h = as_array(height, "height")
    r = as_positive(radius, "radius")
    if np.any(h <= r):
        raise ValueError(f"height: expected the centre height above the wall > radius "
                         f"({r} m), got min {np.min(h)} m")
    return h, r


def faxen_factor(height, radius):
    """γ∥/γ0 for motion parallel to a plane wall (Faxén), height of the centre in m."""
    h, r = _check_height(height, radius)
    e = r / h
    return 1.0 / (1.0 - 9.0 / 16.0 * e + e**3 / 8.0 - 45.0 / 256.0 * e**4 - e**5 / 16.0)


def brenner_factor(height, radius, terms=200):
    """γ⊥/γ0 for motion perpendicular to a plane wall, Brenner's exact series."""
    h, r = _check_height(height, radius)
    al = np.arccosh(h / r)[..., None]
    n = np.arange(1, terms + 1, dtype=float)
    # once (2n+1)α is large the bracket's ratio tends to 1 and the term to 0; cap the
    # exponent so that sinh does not overflow and let those terms vanish exactly
    arg = np.minimum((n + 0.5) * al, 300.0)
    num = 2.0 * np.sinh(2.0 * arg) + (2 * n + 1) * np.sinh(2 * al)
    den = 4.0 * np.sinh(arg) ** 2 - (2 * n + 1) ** 2 * np.sinh(al) ** 2
    ratio = np.where((n + 0.5) * al < 300.0, num / den, 1.0)
    terms_ = n * (n + 1) / ((2 * n - 1) * (2 * n + 3)) * (ratio - 1.0)
    return 4.0 / 3.0 * np.sinh(al[..., 0]) * np.sum(terms_, axis=-1)


def perpendicular_factor(height, radius):
    """γ⊥/γ0, closed form of Schäffer et al. (2007) (< 0.1 % from Brenner for h/r >= 1.1)."""
    h, r = _check_height(height, radius)
    e = r / h
    return 1.0 / (1.0 - 9.0 / 8.0 * e + 0.5 * e**3 - 57.0 / 100.0 * e**4 + e**5 / 5.0
                  + 7.0 / 200.0 * e**11 - e**12 / 25.0)


@dataclass(frozen=True)
class Fluid:
    """A Newtonian fluid.

    Parameters
    ----------
    viscosity : float
        Dynamic viscosity η, Pa·s.
    temperature : float
        Temperature, K.
    name : str
    """

    viscosity: float
    temperature: float = 295.0
    name: str = "fluid"

    def __post_init__(self):
        object.__setattr__(self, "viscosity", as_positive(self.viscosity, "viscosity"))
        object.__setattr__(self, "temperature", as_positive(self.temperature, "temperature"))

    @classmethod
    def water(cls, temperature=295.0) -> Fluid:
        """Water at ``temperature`` (K)."""
        return cls(float(water_viscosity(temperature)), temperature, "water")

    @classmethod
    def glycerol(cls, temperature=295.0, mass_fraction=1.0) -> Fluid:
        """Glycerol (or a glycerol–water mixture of the given mass fraction)."""
        return cls(float(glycerol_viscosity(temperature, mass_fraction)), temperature,
                   f"glycerol ({mass_fraction:.0%})")

    def drag(self, radius, height=None):
        """Drag coefficients (γx, γy, γz), N·s/m, optionally near a wall below (z = 0).

        Parameters
        ----------
        radius : float
            Sphere radius, m.
        height : float, optional
            Height of the sphere centre above the cover glass, m (None: bulk).
        """
        g0 = stokes_drag(self.viscosity, radius)
        if height is None:
            return np.full(3, g0)
        par = float(faxen_factor(height, radius))
        perp = float(perpendicular_factor(height, radius))
        return g0 * np.array([par, par, perp])

    def diffusion(self, radius, height=None):
        """Diffusion coefficients k_BT/γ per axis, m²/s."""
        return BOLTZMANN * self.temperature / self.drag(radius, height)
