"""Flux-distribution-matrix identification with the measurement coils (seed Fig. 2.13).

Each coil j is driven alone with a sinusoid I_j(t) = A sin ωt; the measurement coil on
every pole i reads the EMF E_i = −N_m dΦ_i/dt (Faraday).  With Φ = T I (T = (N_c/ℜ_a)
K_I) the complex amplitudes at ω give column j of T:

    T_ij = −Ê_i / (N_m · iω · Î_j)

(Ê, Î from a linear least-squares fit of cos ωt, sin ωt and a constant to each
channel; the measured current, not the command, is used).  The real part is the
in-phase coupling; the phase of T_ij is reported (hysteresis and eddy currents make
the flux lag).  K̂_I = Re T / (N_c/ℜ_a).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_array, as_int, as_positive
from ..actuator import Actuator
from ..results import FitResult, format_value


def _phasor(t, x, omega):
    """Complex amplitude X̂ with x ≈ Re(X̂ e^{iωt}) + c, per column of x (n, k)."""
    a = np.column_stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(a, x, rcond=None)
    resid = x - a @ coef
    return coef[0] - 1j * coef[1], resid


@dataclass
class FluxMatrixFit(FitResult):
    """Result of :func:`fit_flux_matrix` / :func:`identify_flux_matrix`.

    Attributes
    ----------
    transfer : ndarray (6, 6) complex, Wb/A — T_ij (column j: coil j driven)
    flux_matrix : ndarray (6, 6) — K̂_I = Re T / (N_c/ℜ_a)
    phase : ndarray (6, 6), rad — phase lag of T_ij relative to its sign (arg of
        T_ij·sign(Re T_ij)); 0 for a lossless linear core
    residual_rms : ndarray (6,), V — EMF fit residual RMS per excited coil
    frequency : float, Hz; turns : float; mmf_gain : float, Wb/A
    """

    transfer: np.ndarray
    flux_matrix: np.ndarray
    phase: np.ndarray
    residual_rms: np.ndarray
    frequency: float
    turns: float
    mmf_gain: float

    def max_error(self, reference) -> float:
        """max |K̂_ij − K_ij| against a reference matrix (6, 6) (dimensionless)."""
        ref = as_array(reference, "reference", shape=(6, 6))
        return float(np.max(np.abs(self.flux_matrix - ref)))

    def report(self) -> str:
        lines = [f"Flux-matrix identification at {self.frequency:g} Hz (N_m = {self.turns:g}, "
                 f"N_c/ℜ_a = {self.mmf_gain:.4g} Wb/A)", "  K̂_I (column j: coil j driven):"]
        lines += ["    " + " ".join(f"{v:+.4f}" for v in row) for row in self.flux_matrix]
        lines.append(f"  max |phase|: {np.max(np.abs(self.phase)):.3g} rad; EMF residual RMS "
                     f"{format_value(self.residual_rms, 3)} V")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"kind": "flux-matrix-fit", "flux_matrix": self.flux_matrix,
                "transfer_real": self.transfer.real, "transfer_imag": self.transfer.imag,
                "phase": self.phase, "residual_rms": self.residual_rms,
                "frequency": self.frequency, "turns": self.turns, "mmf_gain": self.mmf_gain}

    @classmethod
    def from_dict(cls, d) -> FluxMatrixFit:
        t = np.asarray(d["transfer_real"]) + 1j * np.asarray(d["transfer_imag"])
        return cls(t, np.asarray(d["flux_matrix"], float), np.asarray(d["phase"], float),
                   np.asarray(d["residual_rms"], float), float(d["frequency"]),
                   float(d["turns"]), float(d["mmf_gain"]))

    def plot(self, fig=None, reference=None):
        """K̂_I as an image (and its difference to ``reference`` when given)."""
        from matplotlib.figure import Figure
        n = 1 if reference is None else 2
        if fig is None:
            fig = Figure(figsize=(4.2 * n, 3.6), layout="constrained")
        axs = np.atleast_1d(fig.subplots(1, n))
        im = axs[0].imshow(self.flux_matrix, cmap="RdBu_r", vmin=-1, vmax=1)
        axs[0].set_title("identified K̂_I (dimensionless)")
        fig.colorbar(im, ax=axs[0])
        if reference is not None:
            d = self.flux_matrix - np.asarray(reference, float)
            im2 = axs[1].imshow(d, cmap="RdBu_r")
            axs[1].set_title("K̂_I − reference")
            fig.colorbar(im2, ax=axs[1])
        for ax in axs:
            ax.set_xlabel("driven coil j")
            ax.set_ylabel("pole i")
            ax.set_xticks(range(6), [str(i + 1) for i in range(6)])
            ax.set_yticks(range(6), [str(i + 1) for i in range(6)])
        return fig


def fit_flux_matrix(time, currents, emf, excited, frequency, *, turns,
                    actuator=None) -> FluxMatrixFit:
    """Fit T (and K̂_I) from one-coil-at-a-time sinusoidal excitation records.

    Parameters
    ----------
    time : array (n,), s
    currents : array (n, 6), A — measured coil currents
    emf : array (n, 6), V — measurement-coil EMFs
    excited : array (n,) of int — index (0..5) of the coil driven at each sample, −1
        for samples to ignore (settling)
    frequency : float, Hz
    turns : float — measurement-coil turns N_m
    actuator : Actuator, optional — gives N_c/ℜ_a (default the hexapole)
    """
    t = as_array(time, "time")
    if t.ndim != 1:
        raise ValueError(f"time: expected shape (n,), got {t.shape}")
    n = t.size
    cur = as_array(currents, "currents", shape=(n, 6))
    e = as_array(emf, "emf", shape=(n, 6))
    ex = np.asarray(excited)
    if ex.shape != (n,) or not np.issubdtype(ex.dtype, np.integer):
        raise ValueError(f"excited: expected an integer array of shape ({n},), got "
                         f"{ex.dtype} {ex.shape}")
    omega = 2 * np.pi * as_positive(frequency, "frequency")
    turns = as_positive(turns, "turns")
    act = Actuator.hexapole() if actuator is None else actuator
    tr = np.zeros((6, 6), complex)
    rms = np.zeros(6)
    for j in range(6):
        m = ex == j
        if np.count_nonzero(m) < 10:
            raise ValueError(f"excited: coil {j} has {np.count_nonzero(m)} samples; expected "
                             f"at least 10 (every coil must be excited)")
        ehat, res = _phasor(t[m], e[m], omega)
        ihat, _ = _phasor(t[m], cur[m, j:j + 1], omega)
        if abs(ihat[0]) == 0:
            raise ValueError(f"currents: coil {j} shows no current at {frequency} Hz")
        tr[:, j] = -ehat / (turns * 1j * omega * ihat[0])
        rms[j] = float(np.sqrt(np.mean(res**2)))
    phase = np.angle(tr * np.where(tr.real < 0, -1.0, 1.0))
    return FluxMatrixFit(tr, tr.real / act.mmf_gain, phase, rms, omega / (2 * np.pi),
                         turns, act.mmf_gain)


def identify_flux_matrix(plant, *, amplitude=0.3, frequency=20.0, cycles=4, settle_cycles=1,
                         step=None, turns=None, actuator=None) -> FluxMatrixFit:
    """Drive each coil of a plant alone with a sinusoid and fit K̂_I from the EMFs.

    Parameters
    ----------
    plant : Plant
        In current drive; its measurements must carry ``emf`` (V).
    amplitude : float, A
    frequency : float, Hz
    cycles, settle_cycles : int
        Cycles fitted per coil, and cycles discarded before them.
    step : float, s, optional
        Update period of the drive and sampling (default the plant's ``inner_period``
        when it has one, else its camera period).  The EMF must be sampled where the
        current changes smoothly: a step much shorter than 1/frequency.
    turns : float, optional
        Measurement-coil turns N_m (default ``plant.config.measurement_coil_turns``).
    actuator : Actuator, optional
        For N_c/ℜ_a (default the hexapole).
    """
    amplitude = as_positive(amplitude, "amplitude")
    f = as_positive(frequency, "frequency")
    cycles = as_int(cycles, "cycles", minimum=1)
    settle_cycles = as_int(settle_cycles, "settle_cycles", minimum=0)
    if step is None:
        step = getattr(plant, "inner_period", None) or plant.camera_period
    step = as_positive(step, "step")
    if turns is None:
        cfg = getattr(plant, "config", None)
        turns = getattr(cfg, "measurement_coil_turns", None)
        if turns is None:
            raise ValueError("turns: the plant does not state its measurement-coil turns; "
                             "pass turns=")
    per = int(round((cycles + settle_cycles) / f / step))
    n_settle = int(round(settle_cycles / f / step))
    rows_t, rows_i, rows_e, rows_x = [], [], [], []
    t = 0.0
    for j in range(6):
        u = np.zeros(6)
        for k in range(per):
            u[j] = amplitude * np.sin(2 * np.pi * f * k * step)
            plant.apply(u)
            plant.advance(step)
            t += step
            m = plant.measure()
            if m.emf is None:
                raise ValueError("plant: its measurements carry no measurement-coil EMF")
            rows_t.append((k + 1) * step)
            rows_i.append(np.asarray(m.currents, float))
            rows_e.append(np.asarray(m.emf, float))
            rows_x.append(j if k >= n_settle else -1)
        plant.zero_currents()
    return fit_flux_matrix(np.array(rows_t), np.array(rows_i), np.array(rows_e),
                           np.array(rows_x), f, turns=turns, actuator=actuator)


__all__ = ["FluxMatrixFit", "fit_flux_matrix", "identify_flux_matrix"]
