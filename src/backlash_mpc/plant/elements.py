"""Transfer elements with dead time and their exact zero-order-hold discretisation.

One *channel* (the plant's inputs, or its disturbance channels) is a ``p x k`` matrix of
elements, written in one of two forms:

* ``gain``/``tau`` -- first order plus dead time, ``K e^{-θs} / (τs + 1)`` (``τ = 0``: a pure
  gain), discretised by the closed-form expressions below;
* ``num``/``den`` -- any proper rational element ``N(s)/D(s) · e^{-θs}`` (coefficients highest
  power first): lead-lag, second order (under-damped too), integrating (a pole at 0), ...,
  discretised through the matrix exponential of a continuous realisation.

Both are exact at the sampling instants for inputs held over each sample, with any dead
time ``θ = N T_s + θ_f`` (``0 ≤ θ_f < T_s``): over one sample the delayed input is
``u(k−N−1)`` for the first ``θ_f`` and ``u(k−N)`` for the rest, so an element state obeys

.. math::

    x(k+1) = Φ x(k) + Γ_0 u(k−N) + Γ_1 u(k−N−1),\\quad
    Φ = e^{A T_s},\\ Γ_0 = \\int_0^{T_s-θ_f} e^{Aσ}dσ\\, B,\\ Γ_1 = e^{A(T_s-θ_f)}\\int_0^{θ_f} e^{Aσ}dσ\\, B

and its output adds ``C x(k) + D u(k − N − [θ_f > 0])``. Every column shares one delay line
per driving signal (its longest need), which the elements tap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from .._validation import FloatArray, as_matrix, as_scalar, ndim
from ..errors import ValidationError, ValidationTypeError
from .signals import readonly

#: Relative tolerance (in units of the sample time) under which a fractional dead time is
#: treated as zero, so that e.g. ``27 / 3`` gives exactly 9 whole samples.
DELAY_TOL = 1e-9

#: Longest dead time, in samples, that a discretisation realises (each sample of delay is
#: one state of the input's delay line).
MAX_DELAY_SAMPLES = 10_000

GAIN_TAU = "gain/tau"
NUM_DEN = "num/den"


def split_delay(theta: float, sample_time: float) -> tuple[int, float]:
    """Split ``theta = N * Ts + theta_f`` with whole ``N >= 0`` and ``0 <= theta_f < Ts``.

    A remainder within ``1e-9 * Ts`` of a whole number of samples is snapped to it.

    Parameters
    ----------
    theta : float
        The dead time, in the plant's time unit.
    sample_time : float
        ``Ts``, in the same unit.

    Returns
    -------
    n : int
        Whole samples of delay.
    theta_f : float
        The remainder, in the plant's time unit.

    Examples
    --------
    >>> split_delay(2.5, 1.0), split_delay(27.0, 3.0)
    ((2, 0.5), (9, 0.0))
    """
    q = theta / sample_time
    n_round = round(q)
    if abs(q - n_round) <= DELAY_TOL:
        return int(n_round), 0.0
    n = math.floor(q)
    frac = theta - n * sample_time
    return int(n), min(max(frac, 0.0), sample_time)


# --- realisation plans --------------------------------------------------------------------


@dataclass
class Block:
    """The states of one element: ``x⁺ = Φ x + g_now s(k−n) + g_prev s(k−n−1)``, output ``c·x``.

    Parameters
    ----------
    row : int
        The output it adds to.
    col : int
        The driving signal.
    phi : ndarray, shape (q, q)
        ``Φ``.
    g_now, g_prev : ndarray, shape (q,)
        The input's gains at ``s(k−n)`` and ``s(k−n−1)`` (``g_prev`` zero for a whole delay).
    c : ndarray, shape (q,)
        The output row.
    n : int
        Whole samples of delay.

    Examples
    --------
    >>> plan = Elements("", gain=[[2.0]], tau=[[10.0]], delay=[[1.5]]).plan(1.0)
    >>> block = plan.blocks[0]  # 1.5 samples of dead time: n = 1 and a fractional part
    >>> block.n, block.phi.round(4).tolist(), bool(block.g_prev[0] > 0)
    (1, [[0.9048]], True)
    """

    row: int  # output index
    col: int  # driving signal index
    phi: FloatArray  # (q, q)
    g_now: FloatArray  # (q,)
    g_prev: FloatArray  # (q,), zero when the delay is whole
    c: FloatArray  # (q,)
    n: int  # whole samples of delay


@dataclass
class Tap:
    """A direct term of an element: ``gain * s(k − index)`` added to its output.

    Parameters
    ----------
    row : int
        The output.
    col : int
        The driving signal.
    gain : float
        The term's gain.
    index : int
        The signal's delay, in samples.

    Examples
    --------
    >>> Elements("", gain=[[2.0]], tau=[[0.0]], delay=[[3.0]]).plan(1.0).taps  # a pure gain
    [Tap(row=0, col=0, gain=2.0, index=3)]
    """

    row: int
    col: int
    gain: float
    index: int


@dataclass
class Channel:
    """Realisation plan of one group of driving signals (inputs or disturbances).

    Parameters
    ----------
    lengths : list of int
        Each driving signal's delay line, in samples.
    blocks : list of Block
        The elements' states.
    taps : list of Tap
        The elements' direct terms.

    Examples
    --------
    >>> plan = Elements("", gain=[[2.0]], tau=[[10.0]], delay=[[1.5]]).plan(1.0)
    >>> plan.lengths, plan.n_states, len(plan.blocks), plan.taps
    ([2], 3, 1, [])
    """

    lengths: list[int]
    blocks: list[Block] = field(default_factory=list)
    taps: list[Tap] = field(default_factory=list)

    @property
    def n_states(self) -> int:
        """The delay lines' and the elements' states together."""
        return sum(self.lengths) + sum(len(b.c) for b in self.blocks)


def _plan_gain_tau(gain: FloatArray, tau: FloatArray, delay: FloatArray, ts: float) -> Channel:
    """First-order elements in closed form: ``a = e^{-Ts/τ}``,
    ``x⁺ = a x + K(1 − e^{-(Ts−θ_f)/τ}) s(k−N) + K e^{-(Ts−θ_f)/τ}(1 − e^{-θ_f/τ}) s(k−N−1)``;
    a pure gain (``τ = 0``) is the tap ``K s(k − N − [θ_f > 0])``."""
    p, m = gain.shape
    plan = Channel([0] * m)
    for j in range(m):
        for i in range(p):
            k_ij = float(gain[i, j])
            if k_ij == 0.0:
                continue
            n, frac = split_delay(float(delay[i, j]), ts)
            fractional = frac > 0.0
            needed = n + (1 if fractional else 0)
            plan.lengths[j] = max(plan.lengths[j], needed)
            t_ij = float(tau[i, j])
            if t_ij == 0.0:
                plan.taps.append(Tap(i, j, k_ij, needed))
                continue
            a = math.exp(-ts / t_ij)
            late = math.exp(-(ts - frac) / t_ij)  # e^{-(Ts - theta_f)/tau}
            b_now = k_ij * -math.expm1(-(ts - frac) / t_ij)
            b_prev = k_ij * late * -math.expm1(-frac / t_ij) if fractional else 0.0
            plan.blocks.append(
                Block(i, j, np.array([[a]]), np.array([b_now]), np.array([b_prev]), np.ones(1), n)
            )
    return plan


def _hold_integrals(a: FloatArray, b: FloatArray, t: float) -> tuple[FloatArray, FloatArray]:
    """``e^{A t}`` and ``∫_0^t e^{Aσ} dσ B`` from one matrix exponential."""
    q = a.shape[0]
    big = np.zeros((q + 1, q + 1))
    big[:q, :q] = a * t
    big[:q, q] = b * t
    e = scipy.linalg.expm(big)
    return e[:q, :q], e[:q, q]


def realise(num: FloatArray, den: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """A continuous realisation ``(A, B, C, D)`` of ``num(s)/den(s)`` (proper), with ``B``
    and ``C`` as vectors (controllable canonical form, scipy's ``tf2ss``).

    Parameters
    ----------
    num, den : ndarray
        Coefficients, highest power first.

    Returns
    -------
    A : ndarray, shape (q, q)
    B, C : ndarray, shape (q,)
    D : float

    Examples
    --------
    >>> import numpy as np
    >>> A, B, C, D = realise(np.array([1.0]), np.array([10.0, 1.0]))  # 1 / (10 s + 1)
    >>> A.tolist(), B.tolist(), C.tolist(), D
    ([[-0.1]], [1.0], [0.1], 0.0)
    """
    if len(den) == 1:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(num[-1] / den[0])
    import scipy.signal  # (here: the package imports faster without it)

    a, b, c, d = scipy.signal.tf2ss(num, den)
    return (
        np.asarray(a, float),
        np.asarray(b, float)[:, 0],
        np.asarray(c, float)[0],
        float(np.asarray(d)[0, 0]),
    )


def _plan_num_den(
    num: tuple[tuple[FloatArray, ...], ...],
    den: tuple[tuple[FloatArray, ...], ...],
    delay: FloatArray,
    ts: float,
) -> Channel:
    """General proper elements through the matrix exponential (see the module's text)."""
    p, m = delay.shape
    plan = Channel([0] * m)
    for j in range(m):
        for i in range(p):
            if not np.any(num[i][j]):
                continue
            n, frac = split_delay(float(delay[i, j]), ts)
            fractional = frac > 0.0
            needed = n + (1 if fractional else 0)
            plan.lengths[j] = max(plan.lengths[j], needed)
            a, b, c, d = realise(num[i][j], den[i][j])
            if d != 0.0:
                if needed == 0:
                    raise ValidationError(
                        f"delay[{i}][{j}]",
                        "a dead time of at least 1e-9 sample times for an element with deg num = deg den "
                        "(direct feedthrough: the output is measured before the command is computed)",
                        float(delay[i, j]),
                    )
                plan.taps.append(Tap(i, j, d, needed))
            if a.shape[0] == 0:
                continue
            phi, _ = _hold_integrals(a, b, ts)
            late, g_now = _hold_integrals(a, b, ts - frac)
            g_prev = late @ _hold_integrals(a, b, frac)[1] if fractional else np.zeros_like(g_now)
            plan.blocks.append(Block(i, j, phi, g_now, g_prev, c, n))
    return plan


def assemble(
    plan: Channel,
    offset: int,
    A: FloatArray,
    B_sig: FloatArray,
    C: FloatArray,
    D_sig: FloatArray,
    signal_names: tuple[str, ...],
    output_names: tuple[str, ...],
) -> list[str]:
    """Write one channel's delay lines, element states and taps into the model matrices.

    States from ``offset``: the delay lines of every signal (``s_j(k-1) .. s_j(k-L_j)``),
    then each element's states. Returns the names of those states.

    Parameters
    ----------
    plan : Channel
        The channel's plan.
    offset : int
        Its first state.
    A : ndarray, shape (n, n)
        The state matrix, written in place.
    B_sig : ndarray, shape (n, k)
        The channel's input matrix, written in place.
    C : ndarray, shape (p, n)
        The output matrix, written in place.
    D_sig : ndarray, shape (p, k)
        The channel's direct terms, written in place.
    signal_names : tuple of str
        The driving signals' names.
    output_names : tuple of str
        The outputs' names.

    Returns
    -------
    list of str
        The names of the channel's states.

    Examples
    --------
    >>> import numpy as np
    >>> plan = Elements("", gain=[[2.0]], tau=[[10.0]], delay=[[1.5]]).plan(1.0)
    >>> A, B, C, D = np.zeros((3, 3)), np.zeros((3, 1)), np.zeros((1, 3)), np.zeros((1, 1))
    >>> assemble(plan, 0, A, B, C, D, ("reflux",), ("xD",))
    ['reflux_lag1', 'reflux_lag2', 'x_xD_reflux']
    >>> B[:, 0].tolist(), C[0].tolist()
    ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    """
    names: list[str] = []
    starts: list[int] = []
    pos = offset
    for j, length in enumerate(plan.lengths):
        starts.append(pos)
        for lag in range(1, length + 1):
            row = pos + lag - 1
            if lag == 1:
                B_sig[row, j] = 1.0
            else:
                A[row, row - 1] = 1.0
            names.append(f"{signal_names[j]}_lag{lag}")
        pos += length

    def add_signal(row: int, col: int, index: int, coef: float, *, out: bool) -> None:
        """Add ``coef * s_col(k - index)`` to state update ``row`` (or output ``row``)."""
        if coef == 0.0:
            return
        if index == 0:
            (D_sig if out else B_sig)[row, col] += coef
        else:
            (C if out else A)[row, starts[col] + index - 1] += coef

    for e in plan.blocks:
        q = len(e.c)
        r = pos
        A[r : r + q, r : r + q] = e.phi
        for k in range(q):
            add_signal(r + k, e.col, e.n, float(e.g_now[k]), out=False)
            add_signal(r + k, e.col, e.n + 1, float(e.g_prev[k]), out=False)
        C[e.row, r : r + q] = e.c
        base = f"x_{output_names[e.row]}_{signal_names[e.col]}"
        names += [base] if q == 1 else [f"{base}_{k + 1}" for k in range(q)]
        pos += q
    for t in plan.taps:
        add_signal(t.row, t.col, t.index, t.gain, out=True)
    return names


# --- one channel's elements, validated ---------------------------------------------------------


def element_matrix(field: str, value: Any, shape: tuple[int, int]) -> FloatArray:
    """A ``shape`` matrix of values ``>= 0``; a scalar is broadcast to every element.

    Parameters
    ----------
    field : str
        The field named in errors.
    value : float or array_like
        A scalar or the matrix.
    shape : tuple of int
        ``(p, k)``.

    Returns
    -------
    ndarray, shape (p, k)

    Raises
    ------
    ValidationTypeError
        ``value`` is None.
    ValidationError
        A negative value, or a matrix of another shape.

    Examples
    --------
    >>> element_matrix("tau", 5.0, (1, 2)).tolist()
    [[5.0, 5.0]]
    >>> element_matrix("tau", -1.0, (1, 2))
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: tau: expected a value >= 0, got -1.0
    """
    if value is None:
        raise ValidationTypeError(field, f"a {shape[0]} x {shape[1]} matrix of numbers >= 0", None)
    if ndim(value) == 0 and shape != (1, 1):
        scalar = as_scalar(field, value, minimum=0.0)
        return np.full(shape, scalar)
    return as_matrix(field, value, shape, minimum=0.0)


def _polynomial(field: str, value: Any) -> FloatArray:
    """Coefficients, highest power first, leading zeros dropped (a number is degree 0)."""
    if isinstance(value, (int, float, np.number)) and not isinstance(value, bool):
        value = [value]
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationTypeError(field, "a list of coefficients (highest power first)", value) from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValidationError(field, "a non-empty list of coefficients (highest power first)", value)
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValidationError(f"{field}[{int(bad[0])}]", "a finite number", float(arr[bad[0]]))
    nz = np.flatnonzero(arr)
    return readonly(arr[nz[0] :] if nz.size else arr[-1:])


def polynomial_matrix(field: str, value: Any, rows: int | None = None) -> tuple[tuple[FloatArray, ...], ...]:
    """A ``p x k`` nested list of polynomials (``num = [[[...], ...], ...]``).

    Parameters
    ----------
    field : str
        The field named in errors.
    value : list
        Rows of coefficient lists (highest power first; a number is degree 0).
    rows : int, optional
        The number of rows required.

    Returns
    -------
    tuple of tuple of ndarray
        Leading zeros dropped.

    Raises
    ------
    ValidationTypeError
        Not a list of rows of coefficient lists.
    ValidationError
        Rows of different lengths, the wrong number of rows, or a coefficient that is not
        finite.

    Examples
    --------
    >>> polynomial_matrix("num", [[[0.0, 1.0], 2.0]])
    ((array([1.]), array([2.])),)
    >>> polynomial_matrix("num", [[[1.0]], [[1.0], [2.0]]])
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: num: expected rows of one non-zero length, got rows of lengths [1, 2]
    """
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if (
        not isinstance(value, (list, tuple))
        or not value
        or not all(isinstance(r, (list, tuple)) for r in value)
    ):
        raise ValidationTypeError(field, "a list of rows, each a list of coefficient lists", value)
    if rows is not None and len(value) != rows:
        raise ValidationError(field, f"{rows} rows (one per output)", f"<{len(value)} rows>")
    cols = {len(r) for r in value}
    if len(cols) != 1 or 0 in cols:
        raise ValidationError(field, "rows of one non-zero length", f"<rows of lengths {sorted(cols)}>")
    return tuple(
        tuple(_polynomial(f"{field}[{i}][{j}]", e) for j, e in enumerate(r)) for i, r in enumerate(value)
    )


class Elements:
    """One channel's ``p x k`` elements, in the ``gain/tau`` or the ``num/den`` form, with
    their dead times. ``prefix`` names the fields in errors (``""`` or ``"disturbance_"``).

    Parameters
    ----------
    prefix : str
        Put before the field names in errors.
    gain, tau : array_like, shape (p, k), optional
        First order plus dead time: gains, and time constants ``>= 0`` (0: a pure gain),
        in the plant's time unit.
    num, den : list, optional
        Rational elements: rows of coefficient lists, highest power first.
    delay : float or array_like, shape (p, k), optional
        Dead times ``>= 0``, in the plant's time unit (default 0).
    rows : int, optional
        The number of outputs ``p`` required.

    Raises
    ------
    ValidationError
        Both forms, or half of one; shapes that do not agree; an element that is not proper
        (or proper without a dead time); a negative time constant or dead time.

    Examples
    --------
    >>> Elements("", gain=[[2.0]], tau=[[10.0]], delay=[[1.5]]).shape
    (1, 1)
    >>> Elements("", num=[[[1.0]]], den=[[[1.0, 0.0]]], delay=[[1.0]]).gain.tolist()  # 1/s
    [[inf]]
    >>> Elements("", gain=[[1.0]], num=[[[1.0]]])
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: gain: expected None: give gain/tau or num/den, not both, got an array
    """

    __slots__ = ("form", "_gain", "_tau", "num", "den", "delay", "prefix")

    def __init__(
        self,
        prefix: str,
        *,
        gain: Any = None,
        tau: Any = None,
        num: Any = None,
        den: Any = None,
        delay: Any = None,
        rows: int | None = None,
    ) -> None:
        self.prefix = prefix
        self._gain: FloatArray | None = None
        self._tau: FloatArray | None = None
        if num is not None or den is not None:
            for name, val in (("gain", gain), ("tau", tau)):
                if val is not None:
                    raise ValidationError(
                        f"{prefix}{name}", "None: give gain/tau or num/den, not both", "<an array>"
                    )
            if num is None or den is None:
                missing = "num" if num is None else "den"
                raise ValidationError(f"{prefix}{missing}", "coefficients: num and den go together", None)
            self.form = NUM_DEN
            self.num = polynomial_matrix(f"{prefix}num", num, rows)
            p, k = len(self.num), len(self.num[0])
            self.den = polynomial_matrix(f"{prefix}den", den, p)
            if len(self.den[0]) != k:
                raise ValidationError(
                    f"{prefix}den", f"{p} x {k} elements like num", f"<{p} x {len(self.den[0])}>"
                )
            self.delay = readonly(element_matrix(f"{prefix}delay", 0.0 if delay is None else delay, (p, k)))
            self._check_proper()
        else:
            self.form = GAIN_TAU
            g = as_matrix(f"{prefix}gain", gain, (rows, None))
            p, k = g.shape
            if p == 0 or k == 0:
                raise ValidationError(f"{prefix}gain", "a p x m matrix with p, m >= 1", f"<{p} x {k}>")
            self._gain = readonly(g)
            self._tau = readonly(element_matrix(f"{prefix}tau", tau, (p, k)))
            self.delay = readonly(element_matrix(f"{prefix}delay", 0.0 if delay is None else delay, (p, k)))
            self.num = tuple(tuple(readonly([g[i, j]]) for j in range(k)) for i in range(p))
            self.den = tuple(
                tuple(readonly([self._tau[i, j], 1.0] if self._tau[i, j] > 0 else [1.0]) for j in range(k))
                for i in range(p)
            )

    def _check_proper(self) -> None:
        for i, row in enumerate(self.num):
            for j, nu in enumerate(row):
                de = self.den[i][j]
                field = f"{self.prefix}num[{i}][{j}]"
                if not np.any(de):
                    raise ValidationError(f"{self.prefix}den[{i}][{j}]", "a nonzero polynomial", de.tolist())
                if not np.any(nu):
                    continue
                if len(nu) > len(de):
                    raise ValidationError(
                        field,
                        f"a proper element: degree at most deg den = {len(de) - 1}",
                        f"<degree {len(nu) - 1}: {nu.tolist()}>",
                    )
                if len(nu) == len(de) and self.delay[i, j] == 0.0:
                    raise ValidationError(
                        field,
                        "a strictly proper element (deg num < deg den) or a dead time > 0: with "
                        "deg num = deg den and no dead time the output would respond to the command "
                        "within the same sample, but it is measured before the command is computed",
                        f"<degree {len(nu) - 1} over degree {len(de) - 1}, delay 0>",
                    )

    @property
    def shape(self) -> tuple[int, int]:
        """``(p, k)``."""
        return (int(self.delay.shape[0]), int(self.delay.shape[1]))

    @property
    def gain(self) -> FloatArray:
        """Steady-state gains ``N(0)/D(0)`` (±inf for an integrating element)."""
        if self._gain is not None:
            return self._gain
        p, k = self.shape
        out = np.zeros((p, k))
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(p):
                for j in range(k):
                    n0, d0 = self.num[i][j][-1], self.den[i][j][-1]
                    out[i, j] = 0.0 if not np.any(self.num[i][j]) else n0 / d0
        return readonly(out)

    @property
    def tau(self) -> FloatArray | None:
        """The time constants of the ``gain/tau`` form (``None`` for ``num/den``)."""
        return self._tau

    def check_delays(self, ts: float) -> None:
        """Refuse dead times of more than :data:`MAX_DELAY_SAMPLES` samples.

        Parameters
        ----------
        ts : float
            The sample time, in the plant's time unit.

        Raises
        ------
        ValidationError
            A dead time too long (the error names the element).
        """
        d = self.delay
        if d.size and np.max(d) / ts > MAX_DELAY_SAMPLES:
            i, j = np.unravel_index(int(np.argmax(d)), d.shape)
            raise ValidationError(
                f"{self.prefix}delay[{i}][{j}]",
                f"a dead time of at most {MAX_DELAY_SAMPLES} samples "
                f"({MAX_DELAY_SAMPLES * ts:g} at sample time {ts:g})",
                float(d[i, j]),
            )

    def plan(self, ts: float) -> Channel:
        """The realisation plan at sample time ``ts``.

        Parameters
        ----------
        ts : float
            The sample time, in the plant's time unit.

        Returns
        -------
        Channel

        Raises
        ------
        ValidationError
            A dead time too long, or an element that cannot be realised.
        """
        self.check_delays(ts)
        if self.form == GAIN_TAU:
            assert self._gain is not None and self._tau is not None  # (set together)
            return _plan_gain_tau(self._gain, self._tau, self.delay, ts)
        try:
            return _plan_num_den(self.num, self.den, self.delay, ts)
        except ValidationError as exc:
            raise ValidationError(f"{self.prefix}{exc.field}", exc.expected, exc.got) from None


__all__ = [
    "DELAY_TOL",
    "Elements",
    "GAIN_TAU",
    "MAX_DELAY_SAMPLES",
    "NUM_DEN",
    "assemble",
    "element_matrix",
    "polynomial_matrix",
    "realise",
    "split_delay",
]
