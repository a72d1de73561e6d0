"""The types every controller shares: its settings, what one step is given and what it
returns, and the protocol the simulator (and the live loop) drive a controller through."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from .._validation import FloatArray
from .solvers import SolverOptions


@dataclass(slots=True)
class Measurement:
    """What a controller is given at sample ``k``.

    Made once per step on the hot path: a plain slotted record, its arrays taken as given
    (the controller validates them).

    Attributes
    ----------
    outputs : array_like, shape (p,)
        The measured outputs ``y(k)`` (NaN where a reading is bad: the step then holds).
    positions : array_like, shape (m,), optional
        The valves' measured positions ``v(k−1)`` where a positioner reports them; used by
        controllers whose ``uses_position`` is true (the others declare that they do not).
    measured_disturbances : array_like, shape (nm,), optional
        The model's measured disturbance channels, in the order of
        ``model.measured_disturbances``; required when the model has any.
    """

    outputs: Any
    positions: Any = None
    measured_disturbances: Any = None


def outputs_of(measurement: Measurement | Any) -> Any:
    """The measured outputs of a :class:`Measurement`, or the argument itself (the outputs
    given alone)."""
    return measurement.outputs if type(measurement) is Measurement else measurement


@dataclass(slots=True)
class StepResult:
    """What one controller step decided.

    Made once per step on the hot path, so it is a plain slotted record (a frozen
    dataclass costs three times as much to build); its arrays are read-only.

    Attributes
    ----------
    command : ndarray, shape (m,)
        Sent to the valves; always finite and within the command limits.
    intended : ndarray, shape (m,)
        ``u(k)``, the intended valve positions (drives the internal model).
    moves : ndarray, shape (M, m)
        The planned moves ``Δu(k) … Δu(k+M−1)`` (zeros when the step held).
    status : str
        ``"optimal"``, ``"feasible"`` (time limit, best point not proven optimal),
        ``"infeasible"``, ``"time_limit"``, ``"failed"`` or ``"bad_measurement"``.
    success : bool
        True when the solution was applied; False when the step held its last command.
    objective : float
        The cost ``J`` of the applied plan (NaN when the step held).
    solve_time : float
        Seconds of wall time inside the solver call.
    message : str
        Human-readable account, saying what was held and why on failure.
    nodes : int
        Branch-and-bound nodes explored (0 for a plain QP).
    iterations : int
        Active-set iterations.
    """

    command: FloatArray
    intended: FloatArray
    moves: FloatArray
    status: str
    success: bool
    objective: float
    solve_time: float
    message: str = ""
    nodes: int = 0
    iterations: int = 0


@dataclass(frozen=True)
class MPCSettings:
    """Tuning of a standard (or MIQP) MPC; every field a plain keyword.

    Scalars broadcast over inputs or outputs. ``None`` limits mean unbounded (input
    limits default to the command limits when those are given). Units are the model's:
    "input units" are those of the valve commands and positions, "output units" those of
    the outputs, and horizons count samples of the model's sample time. The fields are
    checked when a controller is built from them (errors name the field and index, e.g.
    ``move_max[1]``); the objective is the one of ``docs/design.md`` ("The standard MPC").

    Parameters
    ----------
    prediction_horizon : int, default 20
        ``P``, in samples.
    control_horizon : int, default 1
        ``M ≤ P``, in samples; the intended positions are held after it.
    output_weight : float or array_like, shape (p,), default 1.0
        ``Q``, the diagonal weight of each output's squared tracking error, per (output
        unit)² and sample.
    move_weight : float or array_like, shape (m,), default 0.1
        ``R``, the move suppression: the weight of each input's squared move ``Δu``, per
        (input unit)².
    irv_weight : float or array_like, shape (m,), default 0.0
        ``S``, the weight of each input's squared distance from its ideal resting value.
    irv : float or array_like, shape (m,), default 0.0
        The ideal resting values ``u_irv``, in input units.
    input_min, input_max : float or array_like, shape (m,), optional
        Hard limits on the intended positions ``u``, in input units; default the command
        limits where those are known, else unbounded.
    move_max : float or array_like, shape (m,), optional
        Hard limit on ``|Δu|`` per sample, in input units; default unbounded.
    command_min, command_max : float or array_like, shape (m,), optional
        The valves' command limits, in input units; default the valves' (when the
        controller is given ``valve=``), else the input limits. The backlash-aware
        controllers keep the compensated command ``c = u ± d̂`` within them.
    output_min, output_max : float or array_like, shape (p,), optional
        Soft output limits, in output units (``-inf``/``inf`` for none on one output);
        default none.
    soft_linear_penalty : float, default 1e3
        ``ρ₁``, the cost per output unit of violation of a soft limit.
    soft_quadratic_penalty : float, default 1e4
        ``ρ₂``, the cost per (output unit)² of violation.
    terminal_weight : float or array_like, shape (n, n), default 0.0
        ``Q_f`` on the predicted final state's distance from the steady state at the
        setpoint: a scalar (times the identity) or a matrix over the model's states.
    setpoint : float or array_like, shape (p,), default 0.0
        The setpoint of each output, in output units, where a step does not give one.
    terminal : {"none", "output", "state"}, default "none"
        ``"output"``: the predicted outputs end at steady state on the setpoint;
        ``"state"``: the predicted state at sample ``terminal_step`` equals the steady state
        (the MIQP paper's stability condition). A step that the condition makes infeasible
        holds and says so.
    terminal_step : int, optional
        ``N ≤ P`` for ``terminal = "state"``, in samples; default ``P``.
    estimator : {"bias", "kalman", "kalman_input"}, default "bias"
        ``"bias"``: the DMC output bias (the model run open loop, ``y − C x̂`` held over the
        horizon). ``"kalman"``: a steady-state Kalman filter with an integrating
        disturbance on each output (offset-free). ``"kalman_input"``: the same with an
        integrating disturbance on each input, for integrating plants.
    kalman_state_noise : float, default 1e-4
        The Kalman filters' process-noise covariance on the model's states (times the
        identity), in (state unit)².
    kalman_disturbance_noise : float, default 1e-2
        Their covariance of the integrating disturbances' random walk.
    kalman_measurement_noise : float, default 1e-2
        Their measurement-noise covariance, in (output unit)².
    solver : str, default "daqp"
        The name of a registered solver adapter (``backlash_mpc.control.solvers.SOLVERS``);
        the package registers DAQP.
    solver_options : SolverOptions
        Time and iteration limits and the accepted suboptimality of each solve.
    memory_limit : float, default 4 GiB
        The most memory, in bytes, the controller's prediction and QP matrices may take; a
        larger problem is refused when the controller is built, before allocating.

    See Also
    --------
    backlash_mpc.MPC, backlash_mpc.MIQPMPC, backlash_mpc.HybridMPC : what takes them.

    Examples
    --------
    >>> settings = MPCSettings(prediction_horizon=30, control_horizon=2, move_weight=[0.5, 0.1])
    >>> settings.move_max is None, settings.estimator
    (True, 'bias')
    >>> settings.replace(move_max=0.1).move_max
    0.1
    """

    prediction_horizon: int = 20
    control_horizon: int = 1
    output_weight: Any = 1.0  # Q diagonal, per output
    move_weight: Any = 0.1  # R diagonal, per input
    irv_weight: Any = 0.0  # S diagonal, per input
    irv: Any = 0.0  # ideal resting values, per input
    input_min: Any = None
    input_max: Any = None
    move_max: Any = None
    command_min: Any = None  # valve command limits; default: input limits
    command_max: Any = None
    output_min: Any = None  # soft limits, per output (use -inf/inf for none)
    output_max: Any = None
    soft_linear_penalty: float = 1e3  # ρ₁
    soft_quadratic_penalty: float = 1e4  # ρ₂
    terminal_weight: Any = 0.0  # Q_f: scalar (× I) or n × n over the model's states
    setpoint: Any = 0.0  # default setpoint, per output
    terminal: str = "none"  # "none", "output" (steady state at setpoint) or "state" (x̂(k+N) = x_ss)
    terminal_step: int | None = None  # N for terminal = "state"; default P
    # estimator: "bias" (DMC: d = y − C x̂ of the open-loop model, held over the horizon) or
    # "kalman" (steady-state Kalman filter on the model with an integrating disturbance on
    # each output: offset-free; the covariances are these scalars times identities) or
    # "kalman_input" (the same filter with an integrating disturbance on each input: for
    # integrating plants; see control/estimators.py)
    estimator: str = "bias"
    kalman_state_noise: float = 1e-4  # process noise on the model's states
    kalman_disturbance_noise: float = 1e-2  # on the output disturbances (their random walk)
    kalman_measurement_noise: float = 1e-2  # on the measurements
    solver: str = "daqp"
    solver_options: SolverOptions = field(default_factory=SolverOptions)
    # largest memory, in bytes, the controller's prediction and QP matrices may need; a
    # larger problem (e.g. a horizon of 100,000) is refused at construction, before allocating
    memory_limit: float = 4 * 2**30

    def replace(self, **changes: Any) -> MPCSettings:
        """A copy with some fields changed.

        Parameters
        ----------
        **changes
            Fields and their new values.

        Returns
        -------
        MPCSettings
            A new settings object; this one is not changed.
        """
        return replace(self, **changes)


@dataclass(frozen=True)
class ExtraVariables:
    """Decision variables a controller adds after the moves and slacks (the MIQP's binaries,
    the hybrid's commands). ``hessian`` is their block of the cost's Hessian, ``linear`` the
    constant part of their linear term; ``kind`` per variable (INEQUALITY: continuous
    within ``[lower, upper]``, BINARY).

    ``residuals`` are further cost terms ``Σ w (L z + Mθ θ)²`` over the full variable vector
    ``z`` (moves, slacks, extras: ``L`` is r × n_variables) and the parameters θ (``Mθ`` is
    r × nθ, over the layout of ``MPC._parameter_layout``): the hybrid's command moves
    ``c₀ − c(k−1)`` with ``c(k−1)`` in θ. They add to the Hessian, to the θ-dependent linear
    term and to the cost's constant, as the MPC's own tracking and move terms do."""

    hessian: FloatArray  # (n, n)
    linear: FloatArray  # (n,)
    lower: FloatArray  # (n,)
    upper: FloatArray  # (n,)
    kind: np.ndarray  # (n,) int8
    residuals: tuple[tuple[FloatArray, FloatArray, FloatArray], ...] = ()  # (L, Mθ, w)

    @property
    def n(self) -> int:
        return len(self.linear)

    @classmethod
    def none(cls) -> ExtraVariables:
        z = np.zeros(0)
        return cls(np.zeros((0, 0)), z, z, z, np.zeros(0, dtype=np.int8))


@dataclass(frozen=True)
class ExtraRows:
    """Constraint rows a controller adds over the full variable vector,
    ``lower ≤ A z ≤ upper`` (bounds that change per step are set by the controller's
    ``_extra_bounds_affine`` hook)."""

    A: FloatArray  # (rows, n_variables)
    lower: FloatArray
    upper: FloatArray
    kind: np.ndarray  # int8

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @classmethod
    def none(cls, n_variables: int) -> ExtraRows:
        z = np.zeros(0)
        return cls(np.zeros((0, n_variables)), z, z, np.zeros(0, dtype=np.int8))


class Controller(Protocol):
    """What the simulator (and the live loop) needs from a controller: one step protocol.

    ``step(measurement, setpoint)`` takes a :class:`Measurement` (or the outputs alone, an
    array of shape (p,)); ``uses_position`` says whether the controller reads the valves'
    positions from it (a controller that does not declares so here).
    """

    n_inputs: int
    n_outputs: int

    @property
    def uses_position(self) -> bool: ...

    def reset(self, u0: Any = None, command0: Any = None) -> None: ...

    def step(self, measurement: Any, setpoint: Any = None) -> StepResult: ...


__all__ = [
    "Controller",
    "ExtraRows",
    "ExtraVariables",
    "MPCSettings",
    "Measurement",
    "StepResult",
    "outputs_of",
]
