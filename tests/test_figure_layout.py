"""The figures' own layout (``sweep_report.place_panels``): every text inside the figure,
none over a panel it does not belong to: heat maps in rows, with long labels and a
logarithmic colour bar whose minor ticks are labelled too, and a plot with its legend beside
it."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox

from backlash_mpc.workflow.sweep_report import place_panels


def heatmaps(rows: int, cols: int, shown: int, norm, xlabel: str, ylabel: str, yticks: list[str]):
    fig = Figure(figsize=(3.2 * cols + 1.2, 3.1 * rows + 0.3))
    grid = np.atleast_2d(fig.subplots(rows, cols, sharey=True, squeeze=False))
    for ax in grid.ravel()[shown:]:
        ax.set_visible(False)
    im = None
    for k, ax in enumerate(grid.ravel()[:shown]):
        g = np.linspace(norm.vmin, norm.vmax, 3 * len(yticks)).reshape(len(yticks), 3)
        im = ax.imshow(g, origin="lower", aspect="auto", norm=norm)
        ax.set_xticks(range(3), ["0.0125", "0.025", "0.05"], fontsize=8)
        ax.set_yticks(range(len(yticks)), yticks, fontsize=8)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_title(f"strategy {k}", fontsize=10)
    for ax in grid[:, 0]:
        ax.set_ylabel(ylabel, fontsize=8)
    bar = place_panels(fig, grid, shown, im, "mean valve_reversals.reflux", "a study: mean over the seeds")
    return fig, grid, bar


def inside(box, by: float = 1.0):
    """``box`` shrunk by ``by`` pixels on every side (touching is not overlapping)."""
    return Bbox.from_extents(box.x0 + by, box.y0 + by, box.x1 - by, box.y1 - by)


@pytest.mark.parametrize(
    "rows, cols, shown, norm",
    [(1, 3, 3, Normalize(0.0, 1.0)), (2, 4, 8, LogNorm(1.7, 45.8)), (2, 4, 7, LogNorm(1.0, 382.0))],
)
def test_every_text_is_inside_the_figure_and_off_the_panels(rows, cols, shown, norm) -> None:
    fig, grid, bar = heatmaps(
        rows, cols, shown, norm, "valves.stiction_static[0]", "valves.backlash[1]", ["0.01", "0.025", "0.05"]
    )
    assert fig.get_layout_engine() is None  # (laid out here, not by the engine)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    everything = fig.get_tightbbox(renderer)  # inches: every drawn artist
    w, h = fig.get_size_inches()
    assert (
        everything.x0 >= -0.01
        and everything.y0 >= -0.01
        and everything.x1 <= w + 0.01
        and everything.y1 <= h + 0.01
    )
    panels = [inside(ax.get_window_extent(renderer)) for ax in grid.ravel()[:shown]]
    parts = [fig._suptitle.get_window_extent(renderer), bar.ax.get_tightbbox(renderer)]
    for ax in grid.ravel()[:shown]:
        parts += [ax.title.get_window_extent(renderer), ax.xaxis.get_tightbbox(renderer)]
        parts += [ax.yaxis.get_tightbbox(renderer)] if ax in grid[:, 0] else []
    for box in parts:
        assert box is not None and not any(box.overlaps(p) for p in panels), box
    # the colour bar's labelled minor ticks were counted: its label is right of all its ticks
    ticks = bar.ax.yaxis.get_tightbbox(renderer)
    label = bar.ax.yaxis.label.get_window_extent(renderer)
    drawn = [t.get_window_extent(renderer) for t in bar.ax.yaxis.get_ticklabels(which="both") if t.get_text()]
    inside_bar = [b for b in drawn if b.y1 >= ticks.y0 and b.y0 <= ticks.y1]
    assert inside_bar and max(b.x1 for b in inside_bar) <= label.x0 + 0.5


def test_texts_too_large_for_the_figure_leave_it_to_the_layout_engine() -> None:
    long = "a very long parameter name " * 6
    fig, _, _ = heatmaps(1, 3, 3, Normalize(0.0, 1.0), "x", "y", [long, "b", "c"])
    assert fig.get_layout_engine() is not None


@pytest.mark.parametrize("log", [False, True])
def test_a_plot_s_legend_beside_it_is_inside_the_figure_and_off_the_panel(log: bool) -> None:
    fig = Figure(figsize=(8.4, 4.2))
    ax = fig.subplots()
    for k in range(8):
        ax.plot(
            [0.0, 0.5, 1.0], [1.7 + k, 2.0 + 3 * k, 45.8 - k], marker="o", label=f"constant_reinforcement {k}"
        )
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("valves.stiction_dynamic[0] / valves.stiction_static[0]")
    ax.set_ylabel("iae_weighted")
    ax.set_title("stiction: iae_weighted (mean, band: interquartile)", fontsize=10)
    legend = fig.legend(fontsize=8)
    place_panels(fig, np.array([[ax]]), 1, legend=legend)
    assert fig.get_layout_engine() is None
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    everything = fig.get_tightbbox(renderer)
    w, h = fig.get_size_inches()
    assert min(everything.x0, everything.y0) >= -0.01
    assert everything.x1 <= w + 0.01 and everything.y1 <= h + 0.01
    panel = inside(ax.get_window_extent(renderer))
    for box in (legend.get_window_extent(renderer), ax.title.get_window_extent(renderer)):
        assert not box.overlaps(panel), box
    for axis in (ax.xaxis, ax.yaxis):
        assert not axis.get_tightbbox(renderer).overlaps(panel)
