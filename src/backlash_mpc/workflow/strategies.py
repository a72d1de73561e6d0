"""The strategies compared: compositions of a controller, an optional compensator and
the plant's valves (``docs/design.md``, "Strategies").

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

New strategies register a builder with :func:`register_strategy`; the simulator never
needs to know about them. A builder takes ``(model, valve, settings)`` and its own options as
keyword-only parameters (no ``**kwargs``): :func:`build_strategy` refuses any other option,
naming it, and :func:`strategy_options` tells a caller (the scenario runner) which to pass.
"""

from __future__ import annotations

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
from ..errors import ValidationError
from ..plant.models import LinearModel
from ..plant.valves import Valve
from ..sim.results import SimulationResult
from ..sim.simulation import simulate


@dataclass
class Strategy:
    """A controller (with its compensator, if any) and the valves it drives."""

    name: str
    controller: Controller
    valve: Valve
    info: dict[str, Any] = field(default_factory=dict)

    def run(self, plant: LinearModel, steps: int, **kwargs: Any) -> SimulationResult:
        """Simulate this strategy on ``plant`` (keyword arguments go to :func:`simulate`)."""
        info = {**self.info, **kwargs.pop("info", {})}
        return simulate(plant, self.valve, self.controller, steps, strategy=self.name, info=info, **kwargs)


Builder = Callable[..., Strategy]
STRATEGIES: dict[str, Builder] = {}


def register_strategy(name: str) -> Callable[[Builder], Builder]:
    """Decorator: make ``build_strategy(name, …)`` call this builder."""

    def deco(fn: Builder) -> Builder:
        STRATEGIES[name] = fn
        return fn

    return deco


def controller_settings(settings: MPCSettings, valve: Valve) -> MPCSettings:
    """Settings with the valves' command limits filled in where the settings have none."""
    changes: dict[str, Any] = {}
    if settings.command_min is None:
        changes["command_min"] = valve.command_min
    if settings.command_max is None:
        changes["command_max"] = valve.command_max
    return settings.replace(**changes) if changes else settings


def backlash_estimate_for(valve: Valve, backlash_estimate: Any) -> np.ndarray:
    """``d̂`` per input: the valves' true backlash (a stiction valve's backlash-equivalent
    ``(f_s + f_d)/2``, :attr:`Valve.equivalent_backlash`) unless an estimate is given."""
    if backlash_estimate is None:
        return valve.equivalent_backlash
    return as_vector("backlash_estimate", backlash_estimate, valve.n_inputs, minimum=0.0)


def _move_weights(settings: MPCSettings, m: int) -> np.ndarray:
    return as_vector("move_weight", settings.move_weight, m, minimum=0.0)


@register_strategy("ideal")
def build_ideal(model: LinearModel, valve: Valve, settings: MPCSettings) -> Strategy:
    s = controller_settings(settings, valve)
    return Strategy(
        "ideal",
        MPC(model, s),
        valve.without_backlash(),
        {"move_weight": _move_weights(s, model.n_inputs).tolist()},
    )


@register_strategy("standard")
def build_standard(model: LinearModel, valve: Valve, settings: MPCSettings) -> Strategy:
    s = controller_settings(settings, valve)
    return Strategy(
        "standard", MPC(model, s), valve, {"move_weight": _move_weights(s, model.n_inputs).tolist()}
    )


@register_strategy("retuned")
def build_retuned(
    model: LinearModel, valve: Valve, settings: MPCSettings, *, retuned_move_weight: Any = None
) -> Strategy:
    """Standard MPC with the move weight of every backlash input set to
    ``retuned_move_weight`` (scalar, or per input; inputs without backlash keep theirs)."""
    if retuned_move_weight is None:
        raise ValidationError("retuned_move_weight", "a move weight for the backlash inputs", None)
    m = model.n_inputs
    base = _move_weights(settings, m)
    new = as_vector("retuned_move_weight", retuned_move_weight, m, minimum=0.0)
    weights = np.where(valve.equivalent_backlash > 0, new, base)
    s = controller_settings(settings.replace(move_weight=weights), valve)
    return Strategy("retuned", MPC(model, s), valve, {"move_weight": weights.tolist()})


