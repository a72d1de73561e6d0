"""Transfer-function matrices with dead time: :class:`TransferMatrix`.

Each element is first order plus dead time (``gain``/``tau``) or a general proper rational
element (``num``/``den``), both with a dead time; :meth:`TransferMatrix.discretize` turns
the matrix into a :class:`~backlash_mpc.plant.models.LinearModel` by exact zero-order-hold
discretisation (see :mod:`backlash_mpc.plant.elements`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .._validation import FloatArray, as_int, as_matrix, as_scalar
from ..errors import ValidationError, ValidationTypeError
from .elements import GAIN_TAU, Elements, assemble, element_matrix
from .interop import import_control, valid_labels
from .models import LinearModel
from .signals import Signals, measured_names

__all__ = ["TransferMatrix"]


class TransferMatrix(Signals):
    """A ``p x m`` matrix of transfer elements with dead time, and optional disturbance
    channels (``p x nd``) of the same kinds.

    Element ``(i, j)`` (output ``i``, input ``j``) is either first order plus dead time

    .. math:: G_{ij}(s) = \\frac{K_{ij} e^{-\\theta_{ij} s}}{\\tau_{ij} s + 1}

    (``gain``/``tau``; ``tau = 0`` is a pure gain, ``gain = 0`` no coupling), or a proper
    rational element

    .. math:: G_{ij}(s) = \\frac{N_{ij}(s)}{D_{ij}(s)} e^{-\\theta_{ij} s}

    (``num``/``den``, coefficients highest power first, ``deg N ≤ deg D``): lead-lag,
    second order (under-damped too), integrating (``D(0) = 0``), ... An element with
    ``deg N = deg D`` needs a dead time (the output is measured before the command is
    computed, so a same-sample response cannot be used).

    Parameters
    ----------
    gain : array_like, shape (p, m)
        Steady-state gains ``K`` (the ``gain``/``tau`` form).
    tau : array_like, shape (p, m), or scalar
        Time constants ``tau >= 0`` in ``sample_time_unit``; a scalar applies to all elements.
    delay : array_like, shape (p, m), or scalar
        Dead times ``theta >= 0`` in ``sample_time_unit``; default 0.
    input_names, output_names : sequence of str, optional
        Signal names (letters, digits, ``_``, ``-``); default ``u1..um`` and ``y1..yp``.
    disturbance_gain, disturbance_tau, disturbance_delay : array_like, shape (p, nd), optional
        The disturbance channels in the ``gain``/``tau`` form (all three, or none).
    disturbance_names : sequence of str, optional
        Default ``d1..dnd``. Only with disturbance channels.
    sample_time_unit : str
        Unit of ``tau``, ``delay`` and later sample times, e.g. ``"min"``.
    num, den : nested sequences, shape (p, m, ·), keyword only
        The ``num``/``den`` form instead of ``gain``/``tau``.
    disturbance_num, disturbance_den : nested sequences, shape (p, nd, ·), keyword only
        The disturbance channels in the ``num``/``den`` form (with ``disturbance_delay``,
        default 0).
    measured_disturbances : sequence of str, keyword only
        Disturbance channels that are measured (the controllers feed them forward).

    Raises
    ------
    ValidationError
        A shape that does not match, a negative time constant or dead time, an improper
        element, an element with ``deg N = deg D`` and no dead time, or invalid names
        (each error names its field and element, e.g. ``tau[1][0]``).
    ValidationTypeError
        Neither ``gain`` nor ``num``/``den`` given, or a value of the wrong type.

    See Also
    --------
    LinearModel : what :meth:`discretize` returns.

    Examples
    --------
    >>> g = TransferMatrix([[12.8, -18.9]], [[16.7, 21.0]], [[1.0, 3.0]])
    >>> g.n_outputs, g.n_inputs
    (1, 2)
    >>> model = g.discretize(1.0)
    >>> model.n_states  # delay line of u2 (3 samples) + two first-order states
    6
    >>> num, den = [[[0.87 * 11.61, 0.87]]], [[[3.89 * 18.8, 3.89 + 18.8, 1.0]]]
    >>> lead_lag = TransferMatrix(num=num, den=den, delay=1.0)
    >>> lead_lag.discretize(1.0).n_states  # one delay state + two element states
    3
    """

    __slots__ = ("_u", "_w", "_sample_time_unit", "_discretized")

    def __init__(
        self,
        gain: Any = None,
        tau: Any = None,
        delay: Any = None,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        disturbance_gain: Any = None,
        disturbance_tau: Any = None,
        disturbance_delay: Any = None,
        disturbance_names: Sequence[str] | None = None,
        sample_time_unit: str = "min",
        *,
        num: Any = None,
        den: Any = None,
        disturbance_num: Any = None,
        disturbance_den: Any = None,
        measured_disturbances: Sequence[str] | None = None,
    ) -> None:
        if gain is None and num is None and den is None:
            raise ValidationTypeError("gain", "a p x m matrix (or num and den)", None)
        self._u = Elements("", gain=gain, tau=tau, num=num, den=den, delay=delay)
        p, m = self._u.shape
        self._w: Elements | None = None
        if disturbance_num is not None or disturbance_den is not None:
            self._w = Elements(
                "disturbance_",
                gain=disturbance_gain,
                tau=disturbance_tau,
                num=disturbance_num,
                den=disturbance_den,
                delay=disturbance_delay,
                rows=p,
            )
        else:
            dist = {
                "disturbance_gain": disturbance_gain,
                "disturbance_tau": disturbance_tau,
                "disturbance_delay": disturbance_delay,
            }
            given = [name for name, value in dist.items() if value is not None]
            if given and len(given) < 3:
                missing = next(name for name, value in dist.items() if value is None)
                raise ValidationError(
                    missing, f"an array because {given[0]} is given (all three or none)", None
                )
            if given and as_matrix("disturbance_gain", disturbance_gain, (p, None)).shape[1] > 0:
                self._w = Elements(
                    "disturbance_",
                    gain=disturbance_gain,
                    tau=disturbance_tau,
                    delay=disturbance_delay,
                    rows=p,
                )
        nd = 0 if self._w is None else self._w.shape[1]
        if disturbance_names is not None and nd == 0:
            raise ValidationError("disturbance_names", "None (no disturbance channels)", disturbance_names)
        self._set_names(input_names, output_names, disturbance_names, m, p, nd)
        self._measured = measured_names(measured_disturbances, self._disturbance_names)
        if not isinstance(sample_time_unit, str) or not sample_time_unit:
            raise ValidationTypeError("sample_time_unit", "a non-empty string, e.g. 'min'", sample_time_unit)
        self._sample_time_unit = sample_time_unit
        self._discretized: dict[float, LinearModel] = {}  # (the matrix is immutable)

    # -- properties ---------------------------------------------------------------------

    @property
    def form(self) -> str:
        """How the input elements are given: ``"gain/tau"`` or ``"num/den"``."""
        return self._u.form

    @property
    def disturbance_form(self) -> str | None:
        """How the disturbance elements are given, or ``None`` without disturbances."""
        return None if self._w is None else self._w.form

    @property
    def gain(self) -> FloatArray:
        """Steady-state gains, shape (p, m), read-only (``N(0)/D(0)`` in the ``num/den``
        form, ±inf for an integrating element)."""
        return self._u.gain

    @property
    def tau(self) -> FloatArray | None:
        """Time constants, shape (p, m), read-only; ``None`` in the ``num/den`` form."""
        return self._u.tau

    @property
    def delay(self) -> FloatArray:
        """Dead times, shape (p, m), read-only."""
        return self._u.delay

    @property
    def num(self) -> tuple[tuple[FloatArray, ...], ...]:
        """Numerators per element (highest power first); in the ``gain/tau`` form ``(K,)``."""
        return self._u.num

    @property
    def den(self) -> tuple[tuple[FloatArray, ...], ...]:
        """Denominators per element; in the ``gain/tau`` form ``(tau, 1)`` or ``(1,)``."""
        return self._u.den

    @property
    def disturbance_gain(self) -> FloatArray | None:
        """Disturbance steady-state gains, shape (p, nd), or ``None`` without disturbances."""
        return None if self._w is None else self._w.gain

    @property
    def disturbance_tau(self) -> FloatArray | None:
        """Disturbance time constants, shape (p, nd), or ``None`` (also in the num/den form)."""
        return None if self._w is None else self._w.tau

    @property
    def disturbance_delay(self) -> FloatArray | None:
        """Disturbance dead times, shape (p, nd), or ``None``."""
        return None if self._w is None else self._w.delay

    @property
    def disturbance_num(self) -> tuple[tuple[FloatArray, ...], ...] | None:
        """Disturbance numerators per element, or ``None``."""
        return None if self._w is None else self._w.num

    @property
    def disturbance_den(self) -> tuple[tuple[FloatArray, ...], ...] | None:
        """Disturbance denominators per element, or ``None``."""
        return None if self._w is None else self._w.den

    @property
    def sample_time_unit(self) -> str:
        """Time unit of ``tau``, ``delay`` and sample times."""
        return self._sample_time_unit

    def __repr__(self) -> str:
        return (
            f"TransferMatrix(p={self.n_outputs}, m={self.n_inputs}, nd={self.n_disturbances}, "
            f"form={self.form!r}, inputs={list(self._input_names)}, outputs={list(self._output_names)}, "
            f"unit={self._sample_time_unit!r})"
        )

    # -- discretisation ------------------------------------------------------------------

    def discretize(self, sample_time: float) -> LinearModel:
        """Exact zero-order-hold discretisation, fractional dead time included.

        Write each dead time as ``theta = N Ts + theta_f`` with whole ``N >= 0`` and
        ``0 <= theta_f < Ts`` (a remainder below ``1e-9 Ts`` counts as zero). For
        ``tau > 0`` and ``a = exp(-Ts/tau)`` a first-order element's state obeys

        .. math::

            x(k+1) = a x(k) + K (1 - e^{-(T_s-\\theta_f)/\\tau}) u(k-N)
                     + K e^{-(T_s-\\theta_f)/\\tau} (1 - e^{-\\theta_f/\\tau}) u(k-N-1)

        and adds ``x`` to its output, so ``y(k)`` equals the continuous response at
        ``t = k Ts`` exactly. A pure gain (``tau = 0``) adds ``K u(k - N - [theta_f > 0])``:
        a tap of the delay line, or direct feedthrough ``D`` when ``theta = 0``. A
        ``num/den`` element of order ``q`` has ``q`` states, discretised the same way through
        the matrix exponential of its continuous realisation
        (:mod:`backlash_mpc.plant.elements`), and a tap for its direct term.

        The realisation is compact: one delay line per input (states
        ``u_j(k-1) .. u_j(k-L_j)``, ``L_j = max ceil(theta_ij / Ts)`` over the nonzero
        elements of column ``j``) shared by the whole column, then the element states
        (column by column, rows in order), nothing for a zero element. Disturbances get
        their own delay lines and element states. State order: input delay lines, input
        element states, disturbance delay lines, disturbance element states.

        Parameters
        ----------
        sample_time : float
            ``Ts > 0`` in :attr:`sample_time_unit`.

        Returns
        -------
        LinearModel
            With state names ``u1_lag3`` (``u1(k-3)``), ``x_y2_u1`` (first-order element
            ``y2 <- u1``) and ``x_y2_u1_1``, ``x_y2_u1_2`` (a second-order one).

        Raises
        ------
        ValidationError
            ``sample_time`` not positive and finite.

        Examples
        --------
        >>> model = TransferMatrix([[2.0]], [[10.0]], [[2.5]]).discretize(1.0)
        >>> model.state_names  # u1(k-1), u1(k-2), u1(k-3) and the lag
        ('u1_lag1', 'u1_lag2', 'u1_lag3', 'x_y1_u1')
        """
        ts = as_scalar("sample_time", sample_time, minimum=0.0, strict_minimum=True)
        known = self._discretized.get(ts)
        if known is None:  # (a model is immutable: one per sample time, made once)
            known = self._discretized[ts] = self._discretize(ts)
        return known

    def _discretize(self, ts: float) -> LinearModel:
        p, m, nd = self.n_outputs, self.n_inputs, self.n_disturbances
        plan_u = self._u.plan(ts)
        plan_w = None if self._w is None else self._w.plan(ts)
        n = plan_u.n_states + (plan_w.n_states if plan_w is not None else 0)
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        C = np.zeros((p, n))
        D = np.zeros((p, m))
        names = assemble(plan_u, 0, A, B, C, D, self._input_names, self._output_names)
        B_d: FloatArray | None = None
        C_d: FloatArray | None = None
        if plan_w is not None:
            B_d = np.zeros((n, nd))
            C_d = np.zeros((p, nd))
            names += assemble(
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
            measured_disturbances=self._measured,
        )

    def to_control(self, sample_time: float) -> Any:
        """``self.discretize(sample_time).to_control()``: a discrete ``control.StateSpace``.

        Parameters
        ----------
        sample_time : float
            ``Ts > 0`` in :attr:`sample_time_unit`.

        Returns
        -------
        control.StateSpace
            Discrete time (``dt = sample_time``), with the signal names as labels.

        Raises
        ------
        ImportError
            python-control is not installed (the message says how to install it).
        """
        return self.discretize(sample_time).to_control()

    # -- python-control ---------------------------------------------------------------------

    @classmethod
    def from_control(
        cls,
        tf: Any,
        delay: Any = 0.0,
        n_disturbances: int = 0,
        *,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        disturbance_names: Sequence[str] | None = None,
        measured_disturbances: Sequence[str] | None = None,
        sample_time_unit: str = "min",
    ) -> TransferMatrix:
        """A transfer matrix from a continuous python-control ``TransferFunction`` (MIMO
        allowed) and the dead time of each element.

        Parameters
        ----------
        tf : control.TransferFunction
            Continuous time (``dt = 0``), proper elements.
        delay : array_like, shape (p, m + nd), or scalar
            Dead time of each element, in ``sample_time_unit``.
        n_disturbances : int
            The last ``n_disturbances`` inputs of ``tf`` become disturbance channels.
        input_names, output_names, disturbance_names : sequence of str, optional
            Default: the labels of ``tf`` where they are valid names.
        measured_disturbances : sequence of str, optional
            As in the constructor.
        sample_time_unit : str
            Unit of the dead times (and of ``tf``'s time constants).

        Returns
        -------
        TransferMatrix
            In the ``num``/``den`` form.

        Raises
        ------
        ValidationError
            ``tf`` is discrete-time (use :meth:`LinearModel.from_control`), or a shape is wrong.
        ValidationTypeError
            ``tf`` is not a ``control.TransferFunction``.

        Examples
        --------
        >>> import control
        >>> tf = control.tf([[[2.0], [1.0]]], [[[10.0, 1.0], [5.0, 1.0]]])
        >>> g = TransferMatrix.from_control(tf, delay=[[1.0, 0.5]], input_names=["a", "b"])
        >>> g.form, g.input_names, g.gain.tolist()
        ('num/den', ('a', 'b'), [[2.0, 1.0]])
        """
        ct = import_control("TransferMatrix.from_control")
        if not isinstance(tf, ct.TransferFunction):
            hint = " (convert a StateSpace with control.tf first)" if isinstance(tf, ct.StateSpace) else ""
            raise ValidationTypeError(
                "tf", f"a continuous control.TransferFunction{hint}", f"<{type(tf).__name__}>"
            )
        if not ct.isctime(tf, strict=True):
            raise ValidationError(
                "tf",
                "a continuous-time transfer function (dt = 0); for a discrete-time system "
                "use LinearModel.from_control",
                f"<a discrete-time system, dt = {tf.dt}>",
            )
        p, n_in = tf.noutputs, tf.ninputs
        nd = as_int("n_disturbances", n_disturbances, minimum=0, maximum=max(n_in - 1, 0))
        m = n_in - nd
        theta = element_matrix("delay", delay, (p, n_in))
        num = [
            [np.atleast_1d(np.asarray(tf.num[i][j], dtype=float)).tolist() for j in range(n_in)]
            for i in range(p)
        ]
        den = [
            [np.atleast_1d(np.asarray(tf.den[i][j], dtype=float)).tolist() for j in range(n_in)]
            for i in range(p)
        ]
        labels_in = [str(s) for s in getattr(tf, "input_labels", [])]
        labels_out = [str(s) for s in getattr(tf, "output_labels", [])]
        ok_in = valid_labels(labels_in, n_in)
        if input_names is None and ok_in is not None:
            input_names = ok_in[:m]
        if disturbance_names is None and ok_in is not None and nd:
            disturbance_names = ok_in[m:]
        if output_names is None:
            output_names = valid_labels(labels_out, p)
        kw: dict[str, Any] = {}
        if nd:
            kw = {
                "disturbance_num": [r[m:] for r in num],
                "disturbance_den": [r[m:] for r in den],
                "disturbance_delay": theta[:, m:],
                "disturbance_names": disturbance_names,
                "measured_disturbances": measured_disturbances,
            }
        return cls(
            num=[r[:m] for r in num],
            den=[r[:m] for r in den],
            delay=theta[:, :m],
            input_names=input_names,
            output_names=output_names,
            sample_time_unit=sample_time_unit,
            **kw,
        )


def replace_elements(base: TransferMatrix, changes: dict[str, Any]) -> TransferMatrix:
    """``base`` with some definitions replaced (the controller's model of a plant): an
    element form given in ``changes`` (``gain``/``tau`` or ``num``/``den``, with or without
    ``delay``) replaces the plant's elements, ``delay`` alone only its dead times; likewise
    for ``disturbance_*``; names, units and measured channels as ``changes`` say, else the
    plant's.

    Parameters
    ----------
    base : TransferMatrix
        The plant.
    changes : dict
        Constructor keywords to replace (``gain``, ``tau``, ``num``, ``den``, ``delay`` and
        their ``disturbance_`` versions, names, ``measured_disturbances``).

    Returns
    -------
    TransferMatrix
        A new transfer matrix; ``base`` is not changed.

    Raises
    ------
    ValidationError
        Dead times for disturbance channels the plant does not have, or a replacement that
        the constructor refuses.

    Examples
    --------
    >>> plant = TransferMatrix([[12.8, -18.9]], [[16.7, 21.0]], [[1.0, 3.0]])
    >>> longer = replace_elements(plant, {"delay": [[1.0, 4.0]]})  # dead times only
    >>> longer.gain.tolist(), longer.delay.tolist()
    ([[12.8, -18.9]], [[1.0, 4.0]])
    >>> first_order = replace_elements(plant, {"gain": [[15.0, -18.9]], "tau": [[16.7, 21.0]]})
    >>> first_order.gain.tolist(), first_order.delay.tolist()  # the form replaced, delay kept
    ([[15.0, -18.9]], [[1.0, 3.0]])
    """
    kw: dict[str, Any] = {
        "input_names": base.input_names,
        "output_names": base.output_names,
        "sample_time_unit": base.sample_time_unit,
    }
    for prefix, elems in (("", base._u), ("disturbance_", base._w)):
        given = {k: changes[f"{prefix}{k}"] for k in _ELEMENT_KEYS if f"{prefix}{k}" in changes}
        if elems is None and not given:
            continue
        if not ({"gain", "tau", "num", "den"} & set(given)):
            if elems is None:
                raise ValidationError(
                    f"{prefix}delay", "no dead times without disturbance elements", given.get("delay")
                )
            if elems.form == GAIN_TAU:
                given = {"gain": elems.gain, "tau": elems.tau, **given}
            else:
                given = {"num": _nested(elems.num), "den": _nested(elems.den), **given}
        given.setdefault("delay", elems.delay if elems is not None else 0.0)
        kw.update({f"{prefix}{k}": v for k, v in given.items()})
    if base.n_disturbances or any(k.startswith("disturbance_") for k in changes):
        kw["disturbance_names"] = changes.get("disturbance_names", base.disturbance_names or None)
        kw["measured_disturbances"] = changes.get("measured_disturbances", base.measured_disturbances)
    return TransferMatrix(**kw)


_ELEMENT_KEYS = {"gain", "tau", "num", "den", "delay"}


def _nested(polys: tuple[tuple[FloatArray, ...], ...]) -> list[list[list[float]]]:
    return [[list(map(float, e)) for e in row] for row in polys]
