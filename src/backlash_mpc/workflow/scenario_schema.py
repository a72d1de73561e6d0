"""The scenario file's keys, declared once: for each table, every key with its kind (a whole
number, a number, a value per input or per output, a choice, a flag), its checks and its
default. The loader (:func:`~.scenario.scenario_from_dict`) reads a table with
:func:`read_table` and keeps only the rules that tie keys together; the study loader takes
the per-signal keys and their defaults from here too.

Defaults are not repeated: a controller key without one of its own takes ``MPCSettings``'
(:data:`SETTING`), a strategy option its builder's (:data:`BUILDER`); the
:class:`~.scenario.Scenario` fields of the metrics keys take theirs from here.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..control.hybrid import MOVE_PENALTIES
from ..control.miqp import ENCODINGS
from ..control.mpc import MPCSettings
from ..control.solvers import BRANCH_AND_BOUND
from ..control.valve_state import VALVE_STATES
from . import compensator_strategies as _compensator_strategies  # noqa: F401  (registers them)
from .scenario_checks import ScenarioError, _integer, _keys, _number, _vector
from .strategies import STRATEGIES, parameters, strategy_options


class _Marker:
    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


REQUIRED = _Marker("REQUIRED")  # the key must be there
OPTIONAL = _Marker("OPTIONAL")  # absent: not set (the code that uses it decides)
SETTING = _Marker("SETTING")  # absent: MPCSettings' default of the same name
BUILDER = _Marker("BUILDER")  # absent: the strategy builders' default of the same name


@dataclass(frozen=True)
class Key:
    """One key of a table. ``kind``: ``"int"``, ``"number"``, ``"inputs"``/``"outputs"``
    (one number per input/output, or one for all), ``"choice"`` (a string of ``choices``),
    ``"bool"``. ``checks`` go to the validators (``minimum``, ``strict_minimum``,
    ``maximum``, ``finite``); an ``"int"``'s ``maximum`` may name a key read before it.
    ``to``: where the value goes (``"settings"``: an ``MPCSettings`` keyword, ``"solver"``:
    a ``SolverOptions`` attribute, ``"option"``: a strategy option, ``""``: the scenario).

    Parameters
    ----------
    name : str
        The key as the file spells it.
    kind : str
        ``"int"``, ``"number"``, ``"inputs"``, ``"outputs"``, ``"choice"`` or ``"bool"``.
    default : object, optional
        The value when the key is absent, or :data:`REQUIRED`, :data:`OPTIONAL` (the
        default), :data:`SETTING` or :data:`BUILDER`.
    checks : Mapping, optional
        Keywords for the validators (``minimum``, ``strict_minimum``, ``maximum``,
        ``finite``); none by default.
    choices : tuple, optional
        The strings a ``"choice"`` may hold.
    to : str, optional
        Where the value goes: ``"settings"``, ``"solver"``, ``"option"`` or ``""`` (the
        scenario; the default).

    Examples
    --------
    >>> steps = Key("steps", "int", REQUIRED, {"minimum": 1})
    >>> steps.read(50, "simulation.steps", {}, {})
    50
    >>> steps.read(0, "simulation.steps", {}, {})
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: simulation.steps: expected a whole number >= 1, got 0
    >>> Key("noise_std", "outputs", 0.0).read(0.1, "simulation.noise_std", {"outputs": 2}, {})
    array([0.1, 0.1])
    """

    name: str
    kind: str
    default: Any = OPTIONAL
    checks: Mapping[str, Any] = field(default_factory=dict)
    choices: tuple[Any, ...] = ()
    to: str = ""

    def default_value(self) -> Any:
        """The value the loader takes when the file leaves the key out.

        Returns
        -------
        object
            ``default``, or for :data:`SETTING` ``MPCSettings``' default of the same name and
            for :data:`BUILDER` the strategy builders' (:data:`REQUIRED` and
            :data:`OPTIONAL` come back as they are).
        """
        if self.default is SETTING:
            return parameters(MPCSettings)[self.name].default
        if self.default is BUILDER:
            return builder_default(self.name)
        return self.default

    def read(self, value: Any, path: str, sizes: Mapping[str, int], done: Mapping[str, Any]) -> Any:
        """Check ``value`` (given in the file at ``path``) and return it as the loader keeps it.

        Parameters
        ----------
        value : object
            The value as the file gives it.
        path : str
            The key's path in the file, for error messages.
        sizes : Mapping of str to int
            The number of ``"inputs"`` and ``"outputs"`` (for the per-signal kinds).
        done : Mapping
            The keys read before this one (an ``"int"``'s ``maximum`` may name one).

        Returns
        -------
        object
            An ``int``, a ``float``, an array of one value per signal, a ``bool`` or the chosen
            string (``false`` for a choice that has ``"none"`` reads as ``"none"``).

        Raises
        ------
        ScenarioError
            The value is not of the key's kind or fails its checks.
        """
        if self.kind == "int":
            top = self.checks.get("maximum")
            top = done[top] if isinstance(top, str) else top
            return _integer(value, path, minimum=self.checks.get("minimum"), maximum=top)
        if self.kind == "number":
            return _number(value, path, **self.checks)
        if self.kind in ("inputs", "outputs"):
            return _vector(value, path, sizes[self.kind], **self.checks)
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise ScenarioError(path, "true or false", value)
            return value
        if self.kind == "choice":
            if value is False and "none" in self.choices:  # `terminal = false`
                return "none"
            if not isinstance(value, str) or value not in self.choices:
                raise ScenarioError(path, "one of " + ", ".join(map(repr, self.choices)), value)
            return value
        raise AssertionError(self.kind)  # pragma: no cover - a schema error


def builder_default(option: str) -> Any:
    """The default the registered builders give ``option`` (the first that declares it).

    Parameters
    ----------
    option : str
        A keyword-only option of a strategy builder.

    Returns
    -------
    object
        Its default.

    Raises
    ------
    KeyError
        No registered builder declares ``option`` (an error in the schema, not in a file).

    Examples
    --------
    >>> builder_default("encoding"), builder_default("measured_position")
    ('auto', False)
    """
    for builder in STRATEGIES.values():
        param = parameters(builder).get(option)
        if param is not None and param.kind is inspect.Parameter.KEYWORD_ONLY:
            return param.default
    raise KeyError(option)  # pragma: no cover - a schema error


_NON_NEGATIVE = {"minimum": 0.0}
_POSITIVE = {"minimum": 0.0, "strict_minimum": True}

VALVES = (
    Key("backlash", "inputs", REQUIRED),
    Key("command_min", "inputs", REQUIRED),
    Key("command_max", "inputs", REQUIRED),
    Key("stiction_static", "inputs", 0.0),
    Key("stiction_dynamic", "inputs", 0.0),
    Key("initial", "inputs", 0.0),
)

#: One ``[[valves.changes]]`` table: the bands from sample ``time`` on (a band not given keeps
#: its value; see :class:`~backlash_mpc.plant.valves.ValveChange`).
VALVE_CHANGE = (
    Key("time", "int", REQUIRED, {"minimum": 0}),
    Key("backlash", "inputs", OPTIONAL, _NON_NEGATIVE),
    Key("stiction_static", "inputs", OPTIONAL, _NON_NEGATIVE),
    Key("stiction_dynamic", "inputs", OPTIONAL, _NON_NEGATIVE),
)

CONTROLLER = (
    Key("prediction_horizon", "int", REQUIRED, {"minimum": 1, "maximum": 10_000}, to="settings"),
    Key("control_horizon", "int", REQUIRED, {"minimum": 1, "maximum": "prediction_horizon"}, to="settings"),
    Key("output_weight", "outputs", SETTING, _NON_NEGATIVE, to="settings"),
    Key("setpoint", "outputs", SETTING, to="settings"),
    Key("move_weight", "inputs", SETTING, _NON_NEGATIVE, to="settings"),
    Key("irv_weight", "inputs", SETTING, _NON_NEGATIVE, to="settings"),
    Key("irv", "inputs", SETTING, to="settings"),
    Key("move_max", "inputs", OPTIONAL, _POSITIVE, to="settings"),
    Key("input_min", "inputs", to="settings"),  # default: the valves' command limits
    Key("input_max", "inputs", to="settings"),
    Key("output_min", "outputs", OPTIONAL, {"finite": False}, to="settings"),
    Key("output_max", "outputs", OPTIONAL, {"finite": False}, to="settings"),
    Key("soft_linear_penalty", "number", OPTIONAL, _NON_NEGATIVE, to="settings"),
    Key("soft_quadratic_penalty", "number", OPTIONAL, _POSITIVE, to="settings"),
    Key("terminal_weight", "number", OPTIONAL, _NON_NEGATIVE, to="settings"),
    Key("terminal", "choice", SETTING, choices=("none", "output", "state"), to="settings"),
    Key("terminal_step", "int", OPTIONAL, {"minimum": 1, "maximum": "prediction_horizon"}, to="settings"),
    Key("estimator", "choice", SETTING, choices=("bias", "kalman", "kalman_input"), to="settings"),
    Key("kalman_state_noise", "number", OPTIONAL, _NON_NEGATIVE, to="settings"),
    Key("kalman_disturbance_noise", "number", OPTIONAL, _POSITIVE, to="settings"),
    Key("kalman_measurement_noise", "number", OPTIONAL, _POSITIVE, to="settings"),
    Key("time_limit", "number", OPTIONAL, _POSITIVE, to="solver"),
    Key("rel_subopt", "number", OPTIONAL, _NON_NEGATIVE, to="solver"),
    Key("branch_and_bound", "choice", OPTIONAL, choices=BRANCH_AND_BOUND, to="solver"),
    # strategy options every strategy that declares them gets
    Key("encoding", "choice", BUILDER, choices=(*ENCODINGS, "auto"), to="option"),
    Key("move_penalty", "choice", BUILDER, choices=MOVE_PENALTIES, to="option"),
    Key("command_rate_max", "inputs", OPTIONAL, {**_POSITIVE, "finite": False}, to="option"),
    Key("measured_position", "bool", BUILDER, to="option"),
    Key("valve_state", "choice", BUILDER, choices=VALVE_STATES, to="option"),
    Key("noise_hold", "number", OPTIONAL, _NON_NEGATIVE, to="option"),
    Key("noise_hold_std", "outputs", OPTIONAL, _NON_NEGATIVE, to="option"),
)

SIMULATION = (
    Key("steps", "int", REQUIRED, {"minimum": 1, "maximum": 10_000_000}),
    Key("noise_std", "outputs", 0.0, _NON_NEGATIVE),
    Key("seed", "int", 0, {"minimum": 0, "maximum": 2**63 - 1}),
)

#: Where ``identify`` takes d̂ from: ``"none"`` (the valves' own or ``backlash_estimate``),
#: ``"position"`` (the standard loop's commands and positions), ``"outputs"`` (its commands
#: and measured outputs only).
IDENTIFY_SOURCES = ("none", "position", "outputs")

STRATEGIES_TABLE = (
    Key("retuned_move_weight", "inputs", OPTIONAL, _NON_NEGATIVE),
    Key("backlash_estimate", "inputs", OPTIONAL, _NON_NEGATIVE),
    Key("stiction_static_estimate", "inputs", OPTIONAL, _NON_NEGATIVE),
    Key("stiction_dynamic_estimate", "inputs", OPTIONAL, _NON_NEGATIVE),
    Key("identify", "choice", "none", choices=IDENTIFY_SOURCES),
)

METRICS = (
    Key("oscillation_threshold", "outputs", OPTIONAL, _NON_NEGATIVE),  # default: from the output range
    Key("cycle_window", "number", 0.75, {**_POSITIVE, "maximum": 1.0}),  # the last 3/4 of the run
    Key("reversal_deadband", "number", 1e-6, _NON_NEGATIVE),
    Key("tail_fraction", "number", 0.25, {**_POSITIVE, "maximum": 1.0}),
)

#: The options a ``[strategies.NAME]`` table may set, with their checks; an option a
#: registered builder declares that is not here is passed as the file gives it (the builder
#: checks it when the strategy is built).
STRATEGY_OPTIONS = {
    k.name: k
    for k in (
        Key("backlash_estimate", "inputs", OPTIONAL, _NON_NEGATIVE),
        Key("retuned_move_weight", "inputs", OPTIONAL, _NON_NEGATIVE),
        Key("binary_horizon", "int", OPTIONAL, {"minimum": 1, "maximum": "control_horizon"}),
        # the stiction compensators (workflow/compensator_strategies.py)
        Key("amplitude", "inputs", OPTIONAL, _NON_NEGATIVE),
        Key("width", "int", OPTIONAL, {"minimum": 1, "maximum": 1_000_000}),
        Key("period", "int", OPTIONAL, {"minimum": 2, "maximum": 1_000_000}),
        Key("stiction_static_estimate", "inputs", OPTIONAL, _NON_NEGATIVE),
        Key("stiction_dynamic_estimate", "inputs", OPTIONAL, _NON_NEGATIVE),
        Key("threshold", "inputs", OPTIONAL, _NON_NEGATIVE),
        Key("margin", "number", OPTIONAL, _NON_NEGATIVE),
        *(k for k in CONTROLLER if k.to == "option"),
    )
}

TABLES: dict[str, tuple[Key, ...]] = {
    "valves": VALVES,
    "controller": CONTROLLER,
    "simulation": SIMULATION,
    "strategies": STRATEGIES_TABLE,
    "metrics": METRICS,
}


def read_table(
    table: Mapping[str, Any],
    path: str,
    keys: tuple[Key, ...],
    sizes: Mapping[str, int],
    *,
    more: Iterable[str] = (),
    done: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Check a table's keys (unknown ones refused, required ones there; ``more`` are keys
    the caller reads itself) and read each: the result has every key given or defaulted,
    without the :data:`OPTIONAL` ones left out.

    Parameters
    ----------
    table : Mapping
        The table as the file gives it.
    path : str
        The table's path in the file (``"simulation"``), for error messages.
    keys : tuple of Key
        The keys the table may hold.
    sizes : Mapping of str to int
        The number of ``"inputs"`` and ``"outputs"``.
    more : iterable of str, optional
        Further keys the table may hold, read by the caller.
    done : Mapping, optional
        Keys read before (of other tables) that a key's checks may name.

    Returns
    -------
    dict
        The value of every key given or with a default, by name.

    Raises
    ------
    ScenarioError
        A key is unknown, a required key is missing, or a value fails its checks.

    Examples
    --------
    >>> read_table({"steps": 50}, "simulation", SIMULATION, {"outputs": 2})
    {'steps': 50, 'noise_std': array([0., 0.]), 'seed': 0}
    >>> read_table({"step": 50}, "simulation", SIMULATION, {"outputs": 2})
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: simulation.step: ... (did you mean 'steps'?)...
    """
    _keys(table, path, {k.name for k in keys} | set(more), {k.name for k in keys if k.default is REQUIRED})
    out: dict[str, Any] = {}
    context = dict(done or {})
    for k in keys:
        if k.name in table:
            value = table[k.name]
        elif k.default is OPTIONAL:
            continue
        else:
            value = k.default_value()
            if value is None:  # a builder's "not given"
                continue
        out[k.name] = context[k.name] = k.read(value, f"{path}.{k.name}", sizes, context)
    return out


def strategy_tables(
    table: Mapping[str, Any], sizes: Mapping[str, int], done: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """The ``[strategies.NAME]`` tables: options of one registered strategy each, checked
    against what its builder declares.

    Parameters
    ----------
    table : Mapping
        The ``[strategies]`` table.
    sizes : Mapping of str to int
        The number of ``"inputs"`` and ``"outputs"``.
    done : Mapping
        The controller's keys (an option's checks may name one, e.g. ``control_horizon``).

    Returns
    -------
    dict of str to dict
        The options given for each strategy that has a table, by strategy name.

    Raises
    ------
    ScenarioError
        A strategy's entry is not a table, names an option its builder does not declare,
        or gives a value that fails its checks.

    Examples
    --------
    >>> strategy_tables({"inverse": {"backlash_estimate": 0.5}}, {"inputs": 2}, {})
    {'inverse': {'backlash_estimate': array([0.5, 0.5])}}
    >>> strategy_tables({"inverse": 3}, {"inputs": 2}, {})
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: strategies.inverse: expected a table ... got 3
    """
    out: dict[str, dict[str, Any]] = {}
    for name in STRATEGIES:
        if name not in table:
            continue
        path = f"strategies.{name}"
        if not isinstance(table[name], Mapping):
            raise ScenarioError(path, f"a table of options of strategy {name!r}", table[name])
        declared = strategy_options(name)
        keys = tuple(STRATEGY_OPTIONS.get(o, Key(o, "raw")) for o in sorted(declared))
        _keys(table[name], path, declared, set())
        options: dict[str, Any] = {}
        for k in keys:
            if k.name in table[name]:
                value = table[name][k.name]
                options[k.name] = value if k.kind == "raw" else k.read(value, f"{path}.{k.name}", sizes, done)
        out[name] = options
    return out


def per_signal_keys(kind: str) -> set[str]:
    """``"section.key"`` of every key with one value per input (``kind="inputs"``) or output.

    Parameters
    ----------
    kind : str
        ``"inputs"`` or ``"outputs"``.

    Returns
    -------
    set of str
        The keys' paths.

    Examples
    --------
    >>> sorted(per_signal_keys("outputs"))[:3]
    ['controller.noise_hold_std', 'controller.output_max', 'controller.output_min']
    >>> "valves.backlash" in per_signal_keys("inputs")
    True
    """
    return {f"{section}.{k.name}" for section, keys in TABLES.items() for k in keys if k.kind == kind}


def file_default(path: str) -> Any:
    """The default of ``"section.key"`` as a file reads it.

    Parameters
    ----------
    path : str
        ``"section.key"``, e.g. ``"simulation.seed"``.

    Returns
    -------
    object
        The default; ``None`` when the key has none of its own (required, optional or
        unknown).

    Examples
    --------
    >>> file_default("simulation.seed"), file_default("controller.terminal")
    (0, 'none')
    >>> file_default("simulation.steps") is None
    True
    """
    section, _, name = path.partition(".")
    for k in TABLES.get(section, ()):
        if k.name == name and k.default not in (REQUIRED, OPTIONAL):
            return k.default_value()
    return None


__all__ = [
    "BUILDER",
    "CONTROLLER",
    "IDENTIFY_SOURCES",
    "Key",
    "METRICS",
    "OPTIONAL",
    "REQUIRED",
    "SETTING",
    "SIMULATION",
    "STRATEGIES_TABLE",
    "STRATEGY_OPTIONS",
    "TABLES",
    "VALVES",
    "VALVE_CHANGE",
    "builder_default",
    "file_default",
    "per_signal_keys",
    "read_table",
    "strategy_tables",
]
