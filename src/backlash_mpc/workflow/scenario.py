"""Scenario files (TOML): a plant, its valves, the controller tuning, the run and the
strategies to compare. See ``docs/scenarios.md`` for the format with a full example.

Every key is checked: unknown or misspelt keys are an error, required keys must be there,
and every error names its path in the file (``valves.backlash[1]``, ``plant.gain``).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import FloatArray
from ..control.hybrid import MOVE_PENALTIES
from ..control.miqp import ENCODINGS, largest_moves
from ..control.mpc import MPCSettings
from ..control.solvers import SolverOptions
from ..errors import BacklashMPCError, ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.transfer import TransferMatrix
from ..plant.valves import Valve
from ..sim.cycles import default_thresholds
from ..sim.simulation import Profile, StepChange
from . import files
from .scenario_checks import (
    ScenarioError,
    _integer,
    _keys,
    _number,
    _str,
    _table,
    _text,
    _vector,
)

KNOWN_STRATEGIES = ("ideal", "standard", "retuned", "inverse", "miqp", "hybrid")

_TOP = {"name", "description", "plant", "valves", "controller", "simulation", "strategies", "metrics"}
_VALVES = {"backlash", "command_min", "command_max", "initial", "stiction_static", "stiction_dynamic"}
_CONTROLLER = {
    "prediction_horizon",
    "control_horizon",
    "output_weight",
    "move_weight",
    "irv_weight",
    "irv",
    "move_max",
    "input_min",
    "input_max",
    "output_min",
    "output_max",
    "setpoint",
    "encoding",
    "move_penalty",
    "command_rate_max",
    "measured_position",
    "terminal",
    "terminal_step",
    "terminal_weight",
    "soft_linear_penalty",
    "soft_quadratic_penalty",
    "time_limit",
    "rel_subopt",
    "estimator",
    "kalman_state_noise",
    "kalman_disturbance_noise",
    "kalman_measurement_noise",
    "model",
}
_SIM = {"steps", "noise_std", "seed", "disturbance", "setpoint_change", "profile"}
_STRATEGIES = {"run", "retuned_move_weight", "backlash_estimate", "retune_grid", "identify"}
_METRICS = {"oscillation_threshold", "reversal_deadband", "tail_fraction", "cycle_window", "cycle_valves"}

#: Where ``identify`` takes d̂ from: ``"none"`` (the valves' own or ``backlash_estimate``),
#: ``"position"`` (the standard loop's commands and positions), ``"outputs"`` (its commands
#: and measured outputs only).
IDENTIFY_SOURCES = ("none", "position", "outputs")

#: Multipliers of the move weight tried by the ``retuned`` search (×1, 3, 10, … 1000).
RETUNE_GRID = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: everything needed to run and compare the strategies."""

    name: str
    description: str
    plant: TransferMatrix
    sample_time: float
    backlash: FloatArray
    command_min: FloatArray
    command_max: FloatArray
    initial: FloatArray
    settings: MPCSettings
    encoding: str
    steps: int
    noise_std: FloatArray
    seed: int
    disturbances: tuple[StepChange, ...]
    setpoint_changes: tuple[StepChange, ...]
    strategies: tuple[str, ...]
    retuned_move_weight: FloatArray | None
    backlash_estimate: FloatArray | None
    oscillation_threshold: FloatArray | float = 1e-3  # per output (the loader gives an array)
    reversal_deadband: float = 1e-6
    tail_fraction: float = 0.25
    cycle_window: float = 0.75
    cycle_valves_given: tuple[str, ...] | None = None
    retune_grid: tuple[float, ...] = RETUNE_GRID
    move_penalty: str = "position"  # the hybrid's options ([controller] keys)
    command_rate_max: FloatArray | None = None
    measured_position: bool = False
    input_units: tuple[str, ...] = ()  # per input, "" for none (labels only); () when not given
    output_units: tuple[str, ...] = ()
    source: str = ""
    data: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    profiles: tuple[Profile, ...] = ()
    setpoint_profiles: tuple[Profile, ...] = ()
    controller_plant: TransferMatrix | None = None  # [controller.model]; None: the plant
    stiction_static: FloatArray | None = None
    stiction_dynamic: FloatArray | None = None
    identify: str = "none"

    @property
    def input_names(self) -> tuple[str, ...]:
        return self.plant.input_names

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.plant.output_names

    @property
    def cycle_valves(self) -> tuple[str, ...]:
        """The valves the limit-cycle detector requires to reverse with a cycle: those named
        in ``metrics.cycle_valves``, else those with backlash or stiction, else every valve."""
        if self.cycle_valves_given:
            return self.cycle_valves_given
        names = tuple(n for n, d in zip(self.input_names, self.equivalent_backlash, strict=True) if d > 0)
        return names or self.input_names

    def thresholds(self) -> FloatArray:
        """The per-output oscillation thresholds."""
        return np.broadcast_to(np.asarray(self.oscillation_threshold, dtype=float), (len(self.output_names),))

    @property
    def time_unit(self) -> str:
        """The plant's time unit (``plant.time_unit``), for labels."""
        return self.plant.sample_time_unit

    def model(self) -> LinearModel:
        """The plant discretised at the scenario's sample time."""
        return self.plant.discretize(self.sample_time)

    def controller_model(self) -> LinearModel:
        """The model every controller predicts with: ``[controller.model]`` discretised,
        else the plant's own."""
        if self.controller_plant is None:
            return self.model()
        return self.controller_plant.discretize(self.sample_time)

    def valve(self, backlash: Any = None) -> Valve:
        """The plant's valves (with the scenario's backlash and stiction unless another
        backlash is given, which replaces both)."""
        if backlash is not None:
            return Valve(backlash, self.command_min, self.command_max, initial=self.initial)
        return Valve(
            self.backlash,
            self.command_min,
            self.command_max,
            initial=self.initial,
            stiction_static=0.0 if self.stiction_static is None else self.stiction_static,
            stiction_dynamic=0.0 if self.stiction_dynamic is None else self.stiction_dynamic,
        )

    @property
    def equivalent_backlash(self) -> FloatArray:
        """Per valve: the backlash, or a stiction valve's backlash-equivalent ``(f_s + f_d)/2``."""
        return self.valve().equivalent_backlash


