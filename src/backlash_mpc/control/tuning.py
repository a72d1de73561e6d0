"""The tuning of an MPC resolved from its settings: every field checked, broadcast to its
inputs or outputs, and the defaults filled in (input limits from the command limits and the
other way round, unbounded where ``None``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, as_int, as_matrix, as_scalar, as_vector, check_ordered
from ..errors import ModelError, ValidationError, ValidationTypeError
from ..plant.valves import Valve
from .base import MPCSettings


@dataclass(frozen=True)
class Tuning:
    """Checked weights, limits and horizons of one controller (arrays per input or output).

    Built by :func:`resolve_tuning` from :class:`~backlash_mpc.MPCSettings`, whose fields
    (and units) these are, with the defaults filled in.

    Parameters
    ----------
    P, M : int
        ``prediction_horizon`` and ``control_horizon``, in samples.
    Q, R, S, irv : ndarray
        ``output_weight`` (p,), ``move_weight``, ``irv_weight`` and ``irv`` (m,).
    input_min, input_max, command_min, command_max, move_max : ndarray, shape (m,)
        The input, command and move limits (``±inf``: none), in input units.
    output_min, output_max : ndarray, shape (p,)
        The soft output limits, in output units.
    rho1, rho2 : float
        ``soft_linear_penalty``, ``soft_quadratic_penalty``.
    Qf : ndarray, shape (n, n)
        ``terminal_weight`` over the controller's kept states.
    default_setpoint : ndarray, shape (p,)
        ``setpoint``.
    terminal : str
        ``terminal``.
    terminal_step : int
        ``terminal_step`` (``P`` when not given).

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc import MPCSettings
    >>> tuning = resolve_tuning(MPCSettings(command_min=0.0, command_max=1.0), 2, 1, 3, np.arange(3))
    >>> tuning.input_max.tolist(), tuning.move_max.tolist(), tuning.terminal_step
    ([1.0, 1.0], [inf, inf], 20)
    """

    P: int
    M: int
    Q: FloatArray
    R: FloatArray
    S: FloatArray
    irv: FloatArray
    input_min: FloatArray
    input_max: FloatArray
    command_min: FloatArray
    command_max: FloatArray
    move_max: FloatArray
    output_min: FloatArray
    output_max: FloatArray
    rho1: float
    rho2: float
    Qf: FloatArray
    default_setpoint: FloatArray
    terminal: str
    terminal_step: int


def resolve_tuning(s: MPCSettings, m: int, p: int, n_model_states: int, keep: np.ndarray) -> Tuning:
    """The tuning for ``m`` inputs and ``p`` outputs; a matrix terminal weight is given over
    the model's ``n_model_states`` states and kept on the states ``keep``.

    Parameters
    ----------
    s : MPCSettings
        The settings.
    m, p : int
        The numbers of inputs and outputs.
    n_model_states : int
        The model's states (the shape of a matrix ``terminal_weight``).
    keep : ndarray of int
        The states the controller keeps (its minimal realisation).

    Returns
    -------
    Tuning

    Raises
    ------
    ValidationError
        A field out of its range or of the wrong length (the error names the field and
        index, e.g. ``move_max[1]``), limits in the wrong order, an indefinite terminal
        weight or an unknown ``terminal``.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc import MPCSettings
    >>> resolve_tuning(MPCSettings(move_weight=[0.5, 0.1]), 2, 1, 3, np.arange(3)).R.tolist()
    [0.5, 0.1]
    >>> resolve_tuning(MPCSettings(control_horizon=30), 2, 1, 3, np.arange(3))
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: control_horizon: expected ... got 30
    """
    n = len(keep)
    P = as_int("prediction_horizon", s.prediction_horizon, minimum=1)
    M = as_int("control_horizon", s.control_horizon, minimum=1, maximum=P)
    Q = as_vector("output_weight", s.output_weight, p, minimum=0.0)
    R = as_vector("move_weight", s.move_weight, m, minimum=0.0)
    S = as_vector("irv_weight", s.irv_weight, m, minimum=0.0)
    irv = as_vector("irv", s.irv, m)
    inf = np.inf
    input_min = as_vector("input_min", -inf if s.input_min is None else s.input_min, m, finite=False)
    input_max = as_vector("input_max", inf if s.input_max is None else s.input_max, m, finite=False)
    if s.command_min is not None:
        command_min = as_vector("command_min", s.command_min, m, finite=False)
        if s.input_min is None:
            input_min = command_min.copy()
    else:
        command_min = input_min.copy()
    if s.command_max is not None:
        command_max = as_vector("command_max", s.command_max, m, finite=False)
        if s.input_max is None:
            input_max = command_max.copy()
    else:
        command_max = input_max.copy()
    check_ordered("input_min", input_min, "input_max", input_max)
    check_ordered("command_min", command_min, "command_max", command_max)
    move_max = as_vector(
        "move_max",
        inf if s.move_max is None else s.move_max,
        m,
        finite=False,
        minimum=0.0,
        strict_minimum=True,
    )
    output_min = as_vector("output_min", -inf if s.output_min is None else s.output_min, p, finite=False)
    output_max = as_vector("output_max", inf if s.output_max is None else s.output_max, p, finite=False)
    check_ordered("output_min", output_min, "output_max", output_max, strict=False)
    rho1 = as_scalar("soft_linear_penalty", s.soft_linear_penalty, minimum=0.0)
    rho2 = as_scalar("soft_quadratic_penalty", s.soft_quadratic_penalty, minimum=0.0, strict_minimum=True)
    if np.ndim(s.terminal_weight) == 0:
        qf = as_scalar("terminal_weight", s.terminal_weight, minimum=0.0)
        Qf = qf * np.eye(n)
    else:
        Qf = as_matrix("terminal_weight", s.terminal_weight, (n_model_states, n_model_states))
        Qf = Qf[np.ix_(keep, keep)]
        if np.any(np.linalg.eigvalsh((Qf + Qf.T) / 2) < -1e-12):
            raise ValidationError("terminal_weight", "a positive semidefinite matrix", "<indefinite matrix>")
        Qf = (Qf + Qf.T) / 2
    default_setpoint = as_vector("setpoint", s.setpoint, p)
    if s.terminal not in ("none", "output", "state"):
        raise ValidationError("terminal", "one of 'none', 'output', 'state'", s.terminal)
    terminal = s.terminal
    terminal_step = (
        P if s.terminal_step is None else as_int("terminal_step", s.terminal_step, minimum=1, maximum=P)
    )
    return Tuning(
        P=P,
        M=M,
        Q=Q,
        R=R,
        S=S,
        irv=irv,
        input_min=input_min,
        input_max=input_max,
        command_min=command_min,
        command_max=command_max,
        move_max=move_max,
        output_min=output_min,
        output_max=output_max,
        rho1=rho1,
        rho2=rho2,
        Qf=Qf,
        default_setpoint=default_setpoint,
        terminal=terminal,
        terminal_step=terminal_step,
    )


def with_valve_limits(settings: MPCSettings, valve: Valve | None, m: int) -> MPCSettings:
    """``settings`` with the valves' command limits filled in where the settings have none
    (``valve`` None: unchanged).

    Parameters
    ----------
    settings : MPCSettings
        The settings.
    valve : Valve or None
        The valves the controller drives.
    m : int
        The model's inputs.

    Returns
    -------
    MPCSettings

    Raises
    ------
    ValidationTypeError
        ``valve`` is not a :class:`~backlash_mpc.Valve`.
    ValidationError
        ``valve`` has not ``m`` valves.

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Valve
    >>> with_valve_limits(MPCSettings(), Valve(0.02, 0.0, 1.0), 1).command_max.tolist()
    [1.0]
    """
    if valve is None:
        return settings
    if not isinstance(valve, Valve):
        raise ValidationTypeError("valve", "a Valve", type(valve).__name__)
    if valve.n_inputs != m:
        raise ValidationError("valve", f"{m} valves (one per model input)", f"<{valve.n_inputs} valves>")
    changes: dict[str, object] = {}
    if settings.command_min is None:
        changes["command_min"] = valve.command_min
    if settings.command_max is None:
        changes["command_max"] = valve.command_max
    return settings.replace(**changes) if changes else settings


def backlash_estimate_from(backlash_estimate: object, valve: Valve | None, m: int | None) -> FloatArray:
    """``d̂`` per input: ``backlash_estimate`` where given, else the valves' true backlash (a
    stiction valve's backlash-equivalent ``(f_s + f_d)/2``, :attr:`Valve.equivalent_backlash`).

    Parameters
    ----------
    backlash_estimate : float or array_like, shape (m,), optional
        ``d̂``, in input units.
    valve : Valve or None
        The valves, where ``d̂`` is not given.
    m : int or None
        The number of inputs (``None``: as many as given).

    Returns
    -------
    ndarray, shape (m,)

    Raises
    ------
    ValidationError
        Neither ``backlash_estimate`` nor ``valve`` is given, or ``d̂`` is negative or of
        the wrong length.

    Examples
    --------
    >>> from backlash_mpc import Valve
    >>> backlash_estimate_from(None, Valve([0.02, 0.0], -1, 1), 2).tolist()
    [0.02, 0.0]
    >>> backlash_estimate_from(0.01, None, 2).tolist()
    [0.01, 0.01]
    """
    if backlash_estimate is not None:
        return as_vector("backlash_estimate", backlash_estimate, m, minimum=0.0)
    if valve is None:
        raise ValidationError(
            "backlash_estimate", "d̂ per input, or valve= to take it from the valves' backlash", None
        )
    return valve.equivalent_backlash


def uses_stiction_rule(
    backlash_estimate: object, static: object, dynamic: object, valve: Valve | None
) -> bool:
    """Whether the hybrid MPC plans with the stiction rule: stiction estimates are given, or
    the valves have stiction and no ``backlash_estimate`` is given (else the play operator).

    Parameters
    ----------
    backlash_estimate, static, dynamic : object
        ``backlash_estimate``, ``stiction_static_estimate`` and ``stiction_dynamic_estimate``
        as given (``None``: not given).
    valve : Valve or None
        The valves.

    Returns
    -------
    bool

    Examples
    --------
    >>> from backlash_mpc import Valve
    >>> sticky = Valve(0.0, -1, 1, stiction_static=0.02, stiction_dynamic=0.01)
    >>> uses_stiction_rule(None, None, None, sticky), uses_stiction_rule([0.015], None, None, sticky)
    (True, False)
    """
    if static is not None or dynamic is not None:
        return True
    return backlash_estimate is None and valve is not None and bool(valve.has_stiction.any())


SETTLED = 0.02  # the settling band: within 2 % of the final value (the textbook settling time)
STICTION_MOVES = 2  # the fewest moves a stick-slip valve plans (out and back)
#: How many settling times past the horizon a stick-slip valve's held offset is counted for.
SETTLED_TAIL = 5


def settling_samples(model: Any, inputs: Any, band: float = SETTLED, limit: int = 5000) -> int | None:
    """The samples until every output's step response to each of ``inputs`` stays within
    ``band`` of its final value (its settling time, dead time included).

    Parameters
    ----------
    model : LinearModel
        The discrete-time model.
    inputs : sequence of int
        The inputs stepped.
    band : float, default 0.02
        The settling band, relative to each response's final value.
    limit : int, default 5000
        The longest response looked at.

    Returns
    -------
    int or None
        The settling time in samples (0 without inputs or gains); None where the model has
        no steady state (an integrator) or does not settle within ``limit``.

    Examples
    --------
    >>> from backlash_mpc import TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[3.0]]).discretize(1.0)  # τ = 10, dead time 3
    >>> settling_samples(model, [0])  # 3 + about 3.9 τ
    43
    """
    cols = [int(j) for j in inputs]
    if not cols:
        return 0
    try:
        final = model.steady_state_gain()[:, cols]
    except ModelError:
        return None
    response = model.step_response(limit)[:, :, cols]  # (limit, p, len(cols)), the step at 0
    outside = np.any(np.abs(response - final) > band * np.abs(final), axis=(1, 2))
    if outside[-1]:
        return None
    return int(np.flatnonzero(outside)[-1]) + 1 if outside.any() else 0


def stiction_horizons(
    model: Any, f_s: FloatArray, f_d: FloatArray, control: Any, prediction: Any
) -> dict[str, int]:
    """The horizons the stiction hybrid plans over, where they differ from the case's: with a
    stick-slip valve (``f̂_s > f̂_d``) at least :data:`STICTION_MOVES` moves (a position nearer
    than the smallest slip takes two: out and back), and a prediction horizon that lasts until
    the outputs settle after a step of a stick-slip valve (its position is held after its last
    move, and where it rests is counted until the plant has settled there).

    Parameters
    ----------
    model : LinearModel
        The controller's model.
    f_s, f_d : ndarray, shape (m,)
        The bands.
    control, prediction : int
        The control and prediction horizons asked for.

    Returns
    -------
    dict
        ``control_horizon`` and ``prediction_horizon`` where raised (empty: as asked).

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc import TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[3.0]]).discretize(1.0)
    >>> stiction_horizons(model, np.array([0.05]), np.array([0.02]), 1, 20)
    {'prediction_horizon': 43, 'control_horizon': 2}
    >>> stiction_horizons(model, np.array([0.05]), np.array([0.05]), 1, 20)  # backlash: as asked
    {}
    """
    if not isinstance(control, int) or not isinstance(prediction, int) or not np.any(f_s > f_d):
        return {}
    out: dict[str, int] = {}
    settle = _sticky_settling(model, f_s, f_d)
    P = prediction if settle is None else max(prediction, settle)
    if P > prediction:
        out["prediction_horizon"] = P
    if control < STICTION_MOVES <= P:
        out["control_horizon"] = STICTION_MOVES
    return out


def settled_tail(model: Any, f_s: FloatArray, f_d: FloatArray) -> int:
    """Samples past the prediction horizon that the stiction hybrid counts its last predicted
    output error for, with a stick-slip valve (``f̂_s > f̂_d``): :data:`SETTLED_TAIL` settling
    times (:func:`settling_samples`). The horizon lasts until the plant settles, so its last
    sample is the offset the held positions leave; a stick-slip valve holds it until it is
    moved again, which costs at least one slip (out and back, two) and their transient. A
    horizon that ends at settling counts the offset for a sample or so and keeps it for
    ever; the tail counts it for as long as the plant takes to settle five times over (a
    much longer count made the plans pulse more on Wood–Berry). 0 without a stick-slip valve
    or where the plant does not settle (an integrator).

    Parameters
    ----------
    model : LinearModel
        The controller's model.
    f_s, f_d : ndarray, shape (m,)
        The bands.

    Returns
    -------
    int
        The tail's samples.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc import TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[3.0]]).discretize(1.0)
    >>> fs = np.array([0.05])
    >>> settled_tail(model, fs, np.array([0.02])), settled_tail(model, fs, fs)  # stick-slip, backlash
    (215, 0)
    """
    settle = _sticky_settling(model, f_s, f_d)
    return 0 if settle is None else SETTLED_TAIL * settle


def _sticky_settling(model: Any, f_s: FloatArray, f_d: FloatArray) -> int | None:
    """:func:`settling_samples` after a step of the stick-slip valves (``f̂_s > f̂_d``); None
    without one or where the plant does not settle."""
    sticky = np.flatnonzero(f_s > f_d)
    return settling_samples(model, sticky) if sticky.size else None


def stiction_estimates_from(
    static: object, dynamic: object, valve: Valve | None, m: int | None
) -> tuple[FloatArray, FloatArray]:
    """``f̂_s, f̂_d`` per input: the estimates where given, else the valves' true bands (a
    backlash valve's ``f_s = f_d = d``: the stiction rule with equal bands is the play operator).

    Parameters
    ----------
    static, dynamic : float or array_like, shape (m,), optional
        ``f̂_s`` and ``f̂_d``, in input units.
    valve : Valve or None
        The valves, for what is not given.
    m : int or None
        The number of inputs (``None``: as many as given).

    Returns
    -------
    f_s, f_d : ndarray, shape (m,)

    Raises
    ------
    ValidationError
        A band not given without ``valve``, negative or of the wrong length (the error names
        ``stiction_static_estimate`` or ``stiction_dynamic_estimate``).

    Examples
    --------
    >>> from backlash_mpc import Valve
    >>> valve = Valve([0.02, 0.0], -1, 1, stiction_static=[0.0, 0.05], stiction_dynamic=[0.0, 0.01])
    >>> [b.tolist() for b in stiction_estimates_from(None, None, valve, 2)]
    [[0.02, 0.05], [0.02, 0.01]]
    >>> [b.tolist() for b in stiction_estimates_from([0.0, 0.04], None, valve, 2)]
    [[0.0, 0.04], [0.02, 0.01]]
    """
    out = []
    for field, given, true in (
        ("stiction_static_estimate", static, "stiction_static"),
        ("stiction_dynamic_estimate", dynamic, "stiction_dynamic"),
    ):
        if given is not None:
            out.append(as_vector(field, given, m, minimum=0.0))
        elif valve is None:
            raise ValidationError(field, "a band per input, or valve= to take it from the valves", None)
        else:
            out.append(np.where(valve.has_stiction, getattr(valve, true), valve.backlash))
    return out[0], out[1]


def refuse_backlash_keyword(overrides: dict[str, object]) -> None:
    """``backlash=`` given to a controller: the word means a valve's true half-width.

    Parameters
    ----------
    overrides : dict
        The keyword options a controller was given.

    Raises
    ------
    ValidationError
        ``backlash`` is one of them (the message says to use ``backlash_estimate=`` or
        ``valve=``).

    Examples
    --------
    >>> refuse_backlash_keyword({"backlash_estimate": 0.02})
    >>> refuse_backlash_keyword({"backlash": 0.02})
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: backlash: expected no such controller option: ...
    """
    if "backlash" in overrides:
        raise ValidationError(
            "backlash",
            "no such controller option: a controller's d̂ is backlash_estimate=, and the true "
            "backlash belongs to the valve (pass valve= to take d̂ and the command limits from it)",
            overrides["backlash"],
        )


def require_command_limits(d_hat: FloatArray, command_min: FloatArray, command_max: FloatArray) -> None:
    """Finite command limits on every input with ``d̂ > 0``: the controller keeps the
    compensated command ``c = u ± d̂`` within them, which is how it sees the saturation.

    Parameters
    ----------
    d_hat : ndarray, shape (m,)
        ``d̂`` per input.
    command_min, command_max : ndarray, shape (m,)
        The command limits.

    Raises
    ------
    ValidationError
        A limit of an input with ``d̂ > 0`` is infinite (the error names it, e.g.
        ``command_max[0]``).

    Examples
    --------
    >>> import numpy as np
    >>> require_command_limits(np.array([0.02, 0.0]), np.array([-1.0, -np.inf]), np.array([1.0, np.inf]))
    >>> require_command_limits(np.array([0.02]), np.array([-1.0]), np.array([np.inf]))
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: command_max[0]: expected a finite command limit ...
    """
    for jj in np.flatnonzero(d_hat > 0):
        j = int(jj)
        for name, value in (("command_min", command_min[j]), ("command_max", command_max[j])):
            if not np.isfinite(value):
                raise ValidationError(
                    f"{name}[{j}]",
                    f"a finite command limit for backlash input {j} (d̂ = {d_hat[j]:g}): the "
                    "controller keeps its compensated command c = u ± d̂ within the valve's "
                    "command limits, so without them it would plan commands the valve clips; "
                    "pass valve= (its limits) or command_min/command_max (or input limits)",
                    float(value),
                )


__all__ = [
    "SETTLED",
    "SETTLED_TAIL",
    "STICTION_MOVES",
    "Tuning",
    "backlash_estimate_from",
    "refuse_backlash_keyword",
    "require_command_limits",
    "resolve_tuning",
    "settled_tail",
    "settling_samples",
    "stiction_horizons",
    "stiction_estimates_from",
    "uses_stiction_rule",
    "with_valve_limits",
]
