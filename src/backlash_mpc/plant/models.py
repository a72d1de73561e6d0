"""Plant models: FOPDT transfer-function matrices and discrete state-space models.

Two classes, data flowing one way:

* :class:`TransferMatrix` -- a ``p x m`` matrix of first-order-plus-dead-time elements

  .. math:: G_{ij}(s) = \\frac{K_{ij} e^{-\\theta_{ij} s}}{\\tau_{ij} s + 1},

  with optional unmeasured disturbance channels of the same form (``p x nd``).
  :meth:`TransferMatrix.discretize` turns it into a :class:`LinearModel` by *exact*
  zero-order-hold discretisation, fractional dead time included.

* :class:`LinearModel` -- the discrete-time state-space model

  .. math::

      x(k+1) &= A x(k) + B u(k) + B_d w(k) \\\\
      y(k)   &= C x(k) + D u(k) + C_d w(k)

  with signal names, simulation, steady-state gain and python-control interoperability.

python-control is optional: it is imported only inside the functions that need it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from .._validation import FloatArray, as_int, as_matrix, as_names, as_scalar, as_vector
from ..errors import ModelError, ValidationError, ValidationTypeError

__all__ = ["LinearModel", "TransferMatrix"]

_NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")

#: Relative tolerance (in units of the sample time) under which a fractional dead time is
#: treated as zero, so that e.g. ``27 / 3`` gives exactly 9 whole samples.
_DELAY_TOL = 1e-9

#: Longest dead time, in samples, that :meth:`TransferMatrix.discretize` realises (each
#: sample of delay is one state of the input's delay line).
MAX_DELAY_SAMPLES = 10_000

_CONTROL_MISSING = "python-control is needed for this: pip install control"
_CONTINUOUS = "<a continuous-time system, dt = 0>"


def _import_control() -> Any:
    """Import python-control lazily, with an install hint when it is missing."""
    try:
        import control
    except ImportError:
        raise ImportError(_CONTROL_MISSING) from None
    return control


def _readonly(arr: FloatArray) -> FloatArray:
    """A private read-only float copy of ``arr``."""
    out = np.array(arr, dtype=float, copy=True)
    out.flags.writeable = False
    return out


def _split_delay(theta: float, sample_time: float) -> tuple[int, float]:
    """Split ``theta = N * Ts + theta_f`` with whole ``N >= 0`` and ``0 <= theta_f < Ts``.

    A remainder within ``1e-9 * Ts`` of a whole number of samples is snapped to it.
    """
    q = theta / sample_time
    n_round = round(q)
    if abs(q - n_round) <= _DELAY_TOL:
        return int(n_round), 0.0
    n = math.floor(q)
    frac = theta - n * sample_time
    return int(n), min(max(frac, 0.0), sample_time)


def _check_distinct(field: str, names: Sequence[str], others: Sequence[str], other_field: str) -> None:
    """Reject names in ``names`` that also appear in ``others``."""
    taken = set(others)
    for i, name in enumerate(names):
        if name in taken:
            raise ValidationError(f"{field}[{i}]", f"a name not already used in {other_field}", name)


def _channel_names(
    inputs: Any, outputs: Any, disturbances: Any, m: int, p: int, nd: int
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """Input, output and disturbance names (defaults u0…, y0…, d0…), validated; a
    disturbance may not share a name with an input (both can be stepped by name)."""
    u = as_names("input_names", inputs, m, "u")
    y = as_names("output_names", outputs, p, "y")
    d = as_names("disturbance_names", disturbances, nd, "d")
    _check_distinct("disturbance_names", d, u, "input_names")
    return u, y, d


# ---------------------------------------------------------------------------------------
# Transfer-function matrix
# ---------------------------------------------------------------------------------------


@dataclass
class _Element:
    """One first-order element with its own state (tau > 0, K != 0)."""

    row: int  # output index
    col: int  # driving signal index
    a: float  # pole exp(-Ts / tau)
    b_now: float  # coefficient of s(k - n)
    b_prev: float  # coefficient of s(k - n - 1); 0 when the delay is whole
    n: int  # whole samples of delay


@dataclass
class _Tap:
    """A pure-gain element (tau = 0, K != 0): K * s(k - index)."""

    row: int
    col: int
    gain: float
    index: int


@dataclass
class _Channel:
    """Compact realisation plan for one group of driving signals (inputs or disturbances)."""

    lengths: list[int]
    elements: list[_Element] = field(default_factory=list)
    taps: list[_Tap] = field(default_factory=list)

    @property
    def n_line_states(self) -> int:
        return sum(self.lengths)

    @property
    def n_states(self) -> int:
        return self.n_line_states + len(self.elements)


def _plan_channel(gain: FloatArray, tau: FloatArray, delay: FloatArray, sample_time: float) -> _Channel:
    """Work out the delay lines, element states and taps of one channel.

    For ``tau > 0`` with ``a = exp(-Ts/tau)`` and ``theta = N Ts + theta_f`` the element
    obeys (exact ZOH)::

        x(k+1) = a x(k) + K (1 - e^{-(Ts-theta_f)/tau}) s(k-N)
                        + K e^{-(Ts-theta_f)/tau} (1 - e^{-theta_f/tau}) s(k-N-1)

    and a pure gain (``tau = 0``) contributes ``K s(k - N - [theta_f > 0])``.
    """
    p, m = gain.shape
    lengths = [0] * m
    elements: list[_Element] = []
    taps: list[_Tap] = []
    for j in range(m):
        for i in range(p):
            k_ij = float(gain[i, j])
            if k_ij == 0.0:
                continue
            n, frac = _split_delay(float(delay[i, j]), sample_time)
            fractional = frac > 0.0
            needed = n + (1 if fractional else 0)
            lengths[j] = max(lengths[j], needed)
            t_ij = float(tau[i, j])
            if t_ij == 0.0:
                taps.append(_Tap(i, j, k_ij, needed))
                continue
            a = math.exp(-sample_time / t_ij)
            late = math.exp(-(sample_time - frac) / t_ij)  # e^{-(Ts - theta_f)/tau}
            b_now = k_ij * -math.expm1(-(sample_time - frac) / t_ij)
            b_prev = k_ij * late * -math.expm1(-frac / t_ij) if fractional else 0.0
            elements.append(_Element(i, j, a, b_now, b_prev, n))
    return _Channel(lengths, elements, taps)


def _assemble_channel(
    plan: _Channel,
    offset: int,
    A: FloatArray,
    B_sig: FloatArray,
    C: FloatArray,
    D_sig: FloatArray,
    signal_names: Sequence[str],
    output_names: Sequence[str],
) -> list[str]:
    """Write one channel's delay lines, elements and taps into the model matrices.

    States from ``offset``: the delay lines of every signal (``s_j(k-1) .. s_j(k-L_j)``),
    then one state per element. Returns the names of those states.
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

    for e in plan.elements:
        r = pos
        A[r, r] = e.a
        add_signal(r, e.col, e.n, e.b_now, out=False)
        add_signal(r, e.col, e.n + 1, e.b_prev, out=False)
        C[e.row, r] = 1.0
        names.append(f"x_{output_names[e.row]}_{signal_names[e.col]}")
        pos += 1
    for t in plan.taps:
        add_signal(t.row, t.col, t.index, t.gain, out=True)
    return names


