"""The linear part of the joint valve and process fit (``docs/diagnosis.md``): the process's
filters, the noise model and its whitening, the nuisance columns, and the least-squares fit of
every candidate valve's response at every dead time. :mod:`~backlash_mpc.sim.hammerstein`
searches over the valves with these."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from .._validation import FloatArray

#: Largest order of the autoregressive whitening of the residuals (the noise model).
MAX_AR = 6


def segment_rows(segments: list[tuple[int, int]], lag: int) -> np.ndarray:
    """Rows ``k`` whose ``lag`` predecessors lie in ``k``'s own segment."""
    parts = [np.arange(a + lag, b) for a, b in segments if b - a > lag]
    return np.concatenate(parts) if parts else np.zeros(0, int)


def process_filter(kind: str, tau: float, ratio: float) -> tuple[FloatArray, FloatArray]:
    """Numerator and denominator of the process (unit static gain, one sample of delay; the
    integrating process's integrator included)."""
    a = float(np.exp(-1.0 / tau))
    den = np.array([1.0, -a])
    num = np.array([0.0, 1.0 - a])
    if kind == "second order":
        a2 = float(np.exp(-1.0 / (ratio * tau)))
        den = np.convolve(den, [1.0, -a2])
        num = np.convolve(num, [1.0 - a2])
    if kind == "integrating":
        den = np.convolve(den, [1.0, -1.0])
    return num, den


@dataclass(frozen=True)
class Noise:
    """A noise model ``H``: the load's memory ``λ``, the autoregressive whitening polynomial
    ``A(q)``, and where the load enters. ``at_input=False``: a load on the output,
    ``H⁻¹ = A(q)(1−q⁻¹)/(1−λq⁻¹)``; ``at_input=True``: a load at the process's input, so
    the process's own denominator ``F(q)`` is in the noise too, ``H⁻¹ = A(q)(1−q⁻¹)F(q)/(1−λq⁻¹)``
    (the ARMAX form; an unmeasured load through an integrating process is a ramp).

    Parameters
    ----------
    lam : float, optional
        The load's memory ``λ``, in [0, 1] (default 1: white noise on the data as they are).
    ar : ndarray, optional
        The coefficients of ``A(q)``, leading 1 first (default ``[1]``: no whitening).
    at_input : bool, optional
        The load enters at the process's input rather than on its output (default False).
    lam2 : float, optional
        A second memory ``λ₂``, in [0, 1): ``(1−λq⁻¹)`` becomes ``(1−λq⁻¹)(1−λ₂q⁻¹)``
        (default 0: none). Where the noise is measurement noise on top of a load that wanders
        (a load at an integrating process's input: the PV's noise is then a local trend), the
        one memory cannot cancel both differences and the prediction error is the
        measurement noise differenced.
    period : float, optional
        The period of a sinusoidal load, in samples (default 0: none): a sine and a cosine
        per segment, through the noise filter like the level, so that an oscillating
        disturbance is not explained by a band (it passes every process as a sinusoid of the
        same period).

    Examples
    --------
    >>> import numpy as np
    >>> Noise(0.8, np.array([1.0, -0.3]))
    Noise(lam=0.8, ar=array([ 1. , -0.3]), at_input=False, lam2=0.0, period=0.0)
    >>> Noise(0.9, lam2=0.5).memory
    array([ 1.  , -1.4 ,  0.45])
    """

    lam: float = 1.0
    ar: FloatArray = field(default_factory=lambda: np.ones(1))
    at_input: bool = False
    lam2: float = 0.0
    period: float = 0.0

    @property
    def parameters(self) -> int:
        """The noise model's fitted parameters, as counted in the criteria: the whitening's
        order, and a periodic load's amplitude, phase and period."""
        return int(self.ar.size - 1) + (3 if self.period > 0 else 0)

    @property
    def memory(self) -> FloatArray:
        """The moving-average polynomial ``C(q) = (1−λq⁻¹)(1−λ₂q⁻¹)``."""
        return np.convolve([1.0, -self.lam], [1.0, -self.lam2])


