"""Study files (TOML): a base scenario, fixed changes to it, a full-factorial grid over any
of its fields and seeded repetitions. See ``docs/studies.md`` for the format.

A study expands into *runs*: one per grid point and repetition, each a complete scenario
dict (validated with :func:`~backlash_mpc.workflow.scenario.scenario_from_dict`) with its own seed.
Every error names its path in the study file, e.g. ``grid."valves.backlash[5]": expected
an index below 2 …`` or ``grid."valves.backlash[0]"[2]: expected a value < half the
command range (0.5), got 0.7``.

Field paths are dotted keys with ``[i]`` indices into the scenario dict, as the scenario
file writes them: ``valves.backlash[0]``, ``controller.move_weight[1]``,
``simulation.noise_std``, ``simulation.disturbance[0].value``. A grid key of the form
``"TARGET / REFERENCE"`` sweeps a ratio: at every point ``TARGET = value × REFERENCE``
(e.g. ``"strategies.backlash_estimate[0] / valves.backlash[0]"``, the estimate as a
fraction of the true backlash, whatever the backlash of that point).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .fieldpath import FieldPath, format_path, get_field, overlap, parse_path, set_field
from .scenario import (
    ScenarioError,
    _integer,
    _keys,
    _str,
    _table,
    _text,
    case_names,
    check_strategy_list,
    parse_toml,
    read_toml,
    scenario_from_dict,
)
from .scenario_checks import copy_data
from .scenario_plant import inline_profiles

_STUDY = {"name", "description", "base", "repetitions", "seed", "strategies", "metric", "set", "grid"}

#: Columns of ``results.parquet`` besides the grid keys and the metrics.
RESERVED_COLUMNS = ("seed", "strategy", "point", "repetition", "run_id")

#: At most this many runs (grid points × repetitions) in one study, unless the caller raises
#: the limit (``run_limit=``, ``sweep --run-limit``): a larger grid is refused before it is
#: expanded.
MAX_RUNS = 20_000


def check_run_count(count: int, limit: int | None, path: str = "grid") -> None:
    """Refuse ``count`` runs above ``limit`` (default :data:`MAX_RUNS`), saying how to raise it.

    Parameters
    ----------
    count : int
        Grid points times repetitions.
    limit : int or None
        The largest allowed; ``None``: :data:`MAX_RUNS`.
    path : str, default "grid"
        The key named in the error.

    Raises
    ------
    ScenarioError
        ``count`` is above the limit.

    Examples
    --------
    >>> check_run_count(600, None)
    >>> check_run_count(30_000, None)
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: grid: expected at most 20,000 runs ... got 30000
    """
    limit = MAX_RUNS if limit is None else limit
    if count > limit:
        raise ScenarioError(
            path,
            f"at most {limit:,} runs (grid points × repetitions; raise the limit with "
            "--run-limit N, or run_limit=N in the API)",
            count,
        )


@dataclass(frozen=True)
class GridKey:
    """One grid key: the field it sets, the field a ratio is taken of, and its values.

    Parameters
    ----------
    name : str
        The key as written (the results' column name).
    target : tuple
        The field path it sets.
    reference : tuple or None
        For a ratio key (``"TARGET / REFERENCE"``), the field the value multiplies.
    values : tuple
        Its values, in the order written.

    Examples
    --------
    >>> text = '''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard", "inverse"]
    ... repetitions = 2
    ... [set]
    ... "simulation.steps" = 60
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... '''
    >>> key = loads_study(text).grid[0]
    >>> key.name, key.values, key.is_ratio
    ('valves.backlash[0]', (0.0125, 0.025), False)
    """

    name: str
    target: FieldPath
    reference: FieldPath | None
    values: tuple[Any, ...]

    @property
    def is_ratio(self) -> bool:
        return self.reference is not None

    def apply(self, data: dict[str, Any], value: Any, label: str) -> None:
        """Set this key's field of the scenario dict ``data`` (in place) to ``value``, or for
        a ratio to ``value`` times the reference field.

        Parameters
        ----------
        data : dict
            A scenario dict.
        value : object
            One of the key's values.
        label : str
            The key's name in errors.

        Raises
        ------
        ScenarioError
            The field does not fit ``data``, or a ratio's reference is not a non-zero number.
        """
        if self.reference is None:
            set_field(data, self.target, value, label)
            return
        ref = get_field(data, self.reference, label)
        if isinstance(ref, bool) or not isinstance(ref, (int, float)):
            raise ScenarioError(label, f"{format_path(self.reference)} to be a number", ref)
        if ref == 0:  # every ratio would give the same run
            raise ScenarioError(
                label, f"a ratio of a non-zero reference ({format_path(self.reference)} is 0 here)", ref
            )
        set_field(data, self.target, float(value) * float(ref), label)


@dataclass(frozen=True)
class Run:
    """One closed-loop run of the study: a grid point and a repetition (every strategy).

    Parameters
    ----------
    point : int
        The grid point's index.
    repetition : int
        The repetition's index.
    seed : int
        The run's noise seed (the base seed plus the repetition).
    values : tuple
        The grid values of the point, in the order of :attr:`Study.grid`.
    data : dict
        The complete scenario dict.
    run_id : str
        A hash of ``data``: identical scenarios share results.

    Examples
    --------
    >>> text = '''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard", "inverse"]
    ... repetitions = 2
    ... [set]
    ... "simulation.steps" = 60
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... '''
    >>> run = loads_study(text).runs[1]
    >>> run.point, run.repetition, run.seed, run.values
    (0, 1, 1, (0.0125,))
    """

    point: int
    repetition: int
    seed: int
    values: tuple[Any, ...]  # the grid values of the point, in the order of Study.grid
    data: dict[str, Any]  # the complete scenario dict
    run_id: str  # a hash of ``data``: identical scenarios share results


@dataclass(frozen=True)
class Study:
    """A validated study: its grid and the runs it expands into.

    Built by :func:`load_study` or :func:`loads_study`; ``docs/studies.md`` has the format.

    Parameters
    ----------
    name, description : str
        ``name`` and ``description``.
    source : str
        The study file's path (empty for text).
    base_source : str
        The base scenario's path, or ``"inline"``.
    base : dict
        The base scenario dict after ``seed``, ``strategies`` and ``[set]``.
    repetitions : int
        Seeded repetitions per grid point.
    strategies : tuple of str
        The strategies every run compares.
    metric : str
        The metric summarised and plotted (default ``iae_total``).
    grid : tuple of GridKey
        The ``[grid]`` keys (full factorial).
    runs : tuple of Run
        Every grid point times repetition.
    data : dict
        The file's content as parsed.

    Examples
    --------
    >>> text = '''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard", "inverse"]
    ... repetitions = 2
    ... [set]
    ... "simulation.steps" = 60
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... '''
    >>> study = loads_study(text)
    >>> study.keys, study.n_points, len(study.runs), study.strategies, study.metric
    (('valves.backlash[0]',), 2, 4, ('standard', 'inverse'), 'iae_total')
    """

    name: str
    description: str
    source: str
    base_source: str  # the base scenario's path, or "inline"
    base: dict[str, Any]  # the base scenario dict after ``seed``, ``strategies`` and ``[set]``
    repetitions: int
    strategies: tuple[str, ...]
    metric: str
    grid: tuple[GridKey, ...]
    runs: tuple[Run, ...]
    data: dict[str, Any]

    @property
    def keys(self) -> tuple[str, ...]:
        """The grid keys, as written in the study (the column names of the results)."""
        return tuple(k.name for k in self.grid)

    @property
    def swept(self) -> tuple[str, ...]:
        """The grid keys with more than one value."""
        return tuple(k.name for k in self.grid if len(k.values) > 1)

    @property
    def n_points(self) -> int:
        """The number of grid points."""
        return math.prod(len(k.values) for k in self.grid)

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable record of the study (written as ``study.json``).

        Returns
        -------
        dict
            Name, description, source, base, repetitions, strategies, metric, grid,
            number of points and runs, and the base scenario.
        """
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "base": self.base_source,
            "repetitions": self.repetitions,
            "strategies": list(self.strategies),
            "metric": self.metric,
            "grid": {k.name: list(k.values) for k in self.grid},
            "points": self.n_points,
            "runs": len(self.runs),
            "base_scenario": self.base,
        }


