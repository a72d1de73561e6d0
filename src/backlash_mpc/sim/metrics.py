"""Loop-performance metrics of one closed-loop run (docs/design.md, "Metrics").

Plain functions over a :class:`~backlash_mpc.sim.results.SimulationResult`. Throughout,
``Ts`` is ``result.sample_time``, ``N`` the number of samples, and the control error is

.. math:: e_i(k) = y_i(k) - r_i(k)

computed from the *true* output ``y`` (not ``y_measured``). Per-output metrics return an
array of shape ``(p,)``, per-input metrics one of shape ``(m,)``; :func:`summary` collects
them into a JSON-serialisable dict keyed by signal name.

The *tail* of a run is its last ``ceil(fraction · N)`` samples (``fraction · N`` is first
rounded to 9 decimals, so that e.g. ``0.3 · 10`` counts as 3 and not 4).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import FloatArray, as_int, as_scalar, as_vector, check_values, to_float_array
from ..errors import ValidationError
from .cycles import CycleReport, detect_cycle
from .results import SimulationResult
from .results import check_result as _check_result
from .results import tail_length as _tail_length
from .results import tracking_error as _error

__all__ = [
    "CycleReport",
    "detect_cycle",
    "hagglund_oscillation",
    "fallback_statuses",
    "iae",
    "iae_weighted",
    "ise",
    "limit_cycle",
    "limit_cycle_verdict",
    "max_command_violation",
    "oscillating",
    "settling_time",
    "solver_statistics",
    "steady_state_offset",
    "summary",
    "tail_peak_to_peak",
    "tail_peak_to_peak_output",
    "tail_peak_to_peak_valve",
    "tail_valve_reversals",
    "valve_reversals",
    "valve_stuck",
    "valve_travel",
]

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


# ----------------------------------------------------------------------------- helpers


def _check_start(start: Any, n: int) -> int:
    return as_int("start", start, minimum=0, maximum=n - 1)


def _check_fraction(fraction: Any) -> float:
    return as_scalar("fraction", fraction, minimum=0.0, strict_minimum=True, maximum=1.0)


def _plain(x: Any) -> Any:
    """Numpy scalars to plain Python ``float``/``int``/``bool``."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    return x


# ----------------------------------------------------------------------------- integral errors


def iae(result: SimulationResult, start: int = 0) -> FloatArray:
    """Integral of absolute error per output.

    .. math:: \\mathrm{IAE}_i = T_s \\sum_{k=\\mathrm{start}}^{N-1} |y_i(k) - r_i(k)|

    Parameters
    ----------
    result : SimulationResult
        The run.
    start : int, default 0
        First sample included, in ``[0, N)``.

    Returns
    -------
    ndarray, shape (p,)
    """
    result = _check_result(result)
    k0 = _check_start(start, result.steps)
    e = _error(result)[k0:]
    return np.asarray(float(result.sample_time) * np.abs(e).sum(axis=0), dtype=float)


def ise(result: SimulationResult, start: int = 0) -> FloatArray:
    """Integral of squared error per output.

    .. math:: \\mathrm{ISE}_i = T_s \\sum_{k=\\mathrm{start}}^{N-1} (y_i(k) - r_i(k))^2

    Parameters
    ----------
    result : SimulationResult
        The run.
    start : int, default 0
        First sample included, in ``[0, N)``.

    Returns
    -------
    ndarray, shape (p,)
    """
    result = _check_result(result)
    k0 = _check_start(start, result.steps)
    e = _error(result)[k0:]
    return np.asarray(float(result.sample_time) * (e**2).sum(axis=0), dtype=float)


def iae_weighted(result: SimulationResult, weights: ArrayLike | None = None) -> float:
    """The headline IAE: the sum of :func:`iae` over the outputs whose weight is not zero
    (every output when ``weights`` is not given).

    Parameters
    ----------
    result : SimulationResult
        The run.
    weights : array_like of shape (p,), optional
        The controller's output weights, ``>= 0``.
    """
    per = iae(result)
    if weights is None:
        return float(per.sum())
    w = as_vector("weights", weights, per.shape[0], minimum=0.0)
    return float(per[w > 0].sum())


