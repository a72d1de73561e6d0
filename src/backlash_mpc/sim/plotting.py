"""Figures: the outputs and valves of several strategies on shared axes, and a paper-style
figure (one column per strategy: the backlash valve and the key outputs).

Conventions, the same in both figures:

- each strategy has its own colour *and* line style, and the first ones are drawn widest,
  so that strategies whose trajectories coincide still show as a wide line with a narrower
  one on top;
- a valve's position ``v`` is a full line, its command ``c`` a thin, lighter step line
  (valves without backlash, where ``c = v``, get one line);
- valve panels are scaled to the data; a command limit is drawn only when it is near the
  data (within half the data's span), so small hunting is not flattened by the range;
- the time axis is labelled with the time unit, signals with their units when given;
- the legend sits outside the data, below the panels; the title is inside the figure.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg", force=False)  # files, never a screen, unless the user chose a backend
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from ..errors import ValidationError  # noqa: E402
from .results import SimulationResult  # noqa: E402

#: Line styles given to the strategies in turn (with decreasing widths, see the module doc).
LINE_STYLES: tuple[Any, ...] = (
    "-",
    (0, (5, 2)),
    (0, (1.5, 1.5)),
    "-.",
    (0, (8, 2, 1.5, 2)),
    (0, (3, 1, 1, 1)),
)

#: Colours given to the strategies in turn (a colour-blind-safe palette).
COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")


def _select(names: tuple[str, ...], wanted: Sequence[str] | None, what: str) -> list[int]:
    if wanted is None:
        return list(range(len(names)))
    out = []
    for w in wanted:
        if w not in names:
            raise ValidationError(what, f"one of {list(names)}", w)
        out.append(names.index(w))
    return out


def _units(units: Sequence[str] | None, n: int, what: str) -> list[str]:
    if units is None:
        return [""] * n
    if isinstance(units, str) or len(units) != n or not all(isinstance(u, str) for u in units):
        raise ValidationError(what, f"{n} strings", units)
    return list(units)


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _style(n: int, count: int) -> dict[str, Any]:
    """Colour, dash pattern and width of the n-th of ``count`` strategies."""
    width = 1.0 + 1.4 * (count - 1 - n) / max(count - 1, 1) if count > 1 else 1.4
    return {"color": COLOURS[n % len(COLOURS)], "ls": LINE_STYLES[n % len(LINE_STYLES)], "lw": width}


def _has_play(results: Sequence[SimulationResult], j: int) -> bool:
    """Whether command and position differ anywhere for input ``j`` (backlash, limits)."""
    return any(float(np.max(np.abs(r.c[:, j] - r.v[:, j]), initial=0.0)) > 1e-12 for r in results)


def _near_limits(ax: Any, results: Sequence[SimulationResult], j: int) -> None:
    """Draw input ``j``'s command limits that lie within half the data's span of the data."""
    data = np.concatenate([np.concatenate([r.c[:, j], r.v[:, j]]) for r in results])
    lo, hi = float(np.min(data)), float(np.max(data))
    span = max(hi - lo, 1e-9)
    first = results[0]
    for lim, name in ((first.command_min[j], "min"), (first.command_max[j], "max")):
        if np.isfinite(lim) and lo - 0.5 * span <= lim <= hi + 0.5 * span:
            ax.axhline(lim, color="0.35", lw=0.9, ls=(0, (6, 3)), zorder=0.5)
            below = name == "max"  # the label on the data's side of the line, inside the axes
            ax.annotate(
                f"command {name}",
                (1.0, lim),
                xycoords=("axes fraction", "data"),
                xytext=(-3, -2 if below else 2),
                textcoords="offset points",
                ha="right",
                va="top" if below else "bottom",
                fontsize=7,
                color="0.35",
            )


def _draw_valve(
    ax: Any, res: SimulationResult, j: int, style: dict[str, Any], play: bool, label: str
) -> None:
    ax.step(res.time, res.v[:, j], where="post", label=label, **style)
    if play:
        ax.step(res.time, res.c[:, j], where="post", color=style["color"], lw=0.7, alpha=0.55, ls="-")


def _legend(fig: Figure, results: Sequence[SimulationResult], any_play: bool, setpoint: bool) -> None:
    count = len(results)
    handles = [Line2D([], [], **_style(n, count)) for n in range(count)]
    labels = [r.strategy or f"run {n + 1}" for n, r in enumerate(results)]
    if setpoint:
        handles.append(Line2D([], [], color="0.3", lw=0.8, ls=":"))
        labels.append("setpoint")
    if any_play:
        handles += [Line2D([], [], color="0.2", lw=1.8), Line2D([], [], color="0.2", lw=0.7, alpha=0.55)]
        labels += ["valve position v", "valve command c"]
    fig.legend(
        handles, labels, loc="outside lower center", ncol=min(len(labels), 5), fontsize=8, frameon=False
    )


def plot_results(
    results: Sequence[SimulationResult],
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    title: str | None = None,
    *,
    time_unit: str | None = None,
    output_units: Sequence[str] | None = None,
    input_units: Sequence[str] | None = None,
) -> tuple[Figure, Any]:
    """One row per output (``y`` and its setpoint) and per input (position ``v`` full,
    command ``c`` thin where they differ), every strategy on the same axes.

    Parameters
    ----------
    results : sequence of SimulationResult
        The runs, of the same plant; the legend names each by its ``strategy``.
    outputs, inputs : sequence of str, optional
        The signals to plot, by name; default all.
    title : str, optional
        The figure's title.
    time_unit : str, optional
        Labels the time axis (e.g. ``"min"``).
    output_units, input_units : sequence of str, optional
        One string per output / input of the results (``""`` for none), for the panels'
        labels.

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : ndarray of matplotlib.axes.Axes, shape (rows,)
        One panel per plotted output, then per plotted input.

    Raises
    ------
    ValidationError
        No runs, nothing to plot, an unknown signal name, or units of the wrong length.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> runs = [simulate_scenario(scenario, name) for name in ("standard", "inverse")]
    >>> fig, axes = plot_results(runs, outputs=["xD"], time_unit="min")
    >>> len(axes), [ax.get_ylabel() for ax in axes]
    (3, ['xD', 'reflux', 'steam'])
    >>> plt.close(fig)
    """
    if not results:
        raise ValidationError("results", "at least one SimulationResult", "<none>")
    first = results[0]
    oi = _select(first.output_names, outputs, "outputs")
    ii = _select(first.input_names, inputs, "inputs")
    ou = _units(output_units, len(first.output_names), "output_units")
    iu = _units(input_units, len(first.input_names), "input_units")
    rows = len(oi) + len(ii)
    if rows == 0:
        raise ValidationError("outputs", "at least one output or input to plot", "<none>")
    fig = plt.figure(figsize=(8.6, 1.75 * rows + 1.3), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0])
    count = len(results)
    plays = {j: _has_play(results, j) for j in ii}
    for n, res in enumerate(results):
        style = _style(n, count)
        label = res.strategy or f"run {n + 1}"
        for row, i in enumerate(oi):
            ax = axes[row]
            ax.plot(res.time, res.y[:, i], label=label, **style)
            if n == 0:
                ax.plot(res.time, res.r[:, i], color="0.3", lw=0.8, ls=":", zorder=0.6)
            ax.set_ylabel(_label(res.output_names[i], ou[i]), fontsize=9)
        for row, j in enumerate(ii, start=len(oi)):
            _draw_valve(axes[row], res, j, style, plays[j], label)
            axes[row].set_ylabel(_label(res.input_names[j], iu[j]), fontsize=9)
    for row, j in enumerate(ii, start=len(oi)):
        _near_limits(axes[row], results, j)
        d = max(float(r.backlash[j]) for r in results)
        fs = max(0.0 if r.stiction_static is None else float(r.stiction_static[j]) for r in results)
        what = f"the backlash valve (d = {d:g})" if d > 0 else f"the stiction valve (f_s = {fs:g})"
        if d > 0 or fs > 0:
            axes[row].set_title(f"{first.input_names[j]}: {what}", fontsize=8, loc="left")
    for ax in axes:
        ax.grid(True, alpha=0.25)
        ax.tick_params(labelsize=8)
    axes[-1].set_xlabel(f"time [{time_unit}]" if time_unit else "time")
    _legend(fig, results, any(plays.values()), setpoint=bool(oi))
    if title:
        fig.suptitle(title, fontsize=10)
    return fig, axes


def plot_paper(
    results: Sequence[SimulationResult],
    valve: str,
    outputs: Sequence[str],
    title: str | None = None,
    *,
    time_unit: str | None = None,
    output_units: Sequence[str] | None = None,
    input_units: Sequence[str] | None = None,
) -> tuple[Figure, Any]:
    """The paper's kind of figure (its Figs 4–8): one column per strategy, the valve ``valve``
    (position and command) on top and the given outputs below, each row on one y scale, so
    that the strategies compare panel by panel.

    Parameters
    ----------
    results : sequence of SimulationResult
        The runs, one column each.
    valve : str
        The input whose valve is drawn on top.
    outputs : sequence of str
        The outputs drawn below it.
    title : str, optional
        The figure's title.
    time_unit : str, optional
        Labels the time axis.
    output_units, input_units : sequence of str, optional
        One string per output / input of the results, for the labels.

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : ndarray of matplotlib.axes.Axes, shape (1 + len(outputs), len(results))

    Raises
    ------
    ValidationError
        No runs, an unknown signal name, or units of the wrong length.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=60)
    >>> runs = [simulate_scenario(scenario, name) for name in ("standard", "inverse")]
    >>> fig, axes = plot_paper(runs, valve="reflux", outputs=["xD", "xB"])
    >>> axes.shape
    (3, 2)
    >>> plt.close(fig)
    """
    if not results:
        raise ValidationError("results", "at least one SimulationResult", "<none>")
    first = results[0]
    j = _select(first.input_names, [valve], "valve")[0]
    oi = _select(first.output_names, outputs, "outputs")
    ou = _units(output_units, len(first.output_names), "output_units")
    iu = _units(input_units, len(first.input_names), "input_units")
    cols, rows = len(results), 1 + len(oi)
    fig = plt.figure(figsize=(2.9 * cols + 1.0, 1.9 * rows + 1.2), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, sharey="row", squeeze=False)
    play = _has_play(results, j)
    for n, res in enumerate(results):
        style = _style(0, 1) | {"color": COLOURS[n % len(COLOURS)]}
        name = res.strategy or f"run {n + 1}"
        ax = axes[0, n]
        _draw_valve(ax, res, j, style, play, name)
        ax.set_title(f"({chr(97 + n)}) {name}", fontsize=9)
        for row, i in enumerate(oi, start=1):
            ax = axes[row, n]
            ax.plot(res.time, res.y[:, i], **style)
            ax.plot(res.time, res.r[:, i], color="0.3", lw=0.8, ls=":", zorder=0.6)
    for n in range(cols):
        _near_limits(axes[0, n], results, j)
    axes[0, 0].set_ylabel(_label(first.input_names[j], iu[j]), fontsize=9)
    for row, i in enumerate(oi, start=1):
        axes[row, 0].set_ylabel(_label(first.output_names[i], ou[i]), fontsize=9)
    for ax in axes.ravel():
        ax.grid(True, alpha=0.25)
        ax.tick_params(labelsize=8)
    for ax in axes[-1]:
        ax.set_xlabel(f"time [{time_unit}]" if time_unit else "time", fontsize=9)
    if play:
        handles = [Line2D([], [], color="0.2", lw=1.4), Line2D([], [], color="0.2", lw=0.7, alpha=0.55)]
        labels = [f"{first.input_names[j]} position v", f"{first.input_names[j]} command c"]
        handles.append(Line2D([], [], color="0.3", lw=0.8, ls=":"))
        labels.append("setpoint")
        fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig, axes