# --- small checked accessors ----------------------------------------------------------------


def _valve_checked(
    backlash: FloatArray,
    cmin: FloatArray,
    cmax: FloatArray,
    prefix: str,
    backlash_field: str = "backlash",
    stiction: tuple[FloatArray, FloatArray] | None = None,
) -> Valve:
    """The valve's own rules (limits in order, backlash and stiction below half the command
    range, ``f_s ≥ f_d``, backlash or stiction), its errors renamed to the file's keys."""
    f_s, f_d = stiction if stiction is not None else (0.0, 0.0)
    try:
        return Valve(backlash, cmin, cmax, stiction_static=f_s, stiction_dynamic=f_d)
    except (ValidationError, ValidationTypeError) as exc:
        field = (
            exc.field.replace("backlash", backlash_field, 1)
            if exc.field.startswith("backlash")
            else exc.field
        )
        raise ScenarioError(f"{prefix}{field}", exc.expected, exc.got) from None


def check_strategy_list(run: Any, path: str) -> list[str]:
    """A non-empty list of known strategy names, each once."""
    if not isinstance(run, list) or not run:
        raise ScenarioError(path, "a non-empty list of strategy names", run)
    for n, name in enumerate(run):
        if name not in KNOWN_STRATEGIES:
            raise ScenarioError(f"{path}[{n}]", f"one of {', '.join(KNOWN_STRATEGIES)}", name)
    if len(set(run)) != len(run):
        raise ScenarioError(path, "each strategy once", run)
    return list(run)