def steady_state_offset(result: SimulationResult, fraction: float = 0.25) -> FloatArray:
    """Mean control error over the tail (the last ``ceil(fraction · N)`` samples):

    .. math:: \\bar e_i = \\frac{1}{L} \\sum_{k \\ge N-L} (y_i(k) - r_i(k))

    Parameters
    ----------
    result : SimulationResult
        The run.
    fraction : float, default 0.25
        Share of the samples, in ``(0, 1]``, that forms the tail.

    Returns
    -------
    ndarray, shape (p,)
    """
    result = _check_result(result)
    e = _error(result)
    n = _tail_length(e.shape[0], _check_fraction(fraction))
    return np.asarray(e[-n:].mean(axis=0), dtype=float)


# ----------------------------------------------------------------------------- tail amplitude


def tail_peak_to_peak(signal: ArrayLike, fraction: float = 0.25) -> FloatArray:
    """Peak-to-peak value over the last part of a signal (limit-cycle amplitude).

    With ``L = ceil(fraction · N)``,

    .. math:: \\mathrm{PP}_j = \\max_{k \\ge N-L} x_j(k) - \\min_{k \\ge N-L} x_j(k)

    Parameters
    ----------
    signal : array_like, shape (N,) or (N, n)
        Samples in rows; finite values.
    fraction : float, default 0.25
        Share of the samples, in ``(0, 1]``, that forms the tail.

    Returns
    -------
    ndarray, shape (n,), or shape () for a 1-D signal
    """
    x = to_float_array("signal", signal)
    if x.ndim not in (1, 2) or x.shape[0] < 1:
        raise ValidationError("signal", "an (N,) or (N, n) array with N >= 1", f"<shape {x.shape}>")
    check_values("signal", x)
    frac = _check_fraction(fraction)
    tail = x[x.shape[0] - _tail_length(x.shape[0], frac) :]
    return np.asarray(tail.max(axis=0) - tail.min(axis=0), dtype=float)


def tail_peak_to_peak_output(result: SimulationResult, fraction: float = 0.25) -> FloatArray:
    """:func:`tail_peak_to_peak` of the true outputs ``y``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    fraction : float, default 0.25
        Share of the samples, in ``(0, 1]``, that forms the tail.

    Returns
    -------
    ndarray, shape (p,)
    """
    result = _check_result(result)
    return tail_peak_to_peak(np.asarray(result.y, dtype=float).reshape(result.steps, -1), fraction)


def tail_peak_to_peak_valve(result: SimulationResult, fraction: float = 0.25) -> FloatArray:
    """:func:`tail_peak_to_peak` of the valve positions ``v``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    fraction : float, default 0.25
        Share of the samples, in ``(0, 1]``, that forms the tail.

    Returns
    -------
    ndarray, shape (m,)
    """
    result = _check_result(result)
    return tail_peak_to_peak(np.asarray(result.v, dtype=float).reshape(result.steps, -1), fraction)


def oscillating(result: SimulationResult, threshold: ArrayLike = 1e-3, fraction: float = 0.25) -> bool:
    """Whether any output still oscillates at the end of the run.

    True when :math:`\\mathrm{PP}_i > \\mathrm{threshold}_i` for some output ``i``, with
    :math:`\\mathrm{PP}_i` the :func:`tail_peak_to_peak_output` of output ``i``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    threshold : float or array_like of shape (p,), default 1e-3
        Largest acceptable tail peak-to-peak, ``>= 0``, in output units (a scalar applies to
        every output).
    fraction : float, default 0.25
        Share of the samples, in ``(0, 1]``, that forms the tail.

    Returns
    -------
    bool
    """
    pp = tail_peak_to_peak_output(result, fraction)
    thr = as_vector("threshold", threshold, pp.shape[0], minimum=0.0)
    return bool(np.any(pp > thr))


# ----------------------------------------------------------------------------- Hägglund detector


