"""Maximum-likelihood fit of the position PSD of a trapped bead (Long 2016, Ch. 3, Eq. 3.8).

The spectral models are in :mod:`magprobe.calibration.psd_models`, the result type in
:mod:`magprobe.calibration.psd_result`.

Fitting.  The spectrum is the average of non-overlapping boxcar periodograms
(``scipy.signal.welch``; four segments of n/4 samples by default, long enough that the
window's leakage is negligible even next to a sharp resonance), with DC and Nyquist
dropped and ``bins`` adjacent bins averaged into each fitted point, which is then Gamma
distributed with shape ν = segments × bins.  The model is averaged over the same bins
(Gauss–Legendre means) — not just evaluated at their centres.  K_p, γ, τ_D (and σ) are
fitted by maximum likelihood: ``scipy.optimize.least_squares`` on the deviance
residuals r = sign(x − 1)·√(2ν(x − 1 − ln x)), x = P/S, whose sum of squares is twice
the negative Whittle log-likelihood, in log parameters, from the best few points of a
coarse grid (delay, u = K_pτ/γ, noise share; γ from the Küchler–Mensch variance).
Standard errors come from the Fisher information J^T J with J = √ν ∂ln S/∂θ (the
Jacobian of the log model); goodness of fit is χ² = Σ ν (P/S − 1)² with
bins − free-parameters degrees of freedom.
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import as_array, as_choice, as_int, as_positive
from ..constants import BOLTZMANN, ROOM_TEMPERATURE  # J/K, K
from ..results import Quantity
from .psd_models import psd_aliased, psd_discrete
from .psd_result import PARAMS as _PARAMS
from .psd_result import UNITS as _UNITS
from .psd_result import PSDFit


def _least_squares(*args, **kwargs):
    """scipy.optimize.least_squares, imported on first use (keeps `import magprobe` light)."""
    from scipy.optimize import least_squares
    return least_squares(*args, **kwargs)


def _blocked_spectrum(x, rate, nperseg):
    """One-sided averaged periodogram (non-overlapping boxcar segments), without DC/Nyquist."""
    from scipy import signal

    f, p = signal.welch(x, fs=rate, window="boxcar", nperseg=nperseg, noverlap=0,
                        detrend="constant", scaling="density", axis=0)
    keep = slice(1, (nperseg + 1) // 2)  # drop DC and (even nperseg) the Nyquist bin
    return f[keep], p[keep], x.shape[0] // nperseg


def _model_fn(model, rate, temperature, exposure):
    if model == "discrete":
        def fn(f, k, g, tau, sig):
            return psd_discrete(f, k, g, tau, rate, temperature, exposure, sig)
    else:
        def fn(f, k, g, tau, sig):
            return psd_aliased(f, k, g, tau, rate, temperature, exposure, sig)
    return fn


class _Binning:
    """Frequency blocking: groups of adjacent raw bins, and how to average a model over them.

    Groups never span an excluded gap.  A group of m raw bins is averaged exactly when
    m <= ``nodes``; otherwise its model average is the ``nodes``-point Gauss–Legendre mean
    over the group's band [f_first − df/2, f_last + df/2] (the midpoint-rule limit of the
    raw-bin average), which keeps the model cost independent of the record length.
    """

    def __init__(self, freq, df, size, nodes=6):
        breaks = np.flatnonzero(np.diff(freq) > 1.5 * df) + 1
        bounds = np.concatenate([[0], breaks, [freq.size]])
        edges = [0]
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            ng = max(1, int(round((hi - lo) / size)))
            edges += list(np.linspace(lo, hi, ng + 1).astype(int)[1:])
        self.edges = np.array(edges)
        self.counts = np.diff(self.edges)
        xg, wg = np.polynomial.legendre.leggauss(nodes)
        fe, we, start = [], [], []
        for i0, i1 in zip(self.edges[:-1], self.edges[1:], strict=True):
            start.append(sum(len(v) for v in fe))
            m = i1 - i0
            if m <= nodes:
                fe.append(freq[i0:i1])
                we.append(np.full(m, 1.0 / m))
            else:
                a, b = freq[i0] - 0.5 * df, freq[i1 - 1] + 0.5 * df
                fe.append(0.5 * (a + b) + 0.5 * (b - a) * xg)
                we.append(0.5 * wg)
        self.f_eval = np.concatenate(fe)
        self.w_eval = np.concatenate(we)
        self.start = np.array(start)
        self.centre = self.block(freq)

    def block(self, v):
        """Average raw-bin values ``v`` over each group."""
        return np.add.reduceat(v, self.edges[:-1]) / self.counts

    def model(self, fn, *params):
        """Group averages of the model ``fn(f, *params)``."""
        return np.add.reduceat(self.w_eval * fn(self.f_eval, *params), self.start)


def _fit_axis(freq, pdata, shape, binning, fn, rate, temperature, fixed, p0):
    """Maximum-likelihood fit of one axis.

    ``fixed`` maps parameter names to SI values held fixed.  Returns
    (values (4,), cov (4, 4) with zeros for fixed parameters, chi², blocked data,
    blocked model, blocked frequencies, success).
    """
    pb = binning.block(pdata)
    nu = shape * binning.counts  # Gamma shape of each blocked bin
    kt = BOLTZMANN * temperature
    t = 1.0 / rate
    from scipy import integrate

    var = integrate.trapezoid(pdata, freq)
    # rms a white noise would need to make the whole high-frequency floor
    sig_scale = math.sqrt(max(pdata[-max(3, len(pdata) // 20):].mean() * rate / 2.0, 1e-300))
    free = np.array([name not in fixed for name in _PARAMS])

    # full parameter vector θ = (ln K, ln γ, ln τ, (σ/σ_scale)²)
    def to_theta(k, g, tau, sig):
        return np.array([math.log(k), math.log(g), math.log(tau), (sig / sig_scale) ** 2])

    base = to_theta(*(fixed.get(n, 1.0) for n in _PARAMS[:3]), fixed.get("noise", 0.0))

    def full(tf):
        th = base.copy()
        th[free] = tf
        return th

    def unpack(th):
        return math.exp(th[0]), math.exp(th[1]), math.exp(th[2]), math.sqrt(th[3]) * sig_scale

    def model_b(th):
        return binning.model(fn, *unpack(th))

    def resid(tf, coarse=False):
        s = fn(binning.centre, *unpack(full(tf))) if coarse else model_b(full(tf))
        if not np.all(np.isfinite(s)) or np.any(s <= 0):
            return np.full(pb.shape, 1e6)
        x = pb / s
        d = np.maximum(x - 1.0 - np.log(x), 0.0)
        return np.sign(x - 1.0) * np.sqrt(2.0 * nu * d)

    def cost(tf):
        r = resid(tf, coarse=True)
        return float(np.dot(r, r))

    lo = np.array([-np.inf, -np.inf, math.log(0.05 * t), 0.0])[free]
    hi = np.array([np.inf, np.inf, math.log(1e3 * t), np.inf])[free]

    starts = []
    if p0 is not None:
        starts.append(to_theta(p0["stiffness"], p0["drag"], p0["delay"],
                               p0.get("noise", 0.3 * sig_scale))[free])
    else:
        # coarse grid: delay in samples, u = Kτ/γ, noise share of the high-frequency floor;
        # γ from the variance equation (Küchler & Mensch) after removing the noise
        grid = []
        for tau in t * np.array([0.6, 1.0, 1.5, 2.2, 3.0, 4.0, 5.5, 7.5, 10.0, 14.0]):
            for u in (0.15, 0.35, 0.6, 0.9, 1.2, 1.45):
                for fn_ in ((0.05, 0.3, 0.6, 0.85) if "noise" not in fixed else (None,)):
                    sig = fixed.get("noise", 0.0) if fn_ is None else fn_ * sig_scale
                    v = max(var - sig**2, 0.05 * var)
                    h = (1.0 + math.sin(u)) / (u * math.cos(u))
                    g = fixed.get("drag", kt * tau * h / max(v, 1e-300))
                    tau_ = fixed.get("delay", tau)
                    k = fixed.get("stiffness", u * g / tau_)
                    th = to_theta(k, g, tau_, sig)[free]
                    grid.append((cost(np.clip(th, lo + 1e-12, hi)), tuple(th)))
        grid.sort(key=lambda c: c[0])
        seen = []
        for _, th in grid:
            if all(np.max(np.abs(np.array(th) - np.array(o))) > 1e-9 for o in seen):
                seen.append(th)
            if len(seen) == 4:
                break
        starts = [np.array(th) for th in seen]
    best = None
    for th0 in starts:
        th0 = np.clip(th0, lo + 1e-12, hi)
        sol = _least_squares(resid, th0, bounds=(lo, hi), method="trf",
                                     x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                                     max_nfev=2000)
        if best is None or sol.cost < best.cost:
            best = sol
    th = full(best.x)
    s_best = model_b(th)
    # Fisher information: J_bi = sqrt(ν_b) ∂ ln S_b / ∂θ_i (central differences)
    idx = np.flatnonzero(free)
    jac = np.empty((pb.size, idx.size))
    for col, i in enumerate(idx):
        step = 1e-5 if i < 3 else 1e-4 * max(abs(th[i]), 1e-2)
        tp, tm = th.copy(), th.copy()
        tp[i] += step
        tm[i] -= step
        if i == 3 and tm[i] < 0:
            jac[:, col] = (np.log(model_b(tp)) - np.log(s_best)) / step
        else:
            jac[:, col] = (np.log(model_b(tp)) - np.log(model_b(tm))) / (2 * step)
    jw = jac * np.sqrt(nu)[:, None]
    cov_free = np.linalg.pinv(jw.T @ jw)
    vals = np.array([fixed.get(n, v) for n, v in zip(_PARAMS, unpack(th), strict=True)])
    # to SI: d exp(θ)/dθ = value; σ = σ_scale √θ₃, dσ/dθ₃ = σ_scale / (2√θ₃).  At the
    # bound θ₃ = 0 that diverges; there the scale σ_scale·√(stderr θ₃) is reported.
    v3 = max(th[3], 0.0)
    se3 = math.sqrt(max(cov_free[-1, -1], 0.0)) if free[3] else 0.0
    d3 = sig_scale / (2.0 * math.sqrt(v3)) if v3 > 0 else 0.0
    if free[3] and (v3 <= 0 or d3 * se3 > sig_scale * math.sqrt(se3)):
        d3 = sig_scale * math.sqrt(se3) / max(se3, 1e-300)
    dvec = np.array([vals[0], vals[1], vals[2], d3])[idx]
    cov = np.zeros((4, 4))
    cov[np.ix_(idx, idx)] = cov_free * np.outer(dvec, dvec)
    chi2 = float(np.sum(nu * (pb / s_best - 1.0) ** 2))
    return vals, cov, chi2, pb, s_best, binning.centre, bool(best.success)


def fit_position_psd(x, rate, temperature=ROOM_TEMPERATURE, *, model="discrete", exposure=1.0,
                     noise="fit", exclude=(), fmin=None, fmax=None, segment_length=None,
                     bins=None, p0=None, fixed=None):
    """Fit stiffness K_p, drag γ and loop delay τ_D to the position spectrum of a trapped bead.

    Parameters
    ----------
    x : array_like (n,) or (n, n_axes), m
        Measured positions, uniformly sampled; each column is fitted on its own.
    rate : float, Hz
        Sampling (camera) rate.
    temperature : float, K
    model : {"discrete", "continuous"}
        ``"discrete"``: exact spectrum of a P loop running at the camera rate (exposure
        averaging, zero-order hold, fractional delay) — the right model for camera-based
        feedback.  ``"continuous"``: Eq. 3.8 with exposure blur, aliasing and noise floor
        (use it for data from a loop much faster than the camera, or point samples of a
        continuous process).  See the module docstring.
    exposure : float
        Camera exposure as a fraction of the sample period, 0 <= e <= 1 (0: point samples).
    noise : "fit" or float
        Rms white measurement noise per sample (m): fitted (default) or fixed.
    exclude : sequence of (f1, f2), Hz
        Frequency ranges left out of the fit (e.g. ``[(68, 74)]`` for a structural peak).
    fmin, fmax : float, Hz, optional
        Fitted band (default: from the first non-DC bin to just below Nyquist).
    segment_length : int, optional
        Samples per periodogram segment (boxcar, no overlap).  Default n // 4 (n when
        n < 4096): long segments keep the rectangular window's leakage next to a sharp
        resonance small (with 4096-sample segments at K_p = 1.5γ/τ the flanks read 4 %
        high and K_p, γ came out 3 % low; with n/4 of 60 s at 1606 Hz it is < 0.5 %).
        Resolution is then traded for degrees of freedom by ``bins``.
    bins : int, optional
        Adjacent frequency bins averaged after the periodogram (default: ~300 fitted
        points); each fitted point is Gamma distributed with shape segments × bins.
    p0 : dict, optional
        Start values {"stiffness", "drag", "delay"[, "noise"]} (SI) instead of the grid.
    fixed : dict, optional
        Parameters held at known values instead of fitted, e.g. ``{"drag": 3.71e-8}``
        (SI; a float or one value per axis).  ``noise=σ`` is the same as
        ``fixed={"noise": σ}``.  Fixed parameters get a standard error of 0.

    Returns
    -------
    PSDFit
    """
    rate = as_positive(rate, "rate")
    temperature = as_positive(temperature, "temperature")
    model = as_choice(model, "model", ("discrete", "continuous"))
    exposure = float(as_positive(exposure, "exposure", allow_zero=True))
    if exposure > 1.0:
        raise ValueError(f"exposure: expected a fraction of the sample period in [0, 1], "
                         f"got {exposure}")
    arr = as_array(x, "x")
    if arr.ndim not in (1, 2):
        raise ValueError(f"x: expected shape (n,) or (n, n_axes), got {arr.shape}")
    scalar = arr.ndim == 1
    data = arr[:, None] if scalar else arr
    n = data.shape[0]
    if n < 256:
        raise ValueError(f"x: expected at least 256 samples, got {n}")
    if not (isinstance(noise, str) and noise == "fit"):
        if isinstance(noise, str):
            raise ValueError(f"noise: expected 'fit' or a float >= 0 (m), got {noise!r}")
        noise = as_positive(noise, "noise", allow_zero=True)
    if segment_length is None:
        nperseg = n // 4 if n >= 4096 else n
    else:
        nperseg = as_int(segment_length, "segment_length", minimum=16)
    if nperseg > n:
        raise ValueError(f"segment_length: expected <= number of samples {n}, got {nperseg}")
    excl = []
    for item in exclude or ():
        try:
            a, b = (float(v) for v in item)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"exclude: expected pairs (f1, f2) in Hz, got {item!r}") from exc
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"exclude: expected f1 < f2 (finite, Hz), got {item!r}")
        excl.append((a, b))
    n_axes = data.shape[1]
    fixed_axes = [{} for _ in range(n_axes)]
    for key, val in (fixed or {}).items():
        if key not in _PARAMS:
            raise ValueError(f"fixed: expected keys among {list(_PARAMS)}, got {key!r}")
        v = np.broadcast_to(as_array(val, f"fixed[{key!r}]"), (n_axes,)) \
            if np.ndim(val) == 0 or np.size(val) == n_axes else None
        if v is None:
            raise ValueError(f"fixed[{key!r}]: expected a float or {n_axes} values, "
                             f"got shape {np.shape(val)}")
        for i in range(n_axes):
            fixed_axes[i][key] = as_positive(v[i], f"fixed[{key!r}]",
                                             allow_zero=key == "noise")
    if noise != "fit":
        for fa in fixed_axes:
            fa["noise"] = noise
    if p0 is not None:
        for key in ("stiffness", "drag", "delay"):
            if key not in p0:
                raise ValueError(f"p0: expected keys stiffness, drag, delay, missing {key!r}")
            as_positive(p0[key], f"p0[{key!r}]")

    freq, pxx, nseg = _blocked_spectrum(data, rate, nperseg)
    pos = pxx[pxx > 0]
    if not (np.all(np.isfinite(freq)) and np.all(np.isfinite(pxx))) or \
            (pos.size and pos.min() < np.finfo(float).tiny):
        raise ValueError(f"rate: the spectrum of x at rate = {rate:g} Hz under- or overflows "
                         f"float64 (expected a camera rate in Hz and positions in m)")
    keep = np.ones(freq.shape, bool)
    if fmin is not None:
        keep &= freq >= as_positive(fmin, "fmin", allow_zero=True)
    if fmax is not None:
        keep &= freq <= as_positive(fmax, "fmax")
    for a, b in excl:
        keep &= ~((freq >= a) & (freq <= b))
    nfree = 4 - len(fixed_axes[0])
    if nfree < 1:
        raise ValueError("fixed: expected at least one free parameter, got all four fixed")
    if keep.sum() < nfree + 2:
        raise ValueError(f"exclude/fmin/fmax: only {int(keep.sum())} frequency bins left "
                         f"to fit, need at least {nfree + 2}")
    freq, pxx = freq[keep], pxx[keep]
    if bins is None:
        bins = max(1, freq.size // 300)
    bins = as_int(bins, "bins", minimum=1)
    binning = _Binning(freq, rate / nperseg, bins)
    fn = _model_fn(model, rate, temperature, exposure)

    res = [_fit_axis(freq, pxx[:, i], nseg, binning, fn, rate, temperature, fixed_axes[i], p0)
           for i in range(n_axes)]
    vals = np.array([r[0] for r in res])
    errs = np.array([np.sqrt(np.clip(np.diag(r[1]), 0, None)) for r in res])
    cov = [r[1] for r in res]
    corr = np.array([c / np.sqrt(np.outer(np.diag(c), np.diag(c)) + 1e-300) for c in cov])
    nb = binning.counts.size
    dof = nb - nfree
    chi2 = np.array([r[2] for r in res])
    chi2_red = chi2 / dof
    from scipy import stats  # lazily: `import magprobe` must not load scipy.stats
    pval = stats.chi2.sf(chi2, dof)

    def pick(a):
        return float(a[0]) if scalar else a

    quantities = {}
    for j, name in enumerate(_PARAMS):
        v = vals[:, j]
        quantities[name] = Quantity(pick(v), pick(errs[:, j]), _UNITS[name])
    return PSDFit(
        **quantities,
        chi2_reduced=pick(chi2_red), p_value=pick(pval), dof=int(dof),
        frequency=res[0][5], psd=np.array([r[3] for r in res]),
        model_psd=np.array([r[4] for r in res]), bin_shape=nseg * binning.counts,
        model=model, rate=rate, temperature=temperature, exposure=exposure, exclude=excl,
        correlation=corr[0] if scalar else corr,
        success=bool(res[0][6]) if scalar else np.array([r[6] for r in res]),
    )


def fit_log_psd(log, *, field="position_measured", subtract="position_desired", rate=None,
                start=None, stop=None, **kwargs):
    """:func:`fit_position_psd` on a run log (a :class:`magprobe.io.RunData` or a mapping).

    Parameters
    ----------
    log : RunData or mapping
        Needs ``time`` (s) and ``field`` (n, 3) (m); ``subtract`` (the set-point, m) is
        removed when present (pass None to keep the raw positions).
    rate : float, Hz, optional
        Sampling rate; default 1/median(Δt), which must be uniform to 0.1 %.
    start, stop : float, s, optional
        Time window to fit (e.g. one dwell of the stabilization grid).
    **kwargs
        Passed on to :func:`fit_position_psd` (``model``, ``exposure``, ``exclude``...).
    """
    t = as_array(log["time"], "time")
    x = as_array(log[field], field, finite=False)
    if subtract is not None and subtract in log:
        x = x - as_array(log[subtract], subtract, finite=False)
    sel = np.ones(t.shape, bool)
    if start is not None:
        sel &= t >= float(start)
    if stop is not None:
        sel &= t <= float(stop)
    t, x = t[sel], x[sel]
    if t.size < 2:
        raise ValueError(f"start/stop: expected at least 2 samples in the window, got {t.size}")
    if not np.all(np.isfinite(x)):
        bad = int(np.sum(~np.all(np.isfinite(x.reshape(x.shape[0], -1)), axis=1)))
        raise ValueError(f"{field}: {bad} samples are NaN (dropped frames?); the spectrum needs "
                         f"uniform samples — choose a window without them (start/stop)")
    dt = np.diff(t)
    med = float(np.median(dt))
    if rate is None:
        if med <= 0 or np.max(np.abs(dt - med)) > 1e-3 * med:
            raise ValueError("time: expected uniform sampling (within 0.1 %) to infer the rate; "
                             "pass rate=")
        rate = 1.0 / med
    return fit_position_psd(x, rate, **kwargs)


__all__ = ["fit_log_psd", "fit_position_psd"]
