"""The valve-parameter profile shared by the fits of a valve's backlash or stiction
(:mod:`backlash_mpc.sim.identification` with a plant model, :mod:`backlash_mpc.sim.hammerstein`
without one): the valve model driven by a command for a bank of candidate parameters, the
grid and its local refinement, and the profile-likelihood interval (the F-test bound on the
sum of squared residuals, the residuals' correlation discounted).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .._validation import FloatArray
from .cycles import count_reversals

#: Valve models that can be fitted.
VALVE_MODELS = ("backlash", "stiction")

#: Initial positions tried, as fractions of the static band around the first command.
INITIAL_GAPS = (-1.0, -0.5, 0.0, 0.5, 1.0)


#: Confidence level of the intervals.
LEVEL = 0.95

#: What a profile that accepts every band from 0 to the grid's top says.
FLAT_PROFILE = "the data carry no information about this valve's band"

#: At least this many samples.
MIN_SAMPLES = 30


@dataclass(frozen=True)
class ValveEstimate:
    """What the data say about one valve.

    ``values`` and ``intervals`` are keyed by parameter (``backlash`` always, the
    backlash-equivalent ``(f_s + f_d)/2`` for a stiction fit; ``stiction_static`` and
    ``stiction_dynamic`` for a stiction fit); ``None`` where not identifiable. Every value
    is in the valve's command units.

    Parameters
    ----------
    name : str
        The valve (input) name.
    method : str
        How it was estimated, in words.
    valve_model : {"backlash", "stiction"}
        The valve model fitted.
    identifiable : bool
        Whether the data bound the band (then ``values`` and ``intervals`` hold numbers).
    values : dict of str to float or None
        The estimates, by parameter.
    intervals : dict of str to (float, float) or None
        Their 95 % profile-likelihood intervals.
    reason : str, default ""
        Why not identifiable (empty when it is).
    reversals : int, default 0
        The command's reversals in the record.
    lower_bounds : dict of str to float
        Where the data bound a parameter from below only: that bound.
    position : ndarray, shape (N,), optional
        The fitted valve's reconstructed position.
    stiction_p_value : float, optional
        With the stiction model: the p-value of the free valve against the fit, a test of
        whether the record shows the valve sticks at all that allows for the search over the
        bands (``identification._stiction_p_value``); none for a backlash fit or a valve not
        identifiable.

    Examples
    --------
    >>> from backlash_mpc.sim.identification import fit_from_position
    >>> import numpy as np
    >>> from backlash_mpc.sim.valve_profile import valve_positions
    >>> command = np.sin(2 * np.pi * np.arange(200) / 50)  # two-way moves: the band shows
    >>> position = valve_positions(command, np.array([0.1]), np.array([0.1]), np.array([0.0]))[:, 0]
    >>> estimate, _ = fit_from_position("reflux", command, position)
    >>> estimate.identifiable, round(estimate.values["backlash"], 3), estimate.reversals
    (True, 0.1, 8)
    """

    name: str
    method: str
    valve_model: str
    identifiable: bool
    values: dict[str, float | None]
    intervals: dict[str, tuple[float, float] | None]
    reason: str = ""
    reversals: int = 0
    lower_bounds: dict[str, float] = field(default_factory=dict)
    position: FloatArray | None = None  # the fitted valve's position (reconstructed), shape (N,)
    stiction_p_value: float | None = None


def shows_stiction(estimate: ValveEstimate, test: bool = True) -> bool:
    """Whether a stiction fit shows that the valve sticks: its ``f_s`` interval does not reach
    0 and, where the fit tested the free valve against the search over the bands
    (``stiction_p_value``), the test refuses it at the 5 % level (``1 − LEVEL``).
    A profile interval alone is not such a test: it is drawn around the best of thousands of
    candidates, and on a valve that does not stick it leaves out 0 far more often than 5 %.

    Parameters
    ----------
    estimate : ValveEstimate
        A stiction fit's estimate.
    test : bool, default True
        False: the interval's verdict alone (what the fit said before the test).

    Returns
    -------
    bool
        False also where the valve is not identifiable or has no ``f_s`` value.

    Examples
    --------
    >>> import dataclasses
    >>> est = ValveEstimate("u1", "outputs", "stiction", True, {"stiction_static": 4e-4},
    ...                     {"stiction_static": (3e-4, 5e-4)}, stiction_p_value=0.3)
    >>> shows_stiction(est), shows_stiction(dataclasses.replace(est, stiction_p_value=0.005))
    (False, True)
    >>> shows_stiction(est, test=False)  # the interval alone leaves out 0
    True
    """
    static = estimate.intervals.get("stiction_static")
    if not estimate.identifiable or estimate.values.get("stiction_static") is None:
        return False
    if static is not None and not static[0] > 0.0:
        return False
    p = estimate.stiction_p_value
    return not test or p is None or p <= 1.0 - LEVEL


@dataclass(frozen=True)
class FitDiagnostics:
    """How the fit went: residual sum, count, parameters, and the output-based method's
    disturbance ratio and output weights.

    Parameters
    ----------
    sse : float
        The best candidate's sum of squared (weighted) residuals.
    residuals : int
        The number of residuals ``L``.
    parameters : int
        The number of fitted parameters ``k``.
    threshold : float
        The F-test bound on the SSE: candidates at or below it are in the intervals.
    correlation_time : float, default 1.0
        The residuals' integrated autocorrelation time (:func:`correlation_time`), by
        which the number of independent residuals is discounted.
    disturbance_ratio : float, optional
        The output-based method's chosen disturbance-to-noise ratio.
    output_weights : tuple of float
        The output-based method's weight per output.

    Examples
    --------
    >>> from backlash_mpc.sim.identification import fit_from_position
    >>> import numpy as np
    >>> from backlash_mpc.sim.valve_profile import valve_positions
    >>> command = np.sin(2 * np.pi * np.arange(200) / 50)  # two-way moves: the band shows
    >>> position = valve_positions(command, np.array([0.1]), np.array([0.1]), np.array([0.0]))[:, 0]
    >>> _, diagnostics = fit_from_position("reflux", command, position)
    >>> diagnostics.residuals, diagnostics.parameters, diagnostics.sse <= diagnostics.threshold
    (200, 2, True)
    """

    sse: float
    residuals: int
    parameters: int
    threshold: float
    correlation_time: float = 1.0
    disturbance_ratio: float | None = None
    output_weights: tuple[float, ...] = ()


# --- valve model on a bank of candidates -----------------------------------------------------------


def valve_positions(
    command: FloatArray,
    f_static: FloatArray,
    f_dynamic: FloatArray,
    initial_position: FloatArray,
    position_min: float = -np.inf,
    position_max: float = np.inf,
) -> FloatArray:
    """Positions of ``K`` candidate valves driven by one command, shape ``(N, K)``.

    The He et al. stiction rule (backlash where ``f_static = f_dynamic``) with the stroke
    limits, as :class:`~backlash_mpc.plant.valves.Valve` steps it; ``initial_position`` is
    ``v(−1)``.

    Parameters
    ----------
    command : ndarray, shape (N,)
        The command.
    f_static, f_dynamic : ndarray, shape (K,)
        Each candidate's static and dynamic band, in command units.
    initial_position : ndarray, shape (K,)
        Each candidate's position before the first sample.
    position_min, position_max : float, default -inf, inf
        The stroke limits.

    Returns
    -------
    ndarray, shape (N, K)
        Each candidate's position at every sample.

    Examples
    --------
    A healthy valve follows the command; one with a band of 0.5 holds while the command
    turns back:

    >>> import numpy as np
    >>> command = np.array([0.0, 1.0, 2.0, 1.5, 1.0, 2.0])
    >>> valve_positions(command, np.array([0.0, 0.5]), np.array([0.0, 0.5]), np.zeros(2)).T.tolist()
    [[0.0, 1.0, 2.0, 1.5, 1.0, 2.0], [0.0, 0.5, 1.5, 1.5, 1.5, 1.5]]
    """
    c = np.asarray(command, dtype=float)
    fs = np.asarray(f_static, dtype=float)
    fd = np.asarray(f_dynamic, dtype=float)
    v = np.clip(np.asarray(initial_position, dtype=float).copy(), position_min, position_max)
    out = np.empty((c.shape[0], fs.shape[0]))
    for k, ck in enumerate(c):
        gap = ck - v
        v = np.where(np.abs(gap) > fs, ck - np.sign(gap) * fd, v)
        np.clip(v, position_min, position_max, out=v)
        out[k] = v
    return out


@dataclass
class _Bank:
    """Candidate valve parameters of one valve: ``fs``, ``fd = ratio·fs``, the initial gap
    fraction, and each candidate's grid cell (the distance to its neighbours in ``fs`` and
    in the ratio), which widens an interval to the grid's resolution."""

    fs: FloatArray
    ratio: FloatArray
    gap: FloatArray
    dfs: FloatArray
    dratio: FloatArray

    @property
    def fd(self) -> FloatArray:
        return self.fs * self.ratio

    @property
    def size(self) -> int:
        return int(self.fs.shape[0])

    def concat(self, other: _Bank) -> _Bank:
        return _Bank(
            *(
                np.concatenate([getattr(self, k), getattr(other, k)])
                for k in ("fs", "ratio", "gap", "dfs", "dratio")
            )
        )

    def subset(self, keep: np.ndarray) -> _Bank:
        return _Bank(*(getattr(self, k)[keep] for k in ("fs", "ratio", "gap", "dfs", "dratio")))

    def points(self) -> _Bank:
        """The same candidates with no cell: each stands for itself in an interval."""
        return _Bank(self.fs, self.ratio, self.gap, np.zeros_like(self.dfs), np.zeros_like(self.dratio))

    def quantity(self, name: str) -> FloatArray:
        if name == "stiction_static":
            return self.fs
        if name == "stiction_dynamic":
            return self.fd
        return (self.fs + self.fd) / 2  # "backlash": the (equivalent) half-width

    def cell(self, name: str) -> tuple[FloatArray, FloatArray]:
        """Each candidate's grid cell, as a range of the quantity."""
        fs_lo, fs_hi = np.maximum(self.fs - self.dfs, 0.0), self.fs + self.dfs
        r_lo, r_hi = np.clip(self.ratio - self.dratio, 0, 1), np.clip(self.ratio + self.dratio, 0, 1)
        if name == "stiction_static":
            return fs_lo, fs_hi
        if name == "stiction_dynamic":
            return r_lo * fs_lo, r_hi * fs_hi
        return (fs_lo + r_lo * fs_lo) / 2, (fs_hi + r_hi * fs_hi) / 2

    def positions(self, c: FloatArray, vmin: float, vmax: float) -> FloatArray:
        v0 = c[0] + self.gap * self.fs
        return valve_positions(c, self.fs, self.fd, v0, vmin, vmax)