def _zero_crossings(e: FloatArray) -> tuple[IntArray, FloatArray]:
    """Sign changes of a 1-D error.

    Samples with ``e = 0`` take the sign of the previous non-zero sample. A crossing
    between samples ``k−1`` and ``k`` is reported as index ``k`` (the first sample of the
    new half-cycle) and as the fractional sample position ``k − 1 + e(k−1)/(e(k−1) − e(k))``
    found by linear interpolation.
    """
    s = np.sign(e)
    idx = np.where(s != 0, np.arange(e.shape[0]), 0)
    np.maximum.accumulate(idx, out=idx)
    s_ff = s[idx]
    k = np.flatnonzero((s_ff[1:] != s_ff[:-1]) & (s_ff[1:] != 0) & (s_ff[:-1] != 0)) + 1
    frac = e[k - 1] / (e[k - 1] - e[k])
    return k.astype(np.int64), (k - 1 + frac).astype(float)


def hagglund_oscillation(
    result: SimulationResult,
    *,
    period: ArrayLike | None = None,
    amplitude: ArrayLike | None = None,
    threshold: float = 1e-3,
    n_lim: int = 10,
    fraction: float = 0.25,
) -> BoolArray:
    """Hägglund's (1995) oscillation detector, run on each output's control error.

    The detector splits the error into half-cycles between consecutive zero crossings
    ``t_{i-1}, t_i`` and integrates each one,

    .. math:: \\mathrm{IAE}_i = \\int_{t_{i-1}}^{t_i} |e(t)|\\,dt
              \\approx T_s \\sum_{k=k_{i-1}}^{k_i - 1} |e(k)|

    (``k_i`` is the first sample after crossing ``i``). A half-cycle is a *load* when
    :math:`\\mathrm{IAE}_i > \\mathrm{IAE}_{lim}`. Hägglund uses
    :math:`\\mathrm{IAE}_{lim} = 2a/\\omega_u`, the IAE of one half-period of a sine of
    amplitude ``a`` at the ultimate frequency. We have no ultimate frequency, so
    :math:`\\omega = 2\\pi/P` is taken from an expected oscillation period ``P``:

    .. math:: \\mathrm{IAE}_{lim} = \\frac{2a}{\\omega} = \\frac{a P}{\\pi}

    The output is flagged when the number of loads in the supervision window exceeds
    ``n_lim``. Where Hägglund supervises a sliding window of ``50`` ultimate periods, we
    supervise the run's tail (the last ``ceil(fraction · N)`` samples): only half-cycles
    whose two bounding crossings both lie between tail samples are counted, so the initial
    transient after a setpoint or load step is not counted.

    Parameters
    ----------
    result : SimulationResult
        The run.
    period : float or array_like of shape (p,), optional
        Expected oscillation period ``P`` in time units, ``> 0``. Default: per output, twice
        the mean spacing of the interpolated zero crossings in the tail (with fewer than
        two crossings there is no complete half-cycle and the output is not flagged).
    amplitude : float or array_like of shape (p,), optional
        Acceptable oscillation amplitude ``a``, ``>= 0``, in output units. Default
        ``threshold / 2`` (a sine of amplitude ``threshold/2`` has peak-to-peak
        ``threshold``, matching :func:`oscillating`).
    threshold : float, default 1e-3
        Peak-to-peak threshold used only for the default ``amplitude``; ``>= 0``.
    n_lim : int, default 10
        Number of loads, ``>= 0``, that the tail may contain without being flagged
        (Hägglund's recommended value).
    fraction : float, default 0.25
        Share of the samples, in ``(0, 1]``, that forms the supervision window.

    Returns
    -------
    ndarray of bool, shape (p,)
        True where the number of loads in the tail is greater than ``n_lim``.

    References
    ----------
    T. Hägglund, "A control-loop performance monitor", *Control Engineering Practice*
    3(11), 1543–1551, 1995.
    """
    result = _check_result(result)
    e_all = _error(result)
    n, p = e_all.shape
    thr = as_scalar("threshold", threshold, minimum=0.0)
    frac = _check_fraction(fraction)
    nlim = as_int("n_lim", n_lim, minimum=0)
    a = np.full(p, thr / 2.0) if amplitude is None else as_vector("amplitude", amplitude, p, minimum=0.0)
    periods = None if period is None else as_vector("period", period, p, minimum=0.0, strict_minimum=True)
    ts = float(result.sample_time)
    n0 = n - _tail_length(n, frac)

    flags = np.zeros(p, dtype=bool)
    for i in range(p):
        e = e_all[:, i]
        k, pos = _zero_crossings(e)
        in_tail = k - 1 >= n0
        k, pos = k[in_tail], pos[in_tail]
        if k.shape[0] < 2:
            continue
        P = float(periods[i]) if periods is not None else 2.0 * ts * float(np.mean(np.diff(pos)))
        iae_lim = a[i] * P / math.pi
        csum = np.concatenate(([0.0], np.cumsum(np.abs(e))))
        half_iae = ts * (csum[k[1:]] - csum[k[:-1]])
        loads = int(np.count_nonzero(half_iae > iae_lim))
        flags[i] = loads > nlim
    return flags


