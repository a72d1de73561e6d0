"""Run a study (``study.py``) on Dask: one task per run (grid point × seed, every strategy),
or per group of runs that share their ideal loop (``task_groups``), results written
incrementally as parquet parts so that an interrupted sweep resumes where it stopped. See
``docs/studies.md``.

Output directory::

    DIR/study.json             the expanded study (grid, runs, base scenario)
    DIR/results/part-NNNNN.parquet   finished runs, written in chunks as they complete
    DIR/results.parquet        every run of the study, one row per run and strategy
    DIR/summary.md             mean / median of the metric per strategy and swept value
    DIR/plots/*.png            the metric against each swept parameter, heat maps per pair

``results.parquet``, ``summary.md`` and ``plots/`` are written once every run of the study
is in ``results/``: their presence means the sweep is complete. The summary and the plots
are drawn by ``sweep_report.py``.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import functools
import importlib
import json
import re
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._extras import require
from ..errors import BacklashMPCError
from ..sim.metrics import flatten, numeric_columns
from .cluster import DASK_FEATURE, SweepError, check_scheduler, dask_client, default_workers, run_on_dask
from .output import is_output_directory, make_output_directory, mark
from .progress import progress as progress_report
from .runner import json_text, run_scenario, simulate_scenario, write_parquet, write_text
from .scenario import ScenarioError, scenario_from_dict
from .study import Run, Study, load_study, run_id
from .sweep_report import DERIVED_METRICS, grid_value, plot_metric, summary_markdown

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

#: Wall-clock columns: the only ones that differ between two runs of the same sweep.
TIMING_COLUMNS = ("solve_time_median_s", "solve_time_p95_s", "solve_time_max_s")

DEFAULT_CHUNK_SIZE = 16


# --- one task -------------------------------------------------------------------------------------


#: One strategy's metrics.json entry as a flat row (the columns of results.parquet).
flatten_metrics = flatten


#: The valves' fields the ``ideal`` strategy does not read: it runs on the plant's valves with
#: their backlash and stiction removed (``Plant.without_backlash``).
IDEAL_DROPS = ("backlash", "stiction_static", "stiction_dynamic")

#: The most runs one task holds (runs that share their ideal loop go in one task).
MAX_GROUP = 8

# The ideal loops run so far in this task's group (by ideal_view's run id) and their metrics
# kept by run_scenario (``given_metrics``): set by run_group (and the serial sweep) around a
# group, read by run_task; None outside a group. A context variable, not a module global: a
# worker with several threads runs several groups at once.
_shared_ideal: contextvars.ContextVar[tuple[dict[str, Any], dict[Any, Any]] | None] = contextvars.ContextVar(
    "backlash_mpc_shared_ideal", default=None
)


def ideal_view(data: Mapping[str, Any]) -> dict[str, Any] | None:
    """The scenario dict the ``ideal`` strategy runs on: ``data`` with the valves' backlash
    set to zero and their stiction removed (:data:`IDEAL_DROPS`), which the ideal loop does
    not read (its valves are the plant's without backlash and stiction); every other field
    as given. Runs whose views are equal have the same ideal loop, so a sweep runs it once
    for them (a test checks, for backlash, stiction and wear cases, that the ideal loop on
    the view is the one on the scenario). None where the dict has no ``[valves]`` table.

    Parameters
    ----------
    data : mapping
        A scenario dict.

    Returns
    -------
    dict or None

    Examples
    --------
    >>> from backlash_mpc.workflow.study import load_study
    >>> study = load_study("cycle-map-shell")
    >>> views = [ideal_view(run.data) for run in study.runs[:8]]
    >>> views[0]["valves"]["backlash"], study.runs[0].data["valves"]["backlash"]
    ([0.0, 0.0, 0.0], [0.0, 0.01, 0.0])
    >>> views[0] == views[4], study.runs[0].values[3:], study.runs[4].values[3:]  # backlash only
    (True, (0.01, -0.025), (0.025, -0.025))
    """
    valves = data.get("valves")
    if not isinstance(valves, Mapping):
        return None
    view = {k: v for k, v in valves.items() if k not in IDEAL_DROPS}
    d = valves.get("backlash", 0.0)
    view["backlash"] = [0.0] * len(d) if isinstance(d, list) else 0.0
    return {**data, "valves": view}


def _ideal_key(data: Mapping[str, Any]) -> str | None:
    view = ideal_view(data)
    return None if view is None else run_id(view)


def _ideal_run(data: Mapping[str, Any], shared: dict[str, Any]) -> Any:
    """The ideal loop run on the scenario's :func:`ideal_view` (once per view in ``shared``);
    None where the view is not a valid scenario (the run then runs its own)."""
    view = ideal_view(data)
    if view is None:
        return None
    key = run_id(view)
    if key not in shared:
        try:
            reduced = scenario_from_dict(view)
        except ScenarioError:  # (e.g. a band change that needs the valves' own bands)
            return None
        shared[key] = simulate_scenario(reduced, "ideal")
    return shared[key]


def run_task(spec: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Run every strategy of one run's scenario; returns one flat row per strategy.

    ``spec`` holds ``run_id`` and ``data`` (the scenario dict). Within a group
    (:func:`sharing_ideal`, as :func:`run_group` runs it) the ``ideal`` strategy runs on the
    scenario's :func:`ideal_view` (the same loop), taken from a run before it in the group.

    Parameters
    ----------
    spec : mapping
        ``{"run_id": str, "data": dict}``.

    Returns
    -------
    list of dict
        Per strategy: ``run_id``, ``strategy`` and its metrics as flat columns.

    Examples
    --------
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> rows = run_task({"run_id": study.runs[0].run_id, "data": study.runs[0].data})
    >>> [row["strategy"] for row in rows], rows[0]["limit_cycle_verdict"]
    (['standard'], 'too short to tell')
    """
    scenario = scenario_from_dict(spec["data"])
    given = {}
    kept = None
    shared = _shared_ideal.get()
    if shared is not None and "ideal" in scenario.strategies:  # (alone: nothing to share it with)
        loops, kept = shared  # (the ideal's metrics kept too, for the runs whose scenarios agree)
        ideal = _ideal_run(spec["data"], loops)
        if ideal is not None:
            given["ideal"] = ideal
    run = run_scenario(scenario, given=given, given_metrics=kept)
    rows = []
    for name, me in run.metrics.items():
        row: dict[str, Any] = {"run_id": spec["run_id"], "strategy": name}
        row.update(flatten_metrics(me))
        rows.append(row)
    return rows


@contextlib.contextmanager
def sharing_ideal() -> Iterator[None]:
    """Within: :func:`run_task` keeps the ideal loops it runs for the next runs (one group).

    Yields
    ------
    None

    Examples
    --------
    >>> with sharing_ideal():
    ...     pass
    """
    token = _shared_ideal.set(({}, {}))
    try:
        yield
    finally:
        _shared_ideal.reset(token)


def run_group(spec: Mapping[str, Any]) -> tuple[list[list[dict[str, Any]]], str | None]:
    """Run a group of runs (:func:`run_task` on each, the ideal loop shared where their
    :func:`ideal_view` is the same); what a Dask worker executes.

    Parameters
    ----------
    spec : mapping
        ``{"runs": [{"run_id": str, "data": dict}, ...]}``.

    Returns
    -------
    rows : list of list of dict
        Per finished run, in order: its rows (as :func:`run_task`'s).
    error : str or None
        The project error (:class:`~backlash_mpc.errors.BacklashMPCError`) that stopped the
        next run, in words; None when every run finished.

    Examples
    --------
    >>> from backlash_mpc.workflow.cluster import group_spec
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["ideal", "standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> rows, error = run_group(group_spec(study.runs))
    >>> [[row["strategy"] for row in run] for run in rows], error
    ([['ideal', 'standard'], ['ideal', 'standard']], None)
    >>> rows[0][0]["iae_total"] == rows[1][0]["iae_total"]  # one ideal loop for both
    True
    """
    done: list[list[dict[str, Any]]] = []
    with sharing_ideal():
        for one in spec["runs"]:
            try:
                done.append(run_task(one))
            except BacklashMPCError as exc:
                return done, str(exc)
    return done, None


def task_groups(study: Study, runs: list[Run]) -> list[list[Run]]:
    """The runs in tasks: those whose ideal loop is the same (:func:`ideal_view`) together,
    at most :data:`MAX_GROUP` in one, in the order of each group's first run; one run a task
    where the study has no ideal strategy.

    Parameters
    ----------
    study : Study
        The study.
    runs : list of Run
        Its runs to do.

    Returns
    -------
    list of list of Run

    Examples
    --------
    >>> from backlash_mpc.workflow.study import load_study
    >>> study = load_study("cycle-map-shell")
    >>> groups = task_groups(study, study.runs)
    >>> len(study.runs), len(groups), {len(g) for g in groups}
    (252, 84, {3})
    >>> sorted(run.values[3] for run in groups[0])  # the three backlash sizes
    [0.01, 0.025, 0.05]
    """
    if "ideal" not in study.strategies:
        return [[r] for r in runs]
    groups: dict[str, list[list[Run]]] = {}
    for r in runs:
        key = _ideal_key(r.data) or r.run_id
        chunks = groups.setdefault(key, [[]])
        if len(chunks[-1]) >= MAX_GROUP:
            chunks.append([])
        chunks[-1].append(r)
    return [g for chunks in groups.values() for g in chunks]


# --- frames -------------------------------------------------------------------------------------------


def _frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    import pandas as pd

    df = pd.DataFrame.from_records(rows)
    for col in df.columns:
        if df[col].dtype == object and all(v is None or isinstance(v, float) for v in df[col]):
            df[col] = df[col].astype(float)
    return df


def _run_frame(study: Study) -> pd.DataFrame:
    """One row per run: grid columns, seed, point, repetition, run_id."""
    rows = []
    for r in study.runs:
        row: dict[str, Any] = {
            k.name: grid_value(k.values, v) for k, v in zip(study.grid, r.values, strict=True)
        }
        row.update(seed=r.seed, point=r.point, repetition=r.repetition, run_id=r.run_id)
        rows.append(row)
    return _frame(rows)


def _part_rows(run: Run, study: Study, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for row in rows:
        full: dict[str, Any] = {
            k.name: grid_value(k.values, v) for k, v in zip(study.grid, run.values, strict=True)
        }
        full.update(seed=run.seed, point=run.point, repetition=run.repetition)
        full.update(row)
        out.append(full)
    return out


def _parts(results: Path) -> list[Path]:
    return sorted(results.glob("part-*.parquet"))


def finished_run_ids(results: Path) -> set[str]:
    """The run ids already stored in ``results/`` (a part is written whole or not at all).

    Parameters
    ----------
    results : pathlib.Path
        A sweep's ``results/`` directory.

    Returns
    -------
    set of str

    Raises
    ------
    SweepError
        A part that cannot be read (the message names it).

    Examples
    --------
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> import pathlib, tempfile
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> out = pathlib.Path(tmp.name) / "sweep"
    >>> _ = run_sweep(study, out, workers=1, progress=False)
    >>> finished_run_ids(out / "results") == {run.run_id for run in study.runs}
    True
    """
    done: set[str] = set()
    parts = _parts(results)
    if not parts:  # (a fresh sweep: pandas is imported when its first part is written)
        return done
    import pandas as pd

    for p in parts:
        try:
            done.update(pd.read_parquet(p, columns=["run_id"])["run_id"].tolist())
        except Exception as exc:  # a part that cannot be read: name it, never guess
            raise SweepError(f"{p}: unreadable result part ({exc}); delete it to rerun its runs") from None
    return done


class _PartWriter:
    """Buffers finished runs and writes them as ``part-NNNNN.parquet`` (write, then rename)."""

    def __init__(self, directory: Path, chunk_size: int, flush_seconds: float) -> None:
        self.directory = directory
        self.chunk_size = max(1, int(chunk_size))
        self.flush_seconds = flush_seconds
        existing = [int(m.group(1)) for p in _parts(directory) if (m := re.match(r"part-(\d+)", p.name))]
        self.index = max(existing, default=-1) + 1
        self.rows: list[dict[str, Any]] = []
        self.runs = 0
        self.last = time.monotonic()
        self.written: list[Path] = []

    def add(self, rows: list[dict[str, Any]]) -> None:
        self.rows.extend(rows)
        self.runs += 1
        if self.runs >= self.chunk_size or time.monotonic() - self.last >= self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        self.last = time.monotonic()
        if not self.rows:
            return
        path = self.directory / f"part-{self.index:05d}.parquet"
        write_parquet(path, _frame(self.rows))
        self.written.append(path)
        self.index += 1
        self.rows, self.runs = [], 0


def collect_results(study: Study, results: Path) -> tuple[pd.DataFrame, int]:
    """The study's rows from the parts in ``results/`` (rows of runs no longer in the study
    are left out), sorted by grid point, repetition and strategy; and how many runs are missing.

    The grid columns come from the study, the metrics from the parts.

    Parameters
    ----------
    study : Study
        The study.
    results : pathlib.Path
        Its sweep's ``results/`` directory.

    Returns
    -------
    frame : pandas.DataFrame
        One row per run and strategy: the grid columns, ``seed``, ``strategy``, the
        metrics, ``point``, ``repetition`` and ``run_id``.
    missing : int
        Runs of the study not in ``results/`` yet.

    Examples
    --------
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> import pathlib, tempfile
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> out = pathlib.Path(tmp.name) / "sweep"
    >>> _ = run_sweep(study, out, workers=1, progress=False)
    >>> frame, missing = collect_results(study, out / "results")
    >>> frame[["valves.backlash[0]", "strategy"]].values.tolist(), missing
    ([[0.0125, 'standard'], [0.025, 'standard']], 0)
    """
    import pandas as pd

    frames = [pd.read_parquet(p) for p in _parts(results)]
    index = _run_frame(study)
    if not frames:
        return index.iloc[0:0], len(study.runs)
    metrics = pd.concat(frames, ignore_index=True)
    metrics = metrics.drop_duplicates(["run_id", "strategy"], keep="first")
    id_cols = [c for c in index.columns if c != "run_id"]
    metrics = metrics.drop(columns=[c for c in id_cols if c in metrics.columns])
    df = index.merge(metrics, on="run_id", how="inner")
    rank = {s: i for i, s in enumerate(study.strategies)}
    df["_rank"] = df["strategy"].map(lambda s: rank.get(s, len(rank)))
    df = df.sort_values(["point", "repetition", "_rank"], kind="stable").drop(columns="_rank")
    first = [*study.keys, "seed", "strategy"]
    last = ["point", "repetition", "run_id"]
    middle = [c for c in df.columns if c not in first and c not in last]
    df = df[first + middle + last].reset_index(drop=True)
    missing = len(set(index["run_id"]) - set(df["run_id"]))
    return df, missing


# --- summary and plots (the tables and figures: sweep_report.py) ---------------------------------


def metric_names(study: Study) -> list[str]:
    """The metric columns every run of this study produces, known from its scenario's
    outputs and inputs without running it (:func:`~backlash_mpc.sim.metrics.numeric_columns`
    and every strategy's ``move_weight.NAME``). A run may have more (``fallback_statuses.STATUS``,
    ``valve_state_estimate.…``, ``identified.…``): :func:`run_sweep` looks for a metric not
    named here in a trial run (:func:`trial_metric_names`).

    Parameters
    ----------
    study : Study
        The study.

    Returns
    -------
    list of str
        The numeric columns (``iae_total``, ``iae.NAME``, …, ``move_weight.NAME``).

    Examples
    --------
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> metric_names(study)[:4]
    ['iae_total', 'ise_total', 'iae.xD', 'iae.xB']
    """
    sc = scenario_from_dict(study.runs[0].data)
    return numeric_columns(sc.output_names, sc.input_names) + [f"move_weight.{n}" for n in sc.input_names]


def trial_metric_names(study: Study) -> list[str]:
    """Every metric column of a short trial run of the study's first scenario (the standard
    strategy, until the scenario's last event): :func:`metric_names` and the columns a run
    has only by what happened in it.

    Parameters
    ----------
    study : Study
        The study whose first run is tried.

    Returns
    -------
    list of str
        The trial run's numeric columns, then any ``move_weight.NAME`` it lacked.

    Examples
    --------
    >>> from backlash_mpc.workflow.study import load_study
    >>> study = load_study("cycle-map-shell")
    >>> trial_metric_names(study) == metric_names(study)
    True
    """
    sc = scenario_from_dict(study.runs[0].data)
    last = max((e.at_sample for e in (*sc.disturbances, *sc.setpoint_changes)), default=0)
    sc = dataclasses.replace(sc, steps=max(2, last + 1))
    row = flatten_metrics(run_scenario(sc, ["standard"]).metrics["standard"])
    names = [k for k, v in row.items() if not isinstance(v, str)]
    names += [f"move_weight.{n}" for n in sc.input_names if f"move_weight.{n}" not in names]
    return names


# --- the sweep ------------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Parameters
    ----------
    out : pathlib.Path
        The output directory.
    total_runs : int
        The study's runs.
    skipped : int
        Runs already in ``results/`` before this call.
    ran : int
        Runs finished by this call.
    complete : bool
        Every run is in ``results/`` (then ``results.parquet``, ``summary.md`` and the
        plots are written).
    workers : int
        Worker processes the runs were spread over.
    elapsed_s : float
        Seconds of the whole call.
    compute_s : float
        Seconds from the first submitted run to the last result (no cluster start-up).
    metric : str
        The metric summarised and plotted.
    frame : pandas.DataFrame, optional
        The results when complete.
    summary : str, default ""
        ``summary.md``'s text when complete.
    figures : list of pathlib.Path
        The plots written.

    Examples
    --------
    >>> import pathlib
    >>> result = SweepResult(pathlib.Path("out"), 4, 0, 4, True, 1, 2.5, 2.0, "iae_total")
    >>> result.runs_per_second
    2.0
    """

    out: Path
    total_runs: int
    skipped: int  # runs already in results/ before this call
    ran: int  # runs finished by this call
    complete: bool
    workers: int  # worker threads the runs were spread over
    elapsed_s: float  # the whole call
    compute_s: float  # from the first submitted run to the last result (no cluster start-up)
    metric: str
    frame: Any = None  # the results DataFrame when complete
    summary: str = ""
    figures: list[Path] = field(default_factory=list)

    @property
    def runs_per_second(self) -> float:
        """Runs finished per second of compute (NaN when none ran)."""
        return self.ran / self.compute_s if self.compute_s > 0 else float("nan")


@dataclass(frozen=True)
class StudyReport:
    """The writing of a complete sweep's ``results.parquet``, ``summary.md`` and plots (of
    ``metric``), to be done now or elsewhere (a plain object: a study set draws one study's
    in another process while the next study runs); calling it writes them.

    Parameters
    ----------
    out : pathlib.Path
        The sweep's output directory.
    frame : pandas.DataFrame
        Its complete results.
    study : Study
        The study.
    metric : str
        The metric summarised and plotted.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> out = pathlib.Path(tmp.name) / "sweep"
    >>> later = []
    >>> result = run_sweep(study, out, workers=1, progress=False, reports=later)
    >>> result.summary, (out / "summary.md").exists()
    ('', False)
    >>> figures, summary = later[0]()
    >>> [p.name for p in figures], summary.startswith("# Sweep: backlash size")
    (['iae_total-vs-valves.backlash-0.png'], True)
    """

    out: Path
    frame: Any
    study: Study
    metric: str

    def __call__(self) -> tuple[list[Path], str]:
        """Write the files; returns the figures and the summary's text."""
        study, df, metric = self.study, self.frame, self.metric
        return write_results(
            self.out,
            df,
            lambda plots: plot_metric(study, df, metric, plots),
            lambda figures: summary_markdown(study, df, metric, figures),
        )


def _prepare(out: Path, resume: bool, force: bool) -> None:
    results = out / "results"
    if resume and not force:
        if out.exists() and not out.is_dir():
            raise SweepError(f"{out}: exists and is not a directory")
        if out.exists() and any(out.iterdir()) and not results.is_dir():
            raise SweepError(f"{out}: not a sweep output directory (no results/); use --force to replace it")
    else:
        if not force and results.is_dir() and any(results.iterdir()):
            raise SweepError(f"{out}: holds a sweep (use --resume to continue it, or --force to start over)")
    if not out.is_dir() or not resume or force:
        make_output_directory(out, force)
    results.mkdir(parents=True, exist_ok=True)
    if not is_output_directory(out):  # a sweep an earlier version started
        mark(out)
    for tmp in results.glob(".part-*.tmp"):  # a part being written when the last sweep stopped
        tmp.unlink()


def _describe_run(study: Study, run: Run) -> str:
    vals = ", ".join(f"{k} = {json.dumps(v)}" for k, v in zip(study.keys, run.values, strict=True))
    return f"run {run.point}/{run.repetition} (seed {run.seed}{', ' + vals if vals else ''})"


def run_sweep(
    study: Study | str | Path,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    *,
    force: bool = False,
    metric: str | None = None,
    max_runs: int | None = None,
    flush_seconds: float = 30.0,
    reports: list[StudyReport] | None = None,
) -> SweepResult:
    """Run every run of ``study`` not yet in ``out/results/`` and, once all are there, write
    ``results.parquet``, ``summary.md`` and the plots of ``metric`` (default: the study's,
    ``iae_total``).

    ``workers``: number of local worker processes (default: the usable cores; 1 runs in this
    process without Dask). ``scheduler``: the address of an existing Dask scheduler
    (``tcp://host:port``) to submit to instead. ``resume``: keep the finished runs in ``out``
    and run the rest (without it a non-empty ``out`` is refused unless ``force``, which
    deletes it). ``chunk_size``: finished runs per parquet part (a part is also written every
    ``flush_seconds`` and when the sweep stops for any reason). ``max_runs``: stop after this
    many runs (the rest can be resumed).

    Parameters
    ----------
    study : Study or str or pathlib.Path
        The study, a study file or a shipped study's name.
    out : str or pathlib.Path
        The output directory.
    workers : int, optional
        Local worker processes, ``>= 1`` (default the usable cores; 1 runs in this process).
    scheduler : str, optional
        An existing Dask scheduler's address, instead of ``workers``.
    resume : bool, default False
        Keep the finished runs in ``out`` and run the rest.
    progress : bool, default True
        Print a progress line.
    chunk_size : int, default 16
        Finished runs per parquet part.
    force : bool, default False
        Replace a non-empty ``out``.
    metric : str, optional
        The metric summarised and plotted (default the study's).
    max_runs : int, optional
        Stop after this many runs.
    flush_seconds : float, default 30.0
        Write a part at least this often, in seconds.
    reports : list, optional
        Where to leave the writing of ``results.parquet``, ``summary.md`` and the plots of a
        complete sweep, as a ``sweep.StudyReport`` whose call writes them and returns the
        result's ``figures`` and ``summary`` (a study set's ``run_study_set`` draws one
        study's while the next one runs); default: written before this returns.

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepError
        Conflicting or bad options, an output directory that holds something else, an
        unreadable part, a metric the runs do not produce, or a failed run (named by its
        grid values and seed).
    MissingExtraError
        The ``studies`` extra (Dask, pyarrow) is not installed.

    Examples
    --------
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> import pathlib, tempfile
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> out = pathlib.Path(tmp.name) / "sweep"
    >>> _ = run_sweep(study, out, workers=1, progress=False)
    >>> result = run_sweep(study, out, workers=1, progress=False, resume=True)  # nothing left to run
    >>> result.complete, result.total_runs, result.skipped, result.ran, result.frame.shape[0]
    (True, 2, 2, 0, 2)
    >>> sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    ['plots', 'results', 'results.parquet', 'study.json', 'summary.md']
    """
    t0 = time.perf_counter()
    require("studies", "backlash-mpc sweep", "pyarrow")
    if not isinstance(study, Study):
        study = load_study(study)
    out = Path(out)
    if workers is not None and scheduler is not None:
        raise SweepError("--workers and --scheduler: give one or the other")
    if scheduler is not None:
        check_scheduler(scheduler)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepError(f"--workers: expected a whole number >= 1, got {workers!r}")
    if max_runs is not None and max_runs < 0:
        raise SweepError(f"--max-runs: expected a whole number >= 0, got {max_runs!r}")
    if scheduler is not None or (len(study.runs) > 1 and (workers or default_workers()) > 1):
        require("studies", DASK_FEATURE, "dask", "distributed")
    metric = metric or study.metric
    known = metric_names(study)
    if metric not in known:  # a column a run has only by what happens in it
        known = trial_metric_names(study)
    if metric not in known:
        raise SweepError(f"--metric: expected one of {', '.join(known)}, got {metric!r}")

    description = study.describe()
    description["library_version"] = importlib.import_module("backlash_mpc").__version__
    study_text = json_text(description, nonfinite="string")  # before anything is created
    fresh = force or not out.exists() or (out.is_dir() and not any(out.iterdir()))
    _prepare(out, resume, force)
    try:
        write_text(out / "study.json", study_text + "\n")
        results = out / "results"
        done_ids = finished_run_ids(results)
        pending: list[Run] = []
        seen: set[str] = set()
        for r in study.runs:
            if r.run_id not in done_ids and r.run_id not in seen:
                pending.append(r)
                seen.add(r.run_id)
        skipped = len(study.runs) - len(pending)
        if max_runs is not None:
            pending_now = pending[:max_runs]
        else:
            pending_now = pending
        if pending:  # what is there is about to be out of date
            remove_results(out)

        writer = _PartWriter(results, chunk_size, flush_seconds)
        ran = 0
        n_workers = 1
        t_ready = t_last = time.perf_counter()
        with progress_report("rate", eta=True, enabled=progress) as bar:
            task = bar.add_task(study.name, total=len(study.runs), completed=skipped, rate="")

            def on_done(run: Run, rows: list[dict[str, Any]]) -> None:
                nonlocal ran, t_last
                t_last = time.perf_counter()
                writer.add(_part_rows(run, study, rows))
                ran += 1
                rate = ran / max(t_last - t_ready, 1e-9)
                bar.update(task, advance=1, rate=f"{rate:.1f} runs/s")

            try:
                groups = task_groups(study, pending_now)
                n = min(workers or default_workers(), len(groups))
                if groups and scheduler is None and n == 1:
                    t_ready = time.perf_counter()
                    # run_group's loop, but each run handed over as it finishes: run_group
                    # returns a group's rows at its end, and a Ctrl-C would lose them
                    for group in groups:
                        with sharing_ideal():
                            for run in group:
                                try:
                                    rows = run_task({"run_id": run.run_id, "data": run.data})
                                except BacklashMPCError as exc:
                                    raise SweepError(f"{_describe_run(study, run)}: {exc}") from None
                                on_done(run, rows)
                elif groups:
                    where = scheduler or f"{n} local workers"
                    bar.update(task, rate=f"starting {where}…")
                    with dask_client(n, scheduler) as (client, n_workers):
                        window = max(16, 8 * n_workers)
                        t_ready = time.perf_counter()
                        describe = functools.partial(_describe_run, study)
                        run_on_dask(client, run_group, groups, window, on_done, describe)
            finally:
                writer.flush()
    except BaseException:
        # a sweep that fails before its first run is saved leaves nothing behind
        if fresh and not _parts(out / "results"):
            shutil.rmtree(out, ignore_errors=True)
        raise
    t_end = time.perf_counter()

    df, missing = collect_results(study, results)
    res = SweepResult(
        out=out,
        total_runs=len(study.runs),
        skipped=skipped,
        ran=ran,
        complete=missing == 0,
        workers=n_workers,
        elapsed_s=t_end - t0,
        compute_s=t_last - t_ready if ran else 0.0,
        metric=metric,
    )
    if res.complete:
        res.frame = df

        report = StudyReport(out, df, study, metric)
        if reports is None:
            res.figures, res.summary = report()
        else:
            reports.append(report)
    return res


def remove_results(out: Path) -> None:
    """Delete a sweep's ``results.parquet``, ``summary.md`` and ``plots/`` (out of date).

    Parameters
    ----------
    out : pathlib.Path
        The sweep's output directory.

    Examples
    --------
    >>> from backlash_mpc.workflow.study import loads_study
    >>> study = loads_study('''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> import pathlib, tempfile
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> out = pathlib.Path(tmp.name) / "sweep"
    >>> _ = run_sweep(study, out, workers=1, progress=False)
    >>> remove_results(out)
    >>> sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    ['results', 'study.json']
    """
    for stale in ("results.parquet", "summary.md"):
        (out / stale).unlink(missing_ok=True)
    shutil.rmtree(out / "plots", ignore_errors=True)


def write_results(
    out: Path,
    frame: pd.DataFrame,
    plot: Callable[[Path], list[Path]],
    summarise: Callable[[list[Path]], str],
) -> tuple[list[Path], str]:
    """Write a complete sweep's ``results.parquet``, its figures (``plot`` into ``plots/``)
    and ``summary.md`` (``summarise`` of the figures); returns the figures and the summary.

    Parameters
    ----------
    out : pathlib.Path
        The output directory.
    frame : pandas.DataFrame
        The complete results.
    plot : callable
        Draws the figures into the directory it is given; returns their paths.
    summarise : callable
        The summary's text, given the figures.

    Returns
    -------
    figures : list of pathlib.Path
    summary : str

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import pandas as pd
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> out = pathlib.Path(tmp.name)
    >>> figures, text = write_results(out, pd.DataFrame({"a": [1]}), lambda d: [], lambda f: "# done")
    >>> sorted(p.name for p in out.iterdir()), text
    (['results.parquet', 'summary.md'], '# done')
    """
    write_parquet(out / "results.parquet", frame)
    figures = plot(out / "plots")
    summary = summarise(figures)
    write_text(out / "summary.md", summary)
    return figures, summary


__all__ = [
    "DERIVED_METRICS",
    "SweepError",
    "StudyReport",
    "SweepResult",
    "TIMING_COLUMNS",
    "collect_results",
    "finished_run_ids",
    "flatten_metrics",
    "ideal_view",
    "metric_names",
    "plot_metric",
    "run_sweep",
    "run_group",
    "run_task",
    "sharing_ideal",
    "summary_markdown",
    "task_groups",
    "trial_metric_names",
]
