"""The tables and figures of a finished sweep (``sweep.py``): grid values as stored in their
columns, ``summary.md`` (mean / median of the metric per strategy and swept value) and the
plots (the metric against each swept parameter, heat maps per pair of parameters)."""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .study import Study

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

#: Metrics computed from the per-signal ones (not in metrics.json).
DERIVED_METRICS = {
    "iae_total": "the sum of IAE over the outputs",
    "ise_total": "the sum of ISE over the outputs",
}


def grid_value(values: tuple[Any, ...], value: Any) -> Any:
    """A grid value as stored in its column: numbers as float (int if every value is), lists
    and tables as JSON text.

    Parameters
    ----------
    values : tuple
        The grid key's values.
    value : object
        One of them.

    Returns
    -------
    object

    Examples
    --------
    >>> grid_value((1, 2.5), 1), grid_value((1, 2), 1), grid_value(([0.1, 0.2], [0.3, 0.4]), [0.1, 0.2])
    (1.0, 1, '[0.1, 0.2]')
    """
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return value if all(isinstance(v, int) for v in values) else float(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return value


def _fmt(x: Any) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def _values(study: Study, key: str) -> list[Any]:
    k = next(k for k in study.grid if k.name == key)
    vals = [grid_value(k.values, v) for v in k.values]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        vals = sorted(vals)
    return vals


def _columns_of(df: pd.DataFrame, *names: str) -> pd.DataFrame:
    """``df`` cut to the named columns that it has, each once: a report's selections then take
    a few columns, not every metric of a run (a cycle map's frame has over 250).

    Parameters
    ----------
    df : pandas.DataFrame
        The results.
    *names : str
        The columns a report reads.

    Returns
    -------
    pandas.DataFrame

    Examples
    --------
    >>> import pandas as pd
    >>> df = pd.DataFrame({"strategy": ["a"], "iae": [1.0], "other": [2.0]})
    >>> list(_columns_of(df, "strategy", "iae", "iae", "absent").columns)
    ['strategy', 'iae']
    """
    return df[[c for c in dict.fromkeys(names) if c in df.columns]]


def _numeric(df: pd.DataFrame, metric: str) -> pd.Series:
    import pandas as pd

    return pd.to_numeric(df[metric].astype(float), errors="coerce")


def summary_markdown(study: Study, df: pd.DataFrame, metric: str, figures: Iterable[Path] = ()) -> str:
    """Mean and median of ``metric`` per strategy overall and per swept value (Markdown).

    Parameters
    ----------
    study : Study
        The study.
    df : pandas.DataFrame
        Its results (:func:`~backlash_mpc.workflow.sweep.collect_results`).
    metric : str
        The metric summarised.
    figures : iterable of pathlib.Path
        The plots, listed at the end.

    Returns
    -------
    str
        ``summary.md``.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from backlash_mpc.workflow.study import loads_study
    >>> from backlash_mpc.workflow.sweep import run_sweep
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
    >>> frame = run_sweep(study, pathlib.Path(tmp.name) / "sweep", workers=1, progress=False).frame
    >>> summary_markdown(study, frame, "iae_total").splitlines()[0]
    '# Sweep: backlash size'
    """
    df = _columns_of(df, "strategy", metric, "limit_cycle", "limit_cycle_verdict", *study.swept)
    df = df.assign(_m=_numeric(df, metric))
    strategies = [s for s in study.strategies if s in set(df["strategy"])]
    what = DERIVED_METRICS.get(metric, "")
    lines = [
        f"# Sweep: {study.name}",
        "",
        *([study.description, ""] if study.description else []),
        f"{len(study.runs)} runs ({study.n_points} grid points × {study.repetitions} "
        f"repetition{'s' if study.repetitions != 1 else ''}), strategies {', '.join(strategies)}. "
        f"Metric: `{metric}`{f' ({what})' if what else ''}.",
        "",
        "## Overall",
        "",
    ]
    head = ["strategy", "runs", "mean", "median", "min", "max"]
    has_cycle = "limit_cycle" in df.columns
    if has_cycle:
        head.append("limit cycle")
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in strategies:
        sub = df[df["strategy"] == s]
        row = [s, str(len(sub))] + [
            _fmt(float(getattr(sub["_m"], f)())) for f in ("mean", "median", "min", "max")
        ]
        if has_cycle:
            cell = f"{int(sub['limit_cycle'].astype(bool).sum())} of {len(sub)}"
            if "limit_cycle_verdict" in sub.columns:
                short = int((sub["limit_cycle_verdict"] == "too short to tell").sum())
                cell += f" ({short} too short to tell)" if short else ""
            row.append(cell)
        lines.append("| " + " | ".join(row) + " |")
    for key in study.swept:
        lines += [
            "",
            f"## By `{key}`",
            "",
            f"Mean / median of `{metric}` over the other parameters and the seeds.",
            "",
        ]
        head = [f"`{key}`"] + [f"{s} mean / median" for s in strategies]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for v in _values(study, key):
            row = [_fmt(v)]
            for s in strategies:
                sub = df[(df["strategy"] == s) & (df[key] == v)]["_m"]
                row.append(f"{_fmt(float(sub.mean()))} / {_fmt(float(sub.median()))}" if len(sub) else "–")
            lines.append("| " + " | ".join(row) + " |")
    figs = list(figures)
    if figs:
        lines += ["", "## Figures", ""] + [f"![{p.stem}](plots/{p.name})" for p in figs]
    return "\n".join(lines) + "\n"


def _slug(text: str) -> str:
    text = re.sub(r"\[(\d+)\]", r"-\1", re.sub(r"\s*/\s*", "-over-", text))
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")


def _log_scale(values: Any) -> bool:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return bool(v.size) and bool(np.all(v > 0)) and float(v.max() / v.min()) > 20.0


#: Margins of :func:`place_panels`, in inches: the figure's edge, between panels, and the
#: colour bar's width and its distance from the panels.
EDGE, PANEL_GAP, BAR_WIDTH, BAR_GAP = 0.06, 0.12, 0.15, 0.15


def place_panels(
    fig: Any,
    grid: Any,
    shown: int,
    image: Any = None,
    label: str = "",
    title: str = "",
    *,
    shrink: float = 1.0,
    legend: Any = None,
) -> Any:
    """Lay out a figure of panels (heat maps, or one plot); add the colour bar of ``image``
    on the right, or place ``legend`` there, and the title over them.

    The margins are measured from the figure's own texts (tick labels, axis labels, titles,
    the colour bar's ticks and label, the legend), as constrained layout would find them,
    without its passes over every artist of every panel (which cost half of drawing these
    figures). Where the texts leave a panel less than half an inch, constrained layout takes
    over.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (its size is kept).
    grid : numpy.ndarray of Axes, shape (rows, cols)
        The panels, sharing their y axis; the panels after the first ``shown`` are hidden.
    shown : int
        The panels in use.
    image : matplotlib.image.AxesImage, optional
        What the colour bar shows (none without it).
    label : str, default ""
        The colour bar's label.
    title : str, default ""
        The figure's title (fontsize 10), over the panels (none when empty).
    shrink : float, default 1.0
        The colour bar's height, as a fraction of the panels'.
    legend : matplotlib.legend.Legend, optional
        A figure legend, placed right of the panels at their top (where there is no colour
        bar).

    Returns
    -------
    matplotlib.colorbar.Colorbar or None

    Examples
    --------
    >>> import numpy as np
    >>> from matplotlib.figure import Figure
    >>> fig = Figure(figsize=(6.0, 3.0))
    >>> grid = np.atleast_2d(fig.subplots(1, 2, sharey=True, squeeze=False))
    >>> im = [ax.imshow(np.eye(2)) for ax in grid.ravel()][-1]
    >>> bar = place_panels(fig, grid, 2, im, "share", "two panels")
    >>> left, right = grid[0, 0].get_position(), grid[0, 1].get_position()
    >>> bool(0 < left.x0 < left.x1 < right.x0 < right.x1 < bar.ax.get_position().x0 < 1)
    True
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    dpi = fig.dpi

    def extent(text: Any) -> tuple[float, float]:
        if not text.get_visible() or not text.get_text():
            return 0.0, 0.0
        box = text.get_window_extent(renderer)
        return box.width / dpi, box.height / dpi

    def widest(texts: Iterable[Any]) -> float:
        return max((extent(t)[0] for t in texts), default=0.0)

    def tallest(texts: Iterable[Any]) -> float:
        return max((extent(t)[1] for t in texts), default=0.0)

    from matplotlib import rcParams

    tick = (rcParams["ytick.major.size"] + rcParams["ytick.major.pad"]) / 72.0
    labelpad = rcParams["axes.labelpad"] / 72.0
    rows, cols = grid.shape
    axes = list(grid.ravel()[:shown])
    width, height = fig.get_size_inches()
    # vertically: the title over the panels, then per row its title, panel, ticks and label
    top = EDGE
    if title:
        top += tallest([fig.suptitle(title, fontsize=10, y=1.0 - EDGE / height, va="top")]) + labelpad
    above = tallest(ax.title for ax in axes) + rcParams["axes.titlepad"] / 72.0
    below = max((tallest(ax.get_xticklabels(which="both")) for ax in axes), default=0.0) + tick
    below += labelpad + tallest(ax.xaxis.label for ax in axes)
    panel_h = (height - top - EDGE - rows * (above + below)) / rows
    # horizontally: the y labels and ticks of the first column, the panels, the colour bar
    left = EDGE + max(extent(ax.yaxis.label)[0] for ax in grid[:, 0]) + labelpad
    left += max(widest(ax.get_yticklabels(which="both")) for ax in grid[:, 0]) + tick
    low = EDGE + below
    span = rows * panel_h + (rows - 1) * (above + below)
    bar_h = shrink * span
    bar = cax = None
    right = EDGE
    if image is not None:
        cax = fig.add_axes(
            (0.0, (low + (span - bar_h) / 2) / height, BAR_WIDTH / width, max(bar_h, 0.1) / height)
        )
        bar = fig.colorbar(image, cax=cax, label=label)
        right += (
            BAR_GAP
            + BAR_WIDTH
            + tick
            + widest(cax.get_yticklabels(which="both"))
            + labelpad
            + extent(cax.yaxis.label)[0]
        )
    elif legend is not None:
        right += BAR_GAP + legend.get_window_extent(renderer).width / dpi
    panel_w = (width - left - right - (cols - 1) * PANEL_GAP) / cols
    if min(panel_w, panel_h) < 0.5:  # texts too large for the figure: let the layout engine try
        fig.set_layout_engine("constrained")
        return bar
    for r in range(rows):
        y0 = low + (rows - 1 - r) * (panel_h + above + below)
        for c in range(cols):
            x0 = left + c * (panel_w + PANEL_GAP)
            grid[r, c].set_position((x0 / width, y0 / height, panel_w / width, panel_h / height))
    x_bar = left + cols * panel_w + (cols - 1) * PANEL_GAP + BAR_GAP
    if cax is not None:
        cax.set_position((x_bar / width, cax.get_position().y0, BAR_WIDTH / width, cax.get_position().height))
    elif legend is not None:
        legend.set_loc("upper left")
        legend.set_bbox_to_anchor((x_bar / width, (low + span) / height), transform=fig.transFigure)
    return bar


def plot_metric(study: Study, df: pd.DataFrame, metric: str, directory: Path) -> list[Path]:
    """PNG figures of ``metric``: against each swept parameter (mean per strategy over the
    other parameters and seeds, with the interquartile band), and a heat map of the mean for
    each pair of swept parameters, one panel per strategy.

    Parameters
    ----------
    study : Study
        The study.
    df : pandas.DataFrame
        Its results.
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
    >>> from backlash_mpc.workflow.study import loads_study
    >>> from backlash_mpc.workflow.sweep import run_sweep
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
    >>> frame = run_sweep(study, pathlib.Path(tmp.name) / "sweep", workers=1, progress=False).frame
    >>> [p.name for p in plot_metric(study, frame, "iae_total", pathlib.Path(tmp.name) / "plots")]
    ['iae_total-vs-valves.backlash-0.png']
    """
    import numpy as np
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.figure import Figure

    directory.mkdir(parents=True, exist_ok=True)
    df = _columns_of(df, "strategy", metric, *study.swept)
    df = df.assign(_m=_numeric(df, metric))
    strategies = [s for s in study.strategies if s in set(df["strategy"])]
    paths: list[Path] = []
    for key in study.swept:
        vals = _values(study, key)
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)
        xs = np.asarray(vals, dtype=float) if numeric else np.arange(len(vals), dtype=float)
        many = len(strategies) > 4  # the legend beside the axes, not over the data
        fig = Figure(figsize=(8.4 if many else 6.4, 4.2))
        ax = fig.subplots()
        for n_s, s in enumerate(strategies):
            sub = df[df["strategy"] == s]
            groups = [sub[sub[key] == v]["_m"] for v in vals]
            mean = np.array([g.mean() for g in groups], dtype=float)
            q1 = np.array([g.quantile(0.25) for g in groups], dtype=float)
            q3 = np.array([g.quantile(0.75) for g in groups], dtype=float)
            # markers of falling size, so that strategies with the same numbers stay visible
            marker, size = "osD^vPX*"[n_s % 8], 8.0 - 4.0 * n_s / max(1, len(strategies) - 1)
            (line,) = ax.plot(xs, mean, marker=marker, markersize=size, label=s)
            ax.fill_between(xs, q1, q3, color=line.get_color(), alpha=0.15, linewidth=0)
        if not numeric:
            ax.set_xticks(xs, [str(v) for v in vals])
        if _log_scale(df["_m"]):
            ax.set_yscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel(metric)
        ax.set_title(f"{study.name}: {metric} (mean, band: interquartile)", fontsize=10)
        ax.grid(True, alpha=0.3)
        if many:
            place_panels(fig, np.array([[ax]]), 1, legend=fig.legend(fontsize=8))
        else:
            ax.legend()
            place_panels(fig, np.array([[ax]]), 1)
        path = directory / f"{_slug(metric)}-vs-{_slug(key)}.png"
        fig.savefig(path, dpi=110)
        paths.append(path)
    for a, b in itertools.combinations(study.swept, 2):
        va, vb = _values(study, a), _values(study, b)
        grids = []
        for s in strategies:
            sub = df[df["strategy"] == s]
            means = sub.groupby([b, a])["_m"].mean()
            grids.append(np.array([[means.get((y, x), np.nan) for x in va] for y in vb], dtype=float))
        allv = np.concatenate([g.ravel() for g in grids])
        finite = allv[np.isfinite(allv)]
        if finite.size == 0:
            continue
        norm: Normalize = (
            LogNorm(float(finite.min()), float(finite.max()))
            if _log_scale(finite)
            else Normalize(float(finite.min()), float(finite.max()))
        )
        n = len(strategies)
        cols = min(n, 4)  # rows of four panels at most
        rows = -(-n // cols)
        fig = Figure(figsize=(3.2 * cols + 1.2, 3.1 * rows + 0.3))
        grid = np.atleast_2d(fig.subplots(rows, cols, sharey=True, squeeze=False))
        for ax in grid.ravel()[n:]:
            ax.set_visible(False)
        axes = grid.ravel()[:n]
        im = None
        for ax, s, g in zip(axes, strategies, grids, strict=True):
            im = ax.imshow(g, origin="lower", aspect="auto", norm=norm, cmap="viridis")
            ax.set_xticks(range(len(va)), [_fmt(v) for v in va], fontsize=8)
            ax.set_yticks(range(len(vb)), [_fmt(v) for v in vb], fontsize=8)
            ax.set_xlabel(a, fontsize=8)
            ax.set_title(s, fontsize=10)
            for i in range(len(vb)):
                for j in range(len(va)):
                    if np.isfinite(g[i, j]):
                        dark = float(norm(g[i, j])) < 0.6  # viridis: dark below, light above
                        colour = "w" if dark else "k"
                        ax.text(j, i, f"{g[i, j]:.3g}", ha="center", va="center", fontsize=7, color=colour)
        for ax in grid[:, 0]:
            ax.set_ylabel(b, fontsize=8)
        title = f"{study.name}: mean {metric} over the other parameters and seeds"
        place_panels(fig, grid, n, im, f"mean {metric}", title)
        path = directory / f"{_slug(metric)}-{_slug(a)}-x-{_slug(b)}.png"
        fig.savefig(path, dpi=110)
        paths.append(path)
    return paths


__all__ = ["DERIVED_METRICS", "grid_value", "plot_metric", "summary_markdown"]