# ----------------------------------------------------------------------------- valves


def valve_reversals(result: SimulationResult, deadband: float = 1e-6) -> IntArray:
    """Number of direction changes of each input's command.

    The moves are :math:`\\Delta c_j(k) = c_j(k) - c_j(k-1)`, ``k = 1 … N−1``. Moves with
    :math:`|\\Delta c_j(k)| \\le \\mathrm{deadband}` are dropped (they neither count nor
    reset the direction); the result is the number of sign changes between consecutive
    remaining moves. Small moves are not accumulated: a creep of many sub-dead-band
    moves is never a reversal.

    Parameters
    ----------
    result : SimulationResult
        The run.
    deadband : float, default 1e-6
        Largest move magnitude ignored, ``>= 0``, in command units.

    Returns
    -------
    ndarray of int, shape (m,)
    """
    result = _check_result(result)
    db = as_scalar("deadband", deadband, minimum=0.0)
    return _reversals(np.asarray(result.c, dtype=float).reshape(result.steps, -1), db)


def _reversals(c: FloatArray, deadband: float) -> IntArray:
    """Sign changes between consecutive moves larger than ``deadband``, per column."""
    dc = np.diff(c, axis=0)
    out = np.zeros(c.shape[1], dtype=np.int64)
    for j in range(c.shape[1]):
        s = np.sign(dc[np.abs(dc[:, j]) > deadband, j])
        out[j] = int(np.count_nonzero(s[1:] != s[:-1]))
    return out


def tail_valve_reversals(
    result: SimulationResult, deadband: float = 1e-6, fraction: float = 0.25
) -> IntArray:
    """Direction changes of each input's command within the tail (the last ``fraction``
    of the run), counted as in :func:`valve_reversals`."""
    result = _check_result(result)
    db = as_scalar("deadband", deadband, minimum=0.0)
    n = _tail_length(result.steps, _check_fraction(fraction))
    return _reversals(np.asarray(result.c, dtype=float).reshape(result.steps, -1)[-n:], db)


def limit_cycle(
    result: SimulationResult,
    threshold: ArrayLike | None = None,
    deadband: float = 1e-6,
    window: float = 0.75,
    *,
    weights: ArrayLike | None = None,
    valves: Any = None,
    keep_ratio: float = 0.8,
) -> bool:
    """Whether the run ends in a sustained limit cycle: :func:`limit_cycle_verdict` is
    ``"cycle"`` (``False`` for ``"no cycle"`` and for ``"too short to tell"``).

    The parameters are those of :func:`~backlash_mpc.sim.cycles.detect_cycle`: per-output
    ``threshold`` (default 1e-3), the command ``deadband`` of reversals, the judged
    ``window`` (the last 3/4 of the run), output ``weights`` (zero: reported, not judged),
    the judged ``valves`` (default: those with backlash in this run, else all) and
    ``keep_ratio``.
    """
    return (
        limit_cycle_verdict(
            result, threshold, deadband, window, weights=weights, valves=valves, keep_ratio=keep_ratio
        )
        == "cycle"
    )


