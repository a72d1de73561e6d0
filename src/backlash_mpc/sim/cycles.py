"""Limit-cycle detection (``docs/design.md``): is the loop still cycling after its transient?

The detector judges the *window*, the last ``ceil(window · N)`` samples of the run (by
default everything after the first quarter; the ``tail_*`` metrics keep their own,
shorter window). For each output it takes the control error ``e = y − r`` in the window,
removes its least-squares straight line (de-meaned and detrended, so that an offset or a
slow drift is not an oscillation) and asks:

1. **Does it move at all?** The detrended peak-to-peak must exceed the output's
   threshold; else *no cycle*.
2. **Is it regular?** Following Thornhill, Huang and Zhang (2003), the zero crossings of
   the error's autocorrelation function (ACF) are found, up to lags of 3/4 of the window.
   Each interval between consecutive crossings gives a period estimate ``T_j = 2 Δ_j``
   (the first ten intervals, as they use), and the regularity is

   .. math:: r = \\frac{\\bar T}{3\\,\\sigma_T},

   with ``r > 1`` a regular oscillation (the period's spread below a third of its mean).
   The ACF of white or coloured noise and of settling curves crosses zero at irregular
   lags (``r`` well below 1); a periodic signal's ACF is periodic whatever noise rides on
   it, which is why the ACF and not the signal itself is used. Fewer than two period
   estimates: the window is too short to measure the period (see below). The oscillation
   must also dominate the error: the ACF's first peak after lag 0 (between its second and
   third zero crossings), divided by the biased estimator's taper ``1 − k/L``, must be at
   least 0.5 (the periodic part carries at least half of the variance). This is the
   autocorrelation-decay test: the ACF of a sustained oscillation does not decay; that of
   noise, even strongly coloured noise whose crossings look regular by chance, does.
3. **Are there two periods, and does it keep its amplitude?** The window must hold at
   least two mean periods ``T̄``. Over the last two periods, the peak-to-peak of the
   error (smoothed by a moving average over ``T̄/8`` against noise) of the later period
   must exceed the threshold and be at least ``keep_ratio`` (default 0.8) of the earlier
   one's. A decaying transient fails this.
4. **Do the valves take part?** Over the last two periods, the command of some judged
   valve reverses at least 3 times (``0.75 ×`` the 4 half-periods): about once per half
   period, as a valve caught in its dead band does. The judged valves are the ones the
   scenario gives backlash (for every strategy, the ideal one included; the caller names
   them), or every valve when none has. Command moves at or below the reversal dead band
   are not counted.

An output is a *cycle* when all of these hold. It is *too short to tell* when the window
holds too little of the oscillation to estimate the period twice (or fewer than two
periods), the error still moves by more than the threshold over the last third of the
window, and a judged valve reverses at least once in it; otherwise *no cycle*. The loop's
verdict is ``"cycle"`` if some judged output (an output with a non-zero weight) is a
cycle, else ``"too short to tell"`` if some judged output is, else ``"no cycle"``. Outputs
whose weight is zero are reported (their own verdict, period and regularity) but do not
count.

References
----------
N. F. Thornhill, B. Huang and H. Zhang, "Detection of multiple oscillations in control
loops", *Journal of Process Control* 13(1), 91–100, 2003.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import FloatArray, as_scalar, as_vector, to_float_array
from ..errors import ValidationError, ValidationTypeError
from .results import SimulationResult, check_result, tail_length, tracking_error

__all__ = [
    "CYCLE",
    "NO_CYCLE",
    "TOO_SHORT",
    "VERDICTS",
    "CycleReport",
    "OutputCycle",
    "count_reversals",
    "default_thresholds",
    "detect_cycle",
    "judged_valves",
    "reversal_samples",
    "signal_cycle",
]

IntArray = NDArray[np.int64]

CYCLE = "cycle"
NO_CYCLE = "no cycle"
TOO_SHORT = "too short to tell"
#: The detector's verdicts, in order of precedence.
VERDICTS = (CYCLE, TOO_SHORT, NO_CYCLE)

#: Thornhill et al.'s bound: an oscillation is regular when r > 1.
REGULARITY_LIMIT = 1.0
#: A reported regularity is capped here (a perfectly periodic signal has σ_T = 0).
REGULARITY_CAP = 1e6
#: Period estimates (ACF zero-crossing intervals) needed, and at most used (Thornhill et al. use 10).
MIN_ESTIMATES = 2
MAX_INTERVALS = 10
#: Smallest first peak of the (taper-corrected) autocorrelation: the oscillation carries at
#: least this share of the detrended error's variance.
ACF_PEAK_MIN = 0.5
#: Share of the window's length up to which the autocorrelation's zero crossings are used.
ACF_LAGS = 0.75
#: Valve reversals needed per half-cycle of the output.
REVERSALS_PER_HALF_CYCLE = 0.75


@dataclass(frozen=True)
class OutputCycle:
    """What the detector saw on one output (times in samples unless said otherwise).

    Parameters
    ----------
    verdict : str
        ``"cycle"``, ``"no cycle"`` or ``"too short to tell"``.
    judged : bool
        Whether the output counts for the run's verdict (its weight is not zero).
    crossings : int
        Zero crossings of the error's autocorrelation found.
    period : float or None
        The mean period, in samples; ``None`` with fewer than two period estimates.
    regularity : float or None
        Thornhill's ``r`` (capped at ``REGULARITY_CAP``); ``None`` with fewer than two
        period estimates.
    amplitude : float or None
        Peak-to-peak of the (smoothed, detrended) error over the last complete period, in
        the output's units.
    amplitude_ratio : float or None
        The last period's peak-to-peak over the one before.
    valve_reversals : int or None
        Reversals of the most active judged valve over the last two periods (``None``
        without a valve condition).
    reason : str
        Why the verdict, in words.

    Examples
    --------
    >>> import numpy as np
    >>> k = np.arange(400)
    >>> found = signal_cycle(np.sin(2 * np.pi * k / 50), 0.01, np.sign(np.cos(2 * np.pi * k / 50)))
    >>> found.verdict, round(found.period), found.valve_reversals
    ('cycle', 50, 4)
    """

    verdict: str
    judged: bool
    crossings: int
    period: float | None  # mean period, samples
    regularity: float | None  # Thornhill's r (capped), None with fewer than 2 period estimates
    amplitude: float | None  # peak-to-peak over the last complete period
    amplitude_ratio: float | None  # last period's peak-to-peak / the one before
    valve_reversals: int | None  # reversals of the best judged valve over the crossings
    reason: str


@dataclass(frozen=True)
class CycleReport:
    """The detector's verdict on one run, and its evidence per output.

    :func:`detect_cycle` builds it.

    Parameters
    ----------
    verdict : str
        The run's verdict: ``"cycle"`` if some judged output is a cycle, else ``"too short
        to tell"`` if some judged output is, else ``"no cycle"``.
    window_start : int
        The first sample of the judged window.
    outputs : dict of str to OutputCycle
        Each output's evidence, by name.
    valves : tuple of str
        The valves whose commands had to reverse with a cycle.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300), "standard")
    >>> report = detect_cycle(run)
    >>> report.verdict, report.limit_cycle, report.window_start, report.valves
    ('cycle', True, 75, ('reflux',))
    >>> round(report.period(run.sample_time), 1)  # in minutes, the model's time unit
    70.6
    """

    verdict: str
    window_start: int  # first sample of the window
    outputs: dict[str, OutputCycle] = field(default_factory=dict)
    valves: tuple[str, ...] = ()

    @property
    def limit_cycle(self) -> bool:
        return self.verdict == CYCLE

    def period(self, sample_time: float) -> float | None:
        """The period of the cycle in time units (the judged cycling output with the
        largest amplitude), or None without a cycle.

        Parameters
        ----------
        sample_time : float
            The run's sample time, in the model's time unit.

        Returns
        -------
        float or None
            The period in the model's time unit; ``None`` when the verdict is not a cycle.
        """
        cyc = [o for o in self.outputs.values() if o.judged and o.verdict == CYCLE]
        if not cyc:
            return None
        best = max(cyc, key=lambda o: o.amplitude or 0.0)
        return None if best.period is None else best.period * sample_time


# ----------------------------------------------------------------------------- one signal


@functools.lru_cache(maxsize=8)
def _line_basis(n: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """For :func:`_detrend` of ``n`` samples: the times ``0 … n−1``, their straight-line
    basis ``[t, 1]`` with its columns scaled to unit norm, the scales and the cut-off of the
    singular values, as ``np.polyfit(t, x, 1)`` makes them (read-only: shared by every call)."""
    t = np.arange(n, dtype=float)
    basis = np.vander(t, 2)
    scale = np.sqrt((basis * basis).sum(axis=0))
    basis /= scale
    for a in (t, basis, scale):
        a.flags.writeable = False
    return t, basis, scale, n * float(np.finfo(float).eps)


def _detrend(x: FloatArray) -> FloatArray:
    """``x`` minus its least-squares straight line: ``np.polyfit(t, x, 1)``'s, the same
    least-squares solve on the same scaled basis (kept for each length), bit for bit."""
    n = x.shape[0]
    if n < 2:
        return x - x.mean()
    t, basis, scale, rcond = _line_basis(n)
    coef = np.linalg.lstsq(basis, x, rcond)[0] / scale
    slope, intercept = coef
    return np.asarray(x - (slope * t + intercept), dtype=float)


def _autocorrelation(x: FloatArray) -> FloatArray:
    """The biased autocorrelation of ``x`` (de-meaned), lags ``0 … L−1``, normalised to 1 at lag 0."""
    n = x.shape[0]
    x = x - x.mean()
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(x, size)
    acov = np.fft.irfft(f * np.conj(f), size)[:n]
    return np.asarray(acov / acov[0], dtype=float) if acov[0] > 0 else np.zeros(n)


def _zero_crossings(x: FloatArray) -> FloatArray:
    """Fractional positions at which ``x`` changes sign (linear interpolation). Reaching
    exactly zero counts as a crossing at that sample (also when the signal then turns back);
    leaving zero does not count again."""
    a, b = x[:-1], x[1:]
    k = np.flatnonzero(((a < 0) & (b >= 0)) | ((a > 0) & (b <= 0)))
    return np.asarray(k + a[k] / (a[k] - b[k]), dtype=float)


def _smooth(x: FloatArray, width: int) -> FloatArray:
    """Centred moving average (shorter at the ends)."""
    if width <= 1:
        return x
    kernel = np.ones(width)
    num = np.convolve(x, kernel, mode="same")
    den = np.convolve(np.ones_like(x), kernel, mode="same")
    return np.asarray(num / den, dtype=float)


# ----------------------------------------------------------------------------- reversals


def reversal_samples(command: ArrayLike, deadband: float = 1e-6) -> IntArray:
    """Where a command turns: the samples ``k`` whose move ``c(k+1) − c(k)`` goes the other
    way than the command's previous move.

    Moves with :math:`|\\Delta c| \\le \\mathrm{deadband}` are dropped: they neither count
    nor reset the direction (a creep of many small moves is never a reversal). This is the
    package's one reversal rule: :func:`count_reversals`, the metrics' ``valve_reversals``,
    the detector's valve condition and the identification's reversal check all use it.

    Parameters
    ----------
    command : array_like, shape (N,)
        One command's samples.
    deadband : float, default 1e-6
        Largest move magnitude ignored, ``>= 0``, in command units.

    Returns
    -------
    ndarray of int
        The samples ``k`` at which the move from ``k`` to ``k + 1`` reverses the direction.

    Raises
    ------
    ValidationError
        ``command`` is not numeric or ``deadband`` is negative.

    Examples
    --------
    >>> reversal_samples([0, 1, 2, 2, 1, 1.0000001, 3]).tolist()  # the 1e-7 creep is ignored
    [3, 5]
    """
    c = to_float_array("command", command).reshape(-1)
    db = as_scalar("deadband", deadband, minimum=0.0)
    dc = np.diff(c)
    keep = np.flatnonzero(np.abs(dc) > db)
    s = np.sign(dc[keep])
    change = np.flatnonzero(s[1:] != s[:-1]) + 1
    return keep[change].astype(np.int64)


def count_reversals(commands: ArrayLike, deadband: float = 1e-6) -> IntArray:
    """The number of :func:`reversal_samples` of each column of ``commands``.

    Parameters
    ----------
    commands : array_like, shape (N,) or (N, n)
        One command's samples, or one column per command.
    deadband : float, default 1e-6
        Largest move magnitude ignored, in command units (as for :func:`reversal_samples`).

    Returns
    -------
    ndarray of int, shape (n,)
        Reversals per column (shape (1,) for one command).

    Raises
    ------
    ValidationError
        ``commands`` has more than two dimensions, or ``deadband`` is negative.

    Examples
    --------
    >>> count_reversals([[0, 0], [1, 0], [0, 1], [1, 1]]).tolist()
    [2, 0]
    """
    c = to_float_array("commands", commands)
    if c.ndim == 1:
        c = c[:, None]
    if c.ndim != 2:
        raise ValidationError("commands", "an (N,) or (N, n) array", f"<shape {c.shape}>")
    return np.array([reversal_samples(c[:, j], deadband).shape[0] for j in range(c.shape[1])], dtype=np.int64)


def signal_cycle(
    error: ArrayLike,
    threshold: float,
    commands: ArrayLike | None = None,
    *,
    deadband: float = 1e-6,
    keep_ratio: float = 0.8,
    judged: bool = True,
) -> OutputCycle:
    """The detector on one error signal (already cut to the window) and the commands of the
    judged valves over the same samples. See the module's docstring for the rules.

    Parameters
    ----------
    error : array_like, shape (L,)
        The control error ``y − r`` over the judged window.
    threshold : float
        Smallest peak-to-peak that counts as a swing, ``>= 0``, in the output's units.
    commands : array_like, shape (L,) or (L, n_valves), optional
        The judged valves' commands over the same samples; ``None``: no valve condition.
    deadband : float, default 1e-6
        Command moves at or below this (command units) are not counted as reversals.
    keep_ratio : float, default 0.8
        Smallest ratio of the last period's peak-to-peak to the one before, in ``[0, 1]``.
    judged : bool, default True
        Passed to the result's ``judged`` (whether the output counts for a run's verdict).

    Returns
    -------
    OutputCycle
        The verdict and its evidence.

    Raises
    ------
    ValidationError
        A value out of its range, or ``commands`` without one row per sample of ``error``.

    Examples
    --------
    A regular oscillation with a valve reversing every half period is a cycle; a decaying
    transient is not:

    >>> import numpy as np
    >>> k = np.arange(400)
    >>> valve = np.sign(np.cos(2 * np.pi * k / 50))
    >>> signal_cycle(np.sin(2 * np.pi * k / 50), 0.01, valve).reason
    'regular (r = 150), amplitude kept over the last two periods'
    >>> signal_cycle(np.exp(-k / 30.0), 0.01, valve).verdict
    'no cycle'
    """
    x = to_float_array("error", error).reshape(-1)
    thr = as_scalar("threshold", threshold, minimum=0.0)
    keep = as_scalar("keep_ratio", keep_ratio, minimum=0.0, maximum=1.0)
    db = as_scalar("deadband", deadband, minimum=0.0)
    L = x.shape[0]
    cmd = None
    if commands is not None:
        cmd = to_float_array("commands", commands)
        cmd = cmd.reshape(L, -1) if cmd.size else np.zeros((L, 0))
        if cmd.shape[0] != L:
            raise ValidationError("commands", f"{L} rows (one per sample of the error)", f"<{cmd.shape[0]}>")
    return _signal_cycle(x, thr, cmd, db, keep, judged, {})


def _signal_cycle(
    x: FloatArray,
    thr: float,
    cmd: FloatArray | None,
    db: float,
    keep: float,
    judged: bool,
    seen: dict[int, IntArray],
) -> OutputCycle:
    """:func:`signal_cycle` on checked values: ``x`` the error (float, 1-D), ``cmd`` the
    judged valves' commands (L, n) or None, the rest as there; ``seen`` keeps each valve's
    :func:`reversal_samples` for the next output judged on the same commands."""
    L = x.shape[0]

    def result(verdict: str, reason: str, **kw: Any) -> OutputCycle:
        return OutputCycle(
            verdict,
            judged,
            kw.get("crossings", 0),
            kw.get("period"),
            kw.get("regularity"),
            kw.get("amplitude"),
            kw.get("amplitude_ratio"),
            kw.get("valve_reversals"),
            reason,
        )

    def reversals(first: float) -> int | None:
        """Reversals of the most active judged valve from sample ``first`` to the end."""
        if cmd is None:
            return None
        best = 0
        for j in range(cmd.shape[1]):
            if j not in seen:
                seen[j] = reversal_samples(cmd[:, j], db)
            best = max(best, int(np.count_nonzero(seen[j] >= first)))
        return best

    if L < 4 or not np.all(np.isfinite(x)):
        return result(NO_CYCLE, "too few or non-finite samples")
    d = _detrend(x)
    pp = float(np.ptp(d))
    if pp <= thr:
        return result(NO_CYCLE, f"peak-to-peak {pp:.3g} (detrended) at or below the threshold {thr:.3g}")
    acf = _autocorrelation(d)
    z = _zero_crossings(acf[: int(ACF_LAGS * L) + 1])
    nz = int(z.shape[0])
    estimates = 2.0 * np.diff(z)[:MAX_INTERVALS]
    if estimates.shape[0] < MIN_ESTIMATES:
        # the window holds too little of the oscillation to measure its period twice
        rev = reversals(0.0)
        end = float(np.ptp(x[L - max(2, L // 3) :]))
        if end <= thr:
            return result(
                NO_CYCLE, f"settled: peak-to-peak {end:.3g} over the last third of the window", crossings=nz
            )
        if rev is not None and rev < 1:
            return result(
                NO_CYCLE, "slow change, the valves do not reverse", crossings=nz, valve_reversals=rev
            )
        return result(
            TOO_SHORT,
            f"{nz} zero crossing(s) of the autocorrelation: fewer than two periods",
            crossings=nz,
            valve_reversals=rev,
        )
    mean_t = float(estimates.mean())
    sd = float(estimates.std())
    reg = REGULARITY_CAP if sd <= mean_t / (3.0 * REGULARITY_CAP) else mean_t / (3.0 * sd)
    kw: dict[str, Any] = dict(crossings=nz, period=mean_t, regularity=reg)
    if reg <= REGULARITY_LIMIT:
        return result(NO_CYCLE, f"irregular (regularity {reg:.2g} <= 1)", **kw)
    # the ACF's first peak after lag 0 (between its 2nd and 3rd zero crossings), undoing the
    # biased estimator's taper (1 − k/L): the oscillation's share of the signal's variance
    k1, k2 = math.ceil(z[1]), math.floor(z[2])  # (nz >= 3: two period estimates)
    lag = k1 + int(np.argmax(acf[k1 : k2 + 1])) if k2 >= k1 else k1
    share = float(acf[lag]) / max(1.0 - lag / L, 1e-12)
    if share < ACF_PEAK_MIN:
        return result(
            NO_CYCLE, f"weak (the autocorrelation's first peak, {share:.2f}, is below {ACF_PEAK_MIN:g})", **kw
        )
    if L < 2.0 * mean_t:
        kw["valve_reversals"] = reversals(0.0)
        return result(TOO_SHORT, f"period {mean_t:.4g} samples: fewer than two periods in the window", **kw)
    # amplitude over the last two periods, noise smoothed over an eighth of a period
    tp = int(round(mean_t))
    sm = _smooth(d, max(1, tp // 8))
    a1 = float(np.ptp(sm[L - 2 * tp : L - tp]))
    a2 = float(np.ptp(sm[L - tp :]))
    ratio = a2 / a1 if a1 > 0 else 0.0
    rev = reversals(float(L - 2 * tp))
    kw.update(amplitude=a2, amplitude_ratio=ratio, valve_reversals=rev)
    if a2 <= thr:
        return result(NO_CYCLE, f"the last period's peak-to-peak {a2:.3g} is at or below the threshold", **kw)
    if ratio < keep:
        return result(
            NO_CYCLE, f"decaying (amplitude ratio {ratio:.2f} < {keep:g} over the last period)", **kw
        )
    needed = math.ceil(REVERSALS_PER_HALF_CYCLE * 4)
    if rev is not None and rev < needed:
        return result(
            NO_CYCLE, f"the valves reverse {rev} times over the last two periods (need {needed})", **kw
        )
    return result(CYCLE, f"regular (r = {reg:.3g}), amplitude kept over the last two periods", **kw)


# ----------------------------------------------------------------------------- one run


def default_thresholds(
    p: int, output_min: ArrayLike | None = None, output_max: ArrayLike | None = None
) -> FloatArray:
    """Per-output thresholds: ``1e-3 × (output_max − output_min)`` where both limits are finite,
    else ``1e-3``.

    Parameters
    ----------
    p : int
        Number of outputs.
    output_min, output_max : float or array_like of shape (p,), optional
        The outputs' limits, in their units (infinite or missing: no span).

    Returns
    -------
    ndarray, shape (p,)
        The thresholds, in each output's units.

    Examples
    --------
    >>> import numpy as np
    >>> default_thresholds(2, [0.0, -np.inf], [50.0, 1.0]).tolist()
    [0.05, 0.001]
    """
    thr = np.full(p, 1e-3)
    if output_min is None or output_max is None:
        return thr
    lo = np.broadcast_to(np.asarray(output_min, dtype=float), (p,))
    hi = np.broadcast_to(np.asarray(output_max, dtype=float), (p,))
    span = hi - lo
    ok = np.isfinite(span) & (span > 0)
    thr[ok] = 1e-3 * span[ok]
    return thr


def judged_valves(result: SimulationResult, valves: Any = None) -> tuple[int, ...]:
    """Indices of the judged valves: the given names (or indices); by default those with
    backlash (or stiction) in this run, or every valve when none has.

    Parameters
    ----------
    result : SimulationResult
        The run.
    valves : list of str or int, optional
        Input names (or indices); an empty list means every valve.

    Returns
    -------
    tuple of int
        The judged inputs' indices.

    Raises
    ------
    ValidationTypeError
        ``valves`` is not a list.
    ValidationError
        An entry is not one of the run's input names (or a valid index).

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=20), "standard")
    >>> judged_valves(run), judged_valves(run, ["steam"])  # the reflux valve has the backlash
    ((0,), (1,))
    """
    m = len(result.input_names)
    if valves is None:
        bl = np.asarray(result.backlash, dtype=float).reshape(-1)
        if result.stiction_static is not None:  # stiction valves count as backlash valves
            bl = bl + np.asarray(result.stiction_static, dtype=float).reshape(-1)
        idx = tuple(int(j) for j in np.flatnonzero(bl > 0))
        return idx or tuple(range(m))
    if isinstance(valves, (str, bytes)) or not hasattr(valves, "__iter__"):
        raise ValidationTypeError("valves", "a list of input names", valves)
    out = []
    for n, v in enumerate(valves):
        if isinstance(v, str):
            if v not in result.input_names:
                raise ValidationError(f"valves[{n}]", f"an input name ({', '.join(result.input_names)})", v)
            out.append(result.input_names.index(v))
        elif isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= int(v) < m:
            out.append(int(v))
        else:
            raise ValidationError(f"valves[{n}]", f"an input name ({', '.join(result.input_names)})", v)
    return tuple(out) or tuple(range(m))


def detect_cycle(
    result: SimulationResult,
    *,
    threshold: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    valves: Any = None,
    window: float = 0.75,
    deadband: float = 1e-6,
    keep_ratio: float = 0.8,
) -> CycleReport:
    """Judge whether a run ends in a limit cycle (see the module's docstring).

    Parameters
    ----------
    result : SimulationResult
        The run.
    threshold : float or array_like of shape (p,), optional
        Smallest peak-to-peak, per output and in its units, that counts as a swing; default
        1e-3 for every output.
    weights : array_like of shape (p,), optional
        Output weights; outputs with weight 0 are reported, not judged. Default: all judged.
    valves : list of str, optional
        Names of the valves whose commands must reverse with the cycle; default: the
        valves with backlash in this run, or every valve when none has.
    window : float, default 0.75
        Share of the run, at its end, that is judged, in ``(0, 1]``.
    deadband : float, default 1e-6
        Command moves at or below this are not counted in reversals.
    keep_ratio : float, default 0.8
        Smallest ratio of the last period's peak-to-peak to the one before, in ``[0, 1]``.

    Returns
    -------
    CycleReport
        The run's verdict, and each output's evidence.

    Raises
    ------
    ValidationError
        A value out of its range, a vector of the wrong length, or a valve that is not one
        of the run's inputs.

    Examples
    --------
    The standard MPC on the ``wood-berry-cycle`` case: 2.5 % backlash on the reflux valve.

    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300)
    >>> run = simulate_scenario(scenario, "standard")
    >>> report = detect_cycle(run, threshold=scenario.thresholds())
    >>> report.verdict, report.outputs["xD"].reason
    ('cycle', 'regular (r = 29.9), amplitude kept over the last two periods')
    >>> detect_cycle(run, window=0.3).verdict  # 90 samples: less than two periods of 70
    'too short to tell'
    """
    result = check_result(result)
    e = tracking_error(result)
    n, p = e.shape
    frac = as_scalar("window", window, minimum=0.0, strict_minimum=True, maximum=1.0)
    thr = np.full(p, 1e-3) if threshold is None else as_vector("threshold", threshold, p, minimum=0.0)
    w = np.ones(p) if weights is None else as_vector("weights", weights, p, minimum=0.0)
    vidx = judged_valves(result, valves)
    keep = as_scalar("keep_ratio", keep_ratio, minimum=0.0, maximum=1.0)
    db = as_scalar("deadband", deadband, minimum=0.0)
    k0 = n - tail_length(n, frac)
    c = np.asarray(result.c, dtype=float).reshape(n, -1)[k0:, list(vidx)]
    seen: dict[int, IntArray] = {}  # each valve's reversals, found once for every output
    outs: dict[str, OutputCycle] = {}
    for i, name in enumerate(result.output_names):
        outs[name] = _signal_cycle(e[k0:, i], float(thr[i]), c, db, keep, bool(w[i] > 0), seen)
    judged = [o.verdict for o in outs.values() if o.judged]
    verdict = next((v for v in VERDICTS if v in judged), NO_CYCLE)
    names = tuple(result.input_names[j] for j in vidx)
    return CycleReport(verdict, k0, outs, names)
