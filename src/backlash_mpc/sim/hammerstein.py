"""Joint identification of a sticky valve and the process behind it, without a model
(``docs/diagnosis.md``).

The structure is a Hammerstein model: the recorded controller output ``c`` drives a valve
model (the two-parameter stiction rule: the valve holds until the command is more than
``f_s`` away from it, then jumps to ``f_d`` behind the command; backlash where ``f_s = f_d``),
whose unknown position ``v`` drives a linear process with dead time ``θ`` (whole samples)
that gives the process value ``y``. Three processes are tried, each with unit static gain
times a gain ``K``:

- ``first order``  ``K(1−a)q⁻¹/(1−aq⁻¹)``, ``a = exp(−T/τ)``;
- ``second order`` two real lags, ``τ`` and ``τ/2`` or ``τ/5``;
- ``integrating``  ``K(1−a)q⁻¹/((1−q⁻¹)(1−aq⁻¹))``, an integrator with a lag.

The process's output is compared with the data through a fixed noise model for unmeasured
loads, ``y = G v + (1−λq⁻¹)/(1−q⁻¹) e``: both are filtered by ``(1−q⁻¹)/(1−λq⁻¹)`` and the
filtered residual (the one-step prediction error) is minimised; ``λ`` (1: white noise, 0:
a random walk) is chosen by the fit without a band. Without it, a load the controller
cancels (the OP moves, the PV does not) is explained by a band. The level, and the start
transient (and for the integrating process a drift), are fitted too.

The fit is separable least squares, as in the quantification literature (Choudhury, Jain &
Shah; Jelali): an outer search over the valve's parameters (``f_s``, ``f_d/f_s`` and the
valve's unknown initial offset from the command), and for every candidate valve, lag and dead
time the gain, level and transient by linear least squares. The search is global, since the
stiction surface is rough: a grid over the whole admissible range, then finer grids in the
cells of the six best candidates, twice. The process is chosen by the Bayesian information
criterion at the joint optimum of the first grid.

Intervals are profile likelihoods: a parameter's profile at a value is the best fit over all
the others (the valve's parameters, the lag, the dead time, the gain), so that the valve's
intervals carry the process's uncertainty and the process's intervals the valve's. The
F-test bound on the sum of squares is the one of :mod:`backlash_mpc.sim.valve_profile`, with
the residuals' correlation discounted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal
from threadpoolctl import threadpool_limits

from .._validation import FloatArray
from .valve_profile import (
    MIN_SAMPLES,
    ValveEstimate,
    _Bank,
    _bank,
    _coarse_ratios,
    _grid,
    _refine,
    _summarise,
    _threshold,
    _unidentifiable,
    command_reversals,
    correlation_time,
    valve_positions,
)

#: The processes tried, in the order reported.
KINDS = ("first order", "second order", "integrating")
#: Memories λ of the load disturbance tried (1: white noise on the data as they are).
LOAD_MEMORY = (0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 1.0)
#: Time constants tried, in samples.
LAGS = tuple(float(x) for x in np.geomspace(0.5, 300.0, 14))
#: Second lag of the second-order process, as a share of the first.
SECOND_LAG = (0.5, 0.2)
#: Largest dead time tried, in samples.
MAX_DEAD_TIME = 20
METHOD = (
    "Hammerstein (stiction valve + linear process with dead time), separable least squares, "
    "global grid search, profile-likelihood intervals"
)


@dataclass(frozen=True)
class ProcessFit:
    """The fitted process: its kind, dead time (samples), physical parameters (the record's
    time unit, PV per OP unit) with their profile intervals, and the share of the filtered
    PV's variance the model explains."""

    kind: str
    dead_time: int
    parameters: dict[str, float | None]
    intervals: dict[str, tuple[float, float] | None]
    fit: float
    load_memory: float


@dataclass(frozen=True)
class HammersteinFit:
    valve: ValveEstimate
    process: ProcessFit
    sse: float
    sse_linear: float  # the best fit with no band (f_s = 0)
    rows: int
    position: FloatArray  # the fitted valve's position, shape (N,)
    simulated: FloatArray  # the fitted model's PV from the fitted position, level fitted per segment


def _segment_rows(segments: list[tuple[int, int]], lag: int) -> np.ndarray:
    """Rows ``k`` whose ``lag`` predecessors lie in ``k``'s own segment."""
    parts = [np.arange(a + lag, b) for a, b in segments if b - a > lag]
    return np.concatenate(parts) if parts else np.zeros(0, int)


def _positions(bank: _Bank, c: FloatArray, segments: list[tuple[int, int]]) -> FloatArray:
    """Candidate positions, each segment started afresh at its first command and gap."""
    out = np.empty((c.shape[0], bank.size))
    for a, b in segments:
        out[a:b] = valve_positions(c[a:b], bank.fs, bank.fd, c[a] + bank.gap * bank.fs)
    return out