def limit_cycle_verdict(
    result: SimulationResult,
    threshold: ArrayLike | None = None,
    deadband: float = 1e-6,
    window: float = 0.75,
    *,
    weights: ArrayLike | None = None,
    valves: Any = None,
    keep_ratio: float = 0.8,
) -> str:
    """``"cycle"``, ``"no cycle"`` or ``"too short to tell"``: the verdict of
    :func:`~backlash_mpc.sim.cycles.detect_cycle` (see :mod:`backlash_mpc.sim.cycles` for
    the method: regularity of the autocorrelation's zero crossings after Thornhill et al.
    2003, amplitude kept over the last two periods, valves reversing with the cycle)."""
    return detect_cycle(
        result,
        threshold=threshold,
        weights=weights,
        valves=valves,
        window=window,
        deadband=as_scalar("deadband", deadband, minimum=0.0),
        keep_ratio=keep_ratio,
    ).verdict


def valve_stuck(result: SimulationResult, deadband: float = 1e-6) -> tuple[IntArray, FloatArray]:
    """How often each valve's command moved while its position did not.

    A *stuck move* is a sample ``k`` with :math:`|\\Delta c_j(k)| > \\mathrm{deadband}` and
    :math:`|\\Delta v_j(k)| \\le \\mathrm{deadband}`: the command moved inside the dead band
    (or against a stroke limit) and the valve stayed where it was.

    Returns
    -------
    (ndarray of int, ndarray of float), each of shape (m,)
        The number of stuck moves, and their share of the command's moves (0 when the
        command never moves).
    """
    result = _check_result(result)
    db = as_scalar("deadband", deadband, minimum=0.0)
    c = np.asarray(result.c, dtype=float).reshape(result.steps, -1)
    v = np.asarray(result.v, dtype=float).reshape(result.steps, -1)
    moved = np.abs(np.diff(c, axis=0)) > db
    stuck = moved & (np.abs(np.diff(v, axis=0)) <= db)
    n_stuck = stuck.sum(axis=0).astype(np.int64)
    n_moved = moved.sum(axis=0)
    share = np.divide(n_stuck, n_moved, out=np.zeros(c.shape[1]), where=n_moved > 0)
    return n_stuck, np.asarray(share, dtype=float)


def valve_travel(result: SimulationResult) -> FloatArray:
    """Total distance travelled by each valve.

    .. math:: \\mathrm{travel}_j = \\sum_{k=1}^{N-1} |v_j(k) - v_j(k-1)|

    Parameters
    ----------
    result : SimulationResult
        The run.

    Returns
    -------
    ndarray, shape (m,)
    """
    result = _check_result(result)
    v = np.asarray(result.v, dtype=float).reshape(result.steps, -1)
    return np.asarray(np.abs(np.diff(v, axis=0)).sum(axis=0), dtype=float)


# ----------------------------------------------------------------------------- settling


def settling_time(
    result: SimulationResult, tolerance: ArrayLike | None = None, start: int = 0
) -> list[float | None]:
    """Time each output needs to enter, and stay in, a band around its setpoint.

    With ``band_i`` the tolerance (default
    :math:`\\max(0.05 \\max_{k \\ge \\mathrm{start}} |e_i(k)|,\\ 10^{-9})`), the settling
    time is :math:`(k^* - \\mathrm{start})\\,T_s`, where :math:`k^*` is the first sample
    of the final stretch with :math:`|e_i(k)| \\le \\mathrm{band}_i` for every
    :math:`k^* \\le k \\le N-1`.

    Parameters
    ----------
    result : SimulationResult
        The run.
    tolerance : float or array_like of shape (p,), optional
        Half-width of the band, ``>= 0``, in output units; a scalar applies to every output.
        Default: 5 % of the largest absolute error from ``start`` on (at least ``1e-9``).
    start : int, default 0
        Sample from which time is measured (e.g. the step time), in ``[0, N)``.

    Returns
    -------
    list of (float or None), one per output
        ``0.0`` if the error is in the band from ``start`` on, ``None`` if the last
        sample is outside the band (not settled).
    """
    result = _check_result(result)
    k0 = _check_start(start, result.steps)
    e = np.abs(_error(result)[k0:])
    p = e.shape[1]
    if tolerance is None:
        band = np.maximum(0.05 * e.max(axis=0), 1e-9)
    else:
        band = as_vector("tolerance", tolerance, p, minimum=0.0)
    ts = float(result.sample_time)
    out: list[float | None] = []
    for i in range(p):
        outside = np.flatnonzero(e[:, i] > band[i])
        if outside.shape[0] == 0:
            out.append(0.0)
        elif outside[-1] == e.shape[0] - 1:
            out.append(None)
        else:
            out.append(float((int(outside[-1]) + 1) * ts))
    return out


