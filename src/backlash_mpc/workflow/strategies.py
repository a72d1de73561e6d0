"""The strategies compared: compositions of a controller, an optional compensator and
the plant they run on (``docs/design.md``, "Strategies").

=========  ===================  ==========================================================
name       plant valve          controller
=========  ===================  ==========================================================
ideal      no backlash          standard MPC
standard   backlash             standard MPC, ``c = u``
retuned    backlash             standard MPC with a larger move weight on backlash inputs
inverse    backlash             standard MPC, then the nonlinear inverse ``c = u ± d̂``
miqp       backlash             the MIQP MPC (:mod:`backlash_mpc.control.miqp`)
hybrid     backlash             the exact hybrid MPC (:mod:`backlash_mpc.control.hybrid`)
=========  ===================  ==========================================================

A strategy is built on a :class:`~backlash_mpc.plant.plant.Plant` (model and valves) and runs
on the plant it names, :attr:`Strategy.plant`: the given one, or for ``ideal`` a new plant
whose valves have no backlash (the given plant is never changed). The controllers take the
plant's valves (``valve=``): their command limits and, as ``d̂``, their backlash.

New strategies register a builder with :func:`register_strategy`; the simulator never
needs to know about them. A builder takes ``(plant, model, settings)`` (``model``: the
controller's internal model) and its own options as keyword-only parameters (no
``**kwargs``): :func:`build_strategy` refuses any other option, naming it, and
:func:`strategy_options` tells a caller (the scenario runner) which to pass.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import as_vector
from ..control.base import Controller, MPCSettings
from ..control.compensators import BacklashInverse, CompensatedController
from ..control.hybrid import HybridMPC
from ..control.miqp import MIQPMPC
from ..control.mpc import MPC
from ..control.tuning import backlash_estimate_from, uses_stiction_rule
from ..control.valve_state import VALVE_STATES, EstimatedValveState, ValveStateEstimator
from ..errors import ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.plant import Plant
from ..plant.valves import Valve
from ..sim.results import SimulationResult
from ..sim.simulation import simulate


@dataclass
class Strategy:
    """A controller (with its compensator, if any) and the plant it runs on.

    Parameters
    ----------
    name : str
        The strategy's registered name.
    controller : Controller
        What computes the commands.
    plant : Plant
        The plant the strategy runs on (for ``ideal``, the plant without backlash).
    info : dict
        What the builder chose (move weights, ``d̂``, options), carried into the results.

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_strategy("inverse", plant)
    >>> strategy.name, strategy.valve.backlash.tolist(), strategy.info["backlash_estimate"]
    ('inverse', [0.01], [0.01])
    """

    name: str
    controller: Controller
    plant: Plant
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def valve(self) -> Valve:
        """The valves the strategy runs on (``plant.valve``)."""
        return self.plant.valve

    def run(self, steps: int, *extra: Any, **kwargs: Any) -> SimulationResult:
        """Simulate this strategy on its plant.

        Parameters
        ----------
        steps : int
            The number of samples.
        *extra
            Not accepted: the old ``run(plant, steps)`` call is refused with a message.
        **kwargs
            Passed to :func:`~backlash_mpc.simulate`: disturbances, setpoint changes,
            profiles, noise, seed, ``info``.

        Returns
        -------
        SimulationResult

        Raises
        ------
        ValidationTypeError
            ``steps`` is a plant or model (the old call form).

        Examples
        --------
        >>> from backlash_mpc import Plant, TransferMatrix, Valve
        >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
        >>> plant = Plant(model, Valve(0.01, -1, 1))
        >>> build_strategy("standard", plant).run(30).steps
        30
        """
        if isinstance(steps, (LinearModel, Plant)) or extra:  # (the old run(plant, steps))
            raise ValidationTypeError(
                "steps",
                "the number of samples (a strategy runs on its own plant, Strategy.plant: run(steps, ...))",
                type(steps).__name__,
            )
        info = {**self.info, **kwargs.pop("info", {})}
        plant = self.plant
        result = simulate(
            plant.model, plant.valve, self.controller, steps, strategy=self.name, info=info, **kwargs
        )
        if isinstance(self.controller, EstimatedValveState):  # what the estimate did, in the results
            result.info["valve_state_estimate"] = self.controller.summary()
        return result


Builder = Callable[..., Strategy]
STRATEGIES: dict[str, Builder] = {}


def register_strategy(name: str) -> Callable[[Builder], Builder]:
    """Decorator: make ``build_strategy(name, …)`` call this builder.

    A builder takes ``(plant, model, settings)`` and its own options as keyword-only
    parameters with defaults; scenario files may then set them under ``[strategies.NAME]``.

    Parameters
    ----------
    name : str
        The strategy's name (a new one, or an existing one to replace).

    Returns
    -------
    callable
        The decorator; it returns the builder unchanged.

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> @register_strategy("slow-standard")
    ... def build_slow(plant, model, settings, *, factor=10.0):
    ...     return build_standard(plant, model, settings.replace(move_weight=factor * 0.1))
    >>> sorted(strategy_options("slow-standard"))
    ['factor']
    >>> build_strategy("slow-standard", plant, factor=3.0).run(10).steps
    10
    >>> del STRATEGIES["slow-standard"]
    """

    def deco(fn: Builder) -> Builder:
        STRATEGIES[name] = fn
        return fn

    return deco


def _move_weights(settings: MPCSettings, m: int) -> np.ndarray:
    return as_vector("move_weight", settings.move_weight, m, minimum=0.0)


def _mpc(name: str, plant: Plant, model: LinearModel, settings: MPCSettings) -> Strategy:
    """A standard MPC on ``plant`` (its valves' command limits where the settings have none)."""
    ctrl = MPC(model, settings, valve=plant.valve)
    return Strategy(name, ctrl, plant, {"move_weight": _move_weights(ctrl.settings, model.n_inputs).tolist()})


@register_strategy("ideal")
def build_ideal(plant: Plant, model: LinearModel, settings: MPCSettings) -> Strategy:
    """The standard MPC on the plant with its valves' backlash and stiction removed: the
    reference of what the loop could do without a dead band. No options.

    Parameters
    ----------
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    model : LinearModel
        The controller's internal model (the plant's own, or a mismatched one).
    settings : MPCSettings
        The tuning shared by every strategy.
    Returns
    -------
    Strategy
        Its plant is a new one (``plant.without_backlash()``); ``plant`` is not changed.

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_ideal(plant, plant.model, MPCSettings())
    >>> strategy.name, strategy.run(20).steps
    ('ideal', 20)
    """
    return _mpc("ideal", plant.without_backlash(), model, settings)


@register_strategy("standard")
def build_standard(plant: Plant, model: LinearModel, settings: MPCSettings) -> Strategy:
    """The standard MPC on the plant as it is, sending ``c = u``: it does not know about
    the dead band. No options.

    Parameters
    ----------
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    model : LinearModel
        The controller's internal model (the plant's own, or a mismatched one).
    settings : MPCSettings
        The tuning shared by every strategy.
    Returns
    -------
    Strategy

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_standard(plant, plant.model, MPCSettings())
    >>> strategy.name, strategy.run(20).steps
    ('standard', 20)
    """
    return _mpc("standard", plant, model, settings)


@register_strategy("retuned")
def build_retuned(
    plant: Plant, model: LinearModel, settings: MPCSettings, *, retuned_move_weight: Any = None
) -> Strategy:
    """Standard MPC with the move weight of every backlash input set to
    ``retuned_move_weight`` (scalar, or per input; inputs without backlash keep theirs).

    Parameters
    ----------
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    model : LinearModel
        The controller's internal model (the plant's own, or a mismatched one).
    settings : MPCSettings
        The tuning shared by every strategy.
    retuned_move_weight : float or array_like, shape (m,)
        The move weight ``R`` of the backlash inputs, per (input unit)². Required: a
        scenario's runner finds it by a search over multiples of the move weight (the
        smallest that removes the limit cycle, else the lowest IAE) unless the file gives
        ``strategies.retuned_move_weight``.

    Returns
    -------
    Strategy

    Raises
    ------
    ValidationError
        No ``retuned_move_weight``, or a negative one.

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_retuned(plant, plant.model, MPCSettings(), retuned_move_weight=10.0)
    >>> strategy.name, strategy.run(20).steps
    ('retuned', 20)
    """
    if retuned_move_weight is None:
        raise ValidationError("retuned_move_weight", "a move weight for the backlash inputs", None)
    m = model.n_inputs
    base = _move_weights(settings, m)
    new = as_vector("retuned_move_weight", retuned_move_weight, m, minimum=0.0)
    weights = np.where(plant.valve.equivalent_backlash > 0, new, base)
    return _mpc("retuned", plant, model, settings.replace(move_weight=weights))


@register_strategy("inverse")
def build_inverse(
    plant: Plant, model: LinearModel, settings: MPCSettings, *, backlash_estimate: Any = None
) -> Strategy:
    """The standard MPC followed by the nonlinear backlash inverse: ``c = u + d̂`` after an
    upward move, ``u − d̂`` after a downward one, the last command held on a zero move, then
    clipped into the command limits.

    Parameters
    ----------
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    model : LinearModel
        The controller's internal model (the plant's own, or a mismatched one).
    settings : MPCSettings
        The tuning shared by every strategy.
    backlash_estimate : float or array_like, shape (m,), optional
        ``d̂`` per input, in input units; default the valves' true backlash (a stiction
        valve's backlash-equivalent ``(f_s + f_d)/2``). Inputs with ``d̂ = 0`` are treated
        as free of backlash.
    Returns
    -------
    Strategy

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_inverse(plant, plant.model, MPCSettings(), backlash_estimate=0.01)
    >>> strategy.name, strategy.run(20).steps
    ('inverse', 20)
    """
    valve = plant.valve
    d_hat = backlash_estimate_from(backlash_estimate, valve, valve.n_inputs)
    ctrl = CompensatedController(MPC(model, settings, valve=valve), BacklashInverse(d_hat, valve=valve))
    info = {
        "move_weight": _move_weights(settings, model.n_inputs).tolist(),
        "backlash_estimate": d_hat.tolist(),
    }
    return Strategy("inverse", ctrl, plant, info)


def _compensating(
    name: str, ctrl: MIQPMPC | HybridMPC, plant: Plant, settings: MPCSettings, **info: Any
) -> Strategy:
    """A strategy whose controller knows d̂: its info records the move weights, d̂ and ``info``."""
    weights = _move_weights(settings, plant.n_inputs).tolist()
    head = {"move_weight": weights, "backlash_estimate": ctrl.backlash_estimate.tolist()}
    return Strategy(name, ctrl, plant, {**head, **info})


@register_strategy("miqp")
def build_miqp(
    plant: Plant,
    model: LinearModel,
    settings: MPCSettings,
    *,
    backlash_estimate: Any = None,
    encoding: str = "auto",
    binary_horizon: int | None = None,
) -> Strategy:
    """The paper's MIQP MPC on the backlash valves: every move of a valve with ``d̂ > 0`` is
    zero or at least ``d̂``, and the compensated command ``c = u ± d̂`` stays within the
    command limits.

    Parameters
    ----------
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    model : LinearModel
        The controller's internal model (the plant's own, or a mismatched one).
    settings : MPCSettings
        The tuning shared by every strategy.
    backlash_estimate : float or array_like, shape (m,), optional
        ``d̂`` per input, in input units; default the valves' true backlash (a stiction
        valve's backlash-equivalent ``(f_s + f_d)/2``). Inputs with ``d̂ = 0`` are treated
        as free of backlash.
    encoding : {"auto", "compact", "tight", "paper"}, default "auto"
        How the dead band is written with binaries (same feasible set and optimum):
        ``"compact"`` two binaries per move, ``"tight"`` two binaries and two direction
        flags, ``"paper"`` the paper's three binaries and a direction; ``"auto"`` is
        ``"compact"`` where the input limits it needs are finite, else ``"tight"``.
    binary_horizon : int, optional
        Binaries on the first ``K`` moves only (``1 ≤ K ≤ M``); the later moves are
        ordinary continuous moves. Default all ``M`` moves.

    Returns
    -------
    Strategy

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_miqp(plant, plant.model, MPCSettings(), binary_horizon=1)
    >>> strategy.name, strategy.run(20).steps
    ('miqp', 20)
    """
    valve, d_hat = plant.valve, backlash_estimate
    ctrl = MIQPMPC(
        model,
        settings,
        valve=valve,
        backlash_estimate=d_hat,
        encoding=encoding,
        binary_horizon=binary_horizon,
    )
    return _compensating("miqp", ctrl, plant, settings, encoding=ctrl.encoding)  # ("auto" resolved)


@register_strategy("hybrid")
def build_hybrid(
    plant: Plant,
    model: LinearModel,
    settings: MPCSettings,
    *,
    backlash_estimate: Any = None,
    stiction_static_estimate: Any = None,
    stiction_dynamic_estimate: Any = None,
    move_penalty: str = "position",
    command_rate_max: Any = None,
    measured_position: bool = False,
    valve_state: str = "tracked",
    noise_hold: Any = None,
    noise_hold_std: Any = None,
    stick_slip_planning: Any = True,
    settled_tail: Any = False,
    slip_margin: Any = None,
) -> Strategy:
    """The exact hybrid MPC: the play operator with ``d̂`` in the prediction, planning the
    commands (``docs/design.md``, "The exact hybrid MPC"); on a plant with a sticky valve the
    stiction rule with ``f̂_s, f̂_d`` instead (unless only ``backlash_estimate`` is given).

    Parameters
    ----------
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    model : LinearModel
        The controller's internal model (the plant's own, or a mismatched one).
    settings : MPCSettings
        The tuning shared by every strategy.
    backlash_estimate : float or array_like, shape (m,), optional
        ``d̂`` per input, in input units; default the valves' true backlash (a stiction
        valve's backlash-equivalent ``(f_s + f_d)/2``). Inputs with ``d̂ = 0`` are treated
        as free of backlash. Given alone on a sticky plant, the play operator plans with it.
    stiction_static_estimate, stiction_dynamic_estimate : float or array_like, shape (m,), optional
        ``f̂_s ≥ f̂_d`` per input (default the valves' true bands, a backlash valve's
        ``f_s = f_d = d``); either given selects the stiction rule.
    move_penalty : {"position", "command"}, default "position"
        What the move weight ``R`` charges on the backlash valves: the valve's travel ``Δv``
        or the command's travel ``Δc`` (a reversal then costs its ``2d̂``).
    command_rate_max : float or array_like, shape (m,), optional
        A limit on ``|Δc|`` per sample, in input units; default none.
    measured_position : bool, default False
        Take ``v(k−1)`` from the valves' positioners instead of tracking it with the play
        operator and ``d̂`` (the same as ``valve_state="measured"``).
    valve_state : {"tracked", "measured", "estimated"}, default "tracked"
        Where ``v(k−1)`` comes from: the play operator with ``d̂`` ("tracked"), the
        positioners ("measured"), or an estimate of each valve's band and position from the
        commands and measured outputs, with ``d̂`` as its start (with the stiction rule: of each
        sticky valve's pair of bands and its position, with ``f̂_s, f̂_d`` as the start)
        (:class:`~backlash_mpc.control.valve_state.ValveStateEstimator`, "estimated").
    noise_hold : float, optional
        ``κ ≥ 0``: a backlash or sticky valve is not moved for what ``κ`` standard deviations
        of the measurement noise would ask
        (:class:`~backlash_mpc.control.valve_models.noise_hold.NoiseHold`); default 3 with
        ``valve_state="estimated"`` or the stiction rule (a sticky valve), else 0 (off).
    noise_hold_std : float or array_like, shape (p,), optional
        The noise's standard deviation per output for the hold; default estimated from the
        measurements.
    stick_slip_planning : bool, default True
        With the stiction rule, plan a stick-slip valve with its own horizons and move limit
        (two moves, until the plant settles, twice its slip; ``HybridMPC``); False: the
        case's horizons and a move limit of one slip.
    settled_tail : bool, default False
        With the stick-slip planning, count the offset a held stick-slip valve leaves for five
        settling times past the horizon (``HybridMPC``; better without measurement noise, not on
        the noisy ``stiction`` study).
    slip_margin : float or array_like, shape (m,), optional
        With the stiction rule, how far past ``f̂_s`` a planned slip's command goes (the
        static band's uncertainty; ``HybridMPC``). With ``strategies.identify`` the fit's
        interval gives it: its upper end less ``f̂_s``, and at least one step of the valve-state
        estimate's grid of static bands (about 5.9 % of ``f̂_s``) on a stick-slip fit.

    Returns
    -------
    Strategy

    Raises
    ------
    ValidationError
        An unknown ``valve_state``, or ``"estimated"`` given with ``measured_position=True``.

    Examples
    --------
    >>> from backlash_mpc import MPCSettings, Plant, TransferMatrix, Valve
    >>> plant = Plant(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0), Valve(0.01, -1, 1))
    >>> strategy = build_hybrid(plant, plant.model, MPCSettings(), move_penalty="command")
    >>> strategy.name, strategy.run(20).steps
    ('hybrid', 20)

    A sticky valve (``f_s = 0.02``, ``f_d = 0.01``): the stiction rule plans, with the true bands.

    >>> sticky = Plant(plant.model, Valve(0.0, -1, 1, stiction_static=0.02, stiction_dynamic=0.01))
    >>> build_hybrid(sticky, sticky.model, MPCSettings()).info["stiction_estimate"]
    {'static': [0.02], 'dynamic': [0.01]}
    """
    state = _valve_state(valve_state, measured_position)
    sticky = uses_stiction_rule(
        backlash_estimate, stiction_static_estimate, stiction_dynamic_estimate, plant.valve
    )
    ctrl = HybridMPC(
        model,
        settings,
        valve=plant.valve,
        backlash_estimate=backlash_estimate,
        stiction_static_estimate=stiction_static_estimate,
        stiction_dynamic_estimate=stiction_dynamic_estimate,
        move_penalty=move_penalty,
        command_rate_max=command_rate_max,
        measured_position=state != "tracked",
        noise_hold=(3.0 if state == "estimated" or sticky else 0.0) if noise_hold is None else noise_hold,
        noise_hold_std=noise_hold_std,
        stick_slip_planning=stick_slip_planning,
        settled_tail=settled_tail,
        slip_margin=slip_margin,
    )
    rate = None if command_rate_max is None else ctrl.command_rate_max.tolist()
    bands = ctrl.stiction_estimates
    extra = {}
    if bands is not None:
        extra["stiction_estimate"] = {"static": bands[0].tolist(), "dynamic": bands[1].tolist()}
    strategy = _compensating(
        "hybrid",
        ctrl,
        plant,
        settings,
        move_penalty=move_penalty,
        command_rate_max=rate,
        measured_position=state == "measured",
        valve_state=state,
        noise_hold=ctrl.noise_hold,
        **extra,
    )
    if state == "estimated":  # (with the stiction rule: pairs of bands around f̂_s, f̂_d)
        f_s, f_d = bands if bands is not None else (None, None)
        estimator = ValveStateEstimator(
            model,
            ctrl.backlash_estimate,
            ctrl.command_min,
            ctrl.command_max,
            stiction_static_estimate=f_s,
            stiction_dynamic_estimate=f_d,
        )
        strategy = dataclasses.replace(strategy, controller=EstimatedValveState(ctrl, estimator))
    return strategy


def _valve_state(valve_state: Any, measured_position: Any) -> str:
    """``valve_state``, with ``measured_position = True`` meaning ``"measured"``."""
    if not isinstance(valve_state, str) or valve_state not in VALVE_STATES:
        raise ValidationError("valve_state", "one of " + ", ".join(map(repr, VALVE_STATES)), valve_state)
    if measured_position is True and valve_state != "measured":
        if valve_state == "estimated":
            raise ValidationError(
                "valve_state", "'measured' or nothing with measured_position = true", valve_state
            )
        return "measured"
    return valve_state


def build_strategy(
    name: str,
    plant: Plant,
    settings: MPCSettings | None = None,
    *extra: Any,
    model: LinearModel | None = None,
    **options: Any,
) -> Strategy:
    """Build a registered strategy by name.

    Parameters
    ----------
    name : str
        ``"ideal"``, ``"standard"``, ``"retuned"``, ``"inverse"``, ``"miqp"``, …
    plant : Plant
        The plant (model and valves, with their true backlash) the strategy runs on.
    settings : MPCSettings
        The common tuning.
    *extra
        Not accepted: the old ``(name, model, valve, settings)`` call is refused with a
        message saying what to pass instead.
    model : LinearModel, optional
        The controller's internal model; default: the plant's own.
    **options
        The strategy's own options, as its builder declares them: ``retuned_move_weight``
        (:func:`build_retuned`), ``backlash_estimate`` (:func:`build_inverse`),
        ``encoding`` and ``binary_horizon`` (:func:`build_miqp`), ``move_penalty``,
        ``command_rate_max`` and ``measured_position`` (:func:`build_hybrid`).

    Returns
    -------
    Strategy
        The controller and the plant it runs on; ``run(steps, ...)`` simulates it.

    Raises
    ------
    ValidationTypeError
        ``plant`` is not a :class:`~backlash_mpc.plant.plant.Plant`, or ``model`` not a
        :class:`~backlash_mpc.LinearModel`.
    ValidationError
        An unregistered strategy name, an option the strategy does not declare (named), or
        a value its controller refuses.

    Examples
    --------
    >>> from backlash_mpc import Plant, TransferMatrix, Valve, build_strategy
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> build_strategy("miqp", Plant(model, Valve(0.01, -1, 1))).run(20).strategy
    'miqp'
    """
    if not isinstance(plant, Plant) or extra:  # (extra: the old (model, valve, settings) call)
        raise ValidationTypeError(
            "plant", "a Plant (the model and its valves: Plant(model, valve))", type(plant).__name__
        )
    if model is None:
        model = plant.model
    elif not isinstance(model, LinearModel):
        raise ValidationTypeError(
            "model", "a LinearModel (the controller's internal model)", type(model).__name__
        )
    unknown = sorted(set(options) - strategy_options(name))
    if unknown:
        raise ValidationError(
            unknown[0], f"an option of strategy {name!r}: one of {sorted(strategy_options(name))}", unknown[0]
        )
    return STRATEGIES[name](plant, model, settings or MPCSettings(), **options)


def strategy_options(name: str) -> set[str]:
    """The keyword options strategy ``name``'s builder declares (after plant, model and
    settings).

    Parameters
    ----------
    name : str
        A registered strategy.

    Returns
    -------
    set of str

    Raises
    ------
    ValidationError
        An unregistered name.

    Examples
    --------
    >>> sorted(strategy_options("miqp"))
    ['backlash_estimate', 'binary_horizon', 'encoding']
    """
    if name not in STRATEGIES:
        raise ValidationError("strategy", f"one of {sorted(STRATEGIES)}", name)
    params = parameters(STRATEGIES[name])
    return {k for k, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}


@functools.cache
def parameters(fn: Callable[..., Any]) -> Any:
    """``inspect.signature(fn).parameters``, read once per function (a study reads the
    builders' and the settings' signatures for every run).

    Parameters
    ----------
    fn : callable
        A function or class.

    Returns
    -------
    mapping
        Its parameters by name.

    Examples
    --------
    >>> parameters(MPCSettings)["control_horizon"].default
    1
    """
    return inspect.signature(fn).parameters