def _step_changes(
    si: Mapping[str, Any], key: str, name_key: str, names: list[str], what: str, steps: int
) -> list[StepChange]:
    """``[[simulation.KEY]]`` tables of ``NAME_KEY``, ``time`` and ``value``."""
    raw = si.get(key, [])
    if not isinstance(raw, list):
        raise ScenarioError(f"simulation.{key}", f"an array of tables ([[simulation.{key}]])", raw)
    allowed = {name_key, "time", "value"}
    out = []
    for n, item in enumerate(raw):
        path = f"simulation.{key}[{n}]"
        it = _table(item, path)
        _keys(it, path, allowed | {"ramp"}, allowed)
        name = _str(it, name_key, f"{path}.")
        if name not in names:
            raise ScenarioError(f"{path}.{name_key}", f"{what} ({', '.join(names)})", name)
        t = _integer(it["time"], f"{path}.time", minimum=0)
        if t >= steps:
            raise ScenarioError(
                f"{path}.time", f"a sample index below simulation.steps ({steps}): the run ends before it", t
            )
        ramp = _integer(it.get("ramp", 0), f"{path}.ramp", minimum=0, maximum=10_000_000)
        out.append(
            StepChange(name, at_sample=t, value=_number(it["value"], f"{path}.value"), ramp_samples=ramp)
        )
    return out


# --- the loader -----------------------------------------------------------------------------