def noise_times_process(kind: str, tau: float, ratio: float, noise: Noise) -> tuple[FloatArray, FloatArray]:
    """Noise filter times process, ``H⁻¹ G`` (for the integrating process with the load on
    the output the difference cancels its integrator)."""
    num, den = process_filter(kind, tau, ratio)
    lam = noise.memory
    if noise.at_input:
        return np.convolve(np.convolve(num, [1.0, -1.0]), noise.ar), np.array(lam)
    if kind == "integrating":
        num, den = process_filter("first order", tau, ratio)
        return np.convolve(num, noise.ar), np.convolve(den, lam)
    return np.convolve(np.convolve(num, [1.0, -1.0]), noise.ar), np.convolve(den, lam)


def inverse_noise(kind: str, tau: float, ratio: float, noise: Noise) -> tuple[FloatArray, FloatArray]:
    """``H⁻¹`` as numerator and denominator."""
    num = np.convolve([1.0, -1.0], noise.ar)
    if noise.at_input:
        num = np.convolve(num, process_filter(kind, tau, ratio)[1])
    return num, noise.memory


def noise_filter(
    x: FloatArray, segments: list[tuple[int, int]], filt: tuple[FloatArray, FloatArray]
) -> FloatArray:
    """``H⁻¹ x`` per segment, from each segment's start (``x`` relative to its first value)."""
    out = np.zeros_like(np.asarray(x, dtype=float))
    for a, b in segments:
        out[a:b] = signal.lfilter(*filt, x[a:b] - x[a : a + 1], axis=0)
    return out


def response(
    kind: str, tau: float, ratio: float, noise: Noise, V: FloatArray, segments: list[tuple[int, int]]
) -> FloatArray:
    """``H⁻¹ G`` applied to every column of ``V``, per segment (each from rest at its first value)."""
    num, den = noise_times_process(kind, tau, ratio, noise)
    out = np.zeros_like(V)
    for a, b in segments:
        out[a:b] = signal.lfilter(num, den, V[a:b] - V[a : a + 1], axis=0)
    return out


def sinusoid(t: FloatArray, period: float) -> list[FloatArray]:
    """A periodic load's two columns on one segment's samples ``t``: the sine and the cosine
    of ``period`` samples (its amplitude and phase are their coefficients)."""
    return [np.sin(2 * np.pi * t / period), np.cos(2 * np.pi * t / period)]


def nuisance(
    kind: str, tau: float, ratio: float, noise: Noise, n: int, segments: list[tuple[int, int]]
) -> FloatArray:
    """Per segment: its level, its start transient (and for the integrating process its
    drift), through the noise filter (with the load at the input the filter removes them),
    a periodic load's sine and cosine (which no filter removes), and the noise filter's own
    unknown start (``λᵗ``, and ``λ₂ᵗ``)."""
    filt = inverse_noise(kind, tau, ratio, noise)
    a = float(np.exp(-1.0 / tau))
    cols = [np.zeros(n)]
    for s0, s1 in segments:
        t = np.arange(s1 - s0, dtype=float)
        raw = [] if noise.at_input else [np.ones_like(t), a**t] + ([t] if kind == "integrating" else [])
        if noise.period > 0:
            raw += sinusoid(t, noise.period)
        for r in raw:
            col = np.zeros(n)
            col[s0:s1] = signal.lfilter(*filt, r)
            cols.append(col)
        starts = [noise.lam**t] if noise.lam > 0 else []
        if noise.lam2 > 0:
            starts.append(noise.lam2**t if noise.lam2 != noise.lam else t * noise.lam**t)
        for start in starts:
            col = np.zeros(n)
            col[s0:s1] = start
            cols.append(col)
    return np.column_stack(cols)


def orth(X: FloatArray) -> FloatArray:
    """An orthonormal basis of the span of ``X``'s columns (by the singular value
    decomposition: a QR factorisation without pivoting that drops a dependent column also
    drops the parts of the later columns along it)."""
    u, sv, _ = np.linalg.svd(X, full_matrices=False)
    keep = sv > 1e-10 * max(float(sv.max(initial=0.0)), 1e-300)
    return np.asarray(u[:, keep])


