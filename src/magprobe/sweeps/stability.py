"""The stability map's verdict: measured stable region against πγ/(2τ_D), and its figure.

For each (loop delay, camera rate) column of a ``stability_map`` sweep the measured
boundary lies between the largest stable K_p fraction below the first unstable one and
that unstable fraction; it *agrees with theory within the grid resolution* when the
continuous-loop limit (fraction 1 of the controller's calibrated πγ̂/(2τ̂_D)) lies in
that bracket and no cell away from it disagrees with Eq. 3.8's verdict.  The twin's
own limit πγ/(2τ_D) scores the same bracket (``true_bracket``).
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
    delay : (d, r) s — the controller's loop delay τ̂_D (from its calibration)
    stable : (k, d, r) bool — measured
    theory_stable : (k, d, r) bool — Eq. 3.8 (fraction < 1)
    std : (k, d, r, 3) m
    kp_over_drag : (k, d, r) 1/s — K_p/γ (the same on every axis)
    lower, upper : (d, r) — the measured boundary bracket in fractions (NaN: none)
    true_delay : (d, r) s — the twin's effective loop delay τ_D (score)
    true_fraction : (k, d, r) — commanded K_p / the twin's πγ/(2τ_D), largest over the
        axes (score; NaN when the sweep did not record the twin's limit)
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
    true_delay: np.ndarray = None
    true_fraction: np.ndarray = None

    def _bracket(self, values):
        """``values`` (k, d, r) at each column's (lower, upper) fraction, (d, r, 2)."""
        out = np.full(self.lower.shape + (2,), np.nan)
        for i, edge in enumerate((self.lower, self.upper)):
            for j, k in np.ndindex(edge.shape):
                hit = np.flatnonzero(self.fractions == edge[j, k])
                if hit.size:
                    out[j, k, i] = values[hit[0], j, k]
        return out

    @property
    def true_bracket(self) -> np.ndarray:
        """The measured boundary bracket in units of the twin's πγ/(2τ_D), (d, r, 2)."""
        if self.true_fraction is None:
            return np.full(self.lower.shape + (2,), np.nan)
        return self._bracket(self.true_fraction)

    @property
    def agrees_with_truth(self) -> bool:
        """The twin's limit (true fraction 1) inside every measured bracket."""
        b = self.true_bracket
        return bool(np.all((b[..., 0] < 1.0) & (1.0 <= b[..., 1])))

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
                "agrees": self.agrees, "resolution": self.resolution,
                "true_delay_s": None if self.true_delay is None else self.true_delay.tolist(),
                "true_bracket": self.true_bracket.tolist(),
                "agrees_with_truth": self.agrees_with_truth}

    def report(self) -> str:
        lines = [f"stability map: {self.stable.size} points, {self.mismatches} disagree "
                 f"with Eq. 3.8; boundary within the grid resolution "
                 f"({self.resolution:.3g} of πγ/(2τ_D)): {'yes' if self.agrees else 'no'}"]
        tb = self.true_bracket
        for j, n in enumerate(self.delay_samples):
            for k, r in enumerate(self.camera_rate):
                true = "" if self.true_delay is None else (
                    f"; twin τ_D = {self.true_delay[j, k] * 1e3:.2f} ms, bracket "
                    f"[{tb[j, k, 0]:.3g}, {tb[j, k, 1]:.3g}] of its πγ/(2τ_D)")
                lines.append(f"  {r:7.1f} Hz, {int(n)} frame(s), τ̂_D = "
                             f"{self.delay[j, k] * 1e3:6.2f} ms: stable up to "
                             f"{self.lower[j, k]:.3g}, unstable from {self.upper[j, k]:.3g}"
                             + true)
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
    true_delay = true_fraction = None
    if "true_limit_kp" in ds:
        true_delay = np.asarray(ds["true_delay"].values, float)[0]
        true_fraction = np.max(kp / np.asarray(ds["true_limit_kp"].values, float), axis=-1)
    return StabilityMapResult(fractions=fr, delay_samples=np.asarray(ds["delay_samples"].values),
                              camera_rate=np.asarray(ds["camera_rate"].values, float),
                              delay=delay, stable=stable, theory_stable=theory,
                              std=np.asarray(ds["std"].values, float),
                              kp_over_drag=kp_over_drag, lower=lower, upper=upper,
                              true_delay=true_delay, true_fraction=true_fraction)