def scenario_from_dict(data: Mapping[str, Any], source: str = "", base_dir: Path | None = None) -> Scenario:
    """Validate a parsed scenario (a dict as TOML gives it) and build a :class:`Scenario`.

    Profile files are read relative to ``base_dir`` (default: the current directory) and
    kept inline in :attr:`Scenario.data`."""
    top = _table(data, "")
    _keys(top, "", _TOP, {"name", "plant", "valves", "controller", "simulation"})
    name = _text(top, "name", "")
    if not name.strip():
        raise ScenarioError("name", "a non-empty string", name)
    description = _text(top, "description", "", default="")

    # plant
    from .scenario_plant import controller_model, inline_profiles, plant_from_table, plant_units, profiles

    top = inline_profiles(dict(top), base_dir)
    plant, sample_time = plant_from_table(top["plant"], "plant")
    inputs, outputs, dist_names = plant.input_names, plant.output_names, plant.disturbance_names
    m, p = len(inputs), len(outputs)
    input_units = plant_units(top["plant"], "input_units", m)
    output_units = plant_units(top["plant"], "output_units", p)

    # valves
    va = _table(top["valves"], "valves")
    _keys(va, "valves", _VALVES, {"backlash", "command_min", "command_max"})
    cmin = _vector(va["command_min"], "valves.command_min", m)
    cmax = _vector(va["command_max"], "valves.command_max", m)
    backlash = _vector(va["backlash"], "valves.backlash", m)
    f_s = _vector(va.get("stiction_static", 0.0), "valves.stiction_static", m)
    f_d = _vector(va.get("stiction_dynamic", 0.0), "valves.stiction_dynamic", m)
    valve = _valve_checked(backlash, cmin, cmax, "valves.", stiction=(f_s, f_d))
    equivalent = valve.equivalent_backlash
    initial = _vector(va.get("initial", 0.0), "valves.initial", m)
    for j in range(m):
        if not cmin[j] <= initial[j] <= cmax[j]:
            raise ScenarioError(
                f"valves.initial[{j}]", f"a value within [{cmin[j]:g}, {cmax[j]:g}]", float(initial[j])
            )

    # controller
    co = _table(top["controller"], "controller")
    _keys(co, "controller", _CONTROLLER, {"prediction_horizon", "control_horizon"})
    ctrl_plant = controller_model(co["model"], top["plant"], plant) if "model" in co else None
    P = _integer(co["prediction_horizon"], "controller.prediction_horizon", minimum=1, maximum=10_000)
    M = _integer(co["control_horizon"], "controller.control_horizon", minimum=1, maximum=P)
    kw: dict[str, Any] = {"prediction_horizon": P, "control_horizon": M}
    per_out = {"output_weight": 1.0, "setpoint": 0.0}
    per_in = {"move_weight": 0.1, "irv_weight": 0.0, "irv": 0.0}
    for key, default in per_out.items():
        checks: dict[str, Any] = {"minimum": 0.0} if key == "output_weight" else {}
        kw[key] = _vector(co.get(key, default), f"controller.{key}", p, **checks)
    for key, default in per_in.items():
        checks = {"minimum": 0.0} if key.endswith("weight") else {}
        kw[key] = _vector(co.get(key, default), f"controller.{key}", m, **checks)
    if "move_max" in co:
        kw["move_max"] = _vector(co["move_max"], "controller.move_max", m, minimum=0.0, strict_minimum=True)
    for key in ("input_min", "input_max"):
        kw[key] = (
            _vector(co[key], f"controller.{key}", m) if key in co else (cmin if key == "input_min" else cmax)
        )
    for j in range(m):
        if not kw["input_min"][j] < kw["input_max"][j]:
            raise ScenarioError(
                f"controller.input_max[{j}]", f"a value > input_min[{j}]", float(kw["input_max"][j])
            )
    for key in ("output_min", "output_max"):
        if key in co:
            kw[key] = _vector(co[key], f"controller.{key}", p, finite=False)
    if "output_min" in kw and "output_max" in kw:
        for i in range(p):
            if not kw["output_min"][i] <= kw["output_max"][i]:
                raise ScenarioError(
                    f"controller.output_max[{i}]", f"a value >= output_min[{i}]", float(kw["output_max"][i])
                )
    for key in ("soft_linear_penalty", "soft_quadratic_penalty"):
        if key in co:
            kw[key] = _number(
                co[key], f"controller.{key}", minimum=0.0, strict_minimum=key.endswith("c_penalty")
            )
    if "terminal_weight" in co:
        kw["terminal_weight"] = _number(co["terminal_weight"], "controller.terminal_weight", minimum=0.0)
    terminal = co.get("terminal", "none")
    if terminal is False:
        terminal = "none"
    if terminal not in ("none", "output", "state"):
        raise ScenarioError("controller.terminal", "one of 'none', 'output', 'state'", terminal)
    kw["terminal"] = terminal
    if "terminal_step" in co:
        kw["terminal_step"] = _integer(co["terminal_step"], "controller.terminal_step", minimum=1, maximum=P)
    encoding = _str(co, "encoding", "controller.", default="auto")
    if encoding not in (*ENCODINGS, "auto"):
        allowed = ", ".join(map(repr, (*ENCODINGS, "auto")))
        raise ScenarioError("controller.encoding", f"one of {allowed}", encoding)
    move_penalty = _str(co, "move_penalty", "controller.", default="position")
    if move_penalty not in MOVE_PENALTIES:
        raise ScenarioError("controller.move_penalty", "'position' or 'command'", move_penalty)
    rate = None
    if "command_rate_max" in co:
        rate = _vector(
            co["command_rate_max"],
            "controller.command_rate_max",
            m,
            minimum=0.0,
            strict_minimum=True,
            finite=False,
        )
    measured = co.get("measured_position", False)
    if not isinstance(measured, bool):
        raise ScenarioError("controller.measured_position", "true or false", measured)
    estimator = _str(co, "estimator", "controller.", default="bias")
    if estimator not in ("bias", "kalman", "kalman_input"):
        raise ScenarioError("controller.estimator", "'bias', 'kalman' or 'kalman_input'", estimator)
    kw["estimator"] = estimator
    for key, strict in (
        ("kalman_state_noise", False),
        ("kalman_disturbance_noise", True),
        ("kalman_measurement_noise", True),
    ):
        if key in co:
            kw[key] = _number(co[key], f"controller.{key}", minimum=0.0, strict_minimum=strict)
    opts = SolverOptions()
    if "time_limit" in co:
        opts.time_limit = _number(co["time_limit"], "controller.time_limit", minimum=0.0, strict_minimum=True)
    if "rel_subopt" in co:
        opts.rel_subopt = _number(co["rel_subopt"], "controller.rel_subopt", minimum=0.0)
    kw["solver_options"] = opts
    kw["command_min"], kw["command_max"] = cmin, cmax
    settings = MPCSettings(**kw)

    # simulation
    si = _table(top["simulation"], "simulation")
    _keys(si, "simulation", _SIM, {"steps"})
    steps = _integer(si["steps"], "simulation.steps", minimum=1, maximum=10_000_000)
    noise = _vector(si.get("noise_std", 0.0), "simulation.noise_std", p, minimum=0.0)
    seed = _integer(si.get("seed", 0), "simulation.seed", minimum=0, maximum=2**63 - 1)
    channels = set(dist_names) | set(inputs)
    disturbances = _step_changes(
        si, "disturbance", "channel", sorted(channels), "a disturbance or input name", steps
    )
    changes = _step_changes(si, "setpoint_change", "output", list(outputs), "an output name", steps)
    dist_profiles, setpoint_profiles = profiles(si, outputs, channels)

    # strategies
    st = _table(top.get("strategies", {}), "strategies")
    _keys(st, "strategies", _STRATEGIES, set())
    run = check_strategy_list(st.get("run", list(KNOWN_STRATEGIES)), "strategies.run")
    retuned = None
    if "retuned_move_weight" in st:
        retuned = _vector(st["retuned_move_weight"], "strategies.retuned_move_weight", m, minimum=0.0)
    estimate = None
    if "backlash_estimate" in st:
        estimate = _vector(st["backlash_estimate"], "strategies.backlash_estimate", m, minimum=0.0)
        _valve_checked(estimate, cmin, cmax, "strategies.", backlash_field="backlash_estimate")
    grid: tuple[float, ...] = RETUNE_GRID
    if "retune_grid" in st:
        if not isinstance(st["retune_grid"], list) or not st["retune_grid"]:
            raise ScenarioError(
                "strategies.retune_grid", "a non-empty list of multipliers", st["retune_grid"]
            )
        g = _vector(
            st["retune_grid"],
            "strategies.retune_grid",
            len(st["retune_grid"]),
            minimum=0.0,
            strict_minimum=True,
        )
        grid = tuple(sorted(float(x) for x in g))

    identify = _str(st, "identify", "strategies.", default="none")
    if identify not in IDENTIFY_SOURCES:
        raise ScenarioError(
            "strategies.identify", f"one of {', '.join(map(repr, IDENTIFY_SOURCES))}", identify
        )
    if identify != "none" and estimate is not None:
        raise ScenarioError(
            "strategies.identify",
            "'none' when strategies.backlash_estimate is given (d-hat comes from one or the other)",
            identify,
        )

    if "miqp" in run and identify == "none":
        # a backlash valve's MIQP move is 0 or at least d̂: the move limit must allow that
        d_hat = estimate if estimate is not None else equivalent
        try:
            largest_moves(d_hat, kw.get("move_max", np.inf), kw["input_min"], kw["input_max"])
        except ValidationError as exc:
            raise ScenarioError(f"controller.{exc.field}", exc.expected, exc.got) from None

    # metrics
    me = _table(top.get("metrics", {}), "metrics")
    _keys(me, "metrics", _METRICS, set())
    if "oscillation_threshold" in me:
        osc = _vector(me["oscillation_threshold"], "metrics.oscillation_threshold", p, minimum=0.0)
    else:  # 1e-3 of each output's range where its limits give one, else 1e-3
        osc = default_thresholds(p, kw.get("output_min"), kw.get("output_max"))
    window = _number(
        me.get("cycle_window", 0.75), "metrics.cycle_window", minimum=0.0, strict_minimum=True, maximum=1.0
    )
    cycle_valves = None
    if "cycle_valves" in me:
        cv = me["cycle_valves"]
        if not isinstance(cv, list) or not cv:
            raise ScenarioError("metrics.cycle_valves", "a non-empty list of input names", cv)
        for n, name_j in enumerate(cv):
            if name_j not in inputs:
                raise ScenarioError(
                    f"metrics.cycle_valves[{n}]", f"an input name ({', '.join(inputs)})", name_j
                )
        if len(set(cv)) != len(cv):
            raise ScenarioError("metrics.cycle_valves", "each input once", cv)
        cycle_valves = tuple(cv)
    dead = _number(me.get("reversal_deadband", 1e-6), "metrics.reversal_deadband", minimum=0.0)
    tail = _number(
        me.get("tail_fraction", 0.25), "metrics.tail_fraction", minimum=0.0, strict_minimum=True, maximum=1.0
    )

    return Scenario(
        name=name,
        description=description,
        plant=plant,
        sample_time=sample_time,
        backlash=backlash,
        command_min=cmin,
        command_max=cmax,
        initial=initial,
        settings=settings,
        encoding=encoding,
        steps=steps,
        noise_std=noise,
        seed=seed,
        disturbances=tuple(disturbances),
        setpoint_changes=tuple(changes),
        strategies=tuple(run),
        retuned_move_weight=retuned,
        backlash_estimate=estimate,
        oscillation_threshold=osc,
        reversal_deadband=dead,
        tail_fraction=tail,
        cycle_window=window,
        cycle_valves_given=cycle_valves,
        retune_grid=grid,
        move_penalty=move_penalty,
        command_rate_max=rate,
        measured_position=measured,
        input_units=input_units,
        output_units=output_units,
        source=source,
        data=copy.deepcopy(dict(top)),
        profiles=dist_profiles,
        setpoint_profiles=setpoint_profiles,
        controller_plant=ctrl_plant,
        stiction_static=f_s,
        stiction_dynamic=f_d,
        identify=identify,
    )