def _process_filter(kind: str, tau: float, ratio: float) -> tuple[FloatArray, FloatArray]:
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


def _filters(kind: str, tau: float, ratio: float, lam: float) -> tuple[FloatArray, FloatArray]:
    """Noise filter times process, ``H G`` with ``H = (1−q⁻¹)/(1−λq⁻¹)`` (for the integrating
    process the difference cancels its integrator)."""
    if kind == "integrating":
        num, den = _process_filter("first order", tau, ratio)
        return num, np.convolve(den, [1.0, -lam])
    num, den = _process_filter(kind, tau, ratio)
    return np.convolve(num, [1.0, -1.0]), np.convolve(den, [1.0, -lam])


def _noise_filter(x: FloatArray, segments: list[tuple[int, int]], lam: float) -> FloatArray:
    """``H x`` per segment, from each segment's start (``x`` relative to its first value)."""
    out = np.zeros_like(np.asarray(x, dtype=float))
    for a, b in segments:
        out[a:b] = signal.lfilter([1.0, -1.0], [1.0, -lam], x[a:b] - x[a : a + 1], axis=0)
    return out


def _response(
    kind: str, tau: float, ratio: float, lam: float, V: FloatArray, segments: list[tuple[int, int]]
) -> FloatArray:
    """``H G`` applied to every column of ``V``, per segment (each from rest at its first value)."""
    num, den = _filters(kind, tau, ratio, lam)
    out = np.zeros_like(V)
    for a, b in segments:
        out[a:b] = signal.lfilter(num, den, V[a:b] - V[a : a + 1], axis=0)
    return out


def _nuisance(kind: str, tau: float, lam: float, n: int, segments: list[tuple[int, int]]) -> FloatArray:
    """Per segment: its level, its start transient (and for the integrating process its
    drift), through the noise filter."""
    a = float(np.exp(-1.0 / tau))
    cols = []
    for s0, s1 in segments:
        t = np.arange(s1 - s0, dtype=float)
        raw = [np.ones_like(t), a**t] + ([t] if kind == "integrating" else [])
        for r in raw:
            col = np.zeros(n)
            col[s0:s1] = signal.lfilter([1.0, -1.0], [1.0, -lam], r)
            cols.append(col)
    return np.column_stack(cols)


def _orth(X: FloatArray) -> FloatArray:
    q, r = np.linalg.qr(X)
    keep = np.abs(np.diag(r)) > 1e-10 * max(float(np.abs(r).max()), 1e-300)
    return np.asarray(q[:, keep])


@dataclass
class _Setup:
    """What one process shape (kind, lag, second-lag ratio) needs for every candidate."""

    Q: FloatArray  # orthonormal nuisance columns on the rows
    z: FloatArray  # the filtered PV on the rows, nuisance projected out


def _setup(
    kind: str, tau: float, lam: float, yf: FloatArray, rows: np.ndarray, segs: list[tuple[int, int]]
) -> _Setup:
    Q = _orth(_nuisance(kind, tau, lam, yf.shape[0], segs)[rows])
    t = yf[rows]
    return _Setup(Q, t - Q @ (Q.T @ t))