# ----------------------------------------------------------------------------- constraints, solver


def max_command_violation(result: SimulationResult) -> float:
    """Largest violation of the command limits.

    .. math:: \\max_{k, j} \\max\\big(c_j(k) - c_{j,\\max},\\ c_{j,\\min} - c_j(k),\\ 0\\big)

    Parameters
    ----------
    result : SimulationResult
        The run.

    Returns
    -------
    float
        ``0.0`` when every command is within its limits.
    """
    result = _check_result(result)
    c = np.asarray(result.c, dtype=float).reshape(result.steps, -1)
    cmax = np.asarray(result.command_max, dtype=float).reshape(1, -1)
    cmin = np.asarray(result.command_min, dtype=float).reshape(1, -1)
    viol = np.maximum(np.maximum(c - cmax, cmin - c), 0.0)
    return float(viol.max()) if viol.size else 0.0


def solver_statistics(result: SimulationResult) -> dict[str, float | int | None]:
    """Solve-time and branch-and-bound statistics of the controller.

    Parameters
    ----------
    result : SimulationResult
        The run.

    Returns
    -------
    dict
        ``solve_time_median_s``, ``solve_time_p95_s`` (``numpy.percentile`` with linear
        interpolation), ``solve_time_max_s`` over the steps with a finite solve time
        (``None`` if there is none), ``nodes_median`` (float) and ``fallbacks``: the
        number of steps with ``success == False``.
    """
    result = _check_result(result)
    st = np.asarray(result.solve_time, dtype=float).reshape(-1)
    st = st[np.isfinite(st)]
    nodes = np.asarray(result.nodes, dtype=float).reshape(-1)
    nodes = nodes[np.isfinite(nodes)]
    success = np.asarray(result.success, dtype=bool).reshape(-1)
    has_st = st.shape[0] > 0
    return {
        "solve_time_median_s": float(np.median(st)) if has_st else None,
        "solve_time_p95_s": float(np.percentile(st, 95.0)) if has_st else None,
        "solve_time_max_s": float(st.max()) if has_st else None,
        "nodes_median": float(np.median(nodes)) if nodes.shape[0] > 0 else None,
        "fallbacks": int(np.count_nonzero(~success)),
    }


# ----------------------------------------------------------------------------- summary


