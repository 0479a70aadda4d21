"""The bead as a scanning probe: the sample loop, approach/touchdown and the force clamp.

:class:`ScanProbe` runs the twin (any :class:`magprobe.plant.Plant`) sample by sample:
a P position loop with feedback linearization (the calibrated controller model of a
:class:`~magprobe.experiments.settings.TrapSettings`, optimal allocator) holds x, y at
the set-point; z has a soft gain ``kz`` so that a force loop
around it can press the bead on the sample: the set-point z_d integrates the error
between the set contact force and the estimated external force F̂_z of a
:class:`magprobe.estimation.JointEstimator` (the controller never sees the truth).

Contact-height physics: a bead pushed with a constant force F on a hard wall
fluctuates above it with an exponential gap distribution of mean k_B T/F (the
Boltzmann factor of the potential F·g); :func:`contact_height` finds the wall from the
lower edge of the measured heights (an exponentially modified Gaussian fit).  Near
the wall the drag grows (Brenner: γ⊥/γ0 ≈ r/gap), so the gap relaxes in about
r γ0/F (≈ 0.6 s at 0.15 pN for the 4.5 µm bead in water), whatever the push: a pixel
needs a dwell of several of those for an unbiased edge.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .. import progress as sim_progress
from .._validation import as_array, as_int, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE
from ..results import FitResult


def block_stderr(x, blocks=8) -> float:
    """Standard error of the mean of a correlated series from ``blocks`` block means."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        raise ValueError(f"x: expected at least 2 finite samples, got {x.size}")
    b = max(2, min(blocks, x.size // 4))
    if x.size < 2 * b:
        return float(np.std(x) / np.sqrt(max(x.size - 1, 1)))
    means = np.array([c.mean() for c in np.array_split(x, b)])
    return float(np.std(means, ddof=1) / np.sqrt(b))


def mean_gap(force, stiffness=0.0, temperature=ROOM_TEMPERATURE):
    """Mean thermal gap (m) above a hard wall of a bead pushed with mean contact force
    ``force`` (N) by F0 + k·g (a push F0 at contact stiffening with ``stiffness`` k, N/m,
    the soft vertical position loop).

    Boltzmann p(g) ∝ exp(−(F0 g + k g²/2)/k_BT), g ≥ 0.  Integrating U′ e^{−U/k_BT} by
    parts gives ⟨F0 + k g⟩ = k_BT p(0) = k_BT/Z with Z = √(πk_BT/2k)·erfcx(F0/√(2k k_BT)),
    solved for F0; ⟨g⟩ = (⟨F⟩ − F0)/k (→ k_BT/⟨F⟩ as k → 0).
    """
    from scipy.optimize import brentq
    from scipy.special import erfcx
    f = as_positive(force, "force")
    k = as_positive(stiffness, "stiffness", allow_zero=True)
    kt = BOLTZMANN * as_positive(temperature, "temperature")
    if k == 0.0 or k * kt / f**2 < 1e-6:
        return kt / f
    s = np.sqrt(2 * k * kt)

    def resid(f0):
        return kt / (np.sqrt(np.pi * kt / (2 * k)) * erfcx(f0 / s)) - f
    lo = -10 * s
    while resid(lo) > 0:
        lo *= 2
    f0 = brentq(resid, lo, f, xtol=1e-18, rtol=1e-12)
    return float((f - f0) / k)


def _edge(z):
    from scipy import stats
    sd = max(float(np.std(z)), 1e-12)
    k, loc, scale = stats.exponnorm.fit(z, 2.0, loc=float(np.min(z)) + sd / 4, scale=sd / 4)
    return loc, k * scale


#: Frames averaged for the blur extrapolation of the edge method (see contact_height).
BLUR_FRAMES = 4

#: Lags (frames) of the MSD slope in :func:`msd_diffusivity`.
MSD_LAGS = 5


def msd_diffusivity(z, dt, lags=MSD_LAGS, segment=256) -> float:
    """Diffusivity (m²/s) from the slope of the mean squared displacement of the
    sampled heights ``z`` (m, NaN for dropped frames) over lags 1..``lags`` × ``dt`` (s).

    A frame that averages the position over its exposure and white camera noise only
    shift the MSD by a constant (2σ² − 2D·t_exposure/3 for lags ≥ the exposure), so the
    slope 2D is free of both; the lags stay far below the gap's relaxation time.  A
    slow vertical drift v (the force loop re-pressing the bead after a step) would add
    v²τ² to the MSD: the lag-τ displacements are taken about their mean within each
    ``segment`` of frames (0.16 s at 1606 Hz), which removes it (the thermal part
    loses a fraction ≈ τ/(segment·dt) ≤ 2 %, corrected).
    """
    z = np.asarray(z, dtype=float)
    dt = as_positive(dt, "dt")
    k = np.arange(1, as_int(lags, "lags", minimum=2) + 1)
    seg = as_int(segment, "segment", minimum=4 * k[-1])
    if z.size < 4 * k[-1]:
        raise ValueError(f"z: expected at least {4 * k[-1]} samples, got {z.size}")
    msd = []
    for j in k:
        num, den = 0.0, 0
        for c in range(0, z.size - j, seg):
            d = z[c + j:c + seg + j] - z[c:c + seg][:max(0, z.size - j - c)]
            d = d[np.isfinite(d)]
            if d.size > 2 * j:
                # removing the mean of n overlapping lag-j steps removes ≈ (j/n) of
                # their thermal variance: rescale by n/(n − j)
                num += np.sum((d - d.mean()) ** 2) * d.size / (d.size - j)
                den += d.size
        if den == 0:
            raise ValueError("z: no finite displacement at lag " + str(j))
        msd.append(num / den)
    slope = np.polyfit(k * dt, np.asarray(msd), 1)[0]
    return float(slope / 2)


def gap_from_diffusivity(diffusivity, radius, drag, temperature=ROOM_TEMPERATURE,
                         roughness=1e-8) -> float:
    """Mean gap (m) of a bead above a hard wall whose measured perpendicular
    diffusivity is ``diffusivity`` (m²/s): D⊥(g) = k_BT/(γ0 f⊥(r + max(g, roughness)))
    with Brenner's exact series f⊥ (:func:`magprobe.fluid.brenner_factor`), ``drag`` γ0
    the bulk drag (N·s/m, calibrated) and ``roughness`` (m) the gap below which the
    lubrication drag stops growing (the series diverges at contact).

    1/f⊥ is nearly linear in g (2 % off at g = 27 nm), so the mean D over a dwell fixes
    the mean gap whatever its distribution, except below the floor: there the gap is
    taken as exponential (Boltzmann at a constant push, memoryless), E[1/f⊥] =
    (1 − e^{−m/λ})/f⊥(r + m) + e^{−m/λ} E[1/f⊥(r + m + λX)], X ~ Exp(1), solved for
    the mean gap λ.  Returns inf when D reaches the bulk value (no wall in reach).
    """
    from scipy.optimize import brentq
    r = as_positive(radius, "radius")
    g0 = as_positive(drag, "drag")
    m = as_positive(roughness, "roughness", allow_zero=True)
    kt = BOLTZMANN * as_positive(temperature, "temperature")
    d = float(diffusivity)
    if not np.isfinite(d):
        raise ValueError(f"diffusivity: expected a finite value, got {d}")
    psi = d * g0 / kt                     # the measured γ0/γ⊥ = E[1/f⊥]
    x, w, log_s, log_inv = _brenner_table()

    def inv(g):                           # 1/f⊥ at gap g (log–log table)
        return np.exp(np.interp(np.log(g / r), log_s, log_inv))

    def mean_inv(lam):
        tail = np.sum(w * inv(m + lam * x))
        if m == 0:
            return tail
        q = np.exp(-m / lam)
        return (1 - q) * inv(m) + q * tail
    lo, hi = 1e-12, 1e-4
    if psi <= mean_inv(lo):
        return 0.0
    if psi >= mean_inv(hi):
        return math.inf
    return float(brentq(lambda lam: mean_inv(lam) - psi, lo, hi, xtol=1e-13, rtol=1e-10))


@functools.cache
def _brenner_table():
    """Gauss–Laguerre nodes and weights (40) and log(1/f⊥) of Brenner's series on a
    grid of log(g/r) from 1e-3 to 1e3 (below: the lubrication limit 1/f⊥ → g/r;
    interpolation error < 1e-4 relative)."""
    from ..fluid import brenner_factor
    x, w = np.polynomial.laguerre.laggauss(40)
    log_s = np.linspace(np.log(1e-3), np.log(1e3), 600)
    log_inv = -np.log(brenner_factor(1.0 + np.exp(log_s), 1.0, terms=600))
    lim = np.log(1e-9)
    return x, w, np.r_[lim, log_s], np.r_[lim, log_inv]


def contact_height(z, force, radius, temperature=ROOM_TEMPERATURE, stiffness=0.0,
                   method="edge", blocks=4, *, dt=None, drag=None, exposure=0.0,
                   roughness=1e-8):
    """Surface height (m) under the bead and its standard error from the centre heights
    ``z`` (m, one per camera frame) and estimated contact forces ``force`` (N) of one
    clamped dwell.

    ``method="diffusion"`` (the near-wall drag of a real sample): the wall slows the
    bead's vertical diffusion in proportion to the gap (Brenner: γ⊥/γ0 ≈ r/g), so the
    slope of the MSD of z (:func:`msd_diffusivity`, frame period ``dt`` s) gives the
    mean gap over the dwell (:func:`gap_from_diffusivity`, bulk ``drag`` γ0 N·s/m from
    the calibration, ``roughness`` m) and H = ⟨z⟩ − r − ⟨g⟩.  The gap's slow
    fluctuations (relaxation time r γ0/F, ≈ 0.6 s at 0.15 pN) cancel between ⟨z⟩ and
    ⟨g⟩: the error is that of the MSD slope, independent between blocks, and the
    dwell needs no equilibrium; the stated error adds the slow error of the floor
    correction (the floor correction × √(2τ/T), τ = r γ0/F̂, T the dwell).

    ``method="edge"`` (a wall without hydrodynamics, the twin's idealised case):
    z = H + r + g + n with the thermal gap g ≥ 0 exponential (Boltzmann for a constant
    push) and n Gaussian (camera noise), i.e. an exponentially modified Gaussian whose
    location is H + r (``scipy.stats.exponnorm`` fit).  A frame averages the position
    over its ``exposure`` (fraction of ``dt``), which lifts the edge in proportion to
    the bead's diffusion length over the window (√window, measured on the twin); the
    edge is refitted on means of :data:`BLUR_FRAMES` frames and extrapolated to zero
    window, and half that correction enters the stated error as its model error.

    ``method="boltzmann"``: ⟨z⟩ − r − :func:`mean_gap` (needs the true contact force
    and an equilibrium gap).  The standard error is the spread of ``blocks`` block
    estimates / √blocks.
    """
    z_all = np.asarray(z, dtype=float)
    z = z_all[np.isfinite(z_all)]
    if z.size < 8:
        raise ValueError(f"z: expected at least 8 finite heights of the dwell, got {z.size}")
    radius = as_positive(radius, "radius")
    force = np.asarray(force, dtype=float)
    if not np.any(np.isfinite(force)):
        raise ValueError("force: expected finite contact forces, got none")
    fm = float(np.nanmean(force))
    if not fm > 0:
        raise ValueError(f"force: expected a positive mean contact force, got {fm} N")
    if method == "boltzmann":
        g = mean_gap(fm, stiffness, temperature)
        dg = g - mean_gap(fm * 1.01, stiffness, temperature)
        ef = block_stderr(force)
        return (float(np.mean(z)) - radius - g,
                float(np.hypot(block_stderr(z), dg / (0.01 * fm) * ef)))
    if method not in ("edge", "diffusion"):
        raise ValueError(f"method: expected 'diffusion', 'edge' or 'boltzmann', got "
                         f"{method!r}")
    if z.size < 8 * blocks:
        raise ValueError(f"z: expected at least {8 * blocks} finite samples, got {z.size}")
    if method == "diffusion":
        if dt is None or drag is None:
            raise TypeError("contact_height: method='diffusion' needs dt and drag")
        need = blocks * 4 * MSD_LAGS   # each block feeds msd_diffusivity
        if z_all.size < need:
            raise ValueError(f"z: method='diffusion' with blocks={blocks} expected at least "
                             f"{need} samples (each block needs {4 * MSD_LAGS} for "
                             f"its MSD over {MSD_LAGS} lags), got {z_all.size}")

        def est(zz):
            g = gap_from_diffusivity(msd_diffusivity(zz, dt), radius, drag, temperature,
                                     roughness)
            if not np.isfinite(g):
                raise ValueError("z: the bead diffuses as in bulk liquid (no contact)")
            return float(np.nanmean(zz)) - radius - g
        h = est(z_all)
        parts = np.array([est(c) for c in np.array_split(z_all, blocks)])
        # the floor's share of the gap (how long the bead spends below the roughness)
        # drifts with the gap itself, on the relaxation time r γ0/F: a slow error
        # common to the blocks; taken as the floor correction × √(2τ/T)
        d_all = msd_diffusivity(z_all, dt)
        floor = abs(gap_from_diffusivity(d_all, radius, drag, temperature, roughness)
                    - gap_from_diffusivity(d_all, radius, drag, temperature, 0.0))
        tau = radius * drag / fm
        slow = floor * min(1.0, np.sqrt(2 * tau / (z_all.size * dt)))
        return h, float(np.hypot(np.std(parts, ddof=1) / np.sqrt(blocks), slow))
    loc, _ = _edge(z)
    parts = np.array([_edge(c)[0] for c in np.array_split(z, blocks)])
    err = float(np.std(parts, ddof=1) / np.sqrt(blocks))
    e = as_positive(exposure, "exposure", allow_zero=True)
    if e > 0 and z.size >= 8 * blocks * BLUR_FRAMES:
        n = (z.size // BLUR_FRAMES) * BLUR_FRAMES
        loc_w, _ = _edge(z[:n].reshape(-1, BLUR_FRAMES).mean(axis=1))
        c = (loc_w - loc) / (np.sqrt(e + BLUR_FRAMES - 1) - np.sqrt(e))
        bias = c * np.sqrt(e)
        loc -= bias
        err = float(np.hypot(err, 0.5 * bias))
    return float(loc - radius), err


@dataclass
class Samples:
    """Per-sample record (SI): t (n,), position, setpoint, force (F̂_E), true_position,
    true_force (n, 3); ``true_force`` is −(true magnetic force), which the contact force
    balances on average in static contact (scoring only)."""

    t: np.ndarray
    position: np.ndarray
    setpoint: np.ndarray
    force: np.ndarray
    true_position: np.ndarray
    true_force: np.ndarray


class ScanProbe:
    """Closed-loop probe on a plant with the joint Kalman force estimator.

    Parameters
    ----------
    plant : magprobe.plant.Plant
        The twin (``magprobe.twin.Twin``) or another plant in the camera frame {m}.
    drag : float or array (3,), N·s/m
        Calibrated drag (PSD fit); sets the lateral gain and the estimator's γ₀.
    delay : float, samples
        Loop delay (a PSD fit's τ_D × rate); the estimator's ``delay``.
    model : magprobe.ForceModel, optional
        The controller's (calibrated or nominal) current-input model in {m} for the
        allocator (default: the nominal hexapole model).
    estimator_model : magprobe.ForceModel, optional
        Model of the measured currents for the estimator (default: ``model``).
    kp_fraction : float
        Lateral gain as a fraction of the stability limit πγ/(2τ_D).
    kz : float, N/m
        Soft vertical gain (the force loop moves z_d against it).
    force_loop_bandwidth : float, Hz
        Crossover of the integral force loop (below the estimator's bandwidth).
    force_bandwidth : float, Hz
        The estimator's force bandwidth.
    noise, exposure, temperature : estimator settings (m, fraction, K).
    height_method : {"diffusion", "edge", "boltzmann"}
        How a clamped dwell becomes a height (:func:`contact_height`): "diffusion"
        (default; a sample with near-wall hydrodynamics) or "edge" (a wall without).
    roughness : float, m
        The gap below which the lubrication drag stops growing ("diffusion" method).
    """

    def __init__(self, plant, drag, delay, *, model=None, estimator_model=None, kp_fraction=0.3,
                 kz=1e-6, force_loop_bandwidth=1.0, force_bandwidth=4.4, noise=0.0,
                 exposure=0.0, temperature=ROOM_TEMPERATURE, height_method="diffusion",
                 roughness=1e-8):
        from ..control.controllers import PController, stability_limit
        from ..estimation.joint import JointEstimator
        from ..experiments.common import controller_model, make_allocator
        self.plant = plant
        self.dt = as_positive(plant.camera_period, "plant.camera_period")
        g = np.broadcast_to(as_array(drag, "drag"), (3,)).astype(float)
        kp = kp_fraction * stability_limit(g, delay * self.dt)
        self.kz = as_positive(kz, "kz")
        kp = np.array([kp[0], kp[1], self.kz])
        self.controller = PController(kp)
        self.allocator = make_allocator("optimal", controller_model() if model is None
                                        else model)
        self.model = self.allocator.model
        # drag held at its calibrated value: in contact the bead hardly moves, 1/γ is
        # unobservable and a random walk of it scales F̂ without bound
        self.estimator = JointEstimator(1.0 / self.dt, delay, g, temperature, noise=noise,
                                        exposure=exposure, force_bandwidth=force_bandwidth,
                                        drag_walk=0.0, drag_uncertainty=1e-3,
                                        model=self.model if estimator_model is None
                                        else estimator_model)
        self.temperature = temperature
        self.drag = g
        self.exposure = as_positive(exposure, "exposure", allow_zero=True)
        if height_method not in ("diffusion", "edge", "boltzmann"):
            raise ValueError(f"height_method: expected 'diffusion', 'edge' or 'boltzmann', "
                             f"got {height_method!r}")
        self.height_method = height_method
        self.roughness = as_positive(roughness, "roughness", allow_zero=True)
        self.f_loop = as_positive(force_loop_bandwidth, "force_loop_bandwidth")
        self.setpoint = np.zeros(3)
        self.force = np.zeros(3)
        self.force_offset = np.zeros(3)
        self.position = np.zeros(3)
        self.t = 0.0
        self._unreported = 0.0

    @classmethod
    def from_settings(cls, plant, settings, **kwargs) -> ScanProbe:
        """A probe with the drag, loop delay and current model of ``settings`` (a
        :class:`magprobe.experiments.settings.TrapSettings`: a calibration made from data
        or nominal priors, never the twin's truth); τ_D becomes the estimator's delay in
        samples (:func:`magprobe.estimation.joint.delay_samples`)."""
        from ..estimation.joint import delay_samples
        rate = 1.0 / as_positive(plant.camera_period, "plant.camera_period")
        return cls(plant, settings.drag, delay_samples(settings.delay, rate),
                   model=settings.model("current"), **kwargs)

    def relaxation_time(self, force_set, radius=2.25e-6) -> float:
        """The gap's relaxation time r·γ0/F (s) at contact force ``force_set`` (N).

        Near the wall γ⊥ ≈ γ0 r/g (Brenner's lubrication limit), so a gap pushed by F
        relaxes as dg/dt = −F g/(r γ0): exponentially with τ = r γ0/F whatever the gap;
        the thermal gap (mean k_BT/F) fluctuates on the same time (its dynamics is a
        Cox–Ingersoll–Ross process with mean-reversion rate 1/τ).  γ0: the calibrated
        vertical (bulk) drag.  ≈ 0.6 s at 0.15 pN for the 4.5 µm bead in water.
        """
        return as_positive(radius, "radius") * float(self.drag[2]) / _check_force(force_set)

    def height(self, samples, radius=2.25e-6, method=None) -> tuple[float, float]:
        """(surface height, stderr), m, of a clamped dwell (:func:`contact_height` with
        this probe's method, frame period, calibrated drag, exposure and temperature)."""
        return contact_height(samples.position[:, 2], samples.force[:, 2], radius,
                              self.temperature, self.kz,
                              method=self.height_method if method is None else method,
                              dt=self.dt, drag=float(self.drag[2]), exposure=self.exposure,
                              roughness=self.roughness)

    def gap(self, samples, radius=2.25e-6) -> float:
        """Mean gap (m) below the bead over ``samples``, read from its vertical
        diffusion (:func:`msd_diffusivity`, :func:`gap_from_diffusivity`; inf when it
        diffuses as in bulk liquid)."""
        z = samples.position[:, 2]
        return gap_from_diffusivity(msd_diffusivity(z, self.dt, segment=z.size), radius,
                                    float(self.drag[2]), self.temperature, self.roughness)

    def settle_contact(self, force_set, max_wait, chunk=0.1, gaps=2.5,
                       radius=2.25e-6) -> float:
        """Hold the contact force until the bead is back in contact: until the gap read
        from a ``chunk`` s of its diffusion (:meth:`gap`) is below ``gaps`` × k_BT/F, or
        ``max_wait`` s.  A bead climbing a step flies off it by up to ~0.25 µm and comes
        back in about a second; its height then reads with an error ∝ the gap.  Only
        for the "diffusion" height method (returns 0 otherwise); returns the time
        waited, s."""
        if self.height_method != "diffusion":
            return 0.0
        limit = gaps * BOLTZMANN * self.temperature / _check_force(force_set)
        waited = 0.0
        while waited < max_wait:
            s = self.run(chunk, force_set=force_set)
            waited += chunk
            try:
                if self.gap(s, radius) < limit:
                    break
            except ValueError:          # too few finite frames in the chunk: wait on
                continue
        return waited

    # ------------------------------------------------------------ one sample
    def step(self, record=None, force_set=None):
        """One camera sample; with ``force_set`` (N, upward contact force) the force loop
        moves z_d.  Appends to ``record`` (dict of lists) when given."""
        m = self.plant.measure()
        p = m.position if m.frame_ok else self.position
        self.position = p
        if force_set is not None:
            # error clipped to ±F_set: z_d moves at most 2π f_loop F_set/k_z (no wind-up
            # from a force transient at an edge lifting the bead off by microns)
            err = min(max(force_set - self.force[2], -force_set), force_set)
            self.setpoint[2] -= self.dt * 2 * np.pi * self.f_loop * err / self.kz
        f_d = self.controller.update(self.setpoint - p, self.dt)
        u = np.asarray(self.allocator.solve(p, f_d), dtype=float)
        self.plant.apply(u)
        # the loop's model force only when the estimator has no model of its own (it
        # then reads the measured currents instead): one force evaluation per sample
        mf = self.estimator.model_force_of(
            m, self.model.force(p, u) if self.estimator.model is None else None)
        out = self.estimator.update(m.position if m.frame_ok else np.full(3, np.nan), mf)
        f = out[:, 0]
        if np.all(np.isfinite(f)):
            self.force = f - self.force_offset
        self.t = m.t
        if record is not None:
            tr = m.truth
            record["t"].append(m.t)
            record["position"].append(p.copy())
            record["setpoint"].append(self.setpoint.copy())
            record["force"].append(self.force.copy())
            record["true_position"].append(tr.position if tr is not None else np.full(3, np.nan))
            # static contact: the mean contact force balances the true magnetic push
            record["true_force"].append(-tr.force if tr is not None else np.full(3, np.nan))
        self.plant.advance(self.dt)
        self._unreported += self.dt             # simulated seconds for the progress bars
        if self._unreported >= 0.05:
            sim_progress.advance(self._unreported)
            self._unreported = 0.0

    def run(self, duration, force_set=None, move_to=None, speed=None) -> Samples:
        """Run ``duration`` s (clamped at ``force_set`` N when given); ``move_to`` (x, y) m
        moves the lateral set-point there at ``speed`` m/s (None: a jump)."""
        n = int(round(as_positive(duration, "duration") / self.dt))
        rec = {k: [] for k in ("t", "position", "setpoint", "force", "true_position",
                               "true_force")}
        start = self.setpoint[:2].copy()
        target = None if move_to is None else as_array(move_to, "move_to", shape=(2,))
        for k in range(n):
            if target is not None:
                if speed is None:
                    self.setpoint[:2] = target
                else:
                    d = target - start
                    L = np.linalg.norm(d)
                    frac = min(1.0, (k + 1) * self.dt * speed / L) if L > 0 else 1.0
                    self.setpoint[:2] = start + frac * d
            self.step(rec, force_set)
        return Samples(**{k: np.asarray(v, dtype=float) for k, v in rec.items()})

    # ------------------------------------------------------------ approach
    def approach(self, speed=0.5e-6, force_set=0.15e-12, threshold=None, max_travel=5e-6,
                 dwell=1.0, radius=2.25e-6, fine_speed=300e-9, backoff=150e-9,
                 tare=0.0) -> Touchdown:
        """Lower z_d at ``speed`` (m/s) until F̂_z exceeds ``threshold`` (N, default
        max(2 F_set, 0.25 pN)), then clamp at ``force_set`` for ``dwell`` s.

        The touchdown is the change-point of a hinge fit z = h + s·max(t_c − t, 0) to
        the measured approach curve (as pylake's touchdown fit on force–distance
        curves); the surface height comes from the clamped dwell (:func:`contact_height`).
        Near the wall the drag grows (Brenner) and the moving bead's extra drag reads as
        an external force, so the first trip at ``speed`` only finds the surface
        roughly: the probe backs off by ``backoff`` (m) and repeats at ``fine_speed``.
        If the fine descent finds nothing (a noise trip), the coarse descent resumes,
        within ``max_travel`` (m) in all.  With ``tare`` > 0 (s) the free bead's F̂ is
        first averaged that long and subtracted from then on (a model-error offset;
        the free bead's F̂ noise makes a short tare cost more than it saves on the twin).
        """
        if tare:
            self.tare(tare)
        thr = max(2 * force_set, 0.25e-12) if threshold is None else threshold
        z_start = self.setpoint[2]
        while True:
            travel = max_travel - (z_start - self.setpoint[2])
            self._descend(speed, force_set, threshold, travel, None)
            self.setpoint[2] = self.position[2] + as_positive(backoff, "backoff")
            self.run(0.5)
            try:
                return self._descend(fine_speed, force_set, threshold,
                                     backoff + 3 * thr / self.kz, (dwell, radius))
            except RuntimeError:        # the coarse trip was noise: carry on coarsely
                continue

    def tare(self, duration=0.5):
        """Zero the force reading: average F̂ of the free bead over ``duration`` s."""
        self.force_offset = np.zeros(3)
        s = self.run(duration)
        half = s.t.size // 2
        self.force_offset = np.mean(s.force[half:], axis=0)
        self.force = self.force - self.force_offset
        return self.force_offset.copy()

    def _descend(self, speed, force_set, threshold, max_travel, finish):
        speed = as_positive(speed, "speed")
        force_set = _check_force(force_set)
        if max_travel <= 0:
            raise RuntimeError(f"approach: no contact within the travel from z = "
                               f"{self.setpoint[2] * 1e6:.3g} µm")
        thr = max(2 * force_set, 0.25e-12) if threshold is None else as_positive(threshold,
                                                                                 "threshold")
        rec = {k: [] for k in ("t", "position", "setpoint", "force", "true_position",
                               "true_force")}
        z0 = self.setpoint[2]
        n_max = int(np.ceil(as_positive(max_travel, "max_travel") / speed / self.dt))
        hit = False
        for _ in range(n_max):
            self.setpoint[2] -= speed * self.dt
            self.step(rec)
            if self.force[2] > thr:
                hit = True
                break
        if not hit:
            raise RuntimeError(f"approach: no contact within {max_travel * 1e6:.3g} µm "
                               f"below z = {z0 * 1e6:.3g} µm")
        appr = Samples(**{k: np.asarray(v, dtype=float) for k, v in rec.items()})
        if finish is None:
            return appr
        dwell, radius = finish
        tc, hc, hc_err = _hinge_fit(appr.t, appr.position[:, 2], speed)
        clamp = self.run(dwell, force_set=force_set)
        half = clamp.t.size // 2
        tail = Samples(**{k: getattr(clamp, k)[half:] for k in clamp.__dataclass_fields__})
        h, err = self.height(tail, radius)
        return Touchdown(height=h, stderr=err, contact_time=tc,
                         changepoint_height=hc - radius, changepoint_stderr=hc_err,
                         mean_force=float(np.mean(clamp.force[half:, 2])),
                         approach=appr, clamp=clamp)

    def force_clamp(self, force_set, duration, step_to=None, step_time=None) -> ForceClamp:
        """Hold ``force_set`` (N) for ``duration`` s (in contact); with ``step_to`` (N)
        switch the set force at ``step_time`` s (step response)."""
        f0 = _check_force(force_set)
        if step_to is None:
            s = self.run(duration, force_set=f0)
            return ForceClamp(f0, None, None, s)
        f1 = _check_force(step_to)
        st = as_positive(step_time, "step_time")
        a = self.run(st, force_set=f0)
        b = self.run(duration - st, force_set=f1)
        s = Samples(**{k: np.concatenate([getattr(a, k), getattr(b, k)])
                       for k in a.__dataclass_fields__})
        return ForceClamp(f0, f1, a.t[-1] + self.dt, s)


def _check_force(f):
    f = as_positive(f, "force_set")
    if not 0.02e-12 <= f <= 5e-12:
        raise ValueError(f"force_set: expected a contact force in [0.02, 5] pN (N units), "
                         f"got {f} N")
    return f


def _hinge_fit(t, z, speed):
    """Change-point (t_c, h, stderr of h) of z = h + s·max(t_c − t, 0)."""
    from scipy.optimize import curve_fit
    ok = np.isfinite(z)
    t, z = t[ok], z[ok]
    if t.size < 10:
        return float("nan"), float("nan"), float("nan")

    def f(tt, h, s, tc):
        return h + s * np.maximum(tc - tt, 0.0)
    p0 = (float(np.mean(z[-max(5, z.size // 20):])), speed, float(t[-1] - 0.1))
    try:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            p, cov = curve_fit(f, t, z, p0=p0)
    except RuntimeError:
        return float("nan"), float("nan"), float("nan")
    return float(p[2]), float(p[0]), float(np.sqrt(cov[0, 0]))


@dataclass
class Touchdown(FitResult):
    """Approach and touchdown (SI): surface height under the bead ± stderr (m)."""

    height: float
    stderr: float
    contact_time: float
    changepoint_height: float
    changepoint_stderr: float
    mean_force: float
    approach: Samples
    clamp: Samples

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("height", "stderr", "contact_time",
                                              "changepoint_height", "changepoint_stderr",
                                              "mean_force")}

    def report(self) -> str:
        return (f"touchdown at t = {self.contact_time:.3f} s: surface height "
                f"{self.height * 1e9:.1f} ± {self.stderr * 1e9:.1f} nm at "
                f"{self.mean_force * 1e12:.3f} pN (change-point "
                f"{self.changepoint_height * 1e9:.1f} ± {self.changepoint_stderr * 1e9:.1f} nm, "
                f"centre − radius)")


@dataclass
class ForceClamp(FitResult):
    """A force-clamp record: set force(s) (N), step time (s) and the samples."""

    force_set: float
    step_to: float | None
    step_time: float | None
    samples: Samples

    def statistics(self, start=0.0) -> tuple[float, float, float]:
        """(mean F̂_z, std F̂_z, mean true contact force z) in N after ``start`` s of the
        final set force."""
        s = self.samples
        t0 = (self.step_time if self.step_time is not None else s.t[0]) + start
        w = s.t >= t0
        return (float(np.mean(s.force[w, 2])), float(np.std(s.force[w, 2])),
                float(np.nanmean(s.true_force[w, 2])))

    def to_dict(self) -> dict:
        m, sd, tm = self.statistics(0.3)
        return {"force_set": self.force_set, "step_to": self.step_to,
                "step_time": self.step_time, "mean_force": m, "force_std": sd,
                "true_mean_force": tm}

    def report(self) -> str:
        d = self.to_dict()
        return (f"force clamp at {(self.step_to or self.force_set) * 1e12:.3f} pN: "
                f"F̂ = {d['mean_force'] * 1e12:.3f} ± {d['force_std'] * 1e12:.3f} pN, "
                f"true {d['true_mean_force'] * 1e12:.3f} pN")

    def plot(self):
        from matplotlib.figure import Figure
        fig = Figure(figsize=(6, 3.2))
        ax = fig.add_subplot()
        s = self.samples
        ax.plot(s.t, s.force[:, 2] * 1e12, lw=0.7, label="estimated F̂_z")
        ax.plot(s.t, s.true_force[:, 2] * 1e12, lw=0.4, alpha=0.5, label="true contact")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("contact force (pN)")
        ax.legend()
        return fig


def probe_config(config=None, wall=True):
    """The twin configuration of a scan: ``config`` or the fast mode of the seed's
    1606 Hz setup with 31 bead steps per frame (a free step's thermal spread, ~2 nm,
    stays far below the contact physics); with ``wall`` its drag is the Stokes drag of
    its fluid (the bulk value the near-wall factors multiply)."""
    from ..fluid import stokes_drag
    from ..twin import TwinConfig
    cfg = TwinConfig.seed_1606(mode="fast", fast_substeps=31) if config is None else config
    if wall:
        cfg = cfg.replace(drag=np.full(3, stokes_drag(cfg.fluid.medium.viscosity,
                                                      cfg.bead.radius)))
    return cfg


def twin_probe(surface, *, settings=None, config=None, seed=0, stiffness=math.inf,
               wall=True, noise=1e-9, height_method=None, **kwargs):
    """A fresh twin (fast mode of the seed's 1606 Hz setup by default) with ``surface``
    (a :class:`magprobe.twin.surfaces.Surface`) as its sample, and a
    :class:`ScanProbe` on it.

    Truth-blind: the probe's drag, loop delay and current model come from ``settings``
    (a :class:`~magprobe.experiments.settings.TrapSettings`: the pipeline's
    ``ctx.settings(rate)``, a calibration file, or by default the nominal priors of
    :meth:`TrapSettings.nominal` for the twin's stated fluid); the estimator's camera
    noise is the tracker's stated ``noise`` (m rms, default 1 nm) and its exposure the
    camera's configured exposure fraction (instrument settings).  The twin's truth only
    scores (``Samples.true_*``).

    ``stiffness``: the sample's contact stiffness (N/m; default ``math.inf``, the twin's
    exact one-sided hard wall).  ``wall``: the twin's drag grows near the sample
    (Faxén/Brenner, :meth:`magprobe.twin.surfaces.Surface.contact` with
    ``wall_drag=True``, including the Itô drift k_BT ∇·D) from the Stokes drag of its
    fluid far away; twin physics, not part of control.  ``height_method``: the probe's
    (default "diffusion" with the wall drag, "edge" without: the idealised twin has no
    near-wall hydrodynamics to read the gap from).  Returns (probe, twin)."""
    from ..experiments.settings import TrapSettings
    from ..twin import Twin
    cfg = probe_config(config, wall)
    twin = Twin(cfg, seed=seed)
    twin.set_external_force(surface.contact(stiffness, wall_drag=wall))
    if settings is None:
        settings = TrapSettings.nominal(cfg.camera_rate, fluid=cfg.fluid.medium)
    probe = ScanProbe.from_settings(twin, settings, noise=noise,
                                    exposure=cfg.camera.exposure,
                                    temperature=cfg.temperature,
                                    height_method=height_method or ("diffusion" if wall
                                                                    else "edge"), **kwargs)
    return probe, twin
