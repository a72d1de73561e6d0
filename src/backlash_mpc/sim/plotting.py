"""Figures: outputs and valve command/position per strategy on shared axes."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg", force=False)  # files, never a screen, unless the user chose a backend
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ..errors import ValidationError  # noqa: E402
from .results import SimulationResult  # noqa: E402


def _select(names: tuple[str, ...], wanted: Sequence[str] | None, what: str) -> list[int]:
    if wanted is None:
        return list(range(len(names)))
    out = []
    for w in wanted:
        if w not in names:
            raise ValidationError(what, f"one of {list(names)}", w)
        out.append(names.index(w))
    return out


def plot_results(
    results: Sequence[SimulationResult],
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    title: str | None = None,
) -> tuple[Figure, Any]:
    """One row per output (``y`` and its setpoint) and per input (command ``c`` solid,
    position ``v`` dashed), every strategy on the same axes.

    Returns ``(figure, axes)``; ``axes`` is a 1-D array of matplotlib axes.
    """
    if not results:
        raise ValidationError("results", "at least one SimulationResult", "<none>")
    first = results[0]
    oi = _select(first.output_names, outputs, "outputs")
    ii = _select(first.input_names, inputs, "inputs")
    rows = len(oi) + len(ii)
    fig, axes = plt.subplots(rows, 1, figsize=(8.0, 1.9 * rows + 0.8), sharex=True, squeeze=False)
    axes = axes[:, 0]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, res in enumerate(results):
        col = colors[n % len(colors)]
        label = res.strategy or f"run {n + 1}"
        for row, i in enumerate(oi):
            ax = axes[row]
            ax.plot(res.time, res.y[:, i], color=col, lw=1.2, label=label)
            if n == 0:
                ax.plot(res.time, res.r[:, i], color="0.3", lw=0.8, ls=":", label="setpoint")
            ax.set_ylabel(res.output_names[i])
        for row, j in enumerate(ii, start=len(oi)):
            ax = axes[row]
            ax.step(res.time, res.c[:, j], where="post", color=col, lw=1.0, label=f"{label} c")
            ax.step(res.time, res.v[:, j], where="post", color=col, lw=1.0, ls="--", label=f"{label} v")
            if n == 0:
                for lim in (res.command_min[j], res.command_max[j]):
                    if np.isfinite(lim):
                        ax.axhline(lim, color="0.6", lw=0.6)
            ax.set_ylabel(res.input_names[j])
    axes[0].legend(loc="best", fontsize=7, ncol=min(4, len(results) + 1))
    if ii:
        axes[len(oi)].legend(loc="best", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, axes