@dataclass
class Setup:
    """What one process shape (kind, lag, second-lag ratio) needs for every candidate."""

    Q: FloatArray  # orthonormal nuisance columns on the rows
    z: FloatArray  # the filtered PV on the rows, nuisance projected out


def setup(
    kind: str,
    tau: float,
    r: float,
    noise: Noise,
    y: FloatArray,
    rows: np.ndarray,
    segs: list[tuple[int, int]],
) -> Setup:
    Q = orth(nuisance(kind, tau, r, noise, y.shape[0], segs)[rows])
    t = noise_filter(y, segs, inverse_noise(kind, tau, r, noise))[rows]
    return Setup(Q, t - Q @ (Q.T @ t))


def sse(
    st: Setup, R: FloatArray, rows: np.ndarray, delays: list[int] | int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """SSE, gain and ``s·s`` of every candidate response (columns of ``R``) at every dead
    time in ``delays`` (rows of the results; an int: that one dead time, one row less).

    The response at dead time ``d`` is ``s = P R[rows − d]``, ``P`` the projection off the
    nuisance columns ``Q``; since ``z ⊥ Q``, ``z·s = z·R[rows − d]`` and
    ``s·s = |R[rows − d]|² − |Qᵀ R[rows − d]|²``: three matrix products over all dead times.
    """
    one = isinstance(delays, int)
    ds = [delays] if isinstance(delays, int) else list(delays)
    n_full, k = R.shape[0], st.Q.shape[1]
    zm = np.zeros((len(ds), n_full))
    mm = np.zeros((len(ds), n_full))
    qm = np.zeros((len(ds), k, n_full))
    for j, d in enumerate(ds):
        zm[j, rows - d] = st.z
        mm[j, rows - d] = 1.0
        qm[j][:, rows - d] = st.Q.T
    zs = zm @ R
    ss = mm @ (R * R)
    if k:
        qs = (qm.reshape(len(ds) * k, n_full) @ R).reshape(len(ds), k, -1)
        ss = np.maximum(ss - np.einsum("jkb,jkb->jb", qs, qs), 0.0)
    ok = ss > 1e-12 * max(float(ss.max()), 1e-300)
    gain = np.where(ok, zs / np.where(ok, ss, 1.0), 0.0)
    sse = np.maximum(float(st.z @ st.z) - gain * zs, 0.0)
    return (sse[0], gain[0], ss[0]) if one else (sse, gain, ss)


def ar_fit(r: FloatArray, ok: np.ndarray, n_rows: int) -> FloatArray:
    """The autoregressive whitening polynomial ``A(q) = 1 + a₁q⁻¹ + …`` of the residual
    ``r`` (full length; ``ok[t]``: ``r[t-MAX_AR..t]`` are all residuals), its order chosen by
    the Bayesian information criterion up to ``MAX_AR``."""
    t = np.flatnonzero(ok)
    best = (n_rows * np.log(max(float(r[t] @ r[t]) / max(t.size, 1), 1e-300)), np.ones(1))
    for p in range(1, MAX_AR + 1):
        X = np.column_stack([r[t - i] for i in range(1, p + 1)])
        coef, *_ = np.linalg.lstsq(X, r[t], rcond=None)
        e = r[t] - X @ coef
        score = n_rows * np.log(max(float(e @ e) / t.size, 1e-300)) + p * np.log(n_rows)
        if score < best[0]:
            best = (score, np.concatenate([[1.0], -coef]))
    ar = best[1]
    roots = np.roots(ar) if ar.size > 1 else np.zeros(0)
    if roots.size and np.max(np.abs(roots)) >= 0.995:  # keep the whitening filter stable-invertible
        roots = np.where(np.abs(roots) >= 0.995, roots / np.abs(roots) * 0.995, roots)
        ar = np.real(np.poly(roots))
    return np.asarray(ar, dtype=float)


__all__ = [
    "MAX_AR",
    "Noise",
    "Setup",
    "ar_fit",
    "inverse_noise",
    "noise_filter",
    "noise_times_process",
    "nuisance",
    "orth",
    "process_filter",
    "response",
    "segment_rows",
    "setup",
    "sse",
]