def _sse(st: _Setup, R: FloatArray, rows: np.ndarray, d: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """SSE, gain and ``s·s`` of every candidate response (columns of ``R``) at dead time ``d``."""
    S = R[rows - d]
    S = S - st.Q @ (st.Q.T @ S)
    zs = st.z @ S
    ss = np.einsum("ij,ij->j", S, S)
    ok = ss > 1e-12 * max(float(ss.max()), 1e-300)
    gain = np.where(ok, zs / np.where(ok, ss, 1.0), 0.0)
    return np.maximum(float(st.z @ st.z) - gain * zs, 0.0), gain, ss


def _shapes(kind: str) -> list[tuple[float, float]]:
    return [(tau, r) for tau in LAGS for r in (SECOND_LAG if kind == "second order" else (0.0,))]


def fit_hammerstein(
    command: FloatArray,
    output: FloatArray,
    segments: list[tuple[int, int]] | None = None,
    *,
    sample_time: float = 1.0,
    kinds: tuple[str, ...] = KINDS,
    max_dead_time: int = MAX_DEAD_TIME,
    name: str = "valve",
) -> HammersteinFit | ValveEstimate:
    """Fit valve and process jointly to a record of controller output and process value.

    ``segments``: ``(start, stop)`` index ranges of contiguous data (default: one). Returns
    the fit, or a :class:`ValveEstimate` saying why nothing could be fitted.
    """
    with threadpool_limits(1, user_api="blas"):
        return _fit(command, output, segments, sample_time, kinds, max_dead_time, name)


def _fit(
    command: FloatArray,
    output: FloatArray,
    segments: list[tuple[int, int]] | None,
    dt: float,
    kinds: tuple[str, ...],
    max_dead_time: int,
    name: str,
) -> HammersteinFit | ValveEstimate:
    c = np.asarray(command, dtype=float)
    y = np.asarray(output, dtype=float)
    segs = [(0, c.shape[0])] if segments is None else [(int(a), int(b)) for a, b in segments]
    span = float(max(np.ptp(c[a:b]) for a, b in segs))
    rev = sum(command_reversals(c[a:b], 1e-9 * max(span, 1e-300)) for a, b in segs)
    dmax = int(max(0, min(max_dead_time, max(b - a for a, b in segs) // 10)))
    rows = _segment_rows(segs, 3 + dmax)
    if rows.shape[0] < MIN_SAMPLES:
        return _unidentifiable(name, METHOD, "stiction", f"too short: {rows.shape[0]} usable samples", rev)
    if span == 0.0:
        return _unidentifiable(name, METHOD, "stiction", "the controller output never moved", rev)
    if rev == 0:
        return _unidentifiable(
            name,
            METHOD,
            "stiction",
            "no reversal of the controller output: a band is only seen both ways",
            rev,
        )
    n = rows.shape[0]
    # the load's memory λ and the process: by the fit without a band
    best: tuple[float, float, str] = (np.inf, 1.0, kinds[0])
    for lam in LOAD_MEMORY:
        yf = _noise_filter(y, segs, lam)
        for kind in kinds:
            for tau, r in _shapes(kind):
                st = _setup(kind, tau, lam, yf, rows, segs)
                R = _response(kind, tau, r, lam, c[:, None], segs)
                sse0 = min(float(_sse(st, R, rows, d)[0][0]) for d in range(dmax + 1))
                best = min(best, (sse0, lam, kind))
    lam = best[1]
    yf = _noise_filter(y, segs, lam)
    setups = {(k, tau, r): _setup(k, tau, lam, yf, rows, segs) for k in kinds for tau, r in _shapes(k)}

    def evaluate(
        bank: _Bank, kind: str, shapes: list[int], delays: list[int]
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """SSE, gain and ``s·s`` over (shape, dead time, candidate) of one process, and the
        candidates' positions; the shapes and dead times not asked for are left at infinity."""
        V = _positions(bank, c, segs)
        all_shapes = _shapes(kind)
        table = np.full((len(all_shapes), dmax + 1, bank.size), np.inf)
        gains = np.zeros_like(table)
        sss = np.zeros_like(table)
        for i in shapes:
            tau, r = all_shapes[i]
            R = _response(kind, tau, r, lam, V, segs)
            for d in delays:
                table[i, d], gains[i, d], sss[i, d] = _sse(setups[(kind, tau, r)], R, rows, d)
        return table, V, gains, sss

    every = list(range(dmax + 1))
    coarse_d = sorted({d for d in (0, 1, 2, 3, 4, 6, 8, 11, 15, 20) if d <= dmax})
    top_fs = 0.75 * span
    bank = _bank("stiction", _grid(0.75 * span, 30), _coarse_ratios("stiction")[::2], (-1.0, 0.0, 1.0))
    n_coef = {
        "first order": 4,
        "second order": 5,
        "integrating": 5,
    }  # lag(s), dead time, gain, level, transient
    tables = {}
    for k in kinds:
        tables[k], V, _, _ = evaluate(bank, k, list(range(len(_shapes(k)))), coarse_d)
    bic = {k: n * np.log(max(float(t.min()), 1e-300) / n) + n_coef[k] * np.log(n) for k, t in tables.items()}
    kind = min(bic, key=lambda k: bic[k])
    sub = tables[kind]
    shapes = _shapes(kind)
    for _ in range(2):
        profile = sub.min(axis=(0, 1))
        # near the optimum, no band, and the grid's top (an interval reaching it is open above)
        keep = (profile <= np.quantile(profile, 0.1)) | (bank.fs == 0) | (bank.fs >= top_fs)
        bank = bank.subset(keep).concat(_refine("stiction", bank, profile, 0.75 * span))
        by_shape = sub.min(axis=(1, 2))
        near = [int(i) for i in np.argsort(by_shape)[:4]]
        d0 = int(np.argmin(sub.min(axis=(0, 2))))
        sub, V, _, _ = evaluate(bank, kind, near, [d for d in every if abs(d - d0) <= 3])
    # the final profile: every shape and dead time, on the candidates near the optimum
    i_best, d_best, k_best = np.unravel_index(int(np.argmin(sub)), sub.shape)
    tau, r = shapes[int(i_best)]
    st = setups[(kind, tau, r)]
    R = _response(kind, tau, r, lam, V[:, [int(k_best)]], segs)
    sse_b, gain_b, _ = _sse(st, R, rows, int(d_best))
    S = R[rows - int(d_best), 0]
    resid = st.z - gain_b[0] * (S - st.Q @ (st.Q.T @ S))
    sse = float(sse_b[0])
    tau_c = correlation_time(resid)
    n_par = n_coef[kind] + 3  # and f_s, f_d, the valve's initial offset
    thr = _threshold(sse, n / tau_c, n_par, float(st.z @ st.z))
    profile = sub.min(axis=(0, 1))
    rank = np.argsort(np.argsort(profile))
    keep = ((profile <= sse + 2 * (thr - sse)) & (rank < 800)) | (rank < 40)
    zero = np.flatnonzero(bank.fs == 0)
    keep[zero[np.argmin(profile[zero])]] = True
    keep |= bank.fs >= top_fs
    bank = bank.subset(keep)
    sub, V, gains, sss = evaluate(bank, kind, list(range(len(shapes))), every)
    i_best, d_best, k_best = np.unravel_index(int(np.argmin(sub)), sub.shape)
    tau, r = shapes[int(i_best)]
    v_best = V[:, int(k_best)].copy()
    st = setups[(kind, tau, r)]
    sse_b, gain_b, _ = _sse(st, _response(kind, tau, r, lam, v_best[:, None], segs), rows, int(d_best))
    sse = float(sse_b[0])
    valve = _summarise(name, METHOD, "stiction", bank, sub.min(axis=(0, 1)), thr, V, rev)
    linear = float(sub[:, :, bank.fs == 0].min())
    process = _process(kind, shapes, sub, thr, int(i_best), int(d_best), float(gain_b[0]), dt, lam, sse, st)
    room = thr - sub
    ok = room >= 0
    if np.any(ok):  # the gain's profile: sse + (K − K̂)² s·s within the bound, over everything else
        w = np.sqrt(np.where(ok, room, 0.0) / np.where(sss > 0, sss, np.inf))
        scale = 1 / dt if kind == "integrating" else 1.0
        key = "integrating_gain" if kind == "integrating" else "gain"
        lo, hi = float(np.min((gains - w)[ok])) * scale, float(np.max((gains + w)[ok])) * scale
        process.intervals[key] = (lo, hi)
    sim = _simulate(kind, tau, r, float(gain_b[0]), int(d_best), y, v_best, segs)
    return HammersteinFit(valve, process, sse, linear, n, v_best, sim)


def _process(
    kind: str,
    shapes: list[tuple[float, float]],
    sub: FloatArray,
    thr: float,
    i_best: int,
    d_best: int,
    gain: float,
    dt: float,
    lam: float,
    sse: float,
    st: _Setup,
) -> ProcessFit:
    tau, r = shapes[i_best]
    params: dict[str, float | None] = {"dead_time": (d_best + 1) * dt, "time_constant": tau * dt}
    intervals: dict[str, tuple[float, float] | None] = {}
    ok_d = np.flatnonzero(sub.min(axis=(0, 2)) <= thr)
    intervals["dead_time"] = (float((ok_d.min() + 1) * dt), float((ok_d.max() + 1) * dt))
    ok_t = np.flatnonzero(sub.min(axis=(1, 2)) <= thr)
    taus = np.array([s[0] for s in shapes]) * dt
    intervals["time_constant"] = (float(taus[ok_t].min()), float(taus[ok_t].max()))
    if kind == "second order":
        params["time_constant_2"] = r * tau * dt
    if kind == "integrating":
        params["integrating_gain"] = gain / dt  # PV per OP unit per time unit
    else:
        params["gain"] = gain
    fit = 1.0 - sse / max(float(st.z @ st.z), 1e-300)
    return ProcessFit(kind, d_best, params, intervals, float(fit), lam)


def _simulate(
    kind: str,
    tau: float,
    r: float,
    gain: float,
    d: int,
    y: FloatArray,
    v: FloatArray,
    segs: list[tuple[int, int]],
) -> FloatArray:
    """The fitted process's free run from the fitted position, per segment, its level (and
    for the integrating process its drift) fitted to the data: unmeasured loads set them."""
    num, den = _process_filter(kind, tau, r)
    out = np.full(y.shape[0], np.nan)
    for a, b in segs:
        s = gain * signal.lfilter(num, den, v[a:b] - v[a])
        s = np.concatenate([np.zeros(d), s[: b - a - d]])
        t = np.arange(b - a, dtype=float)
        X = np.column_stack([np.ones(b - a)] + ([t] if kind == "integrating" else []))
        coef, *_ = np.linalg.lstsq(X, y[a:b] - s, rcond=None)
        out[a:b] = s + X @ coef
    return out
