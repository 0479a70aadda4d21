"""The stability map's verdict: measured stable region against πγ/(2τ_D), and its figure.

For each (loop delay, camera rate) column of a ``stability_map`` sweep the measured
boundary lies between the largest stable K_p fraction below the first unstable one and
that unstable fraction; it *agrees with theory within the grid resolution* when the
continuous-loop limit (fraction 1) lies in that bracket and no cell away from it
disagrees with Eq. 3.8's verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..results import FitResult


@dataclass
class StabilityMapResult(FitResult):
    """Summary of a stability-map sweep (SI).

    Attributes
    ----------
    fractions : (k,) K_p / (πγ/(2τ_D)) grid
    delay_samples : (d,) frames; camera_rate : (r,) Hz
    delay : (d, r) s — the twin's effective loop delay τ_D
    stable : (k, d, r) bool — measured
    theory_stable : (k, d, r) bool — Eq. 3.8 (fraction < 1)
    std : (k, d, r, 3) m
    kp_over_drag : (k, d, r) 1/s — K_p/γ (the same on every axis)
    lower, upper : (d, r) — the measured boundary bracket in fractions (NaN: none)
    """

    fractions: np.ndarray
    delay_samples: np.ndarray
    camera_rate: np.ndarray
    delay: np.ndarray
    stable: np.ndarray
    theory_stable: np.ndarray
    std: np.ndarray
    kp_over_drag: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def mismatches(self) -> int:
        """Cells where the measured verdict differs from Eq. 3.8's."""
        return int(np.count_nonzero(self.stable != self.theory_stable))

    @property
    def agrees(self) -> bool:
        """Limit 1 inside every column's bracket and no mismatched cell."""
        inside = (self.lower < 1.0) & (1.0 <= self.upper)
        return bool(np.all(inside) and self.mismatches == 0)

    @property
    def resolution(self) -> float:
        """Largest spacing of the fraction grid around 1 (the test's tolerance)."""
        f = self.fractions
        below, above = f[f < 1.0], f[f >= 1.0]
        if below.size == 0 or above.size == 0:
            return float("nan")
        return float(above.min() - below.max())

    def to_dict(self) -> dict:
        return {"fractions": self.fractions.tolist(),
                "delay_samples": self.delay_samples.tolist(),
                "camera_rate_Hz": self.camera_rate.tolist(), "delay_s": self.delay.tolist(),
                "stable": self.stable.tolist(), "theory_stable": self.theory_stable.tolist(),
                "std_m": self.std.tolist(), "lower": self.lower.tolist(),
                "upper": self.upper.tolist(), "mismatches": self.mismatches,
                "agrees": self.agrees, "resolution": self.resolution}

    def report(self) -> str:
        lines = [f"stability map: {self.stable.size} points, {self.mismatches} disagree "
                 f"with Eq. 3.8; boundary within the grid resolution "
                 f"({self.resolution:.3g} of πγ/(2τ_D)): {'yes' if self.agrees else 'no'}"]
        for j, n in enumerate(self.delay_samples):
            for k, r in enumerate(self.camera_rate):
                lines.append(f"  {r:7.1f} Hz, {int(n)} frame(s), τ_D = "
                             f"{self.delay[j, k] * 1e3:6.2f} ms: stable up to "
                             f"{self.lower[j, k]:.3g}, unstable from {self.upper[j, k]:.3g}")
        return "\n".join(lines)

    def plot(self, fig=None):
        """Measured stable/unstable points in (τ_D, K_p/γ) against K_p/γ = π/(2τ_D)."""
        from ..report.stability_map import stability_map_figure
        return stability_map_figure(self, fig)


def stability_summary(result) -> StabilityMapResult:
    """Summarize a ``stability_map`` :class:`~magprobe.sweeps.SweepResult` (product grid)."""
    g = result.grid
    need = ("kp_fraction", "delay_samples", "camera_rate")
    if not g.product or set(g.names) != set(need):
        raise ValueError(f"result: expected a product grid over {need}, got {g.names}")
    if not result.complete:
        raise ValueError("result: expected a complete sweep (some points are not done)")
    ds = result.to_xarray().transpose(*need, ...)
    fr = np.asarray(ds["kp_fraction"].values, float)
    order = np.argsort(fr)
    ds = ds.isel(kp_fraction=order)
    fr = fr[order]
    stable = np.asarray(ds["stable"].values, bool)
    theory = np.asarray(ds["theory_stable"].values, bool)
    delay = np.asarray(ds["delay"].values, float)[0]
    kp = np.asarray(ds["kp"].values, float)
    limit = np.asarray(ds["limit_kp"].values, float)
    kp_over_drag = (kp / limit)[..., 0] * 0.5 * np.pi / np.asarray(ds["delay"].values)
    lower = np.full(delay.shape, np.nan)
    upper = np.full(delay.shape, np.nan)
    for j in range(delay.shape[0]):
        for k in range(delay.shape[1]):
            col = stable[:, j, k]
            bad = np.flatnonzero(~col)
            first_bad = bad[0] if bad.size else None
            if first_bad is not None:
                upper[j, k] = fr[first_bad]
            good = np.flatnonzero(col[:first_bad]) if first_bad is not None else \
                np.flatnonzero(col)
            if good.size:
                lower[j, k] = fr[good[-1]]
    return StabilityMapResult(fractions=fr, delay_samples=np.asarray(ds["delay_samples"].values),
                              camera_rate=np.asarray(ds["camera_rate"].values, float),
                              delay=delay, stable=stable, theory_stable=theory,
                              std=np.asarray(ds["std"].values, float),
                              kp_over_drag=kp_over_drag, lower=lower, upper=upper)
