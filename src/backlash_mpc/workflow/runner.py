"""Run a scenario's strategies, and write the results completely or not at all."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Mapping, MutableMapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.valve_state import BREAKAWAY_MARGIN
from ..errors import BacklashMPCError, ValidationError, ValidationTypeError
from ..plant.plant import Plant
from ..sim import metrics as mt
from ..sim.results import SimulationResult
from ..sim.valve_profile import shows_stiction
from .io import (  # noqa: F401  (re-exported: the place callers have always found them)
    NONFINITE_STRINGS,
    OutputExistsError,
    atomic_directory,
    check_output_directory,
    json_text,
    read_json,
    write_json,
    write_parquet,
    write_text,
)
from .scenario import Scenario, ScenarioError
from .strategies import Strategy, build_strategy, strategy_options


@dataclass
class ScenarioRun:
    """The results of every strategy of one scenario, with their metrics.

    Parameters
    ----------
    scenario : Scenario
        What was run.
    results : dict of str to SimulationResult
        Each strategy's run, by name.
    metrics : dict of str to dict
        Each strategy's metrics (the content of ``metrics.json`` per strategy).

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> run = run_scenario(scenario, strategies=["standard", "inverse"])
    >>> sorted(run.results), run.metrics["inverse"]["limit_cycle_verdict"]  # 60 samples only
    (['inverse', 'standard'], 'too short to tell')
    """

    scenario: Scenario
    results: dict[str, SimulationResult] = field(default_factory=dict)
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)

    def metrics_document(self) -> dict[str, Any]:
        """The content of ``metrics.json``.

        Returns
        -------
        dict
            The scenario's name, description, signal names, sample time and length, and
            under ``strategies`` each strategy's metrics.
        """
        sc = self.scenario
        return {
            "scenario": sc.name,
            "description": sc.description,
            "inputs": list(sc.input_names),
            "outputs": list(sc.output_names),
            "sample_time": sc.sample_time,
            "steps": sc.steps,
            "strategies": self.metrics,
        }


def scenario_strategy(scenario: Scenario, name: str, model: Any = None, **options: Any) -> Strategy:
    """Strategy ``name`` built from the scenario's controller model (``[controller.model]``,
    else the plant's), valves and tuning. The scenario's shared strategy options go to the
    strategies that declare them, its ``[strategies.NAME]`` table's to that strategy (in
    place of the shared ones); ``options`` are passed as given (and replace both).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    name : str
        A registered strategy.
    model : LinearModel, optional
        The controller's model; default the scenario's.
    **options
        Strategy options (see the builders in :mod:`backlash_mpc.workflow.strategies`).

    Returns
    -------
    Strategy

    Raises
    ------
    ScenarioError
        An option of the scenario's ``[strategies.NAME]`` table is refused by the builder
        (the error names ``strategies.NAME.OPTION``).
    ValidationError
        An option passed in ``options`` is refused (the builder's own error).

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> scenario_strategy(scenario, "miqp").info["backlash_estimate"]
    [0.025, 0.0]
    """
    declared = strategy_options(name)
    shared = {
        "backlash_estimate": scenario.backlash_estimate,
        "stiction_static_estimate": scenario.stiction_static_estimate,
        "stiction_dynamic_estimate": scenario.stiction_dynamic_estimate,
        "encoding": scenario.encoding,
        "move_penalty": scenario.move_penalty,
        "command_rate_max": scenario.command_rate_max,
        "measured_position": scenario.measured_position,
        "valve_state": scenario.valve_state,
        "noise_hold": scenario.noise_hold,
        "noise_hold_std": scenario.noise_hold_std,
    }
    own = scenario.strategy_options.get(name, {})
    passed = {k: v for k, v in {**shared, **own}.items() if k in declared and k not in options}
    try:
        return build_strategy(
            name,
            Plant(scenario.model(), scenario.valve()),
            scenario.settings,
            model=scenario.controller_model() if model is None else model,
            **passed,
            **options,
        )
    except (ValidationError, ValidationTypeError) as exc:  # an option of [strategies.NAME]
        option = exc.field.split("[")[0]
        if option in own and option not in options:
            raise ScenarioError(f"strategies.{name}.{exc.field}", exc.expected, exc.got) from None
        raise


def simulate_scenario(scenario: Scenario, name: str, **options: Any) -> SimulationResult:
    """Run strategy ``name`` on the scenario (its plant, run length, events and noise).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    name : str
        A registered strategy.
    **options
        Strategy options, as for :func:`scenario_strategy`.

    Returns
    -------
    SimulationResult

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> simulate_scenario(scenario, "inverse").steps
    60
    """
    strategy = scenario_strategy(scenario, name, **options)  # (the controller's own model)
    return strategy.run(
        scenario.steps,
        disturbances=scenario.disturbances,
        setpoint=scenario.settings.setpoint,
        setpoint_changes=scenario.setpoint_changes,
        profiles=scenario.profiles,
        setpoint_profiles=scenario.setpoint_profiles,
        noise_std=scenario.noise_std,
        seed=scenario.seed,
    )


def summary_key(scenario: Scenario) -> tuple[Any, ...]:
    """Everything the metrics of a run (``_summary``) read of its scenario: the outputs' and
    inputs' names, the oscillation thresholds, the reversal deadband, the tail fraction, the
    output weights, the detector's valves and window. One run's metrics are the same under
    two scenarios with equal keys.

    Parameters
    ----------
    scenario : Scenario
        The scenario.

    Returns
    -------
    tuple

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = load_scenario("wood-berry-cycle")
    >>> summary_key(scenario) == summary_key(dataclasses.replace(scenario, steps=60))
    True
    >>> summary_key(scenario) == summary_key(dataclasses.replace(scenario, tail_fraction=0.5))
    False
    """
    w = scenario.settings.output_weight
    weights = None if w is None else (np.shape(w), np.asarray(w, dtype=float).tobytes())
    thr = scenario.thresholds()
    return (
        scenario.output_names,
        scenario.input_names,
        thr.shape,
        np.ascontiguousarray(thr).tobytes(),
        float(scenario.reversal_deadband),
        float(scenario.tail_fraction),
        weights,
        tuple(scenario.cycle_valves),
        float(scenario.cycle_window),
    )


def _given_summary(
    scenario: Scenario,
    name: str,
    result: SimulationResult,
    kept: MutableMapping[tuple[Any, ...], tuple[SimulationResult, dict[str, Any]]] | None,
) -> dict[str, Any]:
    """``_summary`` of a given run, kept in ``kept`` (by the strategy and :func:`summary_key`)
    for the next scenario that is given the same run; a copy each time."""
    if kept is None:
        return _summary(scenario, result)
    key = (name, summary_key(scenario))
    hit = kept.get(key)
    if hit is None or hit[0] is not result:
        hit = kept[key] = (result, _summary(scenario, result))
    return copy.deepcopy(hit[1])


def _summary(scenario: Scenario, result: SimulationResult) -> dict[str, Any]:
    out = mt.summary(
        result,
        oscillation_threshold=scenario.thresholds(),
        reversal_deadband=scenario.reversal_deadband,
        tail_fraction=scenario.tail_fraction,
        output_weight=scenario.settings.output_weight,
        cycle_valves=scenario.cycle_valves,
        cycle_window=scenario.cycle_window,
    )
    weights = result.info.get("move_weight")
    if weights is not None:
        out["move_weight"] = dict(zip(result.input_names, (float(w) for w in weights), strict=True))
    estimate = result.info.get("valve_state_estimate")
    if estimate is not None:  # valve_state = "estimated": what the estimate did, per valve
        names = result.input_names
        out["valve_state_estimate"] = {
            "backlash_initial": dict(zip(names, estimate["backlash_initial"], strict=True)),
            "backlash_final": dict(zip(names, estimate["backlash_final"], strict=True)),
            "switches": estimate["switches"],
            "informative": estimate["informative"],
        }
        for key in ("stiction_initial", "stiction_final"):  # (the stiction rule's pairs of bands)
            if key in estimate:
                static, dynamic = (dict(zip(names, band, strict=True)) for band in estimate[key])
                out["valve_state_estimate"][key] = {"static": static, "dynamic": dynamic}
    return out


class RunFailedError(BacklashMPCError):
    """Every step of a strategy fell back: the run is no control result.

    Raised by :func:`refuse_failed_run` (and so by the commands before they write anything);
    the message names the strategy and the scenario fields to check.

    Parameters
    ----------
    *args
        The message, as for any exception.

    Examples
    --------
    >>> from backlash_mpc.errors import BacklashMPCError
    >>> issubclass(RunFailedError, BacklashMPCError)
    True
    """


def refuse_failed_run(run: ScenarioRun) -> None:
    """Refuse a run in which some strategy's solver failed at every step (values so large
    that no step could be solved, e.g. gains of 1e308): not a result to write as if normal.

    Parameters
    ----------
    run : ScenarioRun
        The run; each strategy's ``fallbacks`` metric (steps on which the controller held
        because its solver failed) is compared with the scenario's ``steps``.

    Raises
    ------
    RunFailedError
        Some strategy fell back on every step; the message names it.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> refuse_failed_run(ScenarioRun(scenario, metrics={"standard": {"fallbacks": 3}}))
    >>> refuse_failed_run(ScenarioRun(scenario, metrics={"standard": {"fallbacks": 60}}))
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.runner.RunFailedError: strategy standard: every one of the 60 steps fell back ...
    """
    steps = run.scenario.steps
    for name, m in run.metrics.items():
        if m.get("fallbacks", 0) >= steps:
            raise RunFailedError(
                f"strategy {name}: every one of the {steps} steps fell back (the solver found no "
                "solution): no result was written; check the scenario's magnitudes (plant.gain, "
                "simulation.noise_std, the weights and limits)"
            )


def retune_search(scenario: Scenario) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """The ``retuned`` move weights: the backlash inputs' move weight times the smallest
    multiplier of the grid that removes the limit cycle (the detector's verdict is
    ``"no cycle"``; the grid is tried in increasing order and the search stops there); if
    none does, the multiplier with the lowest ``iae_weighted`` (the first of equals).

    Parameters
    ----------
    scenario : Scenario
        The scenario; its ``strategies.retune_grid`` holds the multipliers.

    Returns
    -------
    weights : ndarray, shape (m,)
        The move weights of the ``retuned`` strategy.
    record : list of dict
        Every multiplier tried: its verdict, the largest tail peak-to-peak,
        ``iae_weighted``, ``iae_total``, and ``chosen`` on the one kept.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> weights, record = retune_search(scenario)
    >>> weights.tolist(), [r["multiplier"] for r in record if r["chosen"]]
    ([15.0, 0.5], [30.0])
    """
    m = len(scenario.input_names)
    base = np.broadcast_to(np.asarray(scenario.settings.move_weight, dtype=float), (m,)).copy()
    tried: list[dict[str, Any]] = []
    candidates: list[np.ndarray] = []
    chosen = None
    for mult in scenario.retune_grid:
        weights = np.where(scenario.equivalent_backlash > 0, base * mult, base)
        res = simulate_scenario(scenario, "retuned", retuned_move_weight=weights)
        me = _summary(scenario, res)
        tried.append(
            {
                "multiplier": mult,
                "limit_cycle": bool(me["limit_cycle"]),
                "limit_cycle_verdict": me["limit_cycle_verdict"],
                "tail_peak_to_peak_output_max": float(max(me["tail_peak_to_peak_output"].values())),
                "iae_weighted": float(me["iae_weighted"]),
                "iae_total": float(sum(me["iae"].values())),
                "chosen": False,
            }
        )
        candidates.append(weights)
        if me["limit_cycle_verdict"] == "no cycle":
            chosen = len(tried) - 1
            break
    if chosen is None:  # nothing removed the cycle: the best disturbance rejection
        chosen = min(range(len(tried)), key=lambda i: tried[i]["iae_weighted"])
    tried[chosen]["chosen"] = True
    return candidates[chosen], tried


def run_scenario(
    scenario: Scenario,
    strategies: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
    given: Mapping[str, SimulationResult] | None = None,
    given_metrics: MutableMapping[tuple[Any, ...], Any] | None = None,
) -> ScenarioRun:
    """Run every strategy of the scenario (or the given subset) and compute the metrics.

    With ``strategies.identify`` set, the standard loop is recorded first, each valve's
    backlash is identified from that record (:func:`identify_from_run`) and the other
    strategies get it as ``d̂``; their metrics carry the identification under ``identified``.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    strategies : list of str, optional
        A subset of the scenario's strategies; default all.
    progress : callable, optional
        Called with each strategy's name as its run starts.
    given : mapping of str to SimulationResult, optional
        Strategies already run on this scenario (a sweep's ideal loop, shared by runs that
        differ only in what it does not read): their results are taken as they are and
        their metrics computed on this scenario.
    given_metrics : mutable mapping, optional
        Where the given runs' metrics are kept for the next scenarios given the same runs
        (a sweep's group): a scenario whose :func:`summary_key` is one seen before takes a
        copy of those metrics instead of computing them again. Left empty by the caller.

    Returns
    -------
    ScenarioRun

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> run = run_scenario(scenario, strategies=["standard", "inverse"])
    >>> run.metrics["standard"]["limit_cycle_verdict"] in ("cycle", "no cycle", "too short to tell")
    True
    """
    run = ScenarioRun(scenario)
    names = strategies or list(scenario.strategies)
    record: dict[str, Any] | None = None
    hybrid_record: dict[str, Any] = {}
    if scenario.identify != "none":
        if progress:
            progress("standard")
        recorded = simulate_scenario(scenario, "standard")
        d_hat, record = identify_from_run(scenario, recorded, scenario.identify)
        scenario = dataclasses.replace(scenario, backlash_estimate=d_hat)
        if "hybrid" in names and scenario.valve().has_stiction.any():  # its stiction rule's bands
            scenario, hybrid_record = _hybrid_bands_identified(scenario, recorded)
    for name in names:
        if given is not None and name in given:
            run.results[name] = given[name]
            run.metrics[name] = _given_summary(scenario, name, given[name], given_metrics)
            continue
        if name == "standard" and record is not None:  # the recorded loop
            run.results[name] = recorded
            run.metrics[name] = _summary(scenario, recorded)
            continue
        if progress:
            progress(name)
        extra: dict[str, Any] = {}
        search = None
        if name == "retuned":
            if scenario.retuned_move_weight is not None:
                extra["retuned_move_weight"] = scenario.retuned_move_weight
            else:
                extra["retuned_move_weight"], search = retune_search(scenario)
        res = simulate_scenario(scenario, name, **extra)
        run.results[name] = res
        summary = _summary(scenario, res)
        if search is not None:
            summary["retune_search"] = search
        if record is not None and "backlash_estimate" in strategy_options(name):
            summary["identified"] = {**record, **(hybrid_record if name == "hybrid" else {})}
        run.metrics[name] = summary
    return run


def identify_from_run(
    scenario: Scenario, result: SimulationResult, source: str
) -> tuple[Any, dict[str, Any]]:
    """``d̂`` per valve identified from a recorded run: from the positions (``source =
    "position"``) or from the measured outputs only (``"outputs"``). A valve that the record
    cannot identify gets ``d̂ = 0`` (no compensation).

    Parameters
    ----------
    scenario : Scenario
        The scenario whose model the identification from the outputs uses.
    result : SimulationResult
        The record (the standard loop's run).
    source : {"position", "outputs"}
        What to identify from.

    Returns
    -------
    d_hat : ndarray, shape (m,)
        The estimate per valve.
    record : dict
        Per valve ``NAME.backlash``, ``NAME.lo``, ``NAME.hi`` (the interval) and
        ``NAME.identifiable``.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> record = simulate_scenario(scenario, "standard")
    >>> d_hat, found = identify_from_run(scenario, record, "position")
    >>> d_hat.round(3).tolist(), found["reflux.identifiable"]
    ([0.025, 0.0], True)
    """
    found = _identified(scenario, result, source, "backlash")
    d_hat = np.zeros(len(found.estimates))
    record: dict[str, Any] = {}
    for j, est in enumerate(found.estimates):
        value = est.values.get("backlash")
        interval = est.intervals.get("backlash")
        d_hat[j] = float(value) if est.identifiable and value is not None else 0.0
        record[f"{est.name}.backlash"] = float(d_hat[j])
        record[f"{est.name}.lo"] = None if interval is None else float(interval[0])
        record[f"{est.name}.hi"] = None if interval is None else float(interval[1])
        record[f"{est.name}.identifiable"] = bool(est.identifiable)
    return d_hat, record


def _identified(scenario: Scenario, result: SimulationResult, source: str, valve_model: str) -> Any:
    """The identification (:func:`~.identify.identify`) of a recorded run's valves."""
    from .identify import PlantData, identify

    position = result.v.copy() if source == "position" else np.full(result.v.shape, np.nan)
    data = PlantData(result.time, result.c, result.y_measured, position, (), "standard loop")
    return identify(scenario, data, valve_model=valve_model)


def _slip_margin(f_s: float, static: Any, dynamic: Any) -> float:
    """How far past ``f̂_s`` the hybrid's planned slips go, from the fit's 95 % intervals of the
    bands: to the static band's upper end, and at least one step of the valve-state
    estimate's grid of static bands (:data:`~..control.valve_state.BREAKAWAY_MARGIN` of
    ``f̂_s``), so that a valve whose ``f_s`` the fit put too low still breaks away where the
    plan says (else it sticks, and the position the hybrid plans from parts from the valve's
    by a whole slip until the outputs show it). The interval alone is not enough: it is the
    fit's curvature, and the record bounds ``f_s`` only between the widest gap the valve
    stuck at and the narrowest it slipped at, which the fit's path can miss by more (a fit
    1.5 % low with an interval of ±0.06 % on the ``stiction`` study's seed 8). Where the
    intervals overlap the record cannot tell the valve from a backlash one, which moves as
    soon as the command passes its band, and a missed break-away costs at most the bands'
    difference: 0 there (the built-in margin), and 0 without an interval."""
    if static is None or not np.isfinite(static[1]):
        return 0.0
    if dynamic is not None and dynamic[1] >= static[0]:
        return 0.0
    return max(float(static[1]) - f_s, BREAKAWAY_MARGIN * f_s, 0.0)


def _valve_state_given(scenario: Scenario, own: dict[str, Any]) -> bool:
    """Whether the scenario says where the hybrid's valve state comes from: ``valve_state`` or
    ``measured_position`` in its ``[controller]`` table or in the hybrid's own options ``own``."""
    given = {**scenario.data.get("controller", {}), **own}
    return bool({"valve_state", "measured_position"} & set(given))


def _hybrid_bands_identified(scenario: Scenario, result: SimulationResult) -> tuple[Scenario, dict[str, Any]]:
    """The stiction bands ``f̂_s, f̂_d`` fitted to the recorded run (``identify = "outputs"`` or
    ``"position"``, with the stiction model) as the ``hybrid``'s own options, so that its
    stiction rule plans with them (the other strategies keep the backlash fit's ``d̂``); a valve
    the record does not show sticking (:func:`~..sim.valve_profile.shows_stiction`: its ``f_s``
    interval reaches 0, or the free valve passes the fit's bootstrap test) gets 0 (an
    ordinary input), and planned slips clear the interval
    (:func:`_slip_margin`). Unless the scenario says where the hybrid's valve state comes from
    (``valve_state`` or ``measured_position``, in ``[controller]`` or ``[strategies.hybrid]``),
    it is ``"estimated"`` on a sticky valve: the bands and position are corrected from the
    outputs, starting from the fit's. Returns the scenario and the
    record (``NAME.stiction_static``, ``NAME.stiction_dynamic`` and
    ``NAME.stiction_p_value`` per valve)."""
    found = _identified(scenario, result, scenario.identify, "stiction")
    m = len(found.estimates)
    f_s, f_d, slack = np.zeros(m), np.zeros(m), np.zeros(m)
    record: dict[str, Any] = {}
    for j, est in enumerate(found.estimates):
        static = est.intervals.get("stiction_static")
        if shows_stiction(est):  # (else an ordinary input: the record does not show it sticks)
            f_s[j] = float(est.values["stiction_static"])
            f_d[j] = min(float(est.values.get("stiction_dynamic") or 0.0), f_s[j])
            slack[j] = _slip_margin(f_s[j], static, est.intervals.get("stiction_dynamic"))
        record[f"{est.name}.stiction_static"] = float(f_s[j])
        record[f"{est.name}.stiction_dynamic"] = float(f_d[j])
        if est.stiction_p_value is not None:
            record[f"{est.name}.stiction_p_value"] = est.stiction_p_value
    own = {**scenario.strategy_options.get("hybrid", {}), "stiction_static_estimate": f_s}
    own["stiction_dynamic_estimate"] = f_d
    own.setdefault("slip_margin", slack)
    if np.any(f_s > 0) and not _valve_state_given(scenario, own):
        own["valve_state"] = "estimated"  # a fit can miss the valve: the outputs correct it
    options = {**scenario.strategy_options, "hybrid": own}
    return dataclasses.replace(scenario, strategy_options=options), record
