"""Loop-performance metrics of one closed-loop run, as one object (docs/design.md, "Metrics").

:func:`compute` judges a :class:`~backlash_mpc.sim.results.SimulationResult` and returns
:class:`Metrics`: every metric by signal name, the limit-cycle verdict and its evidence,
and the solver's statistics. ``to_dict()`` is what ``metrics.json`` holds for a strategy,
``to_pandas()`` the one-row frame a study's ``results.parquet`` holds for it::

    from backlash_mpc import metrics
    m = metrics.compute(result, output_weight=[1, 1])
    m.iae["y1"], m.limit_cycle_verdict, m.cycle.outputs["y1"].reason
    m.to_pandas()        # columns iae.y1, …, iae_total, limit_cycle_verdict, …

The single metrics are plain functions, each of its own module and re-exported here:
per output (``loop_metrics.py``: IAE, ISE, offset, tail amplitude, settling time),
per input (``valve_metrics.py``: reversals, stuck moves,
travel, command-limit violation), and the one oscillation verdict,
:func:`~backlash_mpc.sim.cycles.detect_cycle`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_scalar, as_vector
from ..errors import ValidationError, ValidationTypeError
from .cycles import CycleReport, detect_cycle
from .loop_metrics import (
    iae,
    iae_weighted,
    ise,
    settling_time,
    steady_state_offset,
    tail_peak_to_peak,
    tail_peak_to_peak_output,
)
from .results import SimulationResult, check_result
from .valve_metrics import (
    max_command_violation,
    tail_peak_to_peak_valve,
    tail_valve_reversals,
    valve_reversals,
    valve_stuck,
    valve_travel,
)

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = [
    "CycleReport",
    "Metrics",
    "compute",
    "detect_cycle",
    "fallback_statuses",
    "flatten",
    "numeric_columns",
    "iae",
    "iae_weighted",
    "ise",
    "max_command_violation",
    "settling_time",
    "solver_statistics",
    "steady_state_offset",
    "summary",
    "tail_peak_to_peak",
    "tail_peak_to_peak_output",
    "tail_peak_to_peak_valve",
    "tail_valve_reversals",
    "valve_reversals",
    "valve_stuck",
    "valve_travel",
]


def solver_statistics(result: SimulationResult) -> dict[str, float | int | None]:
    """Solve-time and branch-and-bound statistics of the controller.

    Parameters
    ----------
    result : SimulationResult
        The run.

    Returns
    -------
    dict
        ``solve_time_median_s``, ``solve_time_p95_s`` (``numpy.percentile`` with linear
        interpolation), ``solve_time_max_s`` over the steps with a finite solve time
        (``None`` if there is none), ``nodes_median`` (float) and ``fallbacks``: the
        number of steps with ``success == False``.

    Raises
    ------
    ValidationTypeError
        ``result`` is not a :class:`~backlash_mpc.sim.results.SimulationResult`.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300), "standard")
    >>> stats = solver_statistics(run)
    >>> stats["fallbacks"], stats["nodes_median"], stats["solve_time_max_s"] > 0
    (0, 0.0, True)
    """
    result = check_result(result)
    st = np.asarray(result.solve_time, dtype=float).reshape(-1)
    st = st[np.isfinite(st)]
    nodes = np.asarray(result.nodes, dtype=float).reshape(-1)
    nodes = nodes[np.isfinite(nodes)]
    success = np.asarray(result.success, dtype=bool).reshape(-1)
    has_st = st.shape[0] > 0
    return {
        "solve_time_median_s": float(np.median(st)) if has_st else None,
        "solve_time_p95_s": float(np.percentile(st, 95.0)) if has_st else None,
        "solve_time_max_s": float(st.max()) if has_st else None,
        "nodes_median": float(np.median(nodes)) if nodes.shape[0] > 0 else None,
        "fallbacks": int(np.count_nonzero(~success)),
    }


def fallback_statuses(result: SimulationResult) -> dict[str, int]:
    """How many steps held their last command, by status (``"infeasible"``,
    ``"time_limit"``, ``"failed"``, ``"bad_measurement"``, …).

    Parameters
    ----------
    result : SimulationResult
        The run.

    Returns
    -------
    dict of str to int
        The number of held steps (``success == False``) per status; empty when none held.

    Raises
    ------
    ValidationTypeError
        ``result`` is not a :class:`~backlash_mpc.sim.results.SimulationResult`.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300), "standard")
    >>> fallback_statuses(run)
    {}
    >>> import numpy as np
    >>> k = np.arange(run.steps)  # as if the first two solves had timed out
    >>> held = dataclasses.replace(run, success=k >= 2, status=np.where(k < 2, "time_limit", "optimal"))
    >>> fallback_statuses(held)
    {'time_limit': 2}
    """
    result = check_result(result)
    held = np.asarray(result.status)[~np.asarray(result.success, dtype=bool)]
    names, counts = np.unique(held.astype(str), return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts, strict=True)}


def _plain(x: Any) -> Any:
    """Numpy scalars to plain Python ``float``/``int``/``bool``."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    return x