class TransferMatrix:
    """A ``p x m`` matrix of first-order-plus-dead-time (FOPDT) elements.

    Element ``(i, j)`` (output ``i``, input ``j``) is

    .. math:: G_{ij}(s) = \\frac{K_{ij} e^{-\\theta_{ij} s}}{\\tau_{ij} s + 1}.

    ``tau = 0`` is a pure gain (with its dead time); ``gain = 0`` means no coupling (its
    ``tau`` and ``delay`` are ignored). Unmeasured disturbances ``w`` enter through a
    ``p x nd`` matrix of the same form.

    Parameters
    ----------
    gain : array_like, shape (p, m)
        Steady-state gains ``K``.
    tau : array_like, shape (p, m), or scalar
        Time constants ``tau >= 0`` in ``sample_time_unit``; a scalar applies to all elements.
    delay : array_like, shape (p, m), or scalar
        Dead times ``theta >= 0`` in ``sample_time_unit``; a scalar applies to all elements.
    input_names, output_names : sequence of str, optional
        Signal names (letters, digits, ``_``, ``-``); default ``u1..um`` and ``y1..yp``.
    disturbance_gain, disturbance_tau, disturbance_delay : array_like, shape (p, nd), optional
        The disturbance channels; give all three or none (``tau``/``delay`` may be scalars).
    disturbance_names : sequence of str, optional
        Default ``d1..dnd``. Only with the disturbance arrays.
    sample_time_unit : str
        Unit of ``tau``, ``delay`` and later sample times, e.g. ``"min"``.

    Examples
    --------
    >>> g = TransferMatrix([[12.8, -18.9]], [[16.7, 21.0]], [[1.0, 3.0]])
    >>> g.n_outputs, g.n_inputs
    (1, 2)
    >>> model = g.discretize(1.0)
    >>> model.n_states  # delay line of u2 (3 samples) + two first-order states
    6
    """

    __slots__ = (
        "_gain",
        "_tau",
        "_delay",
        "_dist_gain",
        "_dist_tau",
        "_dist_delay",
        "_input_names",
        "_output_names",
        "_disturbance_names",
        "_sample_time_unit",
    )

    def __init__(
        self,
        gain: Any,
        tau: Any,
        delay: Any,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        disturbance_gain: Any = None,
        disturbance_tau: Any = None,
        disturbance_delay: Any = None,
        disturbance_names: Sequence[str] | None = None,
        sample_time_unit: str = "min",
    ) -> None:
        k = as_matrix("gain", gain)
        p, m = k.shape
        if p == 0 or m == 0:
            raise ValidationError("gain", "a p x m matrix with p, m >= 1", f"<{p} x {m}>")
        self._gain = _readonly(k)
        self._tau = _readonly(_element_matrix("tau", tau, (p, m)))
        self._delay = _readonly(_element_matrix("delay", delay, (p, m)))

        dist = {
            "disturbance_gain": disturbance_gain,
            "disturbance_tau": disturbance_tau,
            "disturbance_delay": disturbance_delay,
        }
        given = [name for name, value in dist.items() if value is not None]
        self._dist_gain: FloatArray | None = None
        self._dist_tau: FloatArray | None = None
        self._dist_delay: FloatArray | None = None
        if given and len(given) < 3:
            missing = next(name for name, value in dist.items() if value is None)
            raise ValidationError(missing, f"an array because {given[0]} is given (all three or none)", None)
        nd = 0
        if given:
            kd = as_matrix("disturbance_gain", disturbance_gain, (p, None))
            nd = kd.shape[1]
            if nd > 0:
                self._dist_gain = _readonly(kd)
                self._dist_tau = _readonly(_element_matrix("disturbance_tau", disturbance_tau, (p, nd)))
                self._dist_delay = _readonly(_element_matrix("disturbance_delay", disturbance_delay, (p, nd)))
        if disturbance_names is not None and nd == 0:
            raise ValidationError("disturbance_names", "None (no disturbance channels)", disturbance_names)

        self._input_names, self._output_names, self._disturbance_names = _channel_names(
            input_names, output_names, disturbance_names, m, p, nd
        )
        if not isinstance(sample_time_unit, str) or not sample_time_unit:
            raise ValidationTypeError("sample_time_unit", "a non-empty string, e.g. 'min'", sample_time_unit)
        self._sample_time_unit = sample_time_unit

    # -- properties ---------------------------------------------------------------------

    @property
    def gain(self) -> FloatArray:
        """Gains ``K``, shape (p, m), read-only."""
        return self._gain

    @property
    def tau(self) -> FloatArray:
        """Time constants, shape (p, m), read-only."""
        return self._tau

    @property
    def delay(self) -> FloatArray:
        """Dead times, shape (p, m), read-only."""
        return self._delay

    @property
    def disturbance_gain(self) -> FloatArray | None:
        """Disturbance gains, shape (p, nd), or ``None`` without disturbances."""
        return self._dist_gain

    @property
    def disturbance_tau(self) -> FloatArray | None:
        """Disturbance time constants, shape (p, nd), or ``None``."""
        return self._dist_tau

    @property
    def disturbance_delay(self) -> FloatArray | None:
        """Disturbance dead times, shape (p, nd), or ``None``."""
        return self._dist_delay

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``m``."""
        return int(self._gain.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs ``p``."""
        return int(self._gain.shape[0])

    @property
    def n_disturbances(self) -> int:
        """Number of disturbance channels ``nd`` (0 when absent)."""
        return len(self._disturbance_names)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Input names, length m."""
        return self._input_names

    @property
    def output_names(self) -> tuple[str, ...]:
        """Output names, length p."""
        return self._output_names

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        """Disturbance names, length nd (empty without disturbances)."""
        return self._disturbance_names

    @property
    def sample_time_unit(self) -> str:
        """Time unit of ``tau``, ``delay`` and sample times."""
        return self._sample_time_unit

    def __repr__(self) -> str:
        return (
            f"TransferMatrix(p={self.n_outputs}, m={self.n_inputs}, nd={self.n_disturbances}, "
            f"inputs={list(self._input_names)}, outputs={list(self._output_names)}, "
            f"unit={self._sample_time_unit!r})"
        )

    # -- discretisation ------------------------------------------------------------------

    def discretize(self, sample_time: float) -> LinearModel:
        """Exact zero-order-hold discretisation, fractional dead time included.

        Write each dead time as ``theta = N Ts + theta_f`` with whole ``N >= 0`` and
        ``0 <= theta_f < Ts`` (a remainder below ``1e-9 Ts`` counts as zero). For
        ``tau > 0`` and ``a = exp(-Ts/tau)`` the element state obeys

        .. math::

            x(k+1) = a x(k) + K (1 - e^{-(T_s-\\theta_f)/\\tau}) u(k-N)
                     + K e^{-(T_s-\\theta_f)/\\tau} (1 - e^{-\\theta_f/\\tau}) u(k-N-1)

        and adds ``x`` to its output, so ``y(k)`` equals the continuous response at
        ``t = k Ts`` exactly. A pure gain (``tau = 0``) adds ``K u(k - N - [theta_f > 0])``:
        a tap of the delay line, or direct feedthrough ``D`` when ``theta = 0``.

        The realisation is compact: one delay line per input (states
        ``u_j(k-1) .. u_j(k-L_j)``, ``L_j = max ceil(theta_ij / Ts)`` over the nonzero
        elements of column ``j``) shared by the whole column, one state per element with
        ``tau > 0`` and ``K != 0`` (column by column, rows in order), nothing for ``K = 0``.
        Disturbances get their own delay lines and element states. State order: input
        delay lines, input element states, disturbance delay lines, disturbance element states.

        Parameters
        ----------
        sample_time : float
            ``Ts > 0`` in :attr:`sample_time_unit`.

        Returns
        -------
        LinearModel
            With ``n_states = sum_j L_j + #elements`` (inputs and disturbances) and state
            names ``u1_lag3`` (``u1(k-3)``) and ``x_y2_u1`` (element ``y2 <- u1``).
        """
        ts = as_scalar("sample_time", sample_time, minimum=0.0, strict_minimum=True)
        p, m = self.n_outputs, self.n_inputs
        nd = self.n_disturbances
        for name, delays in (("delay", self._delay), ("disturbance_delay", self._dist_delay)):
            if delays is not None and delays.size and np.max(delays) / ts > MAX_DELAY_SAMPLES:
                i, j = np.unravel_index(int(np.argmax(delays)), delays.shape)
                raise ValidationError(
                    f"{name}[{i}][{j}]",
                    f"a dead time of at most {MAX_DELAY_SAMPLES} samples "
                    f"({MAX_DELAY_SAMPLES * ts:g} at sample time {ts:g})",
                    float(delays[i, j]),
                )
        plan_u = _plan_channel(self._gain, self._tau, self._delay, ts)
        plan_w: _Channel | None = None
        if self._dist_gain is not None and self._dist_tau is not None and self._dist_delay is not None:
            plan_w = _plan_channel(self._dist_gain, self._dist_tau, self._dist_delay, ts)
        n = plan_u.n_states + (plan_w.n_states if plan_w is not None else 0)

        A = np.zeros((n, n))
        B = np.zeros((n, m))
        C = np.zeros((p, n))
        D = np.zeros((p, m))
        names = _assemble_channel(plan_u, 0, A, B, C, D, self._input_names, self._output_names)
        B_d: FloatArray | None = None
        C_d: FloatArray | None = None
        if plan_w is not None:
            B_d = np.zeros((n, nd))
            C_d = np.zeros((p, nd))
            names += _assemble_channel(
                plan_w, plan_u.n_states, A, B_d, C, C_d, self._disturbance_names, self._output_names
            )
        state_names: tuple[str, ...] | None = tuple(names)
        if len(set(names)) != len(names):  # only with contrived signal names; fall back
            state_names = None
        return LinearModel(
            A,
            B,
            C,
            ts,
            D=D,
            B_d=B_d,
            C_d=C_d,
            input_names=self._input_names,
            output_names=self._output_names,
            disturbance_names=self._disturbance_names if nd else None,
            state_names=state_names,
            time_unit=self._sample_time_unit,
        )

    def to_control(self, sample_time: float) -> Any:
        """``self.discretize(sample_time).to_control()``: a discrete ``control.StateSpace``."""
        return self.discretize(sample_time).to_control()


def _element_matrix(field: str, value: Any, shape: tuple[int, int]) -> FloatArray:
    """A ``shape`` matrix of values ``>= 0``; a scalar is broadcast to every element."""
    if value is None:
        raise ValidationTypeError(field, f"a {shape[0]} x {shape[1]} matrix of numbers >= 0", None)
    if np.ndim(value) == 0 and shape != (1, 1):
        scalar = as_scalar(field, value, minimum=0.0)
        return np.full(shape, scalar)
    return as_matrix(field, value, shape, minimum=0.0)


# ---------------------------------------------------------------------------------------
# Discrete state-space model
# ---------------------------------------------------------------------------------------


class LinearModel:
    """Discrete-time linear state-space model with unmeasured disturbances.

    .. math::

        x(k+1) &= A x(k) + B u(k) + B_d w(k) \\\\
        y(k)   &= C x(k) + D u(k) + C_d w(k)

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)
    sample_time : float
        ``Ts > 0`` in ``time_unit``.
    D : array_like, shape (p, m), optional
        Feedthrough; zeros by default.
    B_d : array_like, shape (n, nd), optional
        Disturbance input matrix. Without ``B_d`` and ``C_d`` the model has no disturbances;
        if only one of them is given the other is zero.
    C_d : array_like, shape (p, nd), optional
        Disturbance feedthrough.
    input_names, output_names, disturbance_names, state_names : sequence of str, optional
        Signal names (letters, digits, ``_``, ``-``, unique); default ``u1..``, ``y1..``,
        ``d1..``, ``x1..``. Input and disturbance names must not overlap.
    time_unit : str
        Unit of ``sample_time``, default ``"min"``.

    Attributes
    ----------
    A, B, C, D : numpy.ndarray
        Read-only float arrays.
    B_d, C_d : numpy.ndarray or None
        ``None`` when there are no disturbances.
    """

    __slots__ = (
        "_A",
        "_B",
        "_C",
        "_D",
        "_B_d",
        "_C_d",
        "_sample_time",
        "_input_names",
        "_output_names",
        "_disturbance_names",
        "_state_names",
        "_time_unit",
    )

    def __init__(
        self,
        A: Any,
        B: Any,
        C: Any,
        sample_time: float,
        D: Any = None,
        B_d: Any = None,
        C_d: Any = None,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        disturbance_names: Sequence[str] | None = None,
        state_names: Sequence[str] | None = None,
        time_unit: str = "min",
    ) -> None:
        a = as_matrix("A", A)
        n = a.shape[0]
        if a.shape[1] != n:
            raise ValidationError("A", "a square n x n matrix", f"<{a.shape[0]} x {a.shape[1]}>")
        b = as_matrix("B", B, (n, None))
        m = b.shape[1]
        if m == 0:
            raise ValidationError("B", f"{n} x m with at least one input", f"<{n} x 0>")
        c = as_matrix("C", C, (None, n))
        p = c.shape[0]
        if p == 0:
            raise ValidationError("C", f"p x {n} with at least one output", f"<0 x {n}>")
        d = np.zeros((p, m)) if D is None else as_matrix("D", D, (p, m))
        ts = as_scalar("sample_time", sample_time, minimum=0.0, strict_minimum=True)

        b_d: FloatArray | None = None
        c_d: FloatArray | None = None
        if B_d is not None:
            b_d = as_matrix("B_d", B_d, (n, None))
            nd = b_d.shape[1]
            c_d = np.zeros((p, nd)) if C_d is None else as_matrix("C_d", C_d, (p, nd))
        elif C_d is not None:
            c_d = as_matrix("C_d", C_d, (p, None))
            b_d = np.zeros((n, c_d.shape[1]))
        nd = 0 if b_d is None else b_d.shape[1]
        if nd == 0:
            b_d = c_d = None
        if disturbance_names is not None and nd == 0:
            raise ValidationError("disturbance_names", "None (no disturbance inputs)", disturbance_names)

        self._A = _readonly(a)
        self._B = _readonly(b)
        self._C = _readonly(c)
        self._D = _readonly(d)
        self._B_d = None if b_d is None else _readonly(b_d)
        self._C_d = None if c_d is None else _readonly(c_d)
        self._sample_time = ts
        self._input_names, self._output_names, self._disturbance_names = _channel_names(
            input_names, output_names, disturbance_names, m, p, nd
        )
        self._state_names = as_names("state_names", state_names, n, "x")
        if not isinstance(time_unit, str) or not time_unit:
            raise ValidationTypeError("time_unit", "a non-empty string such as 'min'", time_unit)
        self._time_unit = time_unit

    # -- properties ---------------------------------------------------------------------

    @property
    def A(self) -> FloatArray:
        """State matrix, shape (n, n)."""
        return self._A

    @property
    def B(self) -> FloatArray:
        """Input matrix, shape (n, m)."""
        return self._B

    @property
    def C(self) -> FloatArray:
        """Output matrix, shape (p, n)."""
        return self._C

    @property
    def D(self) -> FloatArray:
        """Feedthrough matrix, shape (p, m)."""
        return self._D

    @property
    def B_d(self) -> FloatArray | None:
        """Disturbance input matrix, shape (n, nd), or ``None``."""
        return self._B_d

    @property
    def C_d(self) -> FloatArray | None:
        """Disturbance feedthrough matrix, shape (p, nd), or ``None``."""
        return self._C_d

    @property
    def sample_time(self) -> float:
        """Sample time ``Ts`` in :attr:`time_unit`."""
        return self._sample_time

    @property
    def time_unit(self) -> str:
        """Unit of the sample time."""
        return self._time_unit

    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return int(self._A.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``m``."""
        return int(self._B.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs ``p``."""
        return int(self._C.shape[0])

    @property
    def n_disturbances(self) -> int:
        """Number of disturbance inputs ``nd`` (0 when absent)."""
        return 0 if self._B_d is None else int(self._B_d.shape[1])

    @property
    def input_names(self) -> tuple[str, ...]:
        """Input names, length m."""
        return self._input_names

    @property
    def output_names(self) -> tuple[str, ...]:
        """Output names, length p."""
        return self._output_names

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        """Disturbance names, length nd (empty without disturbances)."""
        return self._disturbance_names

    @property
    def state_names(self) -> tuple[str, ...]:
        """State names, length n."""
        return self._state_names

    @property
    def has_feedthrough(self) -> bool:
        """``True`` when ``D`` has a nonzero entry (``u(k)`` acts on ``y(k)``)."""
        return bool(np.any(self._D != 0.0))

    def __repr__(self) -> str:
        return (
            f"LinearModel(n={self.n_states}, m={self.n_inputs}, p={self.n_outputs}, "
            f"nd={self.n_disturbances}, sample_time={self._sample_time:g} {self._time_unit})"
        )

    # -- analysis ------------------------------------------------------------------------

    def is_stable(self) -> bool:
        """``True`` when every eigenvalue of ``A`` lies strictly inside the unit circle."""
        if self.n_states == 0:
            return True
        return bool(np.max(np.abs(scipy.linalg.eigvals(self._A))) < 1.0)

    def steady_state_gain(self) -> FloatArray:
        """Steady-state gain from ``u`` to ``y``: ``C (I - A)^{-1} B + D``, shape (p, m).

        Raises
        ------
        ModelError
            When ``A`` is not stable (no steady state to speak of).
        """
        return self._dc_gain(self._B, self._D, "steady_state_gain")

    def disturbance_steady_state_gain(self) -> FloatArray:
        """Steady-state gain from ``w`` to ``y``: ``C (I - A)^{-1} B_d + C_d``, shape (p, nd).

        Raises
        ------
        ModelError
            When the model has no disturbances or ``A`` is not stable.
        """
        if self._B_d is None or self._C_d is None:
            raise ModelError("disturbance_steady_state_gain: the model has no disturbance inputs")
        return self._dc_gain(self._B_d, self._C_d, "disturbance_steady_state_gain")

    def _dc_gain(self, b: FloatArray, d: FloatArray, what: str) -> FloatArray:
        if not self.is_stable():
            raise ModelError(f"{what}: A has an eigenvalue on or outside the unit circle, so there is none")
        if self.n_states == 0:
            return np.array(d, dtype=float)
        eye = np.eye(self.n_states)
        x_ss = scipy.linalg.solve(eye - self._A, b)
        return np.asarray(self._C @ x_ss + d, dtype=float)

    # -- simulation ----------------------------------------------------------------------

    def simulate(self, u: Any, w: Any = None, x0: Any = None) -> tuple[FloatArray, FloatArray]:
        """Simulate ``N`` samples from ``x(0) = x0``.

        .. math::

            x(k+1) = A x(k) + B u(k) + B_d w(k), \\qquad y(k) = C x(k) + D u(k) + C_d w(k)

        Parameters
        ----------
        u : array_like, shape (N, m)
            Inputs ``u(0) .. u(N-1)`` (a 1-D array when ``m = 1``).
        w : array_like, shape (N, nd), optional
            Disturbances; zero by default. Only for models with disturbances.
        x0 : array_like, shape (n,), optional
            Initial state; zero by default.

        Returns
        -------
        x : numpy.ndarray, shape (N, n)
            States ``x(0) .. x(N-1)``.
        y : numpy.ndarray, shape (N, p)
            Outputs ``y(0) .. y(N-1)``.
        """
        uu = as_matrix("u", u, (None, self.n_inputs))
        steps = uu.shape[0]
        nd = self.n_disturbances
        ww: FloatArray | None = None
        if w is not None:
            if nd == 0:
                raise ValidationError("w", "None (the model has no disturbance inputs)", "<an array>")
            ww = as_matrix("w", w, (steps, nd))
        n = self.n_states
        x_init = np.zeros(n) if x0 is None else as_vector("x0", x0, n, broadcast=False)

        drive = uu @ self._B.T
        if ww is not None and self._B_d is not None:
            drive = drive + ww @ self._B_d.T
        x = np.empty((steps, n))
        xk = x_init
        a_t = self._A.T
        for k in range(steps):
            x[k] = xk
            xk = xk @ a_t + drive[k]
        y = x @ self._C.T + uu @ self._D.T
        if ww is not None and self._C_d is not None:
            y = y + ww @ self._C_d.T
        return x, y

    def step_response(self, n_steps: int) -> FloatArray:
        """Unit-step responses of every output to every input, from rest.

        ``u_j(k) = 1`` for ``k >= 0`` and the other inputs zero.

        Parameters
        ----------
        n_steps : int
            Number of samples ``N >= 1``.

        Returns
        -------
        numpy.ndarray, shape (N, p, m)
            ``out[k, i, j]`` is ``y_i(k)`` after a unit step in ``u_j``.
        """
        steps = as_int("n_steps", n_steps, minimum=1)
        m = self.n_inputs
        out = np.empty((steps, self.n_outputs, m))
        for j in range(m):
            u = np.zeros((steps, m))
            u[:, j] = 1.0
            out[:, :, j] = self.simulate(u)[1]
        return out

    # -- python-control interop ------------------------------------------------------------

    def to_control(self) -> Any:
        """The model as a discrete ``control.StateSpace`` with ``dt = sample_time``.

        With disturbances its inputs are ``[u; w]``, i.e. ``B_ext = [B  B_d]`` and
        ``D_ext = [D  C_d]``. Signal and state names are carried over.

        Raises
        ------
        ImportError
            When python-control is not installed.
        """
        ct = _import_control()
        b = self._B
        d = self._D
        inputs = list(self._input_names)
        if self._B_d is not None and self._C_d is not None:
            b = np.hstack([b, self._B_d])
            d = np.hstack([d, self._C_d])
            inputs += list(self._disturbance_names)
        return ct.ss(
            np.array(self._A),
            np.array(b),
            np.array(self._C),
            np.array(d),
            self._sample_time,
            inputs=inputs,
            outputs=list(self._output_names),
            states=list(self._state_names),
        )

    @classmethod
    def from_control(
        cls,
        sys: Any,
        n_disturbances: int = 0,
        *,
        sample_time: float | None = None,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        disturbance_names: Sequence[str] | None = None,
        state_names: Sequence[str] | None = None,
        time_unit: str = "min",
    ) -> LinearModel:
        """Build a model from a discrete-time python-control system.

        Parameters
        ----------
        sys : control.StateSpace or control.TransferFunction
            Discrete-time (``dt > 0``, or ``dt = True`` together with ``sample_time``). A
            transfer function is converted with ``control.ss`` (MIMO without slycot:
            element by element, a non-minimal realisation).
        n_disturbances : int
            The last ``n_disturbances`` inputs of ``sys`` become the disturbances ``w``.
        sample_time : float, optional
            Needed when ``sys.dt`` is ``True`` or ``None``; must agree with a numeric ``dt``.
        input_names, output_names, disturbance_names, state_names : sequence of str, optional
            Default: the labels of ``sys`` where they are valid names, else ``u1..`` etc.
        time_unit : str
            Unit of the sample time.

        Raises
        ------
        ValidationError
            ``sys`` is continuous-time, or its sample time is unknown or inconsistent.
        ValidationTypeError
            ``sys`` is not a python-control system.
        """
        ct = _import_control()
        if isinstance(sys, ct.TransferFunction):
            sys = _tf_to_ss(ct, sys)
        if not isinstance(sys, ct.StateSpace):
            raise ValidationTypeError(
                "sys", "a control.StateSpace or control.TransferFunction", f"<{type(sys).__name__}>"
            )
        dt = sys.dt
        if dt is None or dt is True:
            if sample_time is None:
                raise ValidationError("sample_time", "a sample time > 0 because sys.dt is unspecified", dt)
            ts = as_scalar("sample_time", sample_time, minimum=0.0, strict_minimum=True)
        else:
            if isinstance(dt, bool) or float(dt) == 0.0:
                raise ValidationError("sys", "a discrete-time system (dt > 0)", _CONTINUOUS)
            ts = as_scalar("sys.dt", dt, minimum=0.0, strict_minimum=True)
            if sample_time is not None:
                given = as_scalar("sample_time", sample_time, minimum=0.0, strict_minimum=True)
                if not math.isclose(given, ts, rel_tol=1e-12):
                    raise ValidationError("sample_time", f"None or sys.dt = {ts:g}", given)

        A = np.asarray(sys.A, dtype=float)
        B = np.asarray(sys.B, dtype=float)
        C = np.asarray(sys.C, dtype=float)
        D = np.asarray(sys.D, dtype=float)
        n_in = B.shape[1]
        nd = as_int("n_disturbances", n_disturbances, minimum=0, maximum=max(n_in - 1, 0))
        m = n_in - nd
        labels_in = _valid_labels(getattr(sys, "input_labels", None), n_in)
        if input_names is None and labels_in is not None:
            input_names = labels_in[:m]
        if disturbance_names is None and labels_in is not None and nd > 0:
            disturbance_names = labels_in[m:]
        if output_names is None:
            output_names = _valid_labels(getattr(sys, "output_labels", None), C.shape[0])
        if state_names is None:
            state_names = _valid_labels(getattr(sys, "state_labels", None), A.shape[0])
        return cls(
            A,
            B[:, :m],
            C,
            ts,
            D=D[:, :m],
            B_d=B[:, m:] if nd else None,
            C_d=D[:, m:] if nd else None,
            input_names=input_names,
            output_names=output_names,
            disturbance_names=disturbance_names if nd else None,
            state_names=state_names,
            time_unit=time_unit,
        )


def _valid_labels(labels: Any, count: int) -> tuple[str, ...] | None:
    """python-control signal labels if they are usable names here, else ``None``."""
    if labels is None:
        return None
    out = tuple(str(s) for s in labels)
    if len(out) != count or len(set(out)) != count or not all(_NAME_RE.match(s) for s in out):
        return None
    return out


def _tf_to_ss(ct: Any, tf: Any) -> Any:
    """``control.ss(tf)``, falling back to an element-by-element realisation for MIMO."""
    if ct.isctime(tf, strict=True):
        raise ValidationError("sys", "a discrete-time system (dt > 0)", _CONTINUOUS)
    try:
        return ct.ss(tf)
    except NotImplementedError:  # MIMO conversion without slycot
        pass
    p, m = tf.noutputs, tf.ninputs
    blocks = [[ct.ss(tf[i, j]) for j in range(m)] for i in range(p)]
    n = sum(blk.nstates for row in blocks for blk in row)
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    C = np.zeros((p, n))
    D = np.zeros((p, m))
    pos = 0
    for i in range(p):
        for j in range(m):
            blk = blocks[i][j]
            k = blk.nstates
            A[pos : pos + k, pos : pos + k] = blk.A
            B[pos : pos + k, j] = np.asarray(blk.B).reshape(-1)
            C[i, pos : pos + k] = np.asarray(blk.C).reshape(-1)
            D[i, j] = float(np.asarray(blk.D).reshape(-1)[0])
            pos += k
    return ct.ss(A, B, C, D, tf.dt, inputs=list(tf.input_labels), outputs=list(tf.output_labels))
