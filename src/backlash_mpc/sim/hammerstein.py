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

The process's output is compared with the data through a model of unmeasured loads: the
one-step prediction error ``ε = H⁻¹(y − G v)`` is minimised, ``H⁻¹ = A(q)(1−q⁻¹)/C(q)``
for a load on the output or ``A(q)(1−q⁻¹)F(q)/C(q)`` for a load at the process's input
(``F`` the process's denominator), ``C(q) = (1−λq⁻¹)(1−λ₂q⁻¹)`` the load's memories,
``A(q)`` an autoregressive whitening of the residuals, and optionally a sinusoidal load of a
period found in the residuals (:class:`Noise`, :data:`MEMORIES`, :func:`_load_period`).
Without it, a load the controller cancels (the OP moves, the PV does not), load steps into
an integrator under measurement noise, or an oscillating disturbance are explained by a band.
The noise model comes from the search's own residuals: a first search with ``λ`` from the
fit without a band, then the noise model at its optimum and at its best fit without a band,
and a search with each (both are candidate models below). The level, and
the start transient (and for the integrating process a drift), are fitted too.

The fit is separable least squares, as in the quantification literature (Choudhury, Jain &
Shah; Jelali): an outer search over the valve's parameters (``f_s``, ``f_d/f_s`` and the
valve's unknown initial offset from the command, which sets the first slip's time), and for
every candidate valve, lag and dead time the gain, level and transient by linear least
squares. The search is global, since the stiction surface is rough: a grid over the whole
admissible range, then finer grids in the cells of the ten best candidates, twice, then a
finer grid of lags near the best. The process is chosen by the Bayesian information
criterion at the joint optimum of the first grid; each other process is searched too, with
the better noise model.