def flatten(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """A metrics dict (:meth:`Metrics.to_dict`, or a strategy's entry of ``metrics.json``) as
    one flat row: ``iae.NAME``, ``valve_reversals.NAME``, … (lists, such as
    ``retune_search``, as JSON text), led by the derived ``iae_total`` and ``ise_total``
    (the sums over the outputs). The columns of a study's ``results.parquet``.

    Parameters
    ----------
    metrics : mapping
        A metrics dict: metric names to values, per-signal metrics as dicts by name.

    Returns
    -------
    dict
        One flat row: ``iae_total`` and ``ise_total`` (where there are ``iae``/``ise``
        dicts), then every metric, a per-signal one as ``METRIC.NAME``.

    Examples
    --------
    >>> flatten({"iae": {"xD": 1.0, "xB": 2.0}, "fallbacks": 0, "retune_search": [1, 2]})
    {'iae_total': 3.0, 'iae.xD': 1.0, 'iae.xB': 2.0, 'fallbacks': 0, 'retune_search': '[1, 2]'}
    """
    row: dict[str, Any] = {}
    for key in ("iae", "ise"):
        if isinstance(metrics.get(key), Mapping):
            row[f"{key}_total"] = float(sum(metrics[key].values()))
    for key, value in metrics.items():
        if isinstance(value, Mapping):
            for name, v in value.items():
                row[f"{key}.{name}"] = v
        elif isinstance(value, (list, tuple)):
            row[key] = json.dumps(value)
        else:
            row[key] = value
    return row


#: The metrics of :class:`Metrics` that are dicts by output name, and by input name.
PER_OUTPUT = (
    "iae",
    "ise",
    "tail_peak_to_peak_output",
    "settling_time",
    "steady_state_offset",
    "cycle_verdict",
    "cycle_period",
    "cycle_regularity",
)
PER_INPUT = (
    "tail_peak_to_peak_valve",
    "valve_reversals",
    "valve_travel",
    "tail_valve_reversals",
    "valve_stuck_moves",
    "valve_stuck_fraction",
)
#: Metrics whose values are text (verdicts): not numeric columns.
TEXT_METRICS = ("limit_cycle_verdict", "cycle_verdict")
#: Metrics keyed by what happened in the run (the statuses of held steps): their columns
#: differ from run to run.
RUN_DEPENDENT = ("fallback_statuses",)


def numeric_columns(output_names: tuple[str, ...], input_names: tuple[str, ...]) -> list[str]:
    """The numeric columns (numbers, flags or ``None``) that :func:`flatten` makes of every
    run's :meth:`Metrics.to_dict`, in its order, known from the signal names alone (no run):
    ``iae_total``, ``ise_total``, then each metric, a per-signal one as ``METRIC.NAME``. Left
    out: the text verdicts (``TEXT_METRICS``) and ``fallback_statuses.STATUS``, whose
    columns are the statuses a run held with.

    Parameters
    ----------
    output_names, input_names : tuple of str
        The run's outputs and inputs.

    Returns
    -------
    list of str

    Examples
    --------
    >>> cols = numeric_columns(("xD", "xB"), ("reflux", "steam"))
    >>> cols[:4], "valve_reversals.steam" in cols, "limit_cycle_verdict" in cols
    (['iae_total', 'ise_total', 'iae.xD', 'iae.xB'], True, False)
    """
    cols = ["iae_total", "ise_total"]
    for key in Metrics.keys():
        if key in TEXT_METRICS or key in RUN_DEPENDENT:
            continue
        names = output_names if key in PER_OUTPUT else input_names if key in PER_INPUT else None
        cols += [key] if names is None else [f"{key}.{n}" for n in names]
    return cols


@dataclass(frozen=True)
class Metrics:
    """Every metric of one run; dicts are keyed by output or input name, values are plain
    Python numbers, strings, bools or ``None``. Times are in the model's time unit.

    Build it with :func:`compute`; :meth:`to_dict` / :meth:`from_dict` convert to and from
    a strategy's entry of ``metrics.json`` (what the runner adds, e.g. ``move_weight``, is
    kept in ``extra``).

    Parameters
    ----------
    iae, ise : dict
        Integral of absolute / squared error per output (:func:`iae`, :func:`ise`).
    iae_weighted : float
        IAE summed over the outputs with a non-zero weight.
    tail_peak_to_peak_output, steady_state_offset : dict
        Over the tail (the last ``tail_fraction`` of the run), per output.
    settling_time : dict
        Per output, ``None`` when not settled (:func:`settling_time`, its default band).
    tail_peak_to_peak_valve, valve_reversals, valve_travel, tail_valve_reversals : dict
        Per input (:func:`tail_peak_to_peak_valve`, :func:`valve_reversals`, …).
    valve_stuck_moves, valve_stuck_fraction : dict
        Per input: the command moved and the valve did not (:func:`valve_stuck`).
    oscillating : bool
        Some output's tail peak-to-peak is above its threshold: the run is still moving at
        its end, by a cycle or a slow transient. Not a cycle verdict (that is
        ``limit_cycle_verdict``); the experiments use it to say "still settling".
    limit_cycle, limit_cycle_verdict, limit_cycle_period
        The detector's verdict (:func:`~backlash_mpc.sim.cycles.detect_cycle`):
        ``limit_cycle_verdict`` is ``"cycle"``, ``"no cycle"`` or ``"too short to tell"``,
        ``limit_cycle`` is ``verdict == "cycle"``, the period is ``None`` without a cycle.
    cycle_verdict, cycle_period, cycle_regularity : dict
        The detector's verdict, period and regularity per output.
    max_command_violation : float
        The largest amount by which a command left its limits, in command units (0 when
        it never did; :func:`max_command_violation`).
    solve_time_median_s, solve_time_p95_s, solve_time_max_s, nodes_median, fallbacks
        :func:`solver_statistics` (solve times in seconds).
    fallback_statuses : dict
        Held steps by status.
    cycle : CycleReport or None
        The detector's evidence (each output's reason); not part of :meth:`to_dict`.
    extra : dict
        Further entries of a metrics dict, in :meth:`to_dict` after the metrics.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300), "standard")
    >>> m = compute(run)
    >>> m.limit_cycle_verdict, round(m.limit_cycle_period, 1), m.valve_reversals
    ('cycle', 70.6, {'reflux': 9, 'steam': 12})
    >>> Metrics.from_dict(m.to_dict()) == m  # the evidence (``cycle``) is not compared
    True
    """

    iae: dict[str, float]
    ise: dict[str, float]
    iae_weighted: float
    tail_peak_to_peak_output: dict[str, float]
    settling_time: dict[str, float | None]
    steady_state_offset: dict[str, float]
    tail_peak_to_peak_valve: dict[str, float]
    valve_reversals: dict[str, int]
    valve_travel: dict[str, float]
    tail_valve_reversals: dict[str, int]
    valve_stuck_moves: dict[str, int]
    valve_stuck_fraction: dict[str, float]
    oscillating: bool
    limit_cycle: bool
    limit_cycle_verdict: str
    limit_cycle_period: float | None
    cycle_verdict: dict[str, str]
    cycle_period: dict[str, float | None]
    cycle_regularity: dict[str, float | None]
    max_command_violation: float
    solve_time_median_s: float | None
    solve_time_p95_s: float | None
    solve_time_max_s: float | None
    nodes_median: float | None
    fallbacks: int
    fallback_statuses: dict[str, int]
    cycle: CycleReport | None = field(default=None, repr=False, compare=False)
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The metrics' names, in the order of :meth:`to_dict`.

        Returns
        -------
        tuple of str
            Every field but ``cycle`` and ``extra``.
        """
        return tuple(f.name for f in dataclasses.fields(cls) if f.name not in ("cycle", "extra"))

    def to_dict(self) -> dict[str, Any]:
        """The metrics as a JSON-serialisable dict (a strategy's entry of ``metrics.json``),
        then ``extra``.

        Returns
        -------
        dict
            The metrics by name (:meth:`keys`), then the entries of ``extra``.
        """
        out = {k: getattr(self, k) for k in self.keys()}
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Metrics:
        """The inverse of :meth:`to_dict` (``cycle`` is ``None``); keys that are not metrics
        go to ``extra``.

        Parameters
        ----------
        data : mapping
            A strategy's entry of ``metrics.json``.

        Returns
        -------
        Metrics

        Raises
        ------
        ValidationTypeError
            ``data`` is not a mapping.
        ValidationError
            Some metric is missing (the message names them).
        """
        if not isinstance(data, Mapping):
            raise ValidationTypeError("metrics", "a mapping of metric names to values", data)
        missing = [k for k in cls.keys() if k not in data]
        if missing:
            raise ValidationError("metrics", f"every metric ({', '.join(missing)} missing)", "<a part>")
        known = set(cls.keys())
        return cls(
            **{k: data[k] for k in cls.keys()}, extra={k: v for k, v in data.items() if k not in known}
        )

    def to_pandas(self) -> pd.DataFrame:
        """One row, the columns of a study's ``results.parquet`` for one strategy
        (:func:`flatten`); ``pandas.concat`` stacks the rows of several runs.

        Returns
        -------
        pandas.DataFrame
            One row; columns ``iae_total``, ``ise_total``, ``iae.NAME``, … .
        """
        import pandas as pd

        return pd.DataFrame([flatten(self.to_dict())])


def compute(
    result: SimulationResult,
    *,
    oscillation_threshold: ArrayLike | None = None,
    reversal_deadband: float = 1e-6,
    tail_fraction: float = 0.25,
    output_weight: ArrayLike | None = None,
    cycle_valves: Any = None,
    cycle_window: float = 0.75,
) -> Metrics:
    """Every metric of one run.

    Parameters
    ----------
    result : SimulationResult
        The run.
    oscillation_threshold : float or array_like of shape (p,), optional
        Per-output threshold of ``oscillating`` and of the limit-cycle detector
        (default 1e-3 for every output).
    reversal_deadband : float, default 1e-6
        ``deadband`` of :func:`valve_reversals`, of :func:`valve_stuck` and of the detector.
    tail_fraction : float, default 0.25
        ``fraction`` of the tail metrics (peak-to-peak, reversals, steady-state offset) and
        of ``oscillating``.
    output_weight : array_like of shape (p,), optional
        The controller's output weights: the detector judges, and ``iae_weighted`` sums,
        only the outputs with a non-zero weight (default: every output).
    cycle_valves : list of str, optional
        The valves the detector requires to reverse with a cycle (default: those with
        backlash in this run, or every valve when none has).
    cycle_window : float, default 0.75
        The share of the run, at its end, the detector judges.

    Returns
    -------
    Metrics
        Every metric, with the detector's evidence in ``cycle``.

    Raises
    ------
    ValidationError
        An option out of its range or a vector of the wrong length (the error names it).

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300), "standard")
    >>> m = compute(run, output_weight=[1.0, 0.0])  # judge and weigh xD only
    >>> m.limit_cycle_verdict, m.cycle_verdict, round(m.iae_weighted, 3), round(m.iae["xD"], 3)
    ('cycle', {'xD': 'cycle', 'xB': 'cycle'}, 7.49, 7.49)
    >>> m.to_pandas().columns[:4].tolist()
    ['iae_total', 'ise_total', 'iae.xD', 'iae.xB']
    """
    result = check_result(result)
    outs, ins = result.output_names, result.input_names
    p = len(outs)
    thr = (
        np.full(p, 1e-3)
        if oscillation_threshold is None
        else as_vector("oscillation_threshold", oscillation_threshold, p, minimum=0.0)
    )
    db = as_scalar("reversal_deadband", reversal_deadband, minimum=0.0)

    def by_name(names: tuple[str, ...], values: Any) -> dict[str, Any]:
        return {name: _plain(val) for name, val in zip(names, list(values), strict=True)}

    report = detect_cycle(
        result, threshold=thr, weights=output_weight, valves=cycle_valves, window=cycle_window, deadband=db
    )
    ts = float(result.sample_time)
    stuck_moves, stuck_share = valve_stuck(result, db)
    tail_pp = tail_peak_to_peak_output(result, tail_fraction)
    values: dict[str, Any] = dict(
        iae=by_name(outs, iae(result)),
        ise=by_name(outs, ise(result)),
        iae_weighted=iae_weighted(result, output_weight),
        tail_peak_to_peak_output=by_name(outs, tail_pp),
        settling_time=by_name(outs, settling_time(result)),
        steady_state_offset=by_name(outs, steady_state_offset(result, tail_fraction)),
        tail_peak_to_peak_valve=by_name(ins, tail_peak_to_peak_valve(result, tail_fraction)),
        valve_reversals=by_name(ins, valve_reversals(result, db)),
        valve_travel=by_name(ins, valve_travel(result)),
        tail_valve_reversals=by_name(ins, tail_valve_reversals(result, db, tail_fraction)),
        valve_stuck_moves=by_name(ins, stuck_moves),
        valve_stuck_fraction=by_name(ins, stuck_share),
        oscillating=bool(np.any(tail_pp > thr)),
        limit_cycle=report.limit_cycle,
        limit_cycle_verdict=report.verdict,
        limit_cycle_period=report.period(ts),
        cycle_verdict={n: o.verdict for n, o in report.outputs.items()},
        cycle_period={n: None if o.period is None else o.period * ts for n, o in report.outputs.items()},
        cycle_regularity={n: o.regularity for n, o in report.outputs.items()},
        max_command_violation=max_command_violation(result),
        **solver_statistics(result),
        fallback_statuses=fallback_statuses(result),
    )
    return Metrics(**values, cycle=report)


def summary(result: SimulationResult, **options: Any) -> dict[str, Any]:
    """``compute(result, **options).to_dict()``: the metrics as ``metrics.json`` holds them.

    Parameters
    ----------
    result : SimulationResult
        The run.
    **options
        The keyword options of :func:`compute`.

    Returns
    -------
    dict
        :meth:`Metrics.to_dict`.

    Raises
    ------
    ValidationError
        As for :func:`compute`.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> run = simulate_scenario(dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300), "standard")
    >>> summary(run, tail_fraction=0.5)["limit_cycle_verdict"]
    'cycle'
    """
    return compute(result, **options).to_dict()
