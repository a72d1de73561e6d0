"""Study sets: several studies run one after the other and compared on the grid keys they
share (e.g. the same map on two plants). See ``docs/studies.md``.

A study set is a TOML file with a ``[studies]`` table (label → study file or shipped study
name) instead of a base and a grid::

    name = "cycle-map"
    metric = "limit_cycle"
    [studies]
    shell = "cycle-map-shell"
    wood-berry = "cycle-map-wood-berry"
    [quick]                           # --quick: the same studies on a small grid
    set = { "simulation.steps" = 600 }
    grid = { "controller.irv_weight[1]" = [0.3, 10.0] }

Output directory::

    DIR/study-set.json         the set: its studies, metric and whether it ran --quick
    DIR/LABEL/                 each study's own sweep output (see ``sweep.py``)
    DIR/results.parquet        every study's results, with a ``study`` column (the label)
    DIR/summary.md             the metric per study, strategy and value of each shared key
    DIR/plots/METRIC-by-study-x-KEY.png   heat maps: study × value of the key, per strategy

As for a single study, the combined files are written once every run of every study is done.
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import math
import multiprocessing
import threading
from collections.abc import Mapping
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._extras import require
from .output import make_output_directory
from .runner import write_json
from .scenario import ScenarioError, _keys, _str, _table, _text, read_toml
from .study import Study, resolve_study_path, study_from_dict, study_names
from .sweep_report import _columns_of, _numeric, _slug, place_panels

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

_SET = {"name", "description", "studies", "metric", "quick"}
_QUICK = {"set", "grid"}

#: The column of the combined results that names each row's study (its label in the set).
STUDY_COLUMN = "study"


@dataclass(frozen=True)
class StudySet:
    """A validated study set: its studies, in the order of the file, under their labels.

    Parameters
    ----------
    name, description : str
        ``name`` and ``description``.
    source : str
        The set file's path (empty for a parsed dict).
    metric : str
        The metric summarised and plotted (default ``iae_total``).
    studies : tuple of (str, Study)
        The studies under their labels (``[studies]``).
    quick : bool, default False
        Whether the studies are their ``[quick]`` version.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.scenario import parse_toml
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> for label, base in (("cycle", "wood-berry-cycle"), ("e1", "wood-berry-e1")):
    ...     _ = (folder / f"{label}.toml").write_text(f'''
    ... name = "{label}"
    ... base = "{base}"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> text = '''
    ... name = "two cases"
    ... [studies]
    ... cycle = "cycle.toml"
    ... e1 = "e1.toml"
    ... '''
    >>> sset = study_set_from_dict(parse_toml(text), base_dir=folder)
    >>> sset.labels, sset.shared_keys, sset.total_runs
    (('cycle', 'e1'), ('valves.backlash[0]',), 4)
    """

    name: str
    description: str
    source: str
    metric: str
    studies: tuple[tuple[str, Study], ...]
    quick: bool = False

    @property
    def labels(self) -> tuple[str, ...]:
        """The studies' labels, in the file's order."""
        return tuple(label for label, _ in self.studies)

    @property
    def shared_keys(self) -> tuple[str, ...]:
        """Grid keys swept (more than one value) in every study of the set, in the first
        study's order."""
        first = self.studies[0][1].swept
        return tuple(k for k in first if all(k in st.swept for _, st in self.studies[1:]))

    @property
    def total_runs(self) -> int:
        """The runs of every study together."""
        return sum(len(st.runs) for _, st in self.studies)

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable record of the set (written as ``study-set.json``).

        Returns
        -------
        dict
            Name, description, source, metric, ``quick``, each study's file and run count,
            and the shared keys.
        """
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "metric": self.metric,
            "quick": self.quick,
            "studies": {label: st.source for label, st in self.studies},
            "runs": {label: len(st.runs) for label, st in self.studies},
            "shared_keys": list(self.shared_keys),
        }


def is_study_set(path: str | Path) -> bool:
    """Whether ``path`` (a file or a shipped study name) is a study set (has ``[studies]``).

    Parameters
    ----------
    path : str or pathlib.Path
        A study file or a shipped study's name.

    Returns
    -------
    bool
        False also for a path that is neither.

    Examples
    --------
    >>> is_study_set("cycle-map"), is_study_set("robustness"), is_study_set("no-such-study")
    (True, False, False)
    """
    try:
        p = resolve_study_path(path)
    except ScenarioError:
        return False
    return "studies" in read_toml(p, "study file")


def _apply_quick(data: dict[str, Any], quick: Mapping[str, Any], label: str) -> set[str]:
    """The study dict with the set's quick ``set`` merged into its ``[set]`` and the quick
    ``grid`` values replacing those of the keys it sweeps; returns the grid keys replaced."""
    sets = dict(_table(data.get("set", {}), f"studies.{label} set"))
    sets.update(quick.get("set", {}))
    data["set"] = sets
    grid = dict(_table(data.get("grid", {}), f"studies.{label} grid"))
    replaced = set()
    for key, values in quick.get("grid", {}).items():
        if key in grid:
            grid[key] = copy.deepcopy(values)
            replaced.add(key)
    data["grid"] = grid
    return replaced


def study_set_from_dict(
    data: Mapping[str, Any],
    source: str = "",
    base_dir: Path | None = None,
    quick: bool = False,
    run_limit: int | None = None,
) -> StudySet:
    """Validate a parsed study set and load its studies (with ``quick``: their small version).

    A study path is relative to ``base_dir`` (the set file's directory), else a shipped study.
    Errors name the set's key (``studies.shell``, ``quick.grid``) and, inside a study, that
    study's key as well.

    Parameters
    ----------
    data : mapping
        The parsed set file.
    source : str, default ""
        Where it came from.
    base_dir : pathlib.Path, optional
        The directory study paths are relative to.
    quick : bool, default False
        Load the studies' small version (the set's ``[quick]`` table).
    run_limit : int, optional
        The most runs of each study.

    Returns
    -------
    StudySet

    Raises
    ------
    ScenarioError
        A bad key of the set or of one of its studies (the error names both), a study used
        twice, or ``quick`` without a ``[quick]`` table.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.scenario import parse_toml
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> for label, base in (("cycle", "wood-berry-cycle"), ("e1", "wood-berry-e1")):
    ...     _ = (folder / f"{label}.toml").write_text(f'''
    ... name = "{label}"
    ... base = "{base}"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> text = '''
    ... name = "two cases"
    ... [studies]
    ... cycle = "cycle.toml"
    ... e1 = "e1.toml"
    ... '''
    >>> sset = study_set_from_dict(parse_toml(text), base_dir=folder)
    >>> [(label, study.name, len(study.runs)) for label, study in sset.studies]
    [('cycle', 'cycle', 2), ('e1', 'e1', 2)]
    """
    top = _table(data, "")
    _keys(top, "", _SET, {"name", "studies"})
    name = _text(top, "name", "")
    if not name.strip():
        raise ScenarioError("name", "a non-empty string", name)
    description = _text(top, "description", "", default="")
    metric = _str(top, "metric", "", default="iae_total")
    table = _table(top["studies"], "studies")
    if not table:
        raise ScenarioError("studies", "at least one study (label = study file)", "<none>")
    q: Mapping[str, Any] = {}
    if "quick" in top:
        q = _table(top["quick"], "quick")
        _keys(q, "quick", _QUICK, set())
        for key in _QUICK & set(q):
            _table(q[key], f"quick.{key}")
    elif quick:
        raise ScenarioError("quick", "a [quick] table (--quick runs the set's small version)", "<nothing>")
    studies: list[tuple[str, Study]] = []
    used: set[str] = set()
    root = base_dir or Path.cwd()
    for label, ref in table.items():
        if label == STUDY_COLUMN or not isinstance(ref, str):
            raise ScenarioError(f"studies.{label}", "a study file or a shipped study name", ref)
        local = root / ref
        path = local if local.is_file() else _shipped(ref, f"studies.{label}")
        sdata = read_toml(path, "study file")
        if "studies" in sdata:
            raise ScenarioError(f"studies.{label}", "a study (a set may not contain a set)", ref)
        if quick:
            used |= _apply_quick(sdata, q, label)
        try:
            st = study_from_dict(sdata, source=str(path), base_dir=path.parent, run_limit=run_limit)
        except ScenarioError as exc:
            raise ScenarioError(f"studies.{label} ({ref}): {exc.field}", exc.expected, exc.got) from None
        if STUDY_COLUMN in st.keys:
            raise ScenarioError(f"studies.{label}", f"no grid key named {STUDY_COLUMN!r}", ref)
        studies.append((label, st))
    if quick:
        unused = sorted(set(q.get("grid", {})) - used)
        if unused:
            raise ScenarioError(
                f'quick.grid."{unused[0]}"', "a grid key of one of the studies", "<no study has it>"
            )
    return StudySet(name, description, source, metric, tuple(studies), quick)


def _shipped(ref: str, label: str) -> Path:
    try:
        return resolve_study_path(ref)
    except ScenarioError:
        raise ScenarioError(
            label,
            f"a study file relative to the set file, or a shipped study ({', '.join(study_names())})",
            ref,
        ) from None


def load_study_set(path: str | Path, quick: bool = False, run_limit: int | None = None) -> StudySet:
    """Read and validate a study set file (a path, or the name of a shipped one).

    Parameters
    ----------
    path : str or pathlib.Path
        A study set file or a shipped one's name.
    quick : bool, default False
        Load the studies' small version.
    run_limit : int, optional
        The most runs of each study.

    Returns
    -------
    StudySet

    Raises
    ------
    ScenarioError
        No such file, or a bad set (the error names the key).

    Examples
    --------
    >>> sset = load_study_set("cycle-map", quick=True)
    >>> sset.labels, sset.metric, sset.shared_keys
    (('shell', 'wood-berry'), 'limit_cycle', ('controller.irv_weight[1]',))
    """
    p = resolve_study_path(path)
    data = read_toml(p, "study set file")
    return study_set_from_dict(data, source=str(p), base_dir=p.parent, quick=quick, run_limit=run_limit)


# --- combined results ---------------------------------------------------------------------------


def _is_flag(values: Any) -> bool:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return bool(v.size) and bool(np.all((v == 0) | (v == 1)))


def _cell(x: float, flag: bool) -> str:
    if not math.isfinite(x):
        return "–"
    return f"{100 * x:.0f} %" if flag else f"{x:.4g}"


def combined_frame(frames: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Every study's results in one table, the study's label first (columns a study lacks
    are empty for its rows).

    Parameters
    ----------
    frames : mapping of str to pandas.DataFrame
        Each study's results, by label.

    Returns
    -------
    pandas.DataFrame
        With a ``study`` column first.

    Examples
    --------
    >>> import pandas as pd
    >>> both = combined_frame({"shell": pd.DataFrame({"iae_total": [1.0]}), "wb": pd.DataFrame({"x": [2]})})
    >>> both.columns.tolist(), both["study"].tolist()
    (['study', 'iae_total', 'x'], ['shell', 'wb'])
    """
    import pandas as pd

    parts = [df.assign(**{STUDY_COLUMN: label}) for label, df in frames.items()]
    df = pd.concat(parts, ignore_index=True, sort=False)
    return df[[STUDY_COLUMN] + [c for c in df.columns if c != STUDY_COLUMN]]


def _strategies(sset: StudySet) -> list[str]:
    out: list[str] = []
    for _, st in sset.studies:
        out += [s for s in st.strategies if s not in out]
    return out


def _values(df: pd.DataFrame, key: str) -> list[Any]:
    vals = list(dict.fromkeys(df[key].dropna().tolist()))
    if all(isinstance(v, (int, float)) for v in vals):
        vals = sorted(vals)
    return vals


def _mean(df: pd.DataFrame, metric: str) -> float:
    return float(_numeric(df, metric).mean()) if len(df) else math.nan


def summary_markdown(sset: StudySet, df: pd.DataFrame, metric: str, figures: list[Path]) -> str:
    """The metric per study and strategy, overall and by each shared key (Markdown). A 0/1
    metric (``limit_cycle``) is given as the share of runs, in percent.

    Parameters
    ----------
    sset : StudySet
        The set.
    df : pandas.DataFrame
        The combined results (:func:`combined_frame`).
    metric : str
        The metric summarised.
    figures : list of pathlib.Path
        The heat maps, listed at the end.

    Returns
    -------
    str
        ``summary.md``.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.scenario import parse_toml
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> for label, base in (("cycle", "wood-berry-cycle"), ("e1", "wood-berry-e1")):
    ...     _ = (folder / f"{label}.toml").write_text(f'''
    ... name = "{label}"
    ... base = "{base}"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> text = '''
    ... name = "two cases"
    ... [studies]
    ... cycle = "cycle.toml"
    ... e1 = "e1.toml"
    ... '''
    >>> sset = study_set_from_dict(parse_toml(text), base_dir=folder)
    >>> result = run_study_set(sset, folder / "out", workers=1, progress=False)
    >>> summary_markdown(sset, result.frame, "iae_total", []).splitlines()[0]
    '# Study set: two cases'
    """
    df = _columns_of(df, STUDY_COLUMN, "strategy", metric, *sset.shared_keys)
    flag = _is_flag(df[metric])
    what = f"share of runs with `{metric}`" if flag else f"mean of `{metric}`"
    strategies = _strategies(sset)
    lines = [f"# Study set: {sset.name}{' (quick version)' if sset.quick else ''}", ""]
    if sset.description:
        lines += [sset.description, ""]
    lines += [
        "Studies: "
        + ", ".join(f"`{label}` ({len(st.runs)} runs, in `{label}/`)" for label, st in sset.studies)
        + f". Each cell is the {what}.",
        "",
        "## Overall",
        "",
        "| study | " + " | ".join(strategies) + " |",
        "|---|" + "---|" * len(strategies),
    ]
    for label in sset.labels:
        sub = df[df[STUDY_COLUMN] == label]
        cells = [_cell(_mean(sub[sub["strategy"] == s], metric), flag) for s in strategies]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for key in sset.shared_keys:
        cols = [(label, s) for label in sset.labels for s in strategies]
        lines += [
            "",
            f"## By `{key}`",
            "",
            f"The {what} over the other grid keys and the seeds.",
            "",
            f"| `{key}` | " + " | ".join(f"{label} {s}" for label, s in cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for v in _values(df, key):
            cells = []
            for label, s in cols:
                sub = df[(df[STUDY_COLUMN] == label) & (df["strategy"] == s) & (df[key] == v)]
                cells.append(_cell(_mean(sub, metric), flag))
            lines.append(f"| {v:g} | " if isinstance(v, float) else f"| {v} | ")
            lines[-1] += " | ".join(cells) + " |"
    if figures:
        lines += ["", "## Figures", ""] + [f"![{p.stem}](plots/{p.name})" for p in figures]
    return "\n".join(lines) + "\n"


def plot_by_study(sset: StudySet, df: pd.DataFrame, metric: str, directory: Path) -> list[Path]:
    """For each shared key, a heat map of the metric: one row per study, one column per value
    of the key, one panel per strategy, each cell annotated (a 0/1 metric in percent).

    Parameters
    ----------
    sset : StudySet
        The set.
    df : pandas.DataFrame
        The combined results.
    metric : str
        The metric plotted.
    directory : pathlib.Path
        Where the figures go (created).

    Returns
    -------
    list of pathlib.Path
        The figures written.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.scenario import parse_toml
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> for label, base in (("cycle", "wood-berry-cycle"), ("e1", "wood-berry-e1")):
    ...     _ = (folder / f"{label}.toml").write_text(f'''
    ... name = "{label}"
    ... base = "{base}"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> text = '''
    ... name = "two cases"
    ... [studies]
    ... cycle = "cycle.toml"
    ... e1 = "e1.toml"
    ... '''
    >>> sset = study_set_from_dict(parse_toml(text), base_dir=folder)
    >>> result = run_study_set(sset, folder / "out", workers=1, progress=False)
    >>> [p.name for p in plot_by_study(sset, result.frame, "iae_total", folder / "plots")]
    ['iae_total-by-study-x-valves.backlash-0.png']
    """
    import numpy as np
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    directory.mkdir(parents=True, exist_ok=True)
    df = _columns_of(df, STUDY_COLUMN, "strategy", metric, *sset.shared_keys)
    flag = _is_flag(df[metric])
    strategies = _strategies(sset)
    paths = []
    for key in sset.shared_keys:
        vals = _values(df, key)
        grids = []
        for s in strategies:
            g = np.full((len(sset.labels), len(vals)), np.nan)
            for i, label in enumerate(sset.labels):
                for j, v in enumerate(vals):
                    sub = df[(df[STUDY_COLUMN] == label) & (df["strategy"] == s) & (df[key] == v)]
                    g[i, j] = _mean(sub, metric)
            grids.append(g)
        allv = np.concatenate([g.ravel() for g in grids])
        finite = allv[np.isfinite(allv)]
        if finite.size == 0:
            continue
        norm = Normalize(0.0, 1.0) if flag else Normalize(float(finite.min()), float(finite.max()))
        n = len(strategies)
        fig = Figure(figsize=(0.55 * len(vals) * n + 2.4, 0.5 * len(sset.labels) + 2.2))
        axes = np.atleast_1d(fig.subplots(1, n, sharey=True))
        im = None
        for ax, s, g in zip(axes, strategies, grids, strict=True):
            im = ax.imshow(g, origin="upper", aspect="auto", norm=norm, cmap="magma_r" if flag else "viridis")
            ax.set_xticks(range(len(vals)), [f"{v:g}" if isinstance(v, float) else str(v) for v in vals])
            ax.tick_params(axis="x", labelsize=8, labelrotation=45)
            ax.set_yticks(range(len(sset.labels)), list(sset.labels))
            ax.set_xlabel(key, fontsize=8)
            ax.set_title(s, fontsize=10)
            for i in range(g.shape[0]):
                for j in range(g.shape[1]):
                    if np.isfinite(g[i, j]):
                        light = float(norm(g[i, j])) < 0.5  # magma_r / viridis: light below half
                        colour = ("k" if light else "w") if flag else ("w" if light else "k")
                        text = f"{100 * g[i, j]:.0f}%" if flag else f"{g[i, j]:.3g}"
                        ax.text(j, i, text, ha="center", va="center", fontsize=7, color=colour)
        label = f"share of runs with {metric}" if flag else f"mean {metric}"
        title = f"{sset.name}: {'share of runs with ' if flag else 'mean '}{metric} by study and {key}"
        place_panels(fig, axes.reshape(1, -1), n, im, label, title, shrink=0.9)
        path = directory / f"{_slug(metric)}-by-study-x-{_slug(key)}.png"
        fig.savefig(path, dpi=110)
        paths.append(path)
    return paths


# --- running ------------------------------------------------------------------------------------


@dataclass
class StudySetResult:
    """What :func:`run_study_set` did; ``parts`` holds each study's :class:`SweepResult`.

    Parameters
    ----------
    out : pathlib.Path
        The output directory.
    parts : dict of str to SweepResult
        Each study's sweep, by label.
    complete : bool
        Every run of every study is done (then the combined files are written).
    metric : str
        The metric summarised.
    frame : pandas.DataFrame, optional
        The combined results when complete.
    summary : str, default ""
        ``summary.md``'s text when complete.
    figures : list of pathlib.Path
        The heat maps written.

    Examples
    --------
    >>> import pathlib
    >>> StudySetResult(pathlib.Path("out"), {}, False, "iae_total").ran
    0
    """

    out: Path
    parts: dict[str, Any]
    complete: bool
    metric: str
    frame: Any = None
    summary: str = ""
    figures: list[Path] = field(default_factory=list)

    @property
    def ran(self) -> int:
        """Runs finished by this call, over every study."""
        return sum(p.ran for p in self.parts.values())

    @property
    def compute_s(self) -> float:
        """Seconds of compute over every study."""
        return sum(p.compute_s for p in self.parts.values())


def _warm_up_drawing() -> None:
    """The drawing process's imports, done while the first study runs."""
    importlib.import_module("backlash_mpc.workflow.sweep")
    importlib.import_module("matplotlib.figure")
    importlib.import_module("pandas")


def run_study_set(
    sset: StudySet | str | Path,
    out: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    *,
    force: bool = False,
    metric: str | None = None,
    max_runs: int | None = None,
    quick: bool = False,
) -> StudySetResult:
    """Sweep each study of the set into ``out/LABEL/`` (as :func:`~.sweep.run_sweep`), then,
    once every study is complete, write the combined ``results.parquet``, ``summary.md`` and
    heat maps. ``resume`` continues every study; ``max_runs`` bounds the runs of this call
    over the whole set; ``quick`` loads the set's small version when given a path.

    Parameters
    ----------
    sset : StudySet or str or pathlib.Path
        The set, a set file or a shipped set's name.
    out : str or pathlib.Path
        The output directory.
    workers : int, optional
        Local worker processes (default the usable cores; 1 runs in this process).
    scheduler : str, optional
        An existing Dask scheduler's address.
    resume : bool, default False
        Keep the finished runs and run the rest.
    progress : bool, default True
        Print progress.
    force : bool, default False
        Replace a non-empty ``out``.
    metric : str, optional
        The metric summarised (default the set's).
    max_runs : int, optional
        Stop after this many runs over the whole set.
    quick : bool, default False
        Load the set's small version (when given a path).

    Returns
    -------
    StudySetResult

    Raises
    ------
    SweepError
        As for :func:`~backlash_mpc.workflow.sweep.run_sweep`.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.scenario import parse_toml
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> for label, base in (("cycle", "wood-berry-cycle"), ("e1", "wood-berry-e1")):
    ...     _ = (folder / f"{label}.toml").write_text(f'''
    ... name = "{label}"
    ... base = "{base}"
    ... strategies = ["standard"]
    ... [set]
    ... "simulation.steps" = 30
    ... [grid]
    ... "valves.backlash[0]" = [0.0125, 0.025]
    ... ''')
    >>> text = '''
    ... name = "two cases"
    ... [studies]
    ... cycle = "cycle.toml"
    ... e1 = "e1.toml"
    ... '''
    >>> sset = study_set_from_dict(parse_toml(text), base_dir=folder)
    >>> result = run_study_set(sset, folder / "out", workers=1, progress=False)
    >>> result.complete, result.ran, result.frame[["study", "valves.backlash[0]"]].values.tolist()
    (True, 4, [['cycle', 0.0125], ['cycle', 0.025], ['e1', 0.0125], ['e1', 0.025]])
    >>> sorted(p.name for p in (folder / "out").iterdir() if not p.name.startswith("."))
    ['cycle', 'e1', 'plots', 'results.parquet', 'study-set.json', 'summary.md']
    """
    from .cluster import check_scheduler, dask_client, default_workers, workers_ignore_ctrl_c
    from .sweep import StudyReport, SweepError, remove_results, run_sweep, write_results

    require("studies", "backlash-mpc sweep", "pyarrow")
    if not isinstance(sset, StudySet):
        sset = load_study_set(sset, quick=quick)
    out = Path(out)
    if scheduler is not None:
        check_scheduler(scheduler)
    metric = metric or sset.metric
    if resume and not force:
        if out.exists() and not out.is_dir():
            raise SweepError(f"{out}: exists and is not a directory")
    if not out.is_dir() or not resume or force:
        make_output_directory(out, force)
    write_json(out / "study-set.json", sset.describe())
    parts: dict[str, Any] = {}
    left = max_runs
    drawn: list[tuple[Any, Future[tuple[list[Path], str]]]] = []
    many = sum(len(st.runs) > 1 for _, st in sset.studies) > 1
    local = scheduler is None and many and (workers or default_workers()) > 1
    # each study's results and plots are written while the next study runs (and the cluster
    # shuts down); this waits for every one of them before it returns or raises. Beside a
    # local cluster, whose scheduler runs in this process, in a process of their own: drawn
    # in a thread here, they held the interpreter's lock the scheduler needs to hand out runs
    # (the next study's sweep took twice as long)
    drawing: Executor = (
        ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        if local
        else ThreadPoolExecutor(1, thread_name_prefix="backlash-mpc-report")
    )
    with drawing:
        with contextlib.ExitStack() as stack:
            if local:
                # one local cluster for all the studies (each would start and warm up its own)
                client, _ = stack.enter_context(dask_client(workers or default_workers(), None))
                scheduler, workers = client.scheduler.address, None
                with workers_ignore_ctrl_c():  # (the drawing process starts now, as the workers did)
                    drawing.submit(_warm_up_drawing)
            for label, st in sset.studies:
                reports: list[StudyReport] = []
                res = run_sweep(
                    st,
                    out / label,
                    workers=workers,
                    scheduler=scheduler,
                    resume=True,
                    progress=progress,
                    metric=metric,
                    max_runs=left,
                    reports=reports,
                )
                drawn += [(res, drawing.submit(report)) for report in reports]
                parts[label] = res
                if left is not None:
                    left = max(0, left - res.ran)
            # the runs are done: a local cluster shuts down (in a thread: it waits on its
            # processes) while the combined files are drawn here and the last study's report
            # there
            closing = threading.Thread(target=stack.close, name="backlash-mpc-cluster-close")
            if local:
                closing.start()
            try:
                result = StudySetResult(out, parts, all(p.complete for p in parts.values()), metric)
                remove_results(out)
                if result.complete:
                    df = combined_frame({label: p.frame for label, p in parts.items()})
                    result.figures, result.summary = write_results(
                        out,
                        df,
                        lambda plots: plot_by_study(sset, df, metric, plots),
                        lambda figures: summary_markdown(sset, df, metric, figures),
                    )
                    result.frame = df
            finally:
                if local:
                    closing.join()
        try:
            for res, f in drawn:
                res.figures, res.summary = f.result()  # (an error writing a study's files is raised here)
        except BaseException:
            remove_results(out)  # (no combined files without every study's)
            raise
    return result


__all__ = [
    "STUDY_COLUMN",
    "StudySet",
    "StudySetResult",
    "combined_frame",
    "is_study_set",
    "load_study_set",
    "plot_by_study",
    "run_study_set",
    "study_set_from_dict",
    "summary_markdown",
]