Intervals are profile likelihoods: a parameter's profile at a value is the best fit over all
the others (the valve's parameters, the lag, the dead time, the gain) and over the candidate
models (the two noise models, every process kind): a model whose profile, scaled by its
extra parameters' BIC penalty, reaches the best model's bound widens the valve's interval,
so that the valve's intervals carry the process's and the model choice's uncertainty and the
process's intervals the valve's. The search's candidates cluster at its optimum, so each
model's profile is then followed outward, ring by ring of ``f_s``, to where it crosses the
bound (:data:`EDGE_STEP`); and the profile at no band is also taken over the linear models of
every process kind and place of the load, each with its own noise model, so that ``f_s``'s
interval excludes 0 only where no linear model fits within the bound (the test of the
stiction model against the linear one, at the intervals' level). The F-test bound on the sum
of squares is the one of :mod:`backlash_mpc.sim.valve_profile`, with the residuals'
correlation discounted; ``f_s``'s own interval, and the models and rings admitted to it, take
the wider bound of a threshold parameter (:func:`~backlash_mpc.sim.valve_profile.threshold_critical`:
the position jumps as ``f_s`` crosses one of the record's gaps, so its likelihood ratio is not
χ²), ``f_d``'s and the backlash-equivalent's keep the F-test bound.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from scipy import signal
from threadpoolctl import threadpool_limits

from .._validation import FloatArray
from .hammerstein_filters import (
    MAX_AR,
    Noise,
)
from .hammerstein_filters import Setup as _Setup
from .hammerstein_filters import ar_fit as _ar_fit
from .hammerstein_filters import inverse_noise as _inverse_noise
from .hammerstein_filters import process_filter as _process_filter
from .hammerstein_filters import response as _response
from .hammerstein_filters import segment_rows as _segment_rows
from .hammerstein_filters import setup as _setup
from .hammerstein_filters import sinusoid as _sinusoid
from .hammerstein_filters import sse as _sse
from .valve_profile import (
    MIN_SAMPLES,
    ValveEstimate,
    _band_threshold,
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
#: Second memories λ₂ ≤ λ tried with each (besides none) in the noise models chosen from
#: residuals: measurement noise on a wandering load (a load at an integrating process's input
#: is a local trend in the PV) needs two moving-average roots near 1.
SECOND_MEMORY = (0.5, 0.8, 0.9, 0.95)
#: Periods tried for a sinusoidal load (:func:`_load_period`), log-spaced.
PERIODS = 80
MEMORIES = tuple((lam, 0.0) for lam in LOAD_MEMORY) + tuple(
    (lam, lam2) for lam in LOAD_MEMORY for lam2 in SECOND_MEMORY if lam2 <= lam
)
#: Time constants tried, in samples.
LAGS = tuple(float(x) for x in np.geomspace(0.5, 300.0, 14))
#: Second lag of the second-order process, as a share of the first.
SECOND_LAG = (0.5, 0.2)
#: Lags of the finer grid of shapes near the best (over three steps of ``LAGS``), and its
#: second-lag shares.
FINE_LAGS = 13
FINE_SECOND_LAG = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
#: Cells of the valve's grid refined in each of the search's finer rounds (the best distinct
#: candidates'): the surface is rough, and the truth's cell need not be among the very best.
REFINE_CELLS = 10
#: The valve's initial offset from the command, as a share of ``f_s``, in the coarse grid and
#: in the finer ones: a valve that sticks at the record's start moves first when the command
#: has travelled ``f_s`` from where it stuck, possibly hundreds of samples in, so the offset
#: sets the first slip's time and a coarse grid of it biases the band.
COARSE_GAPS = (-1.0, -0.5, 0.0, 0.5, 1.0)
FINE_GAPS = tuple(float(g) for g in np.linspace(-1.0, 1.0, 7))
#: Largest dead time tried, in samples.
MAX_DEAD_TIME = 20
#: The profile's edges are followed outward (:func:`_edges`): rings of ``f_s`` this share
#: of the edge apart beyond each end of the candidates within the bound, ``EDGE_BATCH`` at a
#: time for as long as a batch has a candidate within the bound (at most ``EDGE_RINGS``
#: rings a side), and ``EDGE_INNER`` between the ends, each on a fine grid of ``f_d/f_s`` and
#: of the initial offset: the search's candidates cluster at its optimum, so the interval's
#: ends would otherwise be where the candidates stop, not where the profile crosses the bound.
EDGE_STEP = 0.02
EDGE_BATCH = 3
EDGE_RINGS = 24
EDGE_INNER = 5
EDGE_RATIOS = tuple(float(x) for x in np.linspace(0.0, 1.0, 21))
EDGE_GAPS = tuple(float(g) for g in np.linspace(-1.0, 1.0, 9))
METHOD = (
    "Hammerstein (stiction valve + linear process with dead time), separable least squares, "
    "global grid search, profile-likelihood intervals"
)


@dataclass(frozen=True)
class ProcessFit:
    """The fitted process: its kind, dead time (samples), physical parameters (the record's
    time unit, PV per OP unit) with their profile intervals, and the share of the filtered
    PV's variance the model explains.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    dead_time : int
        The dead time beyond the process's own sample of delay, in samples (``parameters``
        holds the whole dead time in the record's time unit).
    parameters : dict of str to float or None
        ``dead_time`` and ``time_constant`` (the record's time unit), ``time_constant_2``
        for the second-order process, and ``gain`` (PV per OP unit) or for the integrating
        process ``integrating_gain`` (PV per OP unit per time unit).
    intervals : dict of str to (float, float) or None
        The profile-likelihood interval of each parameter, where one was found.
    fit : float
        The share of the filtered PV's variance the model explains (1: all of it).
    load_memory : float
        The memory ``λ`` of the chosen noise model.
    noise : str, optional
        The noise model, in words (default ``""``).

    Examples
    --------
    >>> process = ProcessFit("first order", 2, {"dead_time": 3.0, "time_constant": 10.0, "gain": 1.5},
    ...                      {"dead_time": (3.0, 4.0)}, 0.9, 0.8)
    >>> process.kind, process.parameters["gain"], process.intervals["dead_time"]
    ('first order', 1.5, (3.0, 4.0))
    """

    kind: str
    dead_time: int
    parameters: dict[str, float | None]
    intervals: dict[str, tuple[float, float] | None]
    fit: float
    load_memory: float
    noise: str = ""  # the noise model, in words


@dataclass(frozen=True)
class HammersteinFit:
    """The joint fit of a sticky valve and the process behind it (:func:`fit_hammerstein`).

    Parameters
    ----------
    valve : ValveEstimate
        The valve's bands ``f_s``, ``f_d`` and their backlash-equivalent, with intervals.
    process : ProcessFit
        The process.
    sse : float
        The sum of squared one-step prediction errors at the optimum.
    sse_linear : float
        The same for the best fit with no band (``f_s = 0``).
    rows : int
        The number of samples the sums run over.
    position : ndarray, shape (N,)
        The fitted valve's position.
    simulated : ndarray, shape (N,)
        The fitted model's PV from the fitted position, its level fitted per segment.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.sim.pi_loop import simulate_loop
    >>> record = simulate_loop(np.random.default_rng(1), f_static=2.0, f_dynamic=1.0,
    ...                        samples=150, warmup=200, noise=0.05)
    >>> fit = fit_hammerstein(record.op, record.pv, kinds=("first order",))
    >>> fit.sse < fit.sse_linear, fit.position.shape == record.op.shape
    (True, True)
    """

    valve: ValveEstimate
    process: ProcessFit
    sse: float
    sse_linear: float  # the best fit with no band (f_s = 0)
    rows: int
    position: FloatArray  # the fitted valve's position, shape (N,)
    simulated: FloatArray  # the fitted model's PV from the fitted position, level fitted per segment


def _positions(bank: _Bank, c: FloatArray, segments: list[tuple[int, int]]) -> FloatArray:
    """Candidate positions, each segment started afresh at its first command and gap."""
    out = np.empty((c.shape[0], bank.size))
    for a, b in segments:
        out[a:b] = valve_positions(c[a:b], bank.fs, bank.fd, c[a] + bank.gap * bank.fs)
    return out


def _shapes(kind: str) -> list[tuple[float, float]]:
    return [(tau, r) for tau in LAGS for r in (SECOND_LAG if kind == "second order" else (0.0,))]


def _fine_shapes(kind: str, tau: float, ratio: float) -> list[tuple[float, float]]:
    """A finer grid of shapes around one: lags within a grid step of ``LAGS`` either side,
    second-lag ratios from 0.1 to 1."""
    step = float(LAGS[1] / LAGS[0])
    taus = np.geomspace(tau / step**1.5, tau * step**1.5, FINE_LAGS)
    taus = taus[(taus >= LAGS[0] / step) & (taus <= LAGS[-1] * step)]
    ratios = FINE_SECOND_LAG if kind == "second order" else (0.0,)
    return [(float(t), float(r)) for t in taus for r in ratios]


@dataclass
class _Search:
    """The state of the search for one noise model."""

    kind: str
    shapes: list[tuple[float, float]]
    bank: _Bank
    table: FloatArray  # SSE over (shape, dead time, candidate)
    V: FloatArray
    gains: FloatArray
    sss: FloatArray
    bic_sse: dict[str, float]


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

    Parameters
    ----------
    command : ndarray, shape (N,)
        The controller output (the valve's command).
    output : ndarray, shape (N,)
        The process value.
    segments : list of (int, int), optional
        ``(start, stop)`` index ranges of contiguous data (default: the whole record).
    sample_time : float, optional
        The sample time, in the record's time unit (default 1); the process's time
        parameters are reported in that unit.
    kinds : tuple of str, optional
        The processes tried (default all of :data:`KINDS`).
    max_dead_time : int, optional
        The largest dead time tried, in samples (default :data:`MAX_DEAD_TIME`; at most a
        tenth of the longest segment).
    name : str, optional
        The valve's name in the result (default ``"valve"``).

    Returns
    -------
    HammersteinFit or ValveEstimate
        The fit, or an unidentifiable :class:`~backlash_mpc.sim.valve_profile.ValveEstimate`
        saying why nothing could be fitted (too short, a command that never moves or never
        reverses).

    Examples
    --------
    A simulated PI loop with a sticky valve (``f_s = 2``, ``f_d = 1`` % OP):

    >>> import numpy as np
    >>> from backlash_mpc.sim.pi_loop import simulate_loop
    >>> record = simulate_loop(np.random.default_rng(1), f_static=2.0, f_dynamic=1.0,
    ...                        samples=150, warmup=200, noise=0.05)
    >>> fit = fit_hammerstein(record.op, record.pv, kinds=("first order",))
    >>> fit.process.kind, abs(fit.valve.values["stiction_static"] - 2.0) < 0.3
    ('first order', True)

    A command that only rises shows no band:

    >>> ramp = np.linspace(0.0, 10.0, 200)
    >>> fit_hammerstein(ramp, ramp + 1.0).reason
    'no reversal of the controller output: a band is only seen both ways'
    """
    with threadpool_limits(1, user_api="blas"):
        return _fit(command, output, segments, sample_time, kinds, max_dead_time, name)


class _Problem:
    """One record's data, rows and dead times, with the filtered PV and the shapes' setups
    cached per noise model."""

    def __init__(self, c: FloatArray, y: FloatArray, segs: list[tuple[int, int]], dmax: int) -> None:
        self.c, self.y, self.segs, self.dmax = c, y, segs, dmax
        self.rows = _segment_rows(segs, 3 + dmax + MAX_AR)
        self.n = int(self.rows.shape[0])
        self._setups: dict[tuple[str, float, float], _Setup] = {}
        self.noise = Noise()

    def use(self, noise: Noise) -> None:
        self.noise = noise
        self._setups = {}

    def ar_rows(self) -> np.ndarray:
        """Samples ``t`` whose residuals ``r[t−MAX_AR..t]`` are all on the rows."""
        rowset = np.zeros(self.c.shape[0], bool)
        rowset[self.rows] = True
        ok = rowset.copy()
        for i in range(1, MAX_AR + 1):
            ok[i:] &= rowset[:-i]
            ok[:i] = False
        return ok

    def linear(self, kind: str, shapes: list[tuple[float, float]]) -> tuple[float, int, int]:
        """The best fit of the command itself (no band) through one process, over its shapes
        and every dead time, with the present noise model: SSE, shape index, dead time."""
        every = list(range(self.dmax + 1))
        table = np.array(
            [
                _sse(
                    self.setup(kind, tau, r),
                    _response(kind, tau, r, self.noise, self.c[:, None], self.segs),
                    self.rows,
                    every,
                )[0][:, 0]
                for tau, r in shapes
            ]
        )
        i, d = np.unravel_index(int(np.argmin(table)), table.shape)
        return float(table[i, d]), int(i), int(d)

    def setup(self, kind: str, tau: float, r: float) -> _Setup:
        key = (kind, tau, r)
        if key not in self._setups:
            self._setups[key] = _setup(kind, tau, r, self.noise, self.y, self.rows, self.segs)
        return self._setups[key]

    def evaluate(
        self, bank: _Bank, kind: str, shapes: list[tuple[float, float]], which: list[int], delays: list[int]
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """SSE, gain and ``s·s`` over (shape, dead time, candidate) of one process, and the
        candidates' positions; the shapes and dead times not asked for are left at infinity."""
        V = _positions(bank, self.c, self.segs)
        table = np.full((len(shapes), self.dmax + 1, bank.size), np.inf)
        gains = np.zeros_like(table)
        sss = np.zeros_like(table)
        for i in which:
            tau, r = shapes[i]
            R = _response(kind, tau, r, self.noise, V, self.segs)
            table[i, delays], gains[i, delays], sss[i, delays] = _sse(
                self.setup(kind, tau, r), R, self.rows, delays
            )
        return table, V, gains, sss

    def residual(self, kind: str, tau: float, r: float, d: int, v: FloatArray) -> tuple[float, FloatArray]:
        """SSE and residual (on the rows) of one position through one process."""
        st = self.setup(kind, tau, r)
        R = _response(kind, tau, r, self.noise, v[:, None], self.segs)
        _, gain, _ = _sse(st, R, self.rows, d)
        S = R[self.rows - d, 0]
        res = st.z - gain[0] * (S - st.Q @ (st.Q.T @ S))
        return float(res @ res), res


N_COEF = {"first order": 4, "second order": 5, "integrating": 5}  # lag(s), dead time, gain, level, transient


def _search(pb: _Problem, kinds: tuple[str, ...], span: float) -> _Search:
    """The global search for one noise model: a coarse grid over the valve for every
    process, the process chosen by BIC, two finer valve grids, then a finer grid of shapes
    near the best and the profile on the candidates near the optimum."""
    every = list(range(pb.dmax + 1))
    coarse_d = sorted({d for d in (0, 1, 2, 3, 4, 6, 8, 11, 15, 20) if d <= pb.dmax})
    top_fs = 0.75 * span
    bank = _bank("stiction", _grid(top_fs, 30), _coarse_ratios("stiction")[::2], COARSE_GAPS)
    tables = {}
    n = pb.n
    for k in kinds:
        sh = _shapes(k)
        tables[k], V, _, _ = pb.evaluate(bank, k, sh, list(range(len(sh))), coarse_d)
    bic_sse = {k: float(t.min()) for k, t in tables.items()}
    bic = {k: n * np.log(max(s, 1e-300) / n) + N_COEF[k] * np.log(n) for k, s in bic_sse.items()}
    kind = min(bic, key=lambda k: bic[k])
    sub = tables[kind]
    shapes = _shapes(kind)
    for _ in range(2):
        profile = sub.min(axis=(0, 1))
        # near the optimum, no band, and the grid's top (an interval reaching it is open above)
        keep = (profile <= np.quantile(profile, 0.1)) | (bank.fs == 0) | (bank.fs >= top_fs)
        bank = bank.subset(keep).concat(_refine("stiction", bank, profile, top_fs, REFINE_CELLS, FINE_GAPS))
        by_shape = sub.min(axis=(1, 2))
        near = [int(i) for i in np.argsort(by_shape)[:4]]
        d0 = int(np.argmin(sub.min(axis=(0, 2))))
        sub, V, _, _ = pb.evaluate(bank, kind, shapes, near, [d for d in every if abs(d - d0) <= 3])
    # a finer grid of shapes around the best one, on the candidates near the optimum
    i_best, d_best, k_best = np.unravel_index(int(np.argmin(sub)), sub.shape)
    shapes = _fine_shapes(kind, *shapes[int(i_best)])
    profile = sub.min(axis=(0, 1))
    rank = np.argsort(np.argsort(profile))
    keep = (rank < 300) | (bank.fs >= top_fs)
    zero = np.flatnonzero(bank.fs == 0)
    keep[zero[np.argmin(profile[zero])]] = True
    bank = bank.subset(keep)
    d0 = int(d_best)
    sub, V, gains, sss = pb.evaluate(
        bank, kind, shapes, list(range(len(shapes))), [d for d in every if abs(d - d0) <= 3]
    )
    return _Search(kind, shapes, bank, sub, V, gains, sss, bic_sse)


def _choose_noise(pb: _Problem, s: _Search, linear: bool, period: float) -> Noise:
    """The noise model at the search's optimum (``linear``: at its best valve without a
    band): for each place of the load and memories λ, λ₂ the best shape and dead time for
    that valve position, an autoregressive whitening of that residual, and the one whose
    whitened refit predicts best; then the same with a periodic load of ``period`` samples
    (if > 0), kept where the criterion says its three parameters are worth it."""
    table = np.where((s.bank.fs == 0)[None, None, :], s.table, np.inf) if linear else s.table
    i_best, d_best, k_best = np.unravel_index(int(np.argmin(table)), table.shape)
    v = s.V[:, int(k_best)]
    tau, r = s.shapes[int(i_best)]
    d = int(d_best)
    ok = pb.ar_rows()
    best: tuple[float, Noise] = (np.inf, pb.noise)
    for at_input in (False, True):
        for lam, lam2 in MEMORIES:
            pb.use(Noise(lam, np.ones(1), at_input, lam2))
            _, res = pb.residual(s.kind, tau, r, d, v)
            full = np.zeros(pb.c.shape[0])
            full[pb.rows] = res
            noise = Noise(lam, _ar_fit(full, ok, pb.n), at_input, lam2)
            pb.use(noise)
            sse, _ = pb.residual(s.kind, tau, r, d, v)
            if sse < best[0]:
                best = (sse, noise)
    return _periodic(pb, best[1], period, lambda: pb.residual(s.kind, tau, r, d, v)[0])


def _periodic(pb: _Problem, noise: Noise, period: float, sse: Callable[[], float]) -> Noise:
    """``noise``, or ``noise`` with a periodic load of ``period`` samples where that lowers the
    Bayesian information criterion (``sse``: the fit's sum of squares with the noise model in
    use)."""
    if period <= 0:
        return noise
    pb.use(noise)
    plain = sse()
    with_load = replace(noise, period=period)
    pb.use(with_load)
    periodic = sse()
    gain = pb.n * np.log(max(plain, 1e-300) / max(periodic, 1e-300))
    return with_load if gain > (with_load.parameters - noise.parameters) * np.log(pb.n) else noise


def _load_period(pb: _Problem, s: _Search) -> float:
    """The period (samples) of a sinusoid that best explains the residual of the search's best
    fit without a band, by least squares over a grid of periods from 6 samples to a third of
    the longest segment (a periodogram through the noise filter); 0 where none lowers the
    criterion by its three parameters."""
    table = np.where((s.bank.fs == 0)[None, None, :], s.table, np.inf)
    i_best, d_best, k_best = np.unravel_index(int(np.argmin(table)), table.shape)
    tau, r = s.shapes[int(i_best)]
    sse, res = pb.residual(s.kind, tau, r, int(d_best), s.V[:, int(k_best)])
    longest = max(b - a for a, b in pb.segs)
    filt = _inverse_noise(s.kind, tau, r, pb.noise)
    best = (0.0, 0.0)
    for period in np.geomspace(6.0, max(longest / 3, 7.0), PERIODS):
        X = np.zeros((pb.c.shape[0], 2 * len(pb.segs)))
        for j, (a, b) in enumerate(pb.segs):
            t = np.arange(b - a, dtype=float)
            for col, raw in enumerate(_sinusoid(t, float(period)), start=2 * j):
                X[a:b, col] = signal.lfilter(*filt, raw)
        coef, *_ = np.linalg.lstsq(X[pb.rows], res, rcond=None)
        drop = float(res @ res) - float(np.sum((res - X[pb.rows] @ coef) ** 2))
        best = max(best, (drop, float(period)))
    gain = pb.n * np.log(max(sse, 1e-300) / max(sse - best[0], 1e-300))
    return best[1] if gain > 3 * np.log(pb.n) else 0.0


@dataclass
class _Model:
    """One candidate model's final profile: every fine shape and dead time, on the valve
    candidates near its optimum."""

    kind: str
    noise: Noise
    shapes: list[tuple[float, float]]
    bank: _Bank
    table: FloatArray
    V: FloatArray
    gains: FloatArray
    sss: FloatArray

    @property
    def n_par(self) -> int:
        """Parameters: the process's, ``f_s``, ``f_d``, the valve's initial offset, the whitening."""
        return N_COEF[self.kind] + 3 + self.noise.parameters

    def criterion(self, n: int) -> float:
        """The Bayesian information criterion at the optimum."""
        return n * np.log(max(float(self.table.min()), 1e-300) / n) + self.n_par * np.log(n)


def _final_profile(pb: _Problem, noise: Noise, s: _Search, span: float) -> _Model:
    """The final profile of one search: its candidates near the optimum (within twice the
    likelihood bound's width, at most 800, at least 40, the best without a band and those at
    the grid's top) at every fine shape and every dead time."""
    pb.use(noise)
    profile = s.table.min(axis=(0, 1))
    sse = float(profile.min())
    margin = _threshold(sse, pb.n, N_COEF[s.kind] + 3 + noise.parameters, sse) - sse
    rank = np.argsort(np.argsort(profile))
    keep = ((profile <= sse + 2 * margin) & (rank < 800)) | (rank < 40)
    zero = np.flatnonzero(s.bank.fs == 0)
    keep[zero[np.argmin(profile[zero])]] = True
    keep |= s.bank.fs >= 0.75 * span
    bank = s.bank.subset(keep)
    every = list(range(len(s.shapes)))
    table, V, gains, sss = pb.evaluate(bank, s.kind, s.shapes, every, list(range(pb.dmax + 1)))
    return _Model(s.kind, noise, s.shapes, bank, table, V, gains, sss)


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
    pb = _Problem(c, y, segs, dmax)
    if pb.n < MIN_SAMPLES:
        return _unidentifiable(name, METHOD, "stiction", f"too short: {pb.n} usable samples", rev)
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
    n = pb.n
    # the first noise model: the load's memory λ by the fit without a band
    best: tuple[float, float] = (np.inf, 1.0)
    for lam in LOAD_MEMORY:
        pb.use(Noise(lam))
        for kind in kinds:
            for tau, r in _shapes(kind):
                st = pb.setup(kind, tau, r)
                R = _response(kind, tau, r, pb.noise, c[:, None], segs)
                sse0 = float(_sse(st, R, pb.rows, list(range(dmax + 1)))[0].min())
                best = min(best, (sse0, lam))
    pb.use(Noise(best[1]))
    s = _search(pb, kinds, span)
    # then the noise model from this search's residuals, at its optimum and at its best fit
    # without a band (a disturbance that a spurious band explains at the one is in the
    # other's residual), and the search again with each
    period = _load_period(pb, s)
    found: list[tuple[Noise, _Search]] = []
    for at_linear in (False, True):
        noise = _choose_noise(pb, s, at_linear, period)
        pb.use(noise)
        found.append((noise, _search(pb, kinds, span)))
    # and every other process, with the better of the two noise models: the interval is the
    # union over the models that fit about as well as the best (below)
    first = min(found, key=lambda f: float(f[1].table.min()))[0]
    pb.use(first)
    tried = {f[1].kind for f in found}
    found += [(first, _search(pb, (k,), span)) for k in kinds if k not in tried]
    models = [_final_profile(pb, noise, s, span) for noise, s in found]
    m = min(models, key=lambda f: f.criterion(pb.n))
    pb.use(m.noise)
    kind, shapes, sub, V, gains, sss = m.kind, m.shapes, m.table, m.V, m.gains, m.sss
    i_best, d_best, k_best = np.unravel_index(int(np.argmin(sub)), sub.shape)
    tau, r = shapes[int(i_best)]
    v_best = V[:, int(k_best)].copy()
    sse, resid = pb.residual(kind, tau, r, int(d_best), v_best)
    n_eff = n / correlation_time(resid)
    st = pb.setup(kind, tau, r)
    thr = _threshold(sse, n_eff, m.n_par, float(st.z @ st.z))
    # f_s is a threshold parameter: its interval has its own, wider bound (threshold_critical)
    thr_fs = _band_threshold(sse, n_eff, m.n_par, float(st.z @ st.z))
    R = _response(kind, tau, r, pb.noise, v_best[:, None], segs)
    _, gain_b, _ = _sse(st, R, pb.rows, int(d_best))
    # the valve's profile over the models too: each model's profile, its sum of squares
    # scaled by its extra parameters' BIC penalty, against the best model's bound
    bank, V, profile = m.bank, m.V, m.table.min(axis=(0, 1))
    for o in models:
        if o is not m:
            scaled = o.table.min(axis=(0, 1)) * np.exp((o.n_par - m.n_par) * np.log(n_eff) / n_eff)
            if scaled.min() <= thr_fs:
                bank, V, profile = bank.concat(o.bank), np.hstack([V, o.V]), np.concatenate([profile, scaled])
    # each model within the bound: its profile followed out to where it crosses the bound
    for o in models:
        scale = float(np.exp((o.n_par - m.n_par) * np.log(n_eff) / n_eff))
        more = _edges(pb, o, scale, thr_fs, 0.75 * span)
        if more is not None:
            bank, V = bank.concat(more[0]), np.hstack([V, more[1]])
            profile = np.concatenate([profile, more[2]])
    # and the profile at no band over the linear models of every kind and place of the load:
    # where one of them fits within the bound, the data do not exclude f_s = 0
    zero = _bank("stiction", np.zeros(1), (1.0,), (0.0,))
    zero.dfs[:] = 0.0
    for sse_lin, n_par in _linear_models(pb, kinds, period):
        scaled_lin = sse_lin * float(np.exp((n_par - m.n_par) * np.log(n_eff) / n_eff))
        if scaled_lin <= thr_fs:
            bank, V = bank.concat(zero), np.hstack([V, c[:, None]])
            profile = np.concatenate([profile, [scaled_lin]])
    pb.use(m.noise)
    valve = _summarise(name, METHOD, "stiction", bank, profile, thr, V, rev, band_threshold=thr_fs)
    linear = float(sub[:, :, m.bank.fs == 0].min())
    process = _process(
        kind, shapes, sub, thr, int(i_best), int(d_best), float(gain_b[0]), dt, pb.noise, sse, st
    )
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


def _linear_models(pb: _Problem, kinds: tuple[str, ...], period: float) -> list[tuple[float, int]]:
    """The linear models (no band) of every process kind and place of the load, each with
    its memories and whitening estimated at its own best fit, and the periodic load where it
    is worth its parameters (see :func:`_choose_noise`): their sums of squares and parameter
    counts (the valve's three counted, as in every candidate model's)."""
    ok = pb.ar_rows()
    out = []
    for kind in kinds:
        shapes = _shapes(kind)
        for at_input in (False, True):
            best: tuple[float, Noise] = (np.inf, Noise())
            for lam, lam2 in MEMORIES:
                pb.use(Noise(lam, np.ones(1), at_input, lam2))
                _, i, d = pb.linear(kind, shapes)
                _, res = pb.residual(kind, *shapes[i], d, pb.c)
                full = np.zeros(pb.c.shape[0])
                full[pb.rows] = res
                noise = Noise(lam, _ar_fit(full, ok, pb.n), at_input, lam2)
                pb.use(noise)
                sse = pb.linear(kind, shapes)[0]
                if sse < best[0]:
                    best = (sse, noise)
            noise = _periodic(pb, best[1], period, partial(_linear_sse, pb, kind, shapes))
            pb.use(noise)
            out.append((pb.linear(kind, shapes)[0], N_COEF[kind] + 3 + noise.parameters))
    return out


def _linear_sse(pb: _Problem, kind: str, shapes: list[tuple[float, float]]) -> float:
    return pb.linear(kind, shapes)[0]


def _edges(
    pb: _Problem, o: _Model, scale: float, thr: float, top: float
) -> tuple[_Bank, FloatArray, FloatArray] | None:
    """The profile of model ``o`` (its sums of squares times ``scale``) near and beyond the
    ends of its band's candidates within the bound ``thr`` (see :data:`EDGE_STEP`): the
    candidates, their positions and their profile (``None`` when none of ``o``'s is within
    the bound)."""
    prof = o.table.min(axis=(0, 1)) * scale
    ok = (prof <= thr) & (o.bank.fs > 0)
    if not np.any(ok):
        return None
    lo, hi = float(o.bank.fs[ok].min()), float(o.bank.fs[ok].max())
    shapes = [i for i in range(len(o.shapes)) if o.table[i].min() * scale <= thr]
    delays = [d for d in range(pb.dmax + 1) if o.table[:, d].min() * scale <= thr]
    pb.use(o.noise)
    found: list[tuple[_Bank, FloatArray, FloatArray]] = []

    def rings(f_values: FloatArray) -> bool:
        """Evaluate these rings; whether one of their candidates is within the bound."""
        f_values = np.unique(f_values[(f_values > 0) & (f_values < top)])
        if f_values.size == 0:
            return False
        bank = _bank("stiction", f_values, EDGE_RATIOS, EDGE_GAPS)
        bank.dfs[:] = EDGE_STEP * bank.fs  # the rings' own spacing, not the neighbours' in this bank
        table, V, _, _ = pb.evaluate(bank, o.kind, o.shapes, shapes, delays)
        found.append((bank, V, table.min(axis=(0, 1)) * scale))
        return bool(np.any(found[-1][2] <= thr))

    rings(np.linspace(lo, hi, EDGE_INNER + 2)[1:-1])
    for end, sign in ((lo, -1.0), (hi, 1.0)):
        for first in range(1, EDGE_RINGS + 1, EDGE_BATCH):
            k = np.arange(first, min(first + EDGE_BATCH, EDGE_RINGS + 1))
            if not rings(end * (1 + sign * EDGE_STEP * k)):
                break
    if not found:
        return None
    bank = found[0][0]
    for more in found[1:]:
        bank = bank.concat(more[0])
    return bank, np.hstack([f[1] for f in found]), np.concatenate([f[2] for f in found])


def _process(
    kind: str,
    shapes: list[tuple[float, float]],
    sub: FloatArray,
    thr: float,
    i_best: int,
    d_best: int,
    gain: float,
    dt: float,
    noise: Noise,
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
    where = "at the process input" if noise.at_input else "on the output"
    memory = f"{noise.lam:g}" + (f" and {noise.lam2:g}" if noise.lam2 > 0 else "")
    text = f"load {where}, memory {memory}, whitening of order {noise.ar.size - 1}"
    if noise.period > 0:
        text += f", a periodic load of {noise.period * dt:.3g} time units"
    return ProcessFit(kind, d_best, params, intervals, float(fit), noise.lam, text)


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