def summary(
    result: SimulationResult,
    *,
    oscillation_threshold: ArrayLike | None = None,
    reversal_deadband: float = 1e-6,
    tail_fraction: float = 0.25,
    output_weight: ArrayLike | None = None,
    cycle_valves: Any = None,
    cycle_window: float = 0.75,
) -> dict[str, Any]:
    """All metrics of one run as a JSON-serialisable dict.

    Parameters
    ----------
    result : SimulationResult
        The run.
    oscillation_threshold : float or array_like of shape (p,), optional
        Per-output threshold of :func:`oscillating` and of the limit-cycle detector
        (default 1e-3 for every output).
    reversal_deadband : float, default 1e-6
        ``deadband`` of :func:`valve_reversals`, of :func:`valve_stuck` and of the detector.
    tail_fraction : float, default 0.25
        ``fraction`` of the tail metrics (peak-to-peak, reversals, steady-state offset) and
        of :func:`oscillating`.
    output_weight : array_like of shape (p,), optional
        The controller's output weights: the detector judges, and ``iae_weighted`` sums,
        only the outputs with a non-zero weight (default: every output).
    cycle_valves : list of str, optional
        The valves the detector requires to reverse with a cycle (default: those with
        backlash in this run, or every valve when none has).
    cycle_window : float, default 0.75
        The share of the run, at its end, the detector judges.

    Returns
    -------
    dict
        ``iae``, ``ise``, ``tail_peak_to_peak_output``, ``settling_time``,
        ``steady_state_offset``, ``cycle_verdict``, ``cycle_period``, ``cycle_regularity``
        (dicts keyed by output name); ``tail_peak_to_peak_valve``, ``valve_reversals``,
        ``valve_travel``, ``tail_valve_reversals``, ``valve_stuck_moves``,
        ``valve_stuck_fraction`` (dicts keyed by input name); ``iae_weighted``;
        ``oscillating`` and ``limit_cycle`` (bools); ``limit_cycle_verdict`` (``"cycle"``,
        ``"no cycle"`` or ``"too short to tell"``) and ``limit_cycle_period`` (time units,
        None without a cycle); ``max_command_violation``; the keys of
        :func:`solver_statistics`; ``fallback_statuses`` (held steps by status). Values are
        plain Python ``float``/``int``/``bool``/``str``/``None``. Settling time uses the
        default band from sample 0.
    """
    result = _check_result(result)
    outs = result.output_names
    ins = result.input_names
    p = len(outs)
    thr = (
        np.full(p, 1e-3)
        if oscillation_threshold is None
        else as_vector("oscillation_threshold", oscillation_threshold, p, minimum=0.0)
    )
    db = as_scalar("reversal_deadband", reversal_deadband, minimum=0.0)

    def by_name(names: tuple[str, ...], values: Any) -> dict[str, Any]:
        return {name: _plain(val) for name, val in zip(names, list(values), strict=True)}

    report = detect_cycle(
        result, threshold=thr, weights=output_weight, valves=cycle_valves, window=cycle_window, deadband=db
    )
    ts = float(result.sample_time)
    stuck_moves, stuck_share = valve_stuck(result, db)
    out: dict[str, Any] = {
        "iae": by_name(outs, iae(result)),
        "ise": by_name(outs, ise(result)),
        "iae_weighted": iae_weighted(result, output_weight),
        "tail_peak_to_peak_output": by_name(outs, tail_peak_to_peak_output(result, tail_fraction)),
        "settling_time": by_name(outs, settling_time(result)),
        "steady_state_offset": by_name(outs, steady_state_offset(result, tail_fraction)),
        "tail_peak_to_peak_valve": by_name(ins, tail_peak_to_peak_valve(result, tail_fraction)),
        "valve_reversals": by_name(ins, valve_reversals(result, db)),
        "valve_travel": by_name(ins, valve_travel(result)),
        "tail_valve_reversals": by_name(ins, tail_valve_reversals(result, db, tail_fraction)),
        "valve_stuck_moves": by_name(ins, stuck_moves),
        "valve_stuck_fraction": by_name(ins, stuck_share),
        "oscillating": oscillating(result, thr, tail_fraction),
        "limit_cycle": report.limit_cycle,
        "limit_cycle_verdict": report.verdict,
        "limit_cycle_period": report.period(ts),
        "cycle_verdict": {n: o.verdict for n, o in report.outputs.items()},
        "cycle_period": {n: None if o.period is None else o.period * ts for n, o in report.outputs.items()},
        "cycle_regularity": {n: o.regularity for n, o in report.outputs.items()},
        "max_command_violation": max_command_violation(result),
    }
    out.update(solver_statistics(result))
    out["fallback_statuses"] = fallback_statuses(result)
    return out


def fallback_statuses(result: SimulationResult) -> dict[str, int]:
    """How many steps held their last command, by status (``"infeasible"``,
    ``"time_limit"``, ``"failed"``, ``"bad_measurement"``, …)."""
    result = _check_result(result)
    held = np.asarray(result.status)[~np.asarray(result.success, dtype=bool)]
    names, counts = np.unique(held.astype(str), return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts, strict=True)}