# --- errors ------------------------------------------------------------------------------------


def _blame(exc: ScenarioError, candidates: list[tuple[str, FieldPath]], context: str = "") -> ScenarioError:
    """Re-raise a scenario error under the study key that caused it (``grid."KEY"[i]``)."""
    label, target = (candidates[0][0], format_path(candidates[0][1])) if candidates else ("study", "")
    f = exc.field
    for lab, path in candidates:
        t = format_path(path)
        if f == t or f.startswith((t + "[", t + ".")) or t.startswith((f + "[", f + ".")):
            label, target = lab, t
            break
    expected = exc.expected
    if exc.field != target:
        expected += f" at {exc.field}"
    if context:
        expected += f" ({context})"
    return ScenarioError(label, expected, exc.got)


def _quoted(key: str) -> str:
    return json.dumps(key, ensure_ascii=False)


def _validate(data: dict[str, Any], candidates: list[tuple[str, FieldPath]], context: str = "") -> None:
    try:
        scenario_from_dict(data)
    except ScenarioError as exc:
        raise _blame(exc, candidates, context) from None


def run_id(data: Mapping[str, Any]) -> str:
    """A short hash of a scenario dict: the key under which a run's results are stored.

    Parameters
    ----------
    data : mapping
        A scenario dict.

    Returns
    -------
    str
        20 hexadecimal digits of its SHA-256 (keys sorted: the same content, the same id).

    Examples
    --------
    >>> run_id({"a": 1, "b": 2}) == run_id({"b": 2, "a": 1}), len(run_id({"a": 1}))
    (True, 20)
    """
    text = json.dumps(data, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


# --- the loader --------------------------------------------------------------------------------


def _resolve_base(value: Any, base_dir: Path | None) -> tuple[dict[str, Any], str, str]:
    """The base scenario dict, where it came from, and the error prefix for its fields."""
    if isinstance(value, Mapping):  # (profile files relative to the study file, read now)
        return inline_profiles(copy.deepcopy(dict(value)), base_dir), "inline", "base."
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError("base", "a scenario path, a shipped case name, or a [base] table", value)
    candidate = (base_dir or Path.cwd()) / value
    path: Path | None = candidate if candidate.is_file() else None
    if path is None and "/" not in value and "\\" not in value:
        name = value[:-5] if value.endswith(".toml") else value
        if name in case_names():
            path = Path(str(resources.files("backlash_mpc") / "cases")) / f"{name}.toml"
    if path is None:
        raise ScenarioError(
            "base",
            f"a scenario file relative to the study file, or a shipped case ({', '.join(case_names())})",
            value,
        )
    data = read_toml(path, "scenario file", "base")
    return inline_profiles(data, path.parent), str(path), f"base ({value}): "


def _grid_keys(grid_table: Mapping[str, Any], repetitions: int, run_limit: int | None) -> list[GridKey]:
    """The ``[grid]`` table's keys, checked: a field path or a ratio of two, each value once,
    no two keys on the same field."""
    grid: list[GridKey] = []
    for key, values in grid_table.items():
        label = f"grid.{_quoted(key)}"
        parts = [p.strip() for p in key.split("/")]
        try:
            if len(parts) > 2:
                raise ValueError(key)
            target = parse_path(parts[0])
            reference = parse_path(parts[1]) if len(parts) == 2 else None
        except ValueError:
            raise ScenarioError(
                label,
                "a dotted field path such as valves.backlash[0], or a ratio TARGET / REFERENCE",
                key,
            ) from None
        if key in RESERVED_COLUMNS:
            raise ScenarioError(label, f"a key other than {', '.join(RESERVED_COLUMNS)}", key)
        if not isinstance(values, list) or not values:
            raise ScenarioError(label, "a non-empty list of values", values)
        check_run_count(len(values) * repetitions, run_limit)
        first: dict[str, int] = {}
        for i, v in enumerate(values):
            if reference is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ScenarioError(f"{label}[{i}]", "a number (a ratio)", v)
            j = first.setdefault(json.dumps(v, sort_keys=True), i)
            if j != i:
                raise ScenarioError(f"{label}[{i}]", f"each value once (same as [{j}])", v)
        if reference is not None and overlap(target, reference):
            raise ScenarioError(label, "a ratio of two different fields", key)
        for other in grid:
            if overlap(other.target, target):
                raise ScenarioError(
                    label, f"a field no other grid key sets (also set by {_quoted(other.name)})", key
                )
        grid.append(GridKey(key, target, reference, tuple(values)))
    for k in grid:
        for other in grid:
            if k.reference is not None and other.reference is not None and overlap(k.reference, other.target):
                raise ScenarioError(
                    f"grid.{_quoted(k.name)}", "a ratio of a field that is not itself set as a ratio", k.name
                )
    return grid


def _runs(
    base: dict[str, Any],
    grid: list[GridKey],
    order: list[GridKey],
    labels: dict[str, str],
    repetitions: int,
) -> list[Run]:
    """Every grid point × repetition as a complete scenario dict, each point validated (an
    error names the values of the point)."""

    runs: list[Run] = []
    for point, idx in enumerate(itertools.product(*(range(len(k.values)) for k in grid))):
        chosen = {k.name: i for k, i in zip(grid, idx, strict=True)}
        d = copy_data(base)
        for k in order:
            k.apply(d, k.values[chosen[k.name]], labels[k.name])
        if len(grid) > 1:
            context = "with " + ", ".join(
                f"{_quoted(k.name)} = {json.dumps(k.values[chosen[k.name]])}" for k in grid
            )
            _validate(
                d, [(f"{labels[k.name]}[{chosen[k.name]}]", k.target) for k in reversed(order)], context
            )
        seed0 = int(d.get("simulation", {}).get("seed", 0))
        values = tuple(k.values[chosen[k.name]] for k in grid)
        for rep in range(repetitions):
            dr = copy_data(d)
            dr["simulation"]["seed"] = seed0 + rep
            runs.append(Run(point, rep, seed0 + rep, values, dr, run_id(dr)))
    return runs


def study_from_dict(
    data: Mapping[str, Any], source: str = "", base_dir: Path | None = None, *, run_limit: int | None = None
) -> Study:
    """Validate a parsed study (a dict as TOML gives it) and expand it into its runs.

    ``base_dir`` is the directory a base path is relative to (the study file's; default: the
    current directory).

    Parameters
    ----------
    data : mapping
        The parsed study file.
    source : str, default ""
        Where it came from.
    base_dir : pathlib.Path, optional
        The directory a base path is relative to.
    run_limit : int, optional
        The most runs allowed (default :data:`MAX_RUNS`); checked before expanding.

    Returns
    -------
    Study

    Raises
    ------
    ScenarioError
        A bad key or value of the study or of the base scenario at some grid value; the
        error names the study key (``grid."valves.backlash[0]"[1]``), or too many runs.

    Examples
    --------
    >>> text = '''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard", "inverse"]
    ... repetitions = 2
    ... [set]
    ... "simulation.steps" = 60
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... '''
    >>> len(study_from_dict(parse_toml(text)).runs)
    4
    >>> study_from_dict(parse_toml(text.replace("0.0125, 0.025", "0.0125, 0.7")))
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: grid."valves.backlash[0]"[1]: expected ... got 0.7
    """
    top = _table(data, "")
    _keys(top, "", _STUDY, {"name", "base"})
    name = _text(top, "name", "")
    if not name.strip():
        raise ScenarioError("name", "a non-empty string", name)
    description = _text(top, "description", "", default="")
    repetitions = _integer(top.get("repetitions", 1), "repetitions", minimum=1, maximum=100_000)
    metric = _str(top, "metric", "", default="iae_total")

    base, base_source, prefix = _resolve_base(top["base"], base_dir)
    try:
        scenario_from_dict(base)
    except ScenarioError as exc:
        if prefix == "base.":
            raise ScenarioError(f"base.{exc.field}", exc.expected, exc.got) from None
        raise ScenarioError(f"{prefix}{exc.field}", exc.expected, exc.got) from None

    fixed: list[tuple[str, FieldPath]] = []
    if "seed" in top:
        seed = _integer(top["seed"], "seed", minimum=0, maximum=2**62)
        base.setdefault("simulation", {})["seed"] = seed
        fixed.append(("seed", ("simulation", "seed")))
    if "strategies" in top:
        run = check_strategy_list(top["strategies"], "strategies")
        if not isinstance(base.get("strategies", {}), dict):
            raise ScenarioError(f"{prefix}strategies", "a table", base["strategies"])
        base.setdefault("strategies", {})["run"] = list(run)
        fixed.append(("strategies", ("strategies", "run")))

    sets = _table(top.get("set", {}), "set")
    for key, value in sets.items():
        label = f"set.{_quoted(key)}"
        try:
            path = parse_path(key)
        except ValueError:
            raise ScenarioError(label, "a dotted field path such as valves.backlash[0]", key) from None
        set_field(base, path, value, label)
        fixed.append((label, path))
    _validate(base, list(reversed(fixed)))

    grid = _grid_keys(_table(top.get("grid", {}), "grid"), repetitions, run_limit)
    # Plain keys first (in the order written), then the ratios, so that a ratio's reference
    # has its value for this point.
    order = [k for k in grid if not k.is_ratio] + [k for k in grid if k.is_ratio]
    labels = {k.name: f"grid.{_quoted(k.name)}" for k in grid}

    check_run_count(math.prod(len(k.values) for k in grid) * repetitions, run_limit)

    # Each value on its own (the others at the base), so that an error names the value.
    # (A path that does not fit the base is the key's error; a value the scenario rejects is
    # the value's.)
    for k in grid:
        for i, v in enumerate(k.values):
            d = copy.deepcopy(base)
            k.apply(d, v, labels[k.name])
            _validate(d, [(f"{labels[k.name]}[{i}]", k.target)])

    runs = _runs(base, grid, order, labels, repetitions)
    strategies = tuple(scenario_from_dict(runs[0].data).strategies)
    return Study(
        name=name,
        description=description,
        source=source,
        base_source=base_source,
        base=base,
        repetitions=repetitions,
        strategies=strategies,
        metric=metric,
        grid=tuple(grid),
        runs=tuple(runs),
        data=copy.deepcopy(dict(top)),
    )


def study_names() -> list[str]:
    """Names of the study files shipped with the package.

    Returns
    -------
    list of str
        Sorted.

    Examples
    --------
    >>> "robustness" in study_names()
    True
    """
    root = resources.files("backlash_mpc") / "cases" / "studies"
    if not root.is_dir():
        return []
    return sorted(Path(str(f)).stem for f in root.iterdir() if str(f).endswith(".toml"))


def resolve_study_path(path: str | Path) -> Path:
    """A path to a study file, or the shipped study of that name.

    Parameters
    ----------
    path : str or pathlib.Path
        A study file, or a shipped study's name.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ScenarioError
        Neither an existing file nor a shipped study.

    Examples
    --------
    >>> resolve_study_path("robustness").name
    'robustness.toml'
    """
    p = Path(path)
    if p.is_file():
        return p
    name = p.name[:-5] if p.name.endswith(".toml") else p.name
    if str(path) == p.name and name in study_names():
        return Path(str(resources.files("backlash_mpc") / "cases" / "studies")) / f"{name}.toml"
    shipped = ", ".join(study_names()) or "none"
    raise ScenarioError(str(path), f"an existing study file or a shipped study ({shipped})", "<no such file>")


def load_study(path: str | Path, run_limit: int | None = None) -> Study:
    """Read and validate a study file (a path, or the name of a shipped study); more than
    ``run_limit`` runs (default :data:`MAX_RUNS`) are refused before they are expanded.

    Parameters
    ----------
    path : str or pathlib.Path
        A study file, or a shipped study's name (``backlash-mpc cases`` lists them).
    run_limit : int, optional
        The most runs allowed.

    Returns
    -------
    Study

    Raises
    ------
    ScenarioError
        No such file, a bad study (the error names the key), or too many runs.

    Examples
    --------
    >>> load_study("robustness", run_limit=100)
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: grid: expected at most 100 runs ... got 600
    """
    p = resolve_study_path(path)
    data = read_toml(p, "study file", str(path))
    return study_from_dict(data, source=str(p), base_dir=p.parent, run_limit=run_limit)


def loads_study(text: str, base_dir: Path | None = None) -> Study:
    """Validate a study given as TOML text (a base path is relative to ``base_dir``).

    Parameters
    ----------
    text : str
        A study file's content.
    base_dir : pathlib.Path, optional
        The directory a base path is relative to (default the current directory).

    Returns
    -------
    Study

    Raises
    ------
    ScenarioError
        A bad study (the error names the key).

    Examples
    --------
    >>> text = '''
    ... name = "backlash size"
    ... base = "wood-berry-cycle"
    ... strategies = ["standard", "inverse"]
    ... repetitions = 2
    ... [set]
    ... "simulation.steps" = 60
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... '''
    >>> [(run.values, run.seed) for run in loads_study(text).runs]
    [((0.0125,), 0), ((0.0125,), 1), ((0.025,), 0), ((0.025,), 1)]
    """
    return study_from_dict(parse_toml(text), base_dir=base_dir)


__all__ = [
    "GridKey",
    "MAX_RUNS",
    "RESERVED_COLUMNS",
    "Run",
    "Study",
    "format_path",
    "get_field",
    "load_study",
    "loads_study",
    "parse_path",
    "resolve_study_path",
    "run_id",
    "set_field",
    "study_from_dict",
    "study_names",
]