@register_strategy("inverse")
def build_inverse(
    model: LinearModel, valve: Valve, settings: MPCSettings, *, backlash_estimate: Any = None
) -> Strategy:
    s = controller_settings(settings, valve)
    d_hat = backlash_estimate_for(valve, backlash_estimate)
    ctrl = CompensatedController(MPC(model, s), BacklashInverse(d_hat, valve.command_min, valve.command_max))
    return Strategy(
        "inverse",
        ctrl,
        valve,
        {"move_weight": _move_weights(s, model.n_inputs).tolist(), "backlash_estimate": d_hat.tolist()},
    )


@register_strategy("miqp")
def build_miqp(
    model: LinearModel,
    valve: Valve,
    settings: MPCSettings,
    *,
    backlash_estimate: Any = None,
    encoding: str = "auto",
    binary_horizon: int | None = None,
) -> Strategy:
    """MIQP MPC on the backlash valves, with ``d̂`` = the true backlash unless estimated."""
    s = controller_settings(settings, valve)
    d_hat = backlash_estimate_for(valve, backlash_estimate)
    ctrl = MIQPMPC(model, s, backlash=d_hat, encoding=encoding, binary_horizon=binary_horizon)
    return Strategy(
        "miqp",
        ctrl,
        valve,
        {
            "move_weight": _move_weights(s, model.n_inputs).tolist(),
            "backlash_estimate": d_hat.tolist(),
            "encoding": ctrl.encoding,  # the one used ("auto" resolved)
        },
    )


@register_strategy("hybrid")
def build_hybrid(
    model: LinearModel,
    valve: Valve,
    settings: MPCSettings,
    *,
    backlash_estimate: Any = None,
    move_penalty: str = "position",
    command_rate_max: Any = None,
    measured_position: bool = False,
) -> Strategy:
    """The exact hybrid MPC (the play operator with ``d̂`` in the prediction), ``d̂`` = the
    true backlash unless estimated; ``measured_position`` takes ``v(k−1)`` from the valves."""
    s = controller_settings(settings, valve)
    d_hat = backlash_estimate_for(valve, backlash_estimate)
    ctrl = HybridMPC(
        model,
        s,
        backlash=d_hat,
        move_penalty=move_penalty,
        command_rate_max=command_rate_max,
        measured_position=measured_position,
    )
    return Strategy(
        "hybrid",
        ctrl,
        valve,
        {
            "move_weight": _move_weights(s, model.n_inputs).tolist(),
            "backlash_estimate": d_hat.tolist(),
            "move_penalty": move_penalty,
            "command_rate_max": None if command_rate_max is None else ctrl.command_rate_max.tolist(),
            "measured_position": measured_position,
        },
    )


def build_strategy(
    name: str, model: LinearModel, valve: Valve, settings: MPCSettings | None = None, **options: Any
) -> Strategy:
    """Build a registered strategy by name.

    Parameters
    ----------
    name : str
        ``"ideal"``, ``"standard"``, ``"retuned"``, ``"inverse"``, ``"miqp"``, …
    model : LinearModel
        The controller's internal model (usually the plant's own).
    valve : Valve
        The plant's valves (with their true backlash).
    settings : MPCSettings
        The common tuning.
    options
        Per-strategy options: ``retuned_move_weight``, ``backlash_estimate``, MIQP options.
    """
    unknown = sorted(set(options) - strategy_options(name))
    if unknown:
        raise ValidationError(
            unknown[0], f"an option of strategy {name!r}: one of {sorted(strategy_options(name))}", unknown[0]
        )
    return STRATEGIES[name](model, valve, settings or MPCSettings(), **options)


def strategy_options(name: str) -> set[str]:
    """The keyword options strategy ``name``'s builder declares (after model, valve and
    settings)."""
    if name not in STRATEGIES:
        raise ValidationError("strategy", f"one of {sorted(STRATEGIES)}", name)
    params = inspect.signature(STRATEGIES[name]).parameters
    return {k for k, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}