def _grid(top: float, n: int) -> FloatArray:
    """0, then ``n`` geometrically spaced values up to ``top``."""
    return np.concatenate([[0.0], np.geomspace(top * 1e-3, top, n)])


def _steps(values: FloatArray) -> FloatArray:
    """Per value of a sorted grid: the larger distance to its neighbours."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return np.zeros(1)
    d = np.diff(v)
    return np.maximum(np.concatenate([[d[0]], d]), np.concatenate([d, [d[-1]]]))


def _bank(
    valve_model: str, f_values: FloatArray, ratios: Sequence[float], gaps: Sequence[float] = INITIAL_GAPS
) -> _Bank:
    f_values = np.unique(f_values)
    df = _steps(f_values)
    rs_all = np.array([1.0]) if valve_model == "backlash" else np.asarray(ratios, dtype=float)
    dr_all = np.zeros(1) if valve_model == "backlash" else _steps(rs_all)
    fs, ratio, gap, dfs, dratio = [], [], [], [], []
    for f, step in zip(f_values, df, strict=True):
        pairs = list(zip(rs_all, dr_all, strict=True)) if f > 0 else [(1.0, 0.0)]
        for r, dr in pairs:
            for g in gaps if f > 0 else (0.0,):
                fs.append(f)
                ratio.append(r)
                gap.append(g)
                dfs.append(step)
                dratio.append(dr)
    return _Bank(np.array(fs), np.array(ratio), np.array(gap), np.array(dfs), np.array(dratio))


def _slip_bank(
    c: FloatArray,
    ratios: Sequence[float],
    gaps: Sequence[float],
    lo: float,
    hi: float,
    vmin: float,
    vmax: float,
    cap: int = 300,
) -> _Bank:
    """Stiction candidates where the record's slips change: per ratio and initial gap, one
    ``f_s`` in each interval of ``[lo, hi]`` over which the valve slips at the same samples,
    walked down from ``hi``.

    With ``f_d = 0`` the rule's position is the command at the last slip, so between two such
    breakpoints the position record, and the fit's residual, do not change at all: the
    profile over ``f_s`` is a staircase whose steps can be narrower than any fixed grid's
    (a few per cent of ``f_s``), and a candidate in the right step is what the fit needs.
    Below ``f_s`` the next breakpoint is the largest gap ``|c_k − v_{k−1}|`` at which the valve
    stuck (just below it, it slips there); with ``f_d > 0`` or an initial gap the positions
    move with ``f_s`` too, and the walk is an approximation the local refinement finishes.
    At most ``cap`` intervals per ratio and gap: the walk stops there (the steps get narrower
    with ``f_s``, and below that the geometric grid covers the range).
    """
    cl = np.asarray(c, dtype=float).tolist()  # (plain floats: a few candidates, many samples)
    fs_out, r_out, g_out, d_out = [], [], [], []
    for r in ratios:
        for g in gaps:
            f = hi
            for _ in range(cap):
                v = min(max(cl[0] + g * f, vmin), vmax)
                below = 0.0  # the largest gap at which the valve stuck
                for ck in cl:
                    gap = abs(ck - v)
                    if gap > f:
                        v = min(max(ck - r * f if ck > v else ck + r * f, vmin), vmax)
                    elif gap > below:
                        below = gap
                bottom = max(min(below, f * (1 - 1e-3)), lo)
                fs_out.append((f + bottom) / 2)
                d_out.append((f - bottom) / 2)
                r_out.append(r)
                g_out.append(g)
                if bottom <= lo:
                    break
                f = bottom * (1 - 1e-9)
    n = len(fs_out)
    dr = _steps(np.asarray(ratios, dtype=float)) if len(ratios) > 1 else np.zeros(1)
    dratio = np.array([dr[list(ratios).index(r)] for r in r_out]) if n else np.zeros(0)
    return _Bank(np.array(fs_out), np.array(r_out), np.array(g_out), np.array(d_out), dratio)


def _pattern_box(
    cl: list[float], fs: float, fd: float, gap: float, vmin: float, vmax: float
) -> tuple[float, float, float, float, float, float]:
    """Where the stiction rule slips at the same samples as with ``(fs, fd)`` and the initial gap
    fraction ``gap``: ``(s_lo, s_hi, j_lo, j_hi, f_lo, f_hi)``, the pattern holding for
    ``s_lo ≤ s < s_hi``, ``j_lo ≤ j < j_hi`` and ``f_lo ≤ f_s < f_hi``, in ``s = f_s + f_d`` and
    ``j = f_s − f_d``.

    After a slip at ``c_i`` in direction ``σ_i`` the valve is at ``c_i − σ_i f_d``, so at a later
    sample whose gap points the same way its size is ``σ_i (c_k − c_i) + f_d`` against ``f_s``:
    it slips where ``σ_i (c_k − c_i) > j``; one that points back has size ``σ_k (c_k − c_i) −
    f_d`` and slips where ``σ_k (c_k − c_i) > s``. Every sample after the first slip bounds ``s``
    or ``j`` alone, so a pattern's region in ``(s, j)`` is a rectangle. Before the first slip
    the valve is at ``c_0 + gap·f_s``, and those samples bound ``f_s`` (``f``). A stroke limit
    the valve meets is not accounted for (its bounds are then approximate)."""
    c0 = cl[0]
    v = min(max(c0 + gap * fs, vmin), vmax)
    moved, cs, ss = False, 0.0, 0.0
    inf = float("inf")
    s_lo, s_hi, j_lo, j_hi, f_lo, f_hi = -inf, inf, -inf, inf, -inf, inf
    for ck in cl:
        d = ck - v
        slip = abs(d) > fs
        if not moved:
            dc = ck - c0  # |c_k − c_0 − gap·f_s| > f_s: dc > (1 + gap) f_s or −dc > (1 − gap) f_s
            den = (1 + gap) if dc > 0 else (1 - gap)
            t = (abs(dc) / den if den > 0 else inf) if dc != 0 else (-inf if slip else 0.0)
            if slip:
                if t < f_hi:
                    f_hi = t
            elif t > f_lo:
                f_lo = t
        else:  # (comparisons, not min/max: this loop is the walk's cost)
            sk = 1.0 if d > 0 else -1.0
            size = sk * (ck - cs)
            if sk == ss:
                if slip:
                    if size < j_hi:
                        j_hi = size
                elif size > j_lo:
                    j_lo = size
            elif slip:
                if size < s_hi:
                    s_hi = size
            elif size > s_lo:
                s_lo = size
        if slip:
            ss = 1.0 if d > 0 else -1.0
            cs, moved = ck, True
            v = ck - ss * fd
            v = vmin if v < vmin else vmax if v > vmax else v
    return s_lo, s_hi, j_lo, j_hi, f_lo, f_hi


def _pattern_walk(
    cl: list[float],
    s: float,
    j: float,
    gap: float,
    axis: str,
    top: float,
    vmin: float,
    vmax: float,
    cap: int,
    span: float = np.inf,
) -> list[tuple[float, float, float]]:
    """Every slip pattern along the line through ``(s, j)`` in ``axis`` (``"j"``: ``s`` fixed,
    ``"s"``: ``j`` fixed) within ``0 ≤ f_d ≤ f_s ≤ top`` (and, along ``s``, within a factor
    ``span`` of the point's), walked both ways from the point by :func:`_pattern_box`: per
    pattern ``(s, j, half length)`` of the middle of its stretch. At most ``cap`` patterns
    each way."""
    if axis == "j":
        lo, hi = 0.0, min(s, 2 * top - s)
    else:
        lo, hi = max(j, s / span), min(2 * top - j, s * span)
    if not hi > lo:
        return []

    def stretch(x: float) -> tuple[float, float]:
        ss, jj = (s, x) if axis == "j" else (x, j)
        s_lo, s_hi, j_lo, j_hi, f_lo, f_hi = _pattern_box(cl, (ss + jj) / 2, (ss - jj) / 2, gap, vmin, vmax)
        other = s if axis == "j" else j  # f_s = (x + other)/2
        a = max(j_lo if axis == "j" else s_lo, 2 * f_lo - other, lo)
        b = min(j_hi if axis == "j" else s_hi, 2 * f_hi - other, hi)
        return min(a, x), max(b, x)

    out: list[tuple[float, float, float]] = []

    def emit(a: float, b: float) -> None:
        m = (a + b) / 2
        out.append((s, m, (b - a) / 2) if axis == "j" else (m, j, (b - a) / 2))

    first = stretch(min(max(j if axis == "j" else s, lo), hi))
    emit(*first)
    a, b = first
    for _ in range(cap):  # down: just below the stretch, the stuck sample at its end slips
        if a <= lo:
            break
        x = a - 1e-9 * max(a, 1e-12)
        a, _ = stretch(x)
        emit(a, x)
    a, b = first
    for _ in range(cap):  # up: at the stretch's end (just past it: rounding), the slip there sticks
        if b >= hi:
            break
        _, nb = stretch(b + 1e-9 * max(b, 1e-12))
        emit(b, nb)
        b = nb
    return out


def _walk_bank(
    c: FloatArray,
    bank: _Bank,
    score: FloatArray,
    top: float,
    vmin: float,
    vmax: float,
    walked: set[tuple[str, float, float]],
    count: int = 6,
    gaps: Sequence[float] = (-1.0, 0.0, 1.0),
    cap: int = 100,
    bands: int = 11,
    span: float = 1.5,
) -> _Bank:
    """Stiction candidates along the slip patterns' own coordinates through the ``count`` best
    distinct candidates of ``bank``: in ``s = f_s + f_d`` (the command's travel between two
    slips that reverse, which the reversals bound) and ``j = f_s − f_d`` (the jump of a slip
    that follows one the same way, which those bound) a pattern's region is a rectangle
    (:func:`_pattern_box`), so a walk along ``j`` with ``s`` fixed, and along ``s`` with ``j``
    fixed, finds every pattern on each line, however narrow. A grid in ``(f_s, f_d/f_s)``
    crosses those thin rectangles diagonally and can miss the right one by a grid step in
    both (a valve of ``0.05/0.025`` fitted as ``0.0465/0.0279``, with the right ``s`` but a
    ``j`` 26 % low). Each line is walked from each initial gap of ``gaps``; at most ``cap``
    patterns each way along a line. The lines in ``walked`` (``(axis, the fixed coordinate,
    gap)``) are not walked again, and those walked are added to it."""
    cl = np.asarray(c, dtype=float).tolist()
    order = np.argsort(score, kind="stable")
    seen: set[tuple[float, float]] = set()
    fs_out: list[float] = []
    r_out: list[float] = []
    g_out: list[float] = []
    d_out: list[float] = []
    dr_out: list[float] = []
    starts: list[int] = []
    for i in order:  # the best distinct candidates
        key = (float(bank.fs[i]), float(bank.ratio[i]))
        if key in seen or bank.fs[i] <= 0:
            continue
        seen.add(key)
        starts.append(int(i))
        if len(starts) == count:
            break
    band = np.minimum((bank.ratio * bands).astype(int), bands - 1)
    for b in range(bands):  # and the best of each band of f_d/f_s
        inside = order[(band[order] == b) & (bank.fs[order] > 0)]
        if inside.size and int(inside[0]) not in starts:
            starts.append(int(inside[0]))
    for i in starts:
        f, d = float(bank.fs[i]), float(bank.fd[i])
        for axis in ("j", "s"):
            for g in gaps:
                line = (axis, f + d if axis == "j" else f - d, g)
                if line in walked:
                    continue
                walked.add(line)
                for s, j, h in _pattern_walk(cl, f + d, f - d, g, axis, top, vmin, vmax, cap, span):
                    fs, fd = (s + j) / 2, (s - j) / 2
                    if not fs > 0:
                        continue
                    fs_out.append(fs)
                    r_out.append(min(max(fd / fs, 0.0), 1.0))
                    g_out.append(g)
                    d_out.append(h / 2)  # along either line, f_s and f_d move by half of s or j
                    dr_out.append(h / 2 * (fs + fd) / fs**2)  # the ratio's change with them
    return _Bank(np.array(fs_out), np.array(r_out), np.array(g_out), np.array(d_out), np.array(dr_out))


def _coarse_ratios(valve_model: str) -> tuple[float, ...]:
    return (1.0,) if valve_model == "backlash" else tuple(np.linspace(0.0, 1.0, 11))


def command_reversals(command: FloatArray, tolerance: float) -> int:
    """Direction changes of the command, moves at or below ``tolerance`` ignored (counted
    by the package's one rule, :func:`~backlash_mpc.sim.cycles.reversal_samples`).

    Parameters
    ----------
    command : ndarray, shape (N,)
        The command.
    tolerance : float
        Largest move ignored, in command units.

    Returns
    -------
    int

    Examples
    --------
    >>> command_reversals([0.0, 1.0, 2.0, 1.5, 1.0, 2.0], 1e-9)
    2
    """
    return int(count_reversals(np.asarray(command, dtype=float).reshape(-1), tolerance)[0])


def _project(Q: FloatArray, X: FloatArray) -> FloatArray:
    """``X`` minus its projection onto the columns of the orthonormal ``Q``."""
    if Q.shape[1] == 0:
        return X
    return X - Q @ (Q.T @ X)


def correlation_time(residuals: FloatArray, max_lag: int = 50) -> float:
    """Integrated autocorrelation time ``τ = 1 + 2 Σ ρ_k`` of residuals (columns are separate
    series; summed until the first non-positive ``ρ_k``), at least 1: ``L/τ`` independent
    residuals carry the information of ``L`` correlated ones.

    Parameters
    ----------
    residuals : ndarray, shape (L,) or (L, n)
        One series, or one per column (their times are averaged).
    max_lag : int, default 50
        Largest lag summed (and at most a quarter of the series' length).

    Returns
    -------
    float
        ``τ``, in samples; 1 for white residuals.

    Examples
    --------
    >>> import numpy as np
    >>> white = np.random.default_rng(0).standard_normal(500)
    >>> smooth = np.convolve(np.random.default_rng(0).standard_normal(520), np.ones(10) / 10, "valid")
    >>> round(correlation_time(white), 1), round(correlation_time(smooth), 1)
    (1.0, 9.1)
    """
    r = np.asarray(residuals, dtype=float)
    r = r.reshape(r.shape[0], -1)
    taus = []
    for col in r.T:
        x = col - col.mean()
        var = float(x @ x)
        if var == 0:
            continue
        tau = 1.0
        for k in range(1, min(max_lag, x.shape[0] // 4)):
            rho = float(x[k:] @ x[:-k]) / var
            if rho <= 0:
                break
            tau += 2 * rho
        taus.append(tau)
    return max(1.0, float(np.mean(taus))) if taus else 1.0


def _threshold(
    sse_min: float, n_res: float, n_par: int, scale: float, critical: float | None = None
) -> float:
    """The bound on the SSE of an interval: the F quantile at :data:`LEVEL`, or ``critical``
    in its place (:func:`_band_threshold`)."""
    from scipy import stats

    dof = max(n_res - n_par, 1.0)
    f = float(stats.f.ppf(LEVEL, 1, dof)) if critical is None else critical
    return sse_min * (1 + f / dof) + 1e-20 * max(scale, 1.0)


def threshold_critical(level: float = LEVEL) -> float:
    """The critical value of the likelihood-ratio statistic of a threshold parameter.

    The stiction rule's static band ``f_s`` is a threshold: the valve moves where the
    command's distance from it exceeds ``f_s``, so the position, and the fit's residual,
    jump as ``f_s`` crosses one of the record's gaps. Such a parameter's likelihood ratio is
    not asymptotically χ² with one degree of freedom; for a threshold regression it tends
    to a law with ``P(ξ ≤ x) = (1 − e^(−x/2))²`` (Hansen, "Sample splitting and threshold
    estimation", Econometrica 68, 2000), whose quantile at ``level`` is returned
    (7.35 at 95 %, against χ²'s 3.84). The other parameters' intervals keep the χ² bound.

    Parameters
    ----------
    level : float, default :data:`LEVEL`
        The confidence level, in (0, 1).

    Returns
    -------
    float

    Examples
    --------
    >>> round(threshold_critical(0.95), 2), round(threshold_critical(0.90), 2)
    (7.35, 5.94)
    """
    return float(-2.0 * np.log(1.0 - np.sqrt(level)))


def _band_threshold(sse_min: float, n_res: float, n_par: int, scale: float) -> float:
    """The bound on the SSE for ``f_s``'s interval: as :func:`_threshold`, with the
    threshold parameter's critical value (:func:`threshold_critical`) in place of the F
    quantile."""
    return _threshold(sse_min, n_res, n_par, scale, threshold_critical())


def _summarise(
    name: str,
    method: str,
    valve_model: str,
    bank: _Bank,
    profile: FloatArray,
    threshold: float,
    positions: FloatArray,
    reversals: int,
    top: float | None = None,
    band_threshold: float | None = None,
) -> ValveEstimate:
    """The estimate from a profile over ``bank``: the best candidate, the intervals over the
    accepted ones (``profile ≤ threshold``; for ``f_s`` ``profile ≤ band_threshold`` where
    given, see :func:`threshold_critical`), or not identifiable where an accepted candidate
    lies at the grid's ``top`` (default the bank's largest ``f_s``; a bank thinned to the
    candidates near the optimum must pass the grid's own)."""
    best = int(np.argmin(profile))
    band = profile <= (threshold if band_threshold is None else max(band_threshold, threshold))
    names = ["backlash"] if valve_model == "backlash" else ["backlash", "stiction_static", "stiction_dynamic"]
    values: dict[str, float | None] = {}
    intervals: dict[str, tuple[float, float] | None] = {}
    lows: dict[str, float] = {}
    for q in names:
        accepted = band if q == "stiction_static" else profile <= threshold
        cell_lo, cell_hi = bank.cell(q)
        lows[q] = float(cell_lo[accepted].min())
        values[q] = float(bank.quantity(q)[best])
        intervals[q] = (lows[q], float(cell_hi[accepted].max()))
    top = float(bank.fs.max()) if top is None else top
    if np.any(band & (bank.fs >= top)):  # the interval reaches the grid's top
        lower = {q: lows[q] for q in names if q != "stiction_dynamic"}
        return ValveEstimate(
            name,
            method,
            valve_model,
            False,
            dict.fromkeys(names),
            dict.fromkeys(names),
            FLAT_PROFILE
            if lower["backlash"] <= 0.0
            else "the data bound the backlash from below only "
            f"(at least {lower['backlash']:.4g}): the command's reversals do not cross the band clearly",
            reversals,
            lower,
            positions[:, best],
        )
    return ValveEstimate(
        name, method, valve_model, True, values, intervals, "", reversals, {}, positions[:, best]
    )


def _unidentifiable(name: str, method: str, valve_model: str, reason: str, reversals: int) -> ValveEstimate:
    names = ["backlash"] if valve_model == "backlash" else ["backlash", "stiction_static", "stiction_dynamic"]
    return ValveEstimate(
        name, method, valve_model, False, dict.fromkeys(names), dict.fromkeys(names), reason, reversals
    )


def _top(c: FloatArray, vmin: float, vmax: float) -> float:
    """Top of the parameter grid: a band wider than the command's excursion is never
    crossed both ways; below half the valve's range."""
    span = float(np.ptp(c))
    top = 0.75 * span
    if np.isfinite(vmax - vmin):
        top = min(top, 0.999 * (vmax - vmin) / 2)
    return top


def _refine(
    valve_model: str,
    bank: _Bank,
    score: FloatArray,
    top: float,
    count: int = 6,
    gaps: Sequence[float] = (-1.0, 0.0, 1.0),
) -> _Bank:
    """Finer local grids in the cells of the ``count`` best distinct candidates (the
    stiction fit's surface is rough: its best coarse point need not lie near the optimum),
    each at the initial gaps ``gaps``."""
    order = np.argsort(score, kind="stable")
    seen: set[tuple[float, float]] = set()
    parts = []
    for i in order:
        key = (float(bank.fs[i]), float(bank.ratio[i]))
        if key in seen:
            continue
        seen.add(key)
        fs, dfs = bank.fs[i], bank.dfs[i]
        f_values = np.linspace(
            max(fs - dfs, 0.0), min(fs + dfs, top), 25 if valve_model == "backlash" else 13
        )
        if valve_model == "backlash":
            ratios: Sequence[float] = (1.0,)
        else:
            r, dr = bank.ratio[i], bank.dratio[i]
            ratios = tuple(np.linspace(max(r - dr, 0.0), min(r + dr, 1.0), 9))
        parts.append(_bank(valve_model, f_values, ratios, tuple(gaps)))
        if len(parts) == count:
            break
    out = parts[0]
    for part in parts[1:]:
        out = out.concat(part)
    return out
