"""Scenario files (TOML): a plant, its valves, the controller tuning, the run and the
strategies to compare. See ``docs/scenarios.md`` for the format with a full example.

Every key is checked: unknown or misspelt keys are an error, required keys must be there,
and every error names its path in the file (``valves.backlash[1]``, ``plant.gain``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import FloatArray
from ..control.miqp import largest_moves
from ..control.mpc import MPCSettings
from ..control.solvers import SolverOptions
from ..errors import BacklashMPCError, ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.transfer import TransferMatrix
from ..plant.valves import Valve, ValveChange
from ..sim.cycles import default_thresholds
from ..sim.simulation import Profile, StepChange
from . import files
from . import scenario_schema as schema
from .compensator_strategies import COMPENSATOR_STRATEGIES
from .scenario_checks import (
    ScenarioError,
    _integer,
    _keys,
    _number,
    _str,
    _table,
    _text,
    _vector,
    copy_data,
)
from .scenario_schema import IDENTIFY_SOURCES
from .strategies import STRATEGIES

#: The strategies a file without ``strategies.run`` runs: the registry's built-in ones but
#: the stiction compensators, which a file names to run them (any strategy registered with
#: :func:`~.strategies.register_strategy` may be named).
KNOWN_STRATEGIES = tuple(name for name in STRATEGIES if name not in COMPENSATOR_STRATEGIES)

_TOP = {"name", "description", "plant", "valves", "controller", "simulation", "strategies", "metrics"}


#: Multipliers of the move weight tried by the ``retuned`` search (×1, 3, 10, … 1000).
RETUNE_GRID = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: everything needed to run and compare the strategies.

    Built by :func:`load_scenario` (or :func:`loads_scenario`) from a scenario file; each
    field is the file's key of that name (``docs/scenarios.md``), checked, with per-signal
    values as arrays. Values are in the plant's units: commands and positions in input
    units, outputs in output units, times in the plant's time unit, ``steps`` and event
    times in samples.

    Parameters
    ----------
    name, description : str
        ``name`` and ``description``.
    plant : TransferMatrix
        ``[plant]``: the true plant, continuous time.
    sample_time : float
        ``plant.sample_time``.
    backlash, command_min, command_max, initial : ndarray, shape (m,)
        ``[valves]``: the true valves' backlash half-widths, command limits and initial
        command (= position).
    settings : MPCSettings
        ``[controller]``: every controller's tuning.
    encoding : str
        ``controller.encoding``: the MIQP's encoding.
    steps : int
        ``simulation.steps``.
    noise_std : ndarray, shape (p,)
        ``simulation.noise_std``: measurement noise per output.
    seed : int
        ``simulation.seed``.
    disturbances, setpoint_changes : tuple of StepChange
        ``[[simulation.disturbance]]`` and ``[[simulation.setpoint_change]]``.
    strategies : tuple of str
        ``strategies.run``: the strategies to compare (default every registered one).
    retuned_move_weight : ndarray, shape (m,), optional
        ``strategies.retuned_move_weight``; ``None``: the ``retuned`` search chooses it.
    backlash_estimate : ndarray, shape (m,), optional
        ``strategies.backlash_estimate``: ``d̂``; ``None``: the true backlash.
    stiction_static_estimate, stiction_dynamic_estimate : ndarray, shape (m,), optional
        ``strategies.stiction_static_estimate`` and ``stiction_dynamic_estimate``: the bands
        ``f̂_s``, ``f̂_d`` the stiction-aware strategies use (the hybrid's stiction rule, the
        two-move method); ``None``: the true ones.
    oscillation_threshold : float or ndarray, shape (p,)
        ``metrics.oscillation_threshold``, in output units.
    reversal_deadband, tail_fraction, cycle_window : float
        ``metrics.*``: the reversal dead band (input units) and the tail's and the
        detector's shares of the run.
    cycle_valves_given : tuple of str, optional
        ``metrics.cycle_valves``, where given (see :attr:`cycle_valves`).
    retune_grid : tuple of float
        ``strategies.retune_grid``: the ``retuned`` search's multipliers.
    move_penalty : str
        ``controller.move_penalty`` (the hybrid's).
    command_rate_max : ndarray, shape (m,), optional
        ``controller.command_rate_max`` (the hybrid's), input units per sample.
    measured_position : bool
        ``controller.measured_position`` (the hybrid's).
    valve_state : {"tracked", "measured", "estimated"}
        ``controller.valve_state``: where the hybrid takes ``v(k−1)`` from (default
        ``"tracked"``).
    noise_hold : float, optional
        ``controller.noise_hold`` (the hybrid's ``κ``; default 3 with ``valve_state =
        "estimated"``, else 0).
    noise_hold_std : ndarray, shape (p,), optional
        ``controller.noise_hold_std`` (default: estimated from the measurements).
    input_units, output_units : tuple of str
        ``plant.input_units`` and ``plant.output_units``, for labels.
    source : str
        The file read (empty for text).
    data : dict
        The file's content as parsed (profile files inlined).
    profiles, setpoint_profiles : tuple of Profile
        ``[[simulation.profile]]`` of disturbance channels and inputs, and of setpoints.
    controller_plant : TransferMatrix, optional
        ``[controller.model]``, the controllers' model; ``None``: the plant.
    stiction_static, stiction_dynamic : ndarray, shape (m,), optional
        ``valves.stiction_static`` and ``valves.stiction_dynamic``, input units.
    identify : {"none", "outputs", "position"}
        ``strategies.identify``: where ``d̂`` is identified from.
    valve_changes : tuple of ValveChange
        ``[[valves.changes]]``.
    strategy_options : dict of str to dict
        ``[strategies.NAME]`` tables.

    Examples
    --------
    >>> text = '''
    ... name = "one loop"
    ... [plant]
    ... sample_time = 1.0
    ... inputs = ["u"]
    ... outputs = ["y"]
    ... gain = [[2.0]]
    ... tau = [[10.0]]
    ... delay = [[1.0]]
    ... [valves]
    ... backlash = 0.02
    ... command_min = -1.0
    ... command_max = 1.0
    ... [controller]
    ... prediction_horizon = 10
    ... control_horizon = 1
    ... [simulation]
    ... steps = 50
    ... '''
    >>> scenario = loads_scenario(text)
    >>> scenario.input_names, scenario.backlash.tolist(), scenario.settings.prediction_horizon
    (('u',), [0.02], 10)
    >>> scenario.model().sample_time, scenario.valve().command_max.tolist(), scenario.cycle_valves
    (1.0, [1.0], ('u',))
    """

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
    reversal_deadband: float = schema.file_default("metrics.reversal_deadband")
    tail_fraction: float = schema.file_default("metrics.tail_fraction")
    cycle_window: float = schema.file_default("metrics.cycle_window")
    cycle_valves_given: tuple[str, ...] | None = None
    retune_grid: tuple[float, ...] = RETUNE_GRID
    move_penalty: str = "position"  # the hybrid's options ([controller] keys)
    command_rate_max: FloatArray | None = None
    measured_position: bool = False
    valve_state: str = "tracked"  # the hybrid's v(k-1): "tracked", "measured" or "estimated"
    noise_hold: float | None = None  # the hybrid's noise hold κ (None: by valve_state)
    noise_hold_std: FloatArray | None = None
    input_units: tuple[str, ...] = ()  # per input, "" for none (labels only); () when not given
    output_units: tuple[str, ...] = ()
    source: str = ""
    data: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    profiles: tuple[Profile, ...] = ()
    setpoint_profiles: tuple[Profile, ...] = ()
    controller_plant: TransferMatrix | None = None  # [controller.model]; None: the plant
    stiction_static: FloatArray | None = None
    stiction_dynamic: FloatArray | None = None
    stiction_static_estimate: FloatArray | None = None
    stiction_dynamic_estimate: FloatArray | None = None
    identify: str = "none"
    #: ``[[valves.changes]]``: the true valves' bands changing during the run (wear, faults)
    valve_changes: tuple[ValveChange, ...] = ()
    #: ``[strategies.NAME]`` tables: options for one strategy (they replace the shared ones)
    strategy_options: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False)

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
        bands = self.equivalent_backlash.copy()
        for _, d, f_s, f_d in self.valve().changes:  # a valve that wears into a band counts too
            bands = np.maximum(bands, np.maximum(d, (f_s + f_d) / 2))
        names = tuple(n for n, d in zip(self.input_names, bands, strict=True) if d > 0)
        return names or self.input_names

    def thresholds(self) -> FloatArray:
        """The per-output oscillation thresholds.

        Returns
        -------
        ndarray, shape (p,)
            In output units.
        """
        return np.broadcast_to(np.asarray(self.oscillation_threshold, dtype=float), (len(self.output_names),))

    @property
    def time_unit(self) -> str:
        """The plant's time unit (``plant.time_unit``), for labels."""
        return self.plant.sample_time_unit

    def model(self) -> LinearModel:
        """The plant discretised at the scenario's sample time.

        Returns
        -------
        LinearModel
        """
        return self.plant.discretize(self.sample_time)

    def controller_model(self) -> LinearModel:
        """The model every controller predicts with: ``[controller.model]`` discretised,
        else the plant's own.

        Returns
        -------
        LinearModel
        """
        if self.controller_plant is None:
            return self.model()
        return self.controller_plant.discretize(self.sample_time)

    def valve(self, backlash: Any = None) -> Valve:
        """The plant's valves (with the scenario's backlash and stiction, and their changes
        during the run, unless another backlash is given, which replaces them all).

        Parameters
        ----------
        backlash : float or array_like, shape (m,), optional
            Another backlash, in input units (no stiction, no changes).

        Returns
        -------
        Valve
        """
        if backlash is not None:
            return Valve(backlash, self.command_min, self.command_max, initial=self.initial)
        return Valve(
            self.backlash,
            self.command_min,
            self.command_max,
            initial=self.initial,
            stiction_static=0.0 if self.stiction_static is None else self.stiction_static,
            stiction_dynamic=0.0 if self.stiction_dynamic is None else self.stiction_dynamic,
            changes=self.valve_changes,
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


_BAND_ESTIMATES = ("stiction_static_estimate", "stiction_dynamic_estimate")


def _bands_checked(opt: Mapping[str, Any], valve: Valve, prefix: str) -> None:
    """Stiction estimates by the valve's rules (``f̂_d ≤ f̂_s``, ``f̂_s`` below half the
    command range), the one not given taken as the true band (a backlash valve's ``d``);
    the errors name the file's keys (``strategies.stiction_dynamic_estimate[0]``)."""
    true = (
        np.where(valve.has_stiction, valve.stiction_static, valve.backlash),
        np.where(valve.has_stiction, valve.stiction_dynamic, valve.backlash),
    )
    f_s, f_d = (t if opt.get(k) is None else opt[k] for k, t in zip(_BAND_ESTIMATES, true, strict=True))
    try:
        Valve(0.0, valve.command_min, valve.command_max, stiction_static=f_s, stiction_dynamic=f_d)
    except (ValidationError, ValidationTypeError) as exc:
        field = exc.field.replace("stiction_static", "stiction_static_estimate").replace(
            "stiction_dynamic", "stiction_dynamic_estimate"
        )
        expected = exc.expected.replace("stiction_static[", "stiction_static_estimate[")
        raise ScenarioError(f"{prefix}{field}", expected, exc.got) from None


def _valve_changes(
    va: Mapping[str, Any], sizes: Mapping[str, int], steps: int, valve: Valve
) -> tuple[ValveChange, ...]:
    """``[[valves.changes]]``: each a sample index before the run's end and the bands from
    then on, checked (in time order) by the valve's own rules."""
    raw = va.get("changes", [])
    if not isinstance(raw, list):
        raise ScenarioError("valves.changes", "an array of tables ([[valves.changes]])", raw)
    out = []
    for n, table in enumerate(raw):
        path = f"valves.changes[{n}]"
        ch = schema.read_table(_table(table, path), path, schema.VALVE_CHANGE, sizes)
        if ch["time"] >= steps:
            raise ScenarioError(f"{path}.time", f"a sample index < simulation.steps = {steps}", ch["time"])
        bands = {k: ch[k] for k in ("backlash", "stiction_static", "stiction_dynamic") if k in ch}
        if not bands:
            raise ScenarioError(path, "at least one of backlash, stiction_static, stiction_dynamic", table)
        out.append(ValveChange(ch["time"], **bands))
    try:
        Valve(
            valve.backlash,
            valve.command_min,
            valve.command_max,
            stiction_static=valve.stiction_static,
            stiction_dynamic=valve.stiction_dynamic,
            changes=out,
        )
    except (ValidationError, ValidationTypeError) as exc:
        raise ScenarioError(f"valves.{exc.field}", exc.expected, exc.got) from None
    return tuple(out)


def check_strategy_list(run: Any, path: str) -> list[str]:
    """A non-empty list of known strategy names, each once.

    Parameters
    ----------
    run : object
        The file's value.
    path : str
        Its key, for the error.

    Returns
    -------
    list of str

    Raises
    ------
    ScenarioError
        Not a non-empty list of registered strategy names, or a name given twice.

    Examples
    --------
    >>> check_strategy_list(["standard", "miqp"], "strategies.run")
    ['standard', 'miqp']
    >>> check_strategy_list(["standard", "standard"], "strategies.run")
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: strategies.run: expected each strategy once, ...
    """
    if not isinstance(run, list) or not run:
        raise ScenarioError(path, "a non-empty list of strategy names", run)
    for n, name in enumerate(run):
        if not isinstance(name, str) or name not in STRATEGIES:
            raise ScenarioError(f"{path}[{n}]", f"one of {', '.join(STRATEGIES)}", name)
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

    Each table's keys are declared in :mod:`.scenario_schema`; this function adds the
    rules between keys. Profile files are read relative to ``base_dir`` (default: the
    current directory) and kept inline in :attr:`Scenario.data`.

    Parameters
    ----------
    data : mapping
        The parsed file.
    source : str, default ""
        Where it came from, kept in :attr:`Scenario.source`.
    base_dir : pathlib.Path, optional
        The directory profile files are read from.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        A missing, unknown or misspelt key, or a value out of its range; the error names
        its path in the file (``valves.backlash[1]``).

    Examples
    --------
    >>> text = '''
    ... name = "one loop"
    ... [plant]
    ... sample_time = 1.0
    ... inputs = ["u"]
    ... outputs = ["y"]
    ... gain = [[2.0]]
    ... tau = [[10.0]]
    ... delay = [[1.0]]
    ... [valves]
    ... backlash = 0.02
    ... command_min = -1.0
    ... command_max = 1.0
    ... [controller]
    ... prediction_horizon = 10
    ... control_horizon = 1
    ... [simulation]
    ... steps = 50
    ... '''
    >>> scenario_from_dict(parse_toml(text)).steps
    50
    >>> scenario_from_dict(parse_toml(text.replace("backlash = 0.02", "backlash = 2.0")))
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: valves.backlash[0]: expected a value < half ... 2.0
    """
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
    sizes = {"inputs": m, "outputs": p}
    input_units = plant_units(top["plant"], "input_units", m)
    output_units = plant_units(top["plant"], "output_units", p)

    # valves
    va = schema.read_table(_table(top["valves"], "valves"), "valves", schema.VALVES, sizes, more={"changes"})
    cmin, cmax, backlash = va["command_min"], va["command_max"], va["backlash"]
    f_s, f_d, initial = va["stiction_static"], va["stiction_dynamic"], va["initial"]
    valve = _valve_checked(backlash, cmin, cmax, "valves.", stiction=(f_s, f_d))
    for j in range(m):
        if not cmin[j] <= initial[j] <= cmax[j]:
            raise ScenarioError(
                f"valves.initial[{j}]", f"a value within [{cmin[j]:g}, {cmax[j]:g}]", float(initial[j])
            )

    # controller
    co = _table(top["controller"], "controller")
    ctrl = schema.read_table(co, "controller", schema.CONTROLLER, sizes, more={"model"})
    ctrl_plant = controller_model(co["model"], top["plant"], plant) if "model" in co else None
    kw = {k.name: ctrl[k.name] for k in schema.CONTROLLER if k.to == "settings" and k.name in ctrl}
    kw.setdefault("input_min", cmin)
    kw.setdefault("input_max", cmax)
    _check_order(kw, "input_min", "input_max", m, strict=True)
    if "output_min" in kw and "output_max" in kw:
        _check_order(kw, "output_min", "output_max", p, strict=False)
    opts = SolverOptions()
    for k in schema.CONTROLLER:
        if k.to == "solver" and k.name in ctrl:
            setattr(opts, k.name, ctrl[k.name])
    kw["solver_options"] = opts
    kw["command_min"], kw["command_max"] = cmin, cmax
    settings = MPCSettings(**kw)

    if ctrl.get("measured_position") is True and ctrl.get("valve_state") == "estimated":
        why = "'measured' or no value with controller.measured_position = true"
        raise ScenarioError("controller.valve_state", why, "estimated")

    # simulation
    si = _table(top["simulation"], "simulation")
    sim = schema.read_table(si, "simulation", schema.SIMULATION, sizes, more=_SIM_EVENTS)
    steps = sim["steps"]
    channels = set(dist_names) | set(inputs)
    disturbances = _step_changes(
        si, "disturbance", "channel", sorted(channels), "a disturbance or input name", steps
    )
    changes = _step_changes(si, "setpoint_change", "output", list(outputs), "an output name", steps)
    valve_changes = _valve_changes(top["valves"], sizes, steps, valve)
    dist_profiles, setpoint_profiles = profiles(si, outputs, channels)

    # strategies
    st_table = _table(top.get("strategies", {}), "strategies")
    more = {"run", "retune_grid", *STRATEGIES}
    st = schema.read_table(st_table, "strategies", schema.STRATEGIES_TABLE, sizes, more=more)
    run = check_strategy_list(st_table.get("run", list(KNOWN_STRATEGIES)), "strategies.run")
    options = schema.strategy_tables(st_table, sizes, ctrl)
    retuned = st.get("retuned_move_weight")
    if "retuned_move_weight" in options.get("retuned", {}):
        if retuned is not None:
            raise ScenarioError(
                "strategies.retuned.retuned_move_weight",
                "no second value (strategies.retuned_move_weight is given)",
                "<both>",
            )
        retuned = options["retuned"].pop("retuned_move_weight")
    estimate, identify = st.get("backlash_estimate"), st["identify"]
    bands = {k: st.get(k) for k in _BAND_ESTIMATES}
    shared_options = {"backlash_estimate": estimate, **bands}
    for n, opt in [("", shared_options), *((f"{k}.", v) for k, v in options.items())]:
        if opt.get("backlash_estimate") is not None:
            _valve_checked(opt["backlash_estimate"], cmin, cmax, f"strategies.{n}", "backlash_estimate")
        if any(opt.get(k) is not None for k in _BAND_ESTIMATES):
            _bands_checked(opt, valve, f"strategies.{n}")
        given = [k for k in ("backlash_estimate", *_BAND_ESTIMATES) if opt.get(k) is not None]
        if given and identify != "none":
            why = f"'none' when strategies.{n}{given[0]} is given (the bands come from one or the other)"
            raise ScenarioError("strategies.identify", why, identify)
    grid = _retune_grid(st_table)

    if "miqp" in run and identify == "none":
        # a backlash valve's MIQP move is 0 or at least d̂: the move limit must allow that
        d_hat = options.get("miqp", {}).get("backlash_estimate", estimate)
        d_hat = valve.equivalent_backlash if d_hat is None else d_hat
        try:
            largest_moves(d_hat, kw.get("move_max", np.inf), kw["input_min"], kw["input_max"])
        except ValidationError as exc:
            raise ScenarioError(f"controller.{exc.field}", exc.expected, exc.got) from None

    # metrics
    me_table = _table(top.get("metrics", {}), "metrics")
    me = schema.read_table(me_table, "metrics", schema.METRICS, sizes, more={"cycle_valves"})
    if "oscillation_threshold" not in me:  # 1e-3 of each output's range where its limits give one
        me["oscillation_threshold"] = default_thresholds(p, kw.get("output_min"), kw.get("output_max"))
    cycle_valves = _cycle_valves(me_table, inputs)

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
        encoding=ctrl["encoding"],
        steps=steps,
        noise_std=sim["noise_std"],
        seed=sim["seed"],
        disturbances=tuple(disturbances),
        setpoint_changes=tuple(changes),
        strategies=tuple(run),
        retuned_move_weight=retuned,
        backlash_estimate=estimate,
        stiction_static_estimate=bands["stiction_static_estimate"],
        stiction_dynamic_estimate=bands["stiction_dynamic_estimate"],
        oscillation_threshold=me["oscillation_threshold"],
        reversal_deadband=me["reversal_deadband"],
        tail_fraction=me["tail_fraction"],
        cycle_window=me["cycle_window"],
        cycle_valves_given=cycle_valves,
        retune_grid=grid,
        move_penalty=ctrl["move_penalty"],
        command_rate_max=ctrl.get("command_rate_max"),
        measured_position=ctrl["measured_position"],
        valve_state=ctrl["valve_state"],
        noise_hold=ctrl.get("noise_hold"),
        noise_hold_std=ctrl.get("noise_hold_std"),
        input_units=input_units,
        output_units=output_units,
        source=source,
        data=copy_data(dict(top)),
        profiles=dist_profiles,
        setpoint_profiles=setpoint_profiles,
        controller_plant=ctrl_plant,
        stiction_static=f_s,
        stiction_dynamic=f_d,
        identify=identify,
        valve_changes=valve_changes,
        strategy_options=options,
    )


_SIM_EVENTS = {"disturbance", "setpoint_change", "profile"}


def _check_order(kw: Mapping[str, Any], low: str, high: str, n: int, strict: bool) -> None:
    """``controller.LOW[i] < controller.HIGH[i]`` (``<=`` unless ``strict``) for each signal."""
    for i in range(n):
        lo, hi = kw[low][i], kw[high][i]
        if not (lo < hi if strict else lo <= hi):
            raise ScenarioError(
                f"controller.{high}[{i}]", f"a value {'>' if strict else '>='} {low}[{i}]", float(hi)
            )


def _retune_grid(st: Mapping[str, Any]) -> tuple[float, ...]:
    if "retune_grid" not in st:
        return RETUNE_GRID
    raw = st["retune_grid"]
    if not isinstance(raw, list) or not raw:
        raise ScenarioError("strategies.retune_grid", "a non-empty list of multipliers", raw)
    g = _vector(raw, "strategies.retune_grid", len(raw), minimum=0.0, strict_minimum=True)
    return tuple(sorted(float(x) for x in g))


def _cycle_valves(me: Mapping[str, Any], inputs: tuple[str, ...]) -> tuple[str, ...] | None:
    if "cycle_valves" not in me:
        return None
    cv = me["cycle_valves"]
    if not isinstance(cv, list) or not cv:
        raise ScenarioError("metrics.cycle_valves", "a non-empty list of input names", cv)
    for n, name_j in enumerate(cv):
        if name_j not in inputs:
            raise ScenarioError(f"metrics.cycle_valves[{n}]", f"an input name ({', '.join(inputs)})", name_j)
    if len(set(cv)) != len(cv):
        raise ScenarioError("metrics.cycle_valves", "each input once", cv)
    return tuple(cv)


def parse_toml(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse TOML text, turning a syntax error (or nesting too deep) into a :class:`ScenarioError`.

    Parameters
    ----------
    text : str
        TOML.
    source : str, default "<string>"
        Named in the error.

    Returns
    -------
    dict

    Raises
    ------
    ScenarioError
        Not valid TOML, or nested too deep.

    Examples
    --------
    >>> parse_toml('b = { c = "x", d = [1, 2] }')
    {'b': {'c': 'x', 'd': [1, 2]}}
    >>> parse_toml("a = ")
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: <string>: expected valid TOML, got Invalid value ...
    """
    return files.parse_toml(text, source, error=ScenarioError)


def read_toml(path: Path, what: str, name: str | None = None) -> dict[str, Any]:
    """Read and parse a TOML file (a regular UTF-8 file, a byte-order mark allowed, at most
    :data:`~.files.MAX_TEXT_BYTES`); an unreadable file is a :class:`ScenarioError` on
    ``name`` (default: the path).

    Parameters
    ----------
    path : pathlib.Path
        The file.
    what : str
        What it is, for the error (``"scenario file"``).
    name : str, optional
        The field named in the error.

    Returns
    -------
    dict

    Raises
    ------
    ScenarioError
        Not a regular readable UTF-8 file, too large, or not valid TOML.

    Examples
    --------
    >>> read_toml(resolve_case_path("wood-berry-cycle"), "scenario file")["name"]
    'wood-berry-cycle'
    """
    return files.read_toml(path, name or str(path), what, error=ScenarioError)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (a path, or the name of a shipped case).

    Parameters
    ----------
    path : str or pathlib.Path
        A scenario file, or a shipped case's name (``backlash-mpc cases`` lists them).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        No such file or case, or an invalid file (the error names the key).

    Examples
    --------
    >>> scenario = load_scenario("wood-berry-cycle")
    >>> scenario.input_names, scenario.backlash.tolist(), scenario.steps
    (('reflux', 'steam'), [0.025, 0.0], 400)
    """
    p = resolve_case_path(path)
    return scenario_from_dict(read_toml(p, "scenario file", str(path)), source=str(p), base_dir=p.parent)


def loads_scenario(text: str) -> Scenario:
    """Validate a scenario given as TOML text.

    Parameters
    ----------
    text : str
        A scenario file's content.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        An invalid scenario (the error names the key).

    Examples
    --------
    >>> loads_scenario(resolve_case_path("wood-berry-cycle").read_text(encoding="utf-8")).name
    'wood-berry-cycle'
    >>> loads_scenario('name = "x"')
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: ...: expected this required key, got nothing
    """
    return scenario_from_dict(parse_toml(text))


# --- shipped cases --------------------------------------------------------------------------


def case_names() -> list[str]:
    """Names of the scenario files shipped with the package.

    Returns
    -------
    list of str
        Sorted.

    Examples
    --------
    >>> "wood-berry-cycle" in case_names()
    True
    """
    root = resources.files("backlash_mpc") / "cases"
    return sorted(Path(str(f)).stem for f in root.iterdir() if str(f).endswith(".toml"))


def resolve_case_path(path: str | Path) -> Path:
    """A path to a file, or the shipped case of that name.

    Parameters
    ----------
    path : str or pathlib.Path
        A file, or a shipped case's name (with or without ``.toml``).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ScenarioError
        Neither an existing file nor a shipped case.

    Examples
    --------
    >>> resolve_case_path("wood-berry-cycle").name
    'wood-berry-cycle.toml'
    """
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