def parse_toml(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse TOML text, turning a syntax error (or nesting too deep) into a :class:`ScenarioError`."""
    return files.parse_toml(text, source, error=ScenarioError)


def read_toml(path: Path, what: str, name: str | None = None) -> dict[str, Any]:
    """Read and parse a TOML file (a regular UTF-8 file, a byte-order mark allowed, at most
    :data:`~.files.MAX_TEXT_BYTES`); an unreadable file is a :class:`ScenarioError` on
    ``name`` (default: the path)."""
    return files.read_toml(path, name or str(path), what, error=ScenarioError)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (a path, or the name of a shipped case)."""
    p = resolve_case_path(path)
    return scenario_from_dict(read_toml(p, "scenario file", str(path)), source=str(p), base_dir=p.parent)


def loads_scenario(text: str) -> Scenario:
    """Validate a scenario given as TOML text."""
    return scenario_from_dict(parse_toml(text))


# --- shipped cases --------------------------------------------------------------------------


def case_names() -> list[str]:
    """Names of the scenario files shipped with the package."""
    root = resources.files("backlash_mpc") / "cases"
    return sorted(Path(str(f)).stem for f in root.iterdir() if str(f).endswith(".toml"))


def resolve_case_path(path: str | Path) -> Path:
    """A path to a file, or the shipped case of that name."""
    p = Path(path)
    if p.exists():
        return p
    root = Path(str(resources.files("backlash_mpc") / "cases"))
    name = p.name[:-5] if p.name.endswith(".toml") else p.name
    candidate = root / f"{name}.toml"
    if str(path) == p.name and candidate.exists():
        return candidate
    raise ScenarioError(
        str(path), f"an existing file or a shipped case ({', '.join(case_names())})", "<no such file>"
    )


__all__ = [
    "BacklashMPCError",
    "IDENTIFY_SOURCES",
    "KNOWN_STRATEGIES",
    "RETUNE_GRID",
    "Scenario",
    "ScenarioError",
    "case_names",
    "load_scenario",
    "loads_scenario",
    "parse_toml",
    "read_toml",
    "resolve_case_path",
    "scenario_from_dict",
]
