"""Result of a closed-loop simulation: named signals, per-step controller data."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import FloatArray
from ..errors import ValidationError, ValidationTypeError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class SimulationResult:
    """Trajectories of one closed-loop run, sample ``k = 0 … N−1``.

    Signals are in deviation units, one row per sample.

    Attributes
    ----------
    strategy : str
        Name of the strategy that produced the run.
    sample_time : float
        ``Ts``; ``time = k · Ts``.
    time : ndarray, shape (N,)
    y : ndarray, shape (N, p)
        True plant outputs (without measurement noise).
    y_measured : ndarray, shape (N, p)
        What the controller saw: ``y`` plus noise.
    r : ndarray, shape (N, p)
        Setpoints.
    u : ndarray, shape (N, m)
        Intended positions (the controller's decision).
    c : ndarray, shape (N, m)
        Commands sent to the valves.
    v : ndarray, shape (N, m)
        Valve positions (after backlash and stroke limits).
    w : ndarray, shape (N, nd)
        Disturbance-channel values; input disturbances (added to ``v``) are in ``input_disturbance``.
    input_disturbance : ndarray, shape (N, m)
    status : ndarray of str, shape (N,)
        Controller status per step (``"optimal"``, ``"infeasible"``, …).
    success : ndarray of bool, shape (N,)
        False where the controller held its last command because the solve failed.
    objective, solve_time : ndarray, shape (N,)
    nodes : ndarray of int, shape (N,)
        Branch-and-bound nodes (0 for plain QPs).
    command_min, command_max : ndarray, shape (m,)
        The valves' command limits, for the violation metric.
    backlash : ndarray, shape (m,)
        Backlash half-width of each plant valve in this run.
    stiction_static, stiction_dynamic : ndarray, shape (m,)
        The stiction bands ``f_s``, ``f_d`` of each plant valve (0 without stiction).
    input_names, output_names, disturbance_names : tuple of str
    info : dict
        Free-form extras (e.g. the move weights used).
    """

    strategy: str
    sample_time: float
    time: FloatArray
    y: FloatArray
    y_measured: FloatArray
    r: FloatArray
    u: FloatArray
    c: FloatArray
    v: FloatArray
    w: FloatArray
    input_disturbance: FloatArray
    status: np.ndarray
    success: np.ndarray
    objective: FloatArray
    solve_time: FloatArray
    nodes: np.ndarray
    command_min: FloatArray
    command_max: FloatArray
    backlash: FloatArray
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    disturbance_names: tuple[str, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)
    stiction_static: FloatArray | None = None
    stiction_dynamic: FloatArray | None = None

    @property
    def steps(self) -> int:
        """Number of samples ``N``."""
        return int(self.time.shape[0])

    def to_pandas(self) -> pd.DataFrame:
        """One row per sample: ``k``, ``time``, ``y.NAME``, ``ym.NAME`` (measured), ``r.NAME``
        per output and ``u.NAME``, ``c.NAME``, ``v.NAME`` per input, then the controller's
        status columns."""
        import pandas as pd

        cols: dict[str, Any] = {"k": np.arange(self.steps), "time": self.time}
        for i, name in enumerate(self.output_names):
            cols[f"y.{name}"] = self.y[:, i]
        for i, name in enumerate(self.output_names):
            cols[f"ym.{name}"] = self.y_measured[:, i]
        for i, name in enumerate(self.output_names):
            cols[f"r.{name}"] = self.r[:, i]
        for sig in ("u", "c", "v"):
            arr = getattr(self, sig)
            for j, name in enumerate(self.input_names):
                cols[f"{sig}.{name}"] = arr[:, j]
        for i, name in enumerate(self.disturbance_names):
            cols[f"w.{name}"] = self.w[:, i]
        cols["status"] = self.status
        cols["success"] = self.success
        cols["objective"] = self.objective
        cols["solve_time"] = self.solve_time
        cols["nodes"] = self.nodes
        return pd.DataFrame(cols)

    def plot(self, outputs: list[str] | None = None, inputs: list[str] | None = None) -> tuple[Figure, Any]:
        """Outputs with setpoints, and per input the command and valve position.

        Returns ``(figure, axes)``; axes is an array with one row per plotted signal.
        """
        from .plotting import plot_results

        return plot_results([self], outputs=outputs, inputs=inputs)


def check_result(result: Any) -> SimulationResult:
    """``result`` itself, checked to be a run with at least one sample."""
    if not isinstance(result, SimulationResult):
        raise ValidationTypeError("result", "a SimulationResult", f"<{type(result).__name__}>")
    if result.steps < 1:
        raise ValidationError("result", "a SimulationResult with at least one sample", "<0 samples>")
    return result


def tracking_error(result: SimulationResult) -> FloatArray:
    """``e = y − r``, shape (N, p)."""
    y = np.asarray(result.y, dtype=float).reshape(result.steps, -1)
    r = np.asarray(result.r, dtype=float).reshape(result.steps, -1)
    return y - r


def tail_length(n: int, fraction: float) -> int:
    """``ceil(fraction · N)``, at least 1, robust to floating-point round-off."""
    return min(n, max(1, math.ceil(round(fraction * n, 9))))
