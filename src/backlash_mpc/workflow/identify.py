"""``backlash-mpc identify``: estimate each valve's backlash (or stiction) from plant data.

The scenario supplies the plant model, the valve names and their limits (its backlash and
stiction values are ignored: they are what is estimated). The data is a CSV file with
``time``, ``c.NAME`` per input, ``ym.NAME`` or ``y.NAME`` per output (measured outputs;
``ym`` preferred where both are there) and, optionally, ``v.NAME`` per input (a
positioner's readback). ``simulate``'s ``trajectories.csv`` filtered to one strategy is such a
file. The numerical methods are in :mod:`backlash_mpc.sim.identification`.

Output: ``identified.json``, ``identified.png`` (command against position per valve) and
``report.md``; the command line (:mod:`~backlash_mpc.workflow.identify_command`) writes them
completely or not at all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import FloatArray
from ..errors import ValidationError
from ..sim.identification import (
    LEVEL,
    VALVE_MODELS,
    FitDiagnostics,
    ValveEstimate,
    fit_from_outputs,
    fit_from_position,
)
from ..sim.valve_profile import shows_stiction
from .files import read_csv
from .io import write_json, write_text
from .scenario import Scenario


class DataError(ValidationError):
    """The data file does not fit the scenario; the message names the column.

    Parameters
    ----------
    field : str
        The file, or ``FILE: COLUMN``.
    expected : str
        What the column must hold.
    got : object
        What the file has.

    Examples
    --------
    >>> print(DataError("data.csv: c.reflux", "a column of numbers", "<missing>"))
    data.csv: c.reflux: expected a column of numbers, got missing
    """


@dataclass(frozen=True)
class PlantData:
    """Recorded commands, outputs and (where read back) positions, one row per sample.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, in the scenario's time unit.
    command : ndarray, shape (N, m)
        The commands ``c`` sent to the valves.
    outputs : ndarray, shape (N, p)
        The measured outputs.
    position : ndarray, shape (N, m)
        The positioners' readback ``v``; a column of NaN where a valve has none.
    output_columns : tuple of str
        The columns the outputs were read from (``ym.NAME`` or ``y.NAME``).
    source : str
        Where the data came from, for messages and the report.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> data = PlantData(run.time, run.c, run.y_measured, run.v, (), "record")
    >>> data.samples
    200
    """

    time: FloatArray
    command: FloatArray  # (N, m)
    outputs: FloatArray  # (N, p)
    position: FloatArray  # (N, m), NaN columns where not read back
    output_columns: tuple[str, ...]
    source: str = ""

    @property
    def samples(self) -> int:
        return int(self.time.shape[0])


def _column(df: Any, name: str, source: str) -> FloatArray:
    import pandas as pd

    values = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DataError(f"{source}: {name}[{row}]", "a finite number in every row", df[name].iloc[row])
    return values


def data_from_frame(
    df: Any, scenario: Scenario, *, ignore_position: bool = False, source: str = "data"
) -> PlantData:
    """Check a data table against the scenario and extract the signals.

    Parameters
    ----------
    df : pandas.DataFrame
        Columns ``time``, ``c.NAME`` per input, ``ym.NAME`` or ``y.NAME`` per output and,
        optionally, ``v.NAME`` per input; ``simulate``'s trajectories of one strategy are such
        a table.
    scenario : Scenario
        Gives the signal names (and the model the identification uses).
    ignore_position : bool
        Leave out the ``v.NAME`` columns (identify from the outputs only).
    source : str
        Names the data in error messages.

    Returns
    -------
    PlantData

    Raises
    ------
    DataError
        A missing or non-numeric column, rows of several strategies, fewer than 2 rows, or
        times not spaced by the scenario's sample time; the message names the column.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> data = data_from_frame(run.to_pandas(), scenario)
    >>> data.samples, data.output_columns
    (200, ('ym.xD', 'ym.xB'))
    """
    if "strategy" in df.columns and df["strategy"].nunique() > 1:
        names = sorted(map(str, df["strategy"].unique()))
        raise DataError(
            f"{source}: strategy",
            "the rows of one strategy (filter simulate's trajectories.csv to one, e.g. standard)",
            f"<{len(names)} strategies: {', '.join(names)}>",
        )
    missing = []
    if "time" not in df.columns:
        missing.append("time")
    for name in scenario.input_names:
        if f"c.{name}" not in df.columns:
            missing.append(f"c.{name}")
    outs = []
    for name in scenario.output_names:
        col = f"ym.{name}" if f"ym.{name}" in df.columns else f"y.{name}"
        if col not in df.columns:
            missing.append(f"y.{name} (or ym.{name})")
        outs.append(col)
    if missing:
        raise DataError(
            f"{source}: {missing[0]}", "this column (one per scenario signal)", "<no such column>"
        )
    if len(df) < 2:
        raise DataError(f"{source}: time", "at least 2 rows", f"<{len(df)} rows>")
    time = _column(df, "time", source)
    ts = scenario.sample_time
    steps = np.diff(time)
    bad = np.flatnonzero(~np.isclose(steps, ts, rtol=1e-6, atol=1e-9 * ts))
    if bad.size:
        i = int(bad[0])
        unit = scenario.plant.sample_time_unit
        raise DataError(
            f"{source}: time[{i + 1}]",
            f"samples every {ts:g} {unit} (the scenario's sample time)",
            f"<a step of {steps[i]:g} {unit} after time {time[i]:g}>",
        )
    command = np.column_stack([_column(df, f"c.{n}", source) for n in scenario.input_names])
    outputs = np.column_stack([_column(df, c, source) for c in outs])
    position = np.full(command.shape, np.nan)
    if not ignore_position:
        for j, name in enumerate(scenario.input_names):
            if f"v.{name}" in df.columns:
                position[:, j] = _column(df, f"v.{name}", source)
    return PlantData(time, command, outputs, position, tuple(outs), source)


def load_data(path: str | Path, scenario: Scenario, *, ignore_position: bool = False) -> PlantData:
    """Read a CSV data file and check it against the scenario.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file (a header row, one row per sample).
    scenario : Scenario
        Gives the signal names.
    ignore_position : bool
        Leave out the ``v.NAME`` columns.

    Returns
    -------
    PlantData

    Raises
    ------
    DataError
        The file cannot be read as CSV, or does not fit the scenario (see
        :func:`data_from_frame`).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> path = Path(tempfile.mkdtemp()) / "record.csv"
    >>> run.to_pandas().to_csv(path, index=False)
    >>> load_data(path, scenario, ignore_position=True).position[0].tolist()
    [nan, nan]
    """
    df = read_csv(path, str(path), "CSV file", error=DataError)
    return data_from_frame(df, scenario, ignore_position=ignore_position, source=str(path))


@dataclass
class Identification:
    """The estimates of every valve, and how they were obtained.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose model and valve names were used.
    data : PlantData
        The record.
    valve_model : str
        ``"backlash"`` or ``"stiction"``.
    estimates : list of ValveEstimate
        One per valve: values and intervals per parameter, or the reason there are none.
    diagnostics : dict
        Per valve fitted from the outputs, the fit's details.
    refinement : ModelRefinement, optional
        With ``identify --refine-model``: the refined model
        (:mod:`~backlash_mpc.workflow.identify_refine`); default ``None``.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> found = identify(scenario, PlantData(run.time, run.c, run.y_measured, run.v, (), "record"))
    >>> est = found.estimates[0]
    >>> est.name, est.identifiable, round(est.values["backlash"], 3)
    ('reflux', True, 0.025)
    """

    scenario: Scenario
    data: PlantData
    valve_model: str
    estimates: list[ValveEstimate]
    diagnostics: dict[str, FitDiagnostics] = field(default_factory=dict)
    refinement: Any = None  # a ModelRefinement with --refine-model

    def document(self) -> dict[str, Any]:
        """The content of ``identified.json``.

        Returns
        -------
        dict
            The scenario and data names, the valve model, and per valve its estimates,
            intervals, method and reason.
        """
        valves: dict[str, Any] = {}
        for est in self.estimates:
            entry: dict[str, Any] = {
                "backlash": _num(est.values.get("backlash")),
                "interval": _pair(est.intervals.get("backlash")),
                "method": est.method,
                "identifiable": est.identifiable,
                "reason": est.reason,
                "reversals": est.reversals,
            }
            if self.valve_model == "stiction":
                entry["backlash_meaning"] = "backlash-equivalent (f_s + f_d)/2"
                for key in ("stiction_static", "stiction_dynamic"):
                    entry[key] = _num(est.values.get(key))
                    entry[f"{key}_interval"] = _pair(est.intervals.get(key))
                entry["stiction_p_value"] = est.stiction_p_value
                entry["shows_stiction"] = shows_stiction(est)
            if est.lower_bounds:
                entry["lower_bounds"] = {k: float(v) for k, v in est.lower_bounds.items()}
            valves[est.name] = entry
        diag = {
            k: {
                "sse": d.sse,
                "residuals": d.residuals,
                "parameters": d.parameters,
                "threshold": d.threshold,
                "correlation_time": d.correlation_time,
                **({"disturbance_ratio": d.disturbance_ratio} if d.disturbance_ratio is not None else {}),
                **({"output_weights": list(d.output_weights)} if d.output_weights else {}),
            }
            for k, d in self.diagnostics.items()
        }
        refined = {} if self.refinement is None else {"model_refinement": self.refinement.document()}
        return {
            **refined,
            "scenario": self.scenario.name,
            "data": self.data.source,
            "samples": self.data.samples,
            "valve_model": self.valve_model,
            "confidence": LEVEL,
            "outputs_read": list(self.data.output_columns),
            "valves": valves,
            "diagnostics": diag,
        }

    def backlash_estimate(self) -> FloatArray | None:
        """``d̂`` per valve for the strategies.

        Returns
        -------
        ndarray, shape (m,) or None
            The identified backlash (a stiction fit's backlash-equivalent) per valve, or
            ``None`` if some valve is not identifiable.
        """
        if not all(e.identifiable for e in self.estimates):
            return None
        return np.array([float(e.values["backlash"] or 0.0) for e in self.estimates])


def _num(x: float | None) -> float | None:
    return None if x is None else float(x)


def _pair(x: tuple[float, float] | None) -> list[float] | None:
    return None if x is None else [float(x[0]), float(x[1])]


def _check_command_limits(scenario: Scenario, data: PlantData) -> None:
    """Refuse data whose commands leave the scenario's command limits (beyond a rounding
    margin): the limits are the fitted valve's stroke, and a record outside them is of
    another valve or another scaling."""
    for j, name in enumerate(scenario.input_names):
        c = data.command[:, j]
        lo, hi = float(scenario.command_min[j]), float(scenario.command_max[j])
        margin = 1e-6 * max(abs(lo) if np.isfinite(lo) else 0.0, abs(hi) if np.isfinite(hi) else 0.0, 1.0)
        cmin, cmax = float(np.min(c)), float(np.max(c))
        if cmin < lo - margin or cmax > hi + margin:
            raise DataError(
                f"{data.source}: c.{name}",
                f"commands within the scenario's command limits [{lo:g}, {hi:g}] "
                f"(command_min, command_max of input {name!r})",
                f"<commands from {cmin:.6g} to {cmax:.6g}>",
            )


def identify(scenario: Scenario, data: PlantData, *, valve_model: str = "backlash") -> Identification:
    """Estimate every valve of the scenario from the data: from the position where it was
    read back, else jointly from the outputs through the scenario's model.

    Parameters
    ----------
    scenario : Scenario
        The plant model and the valves' names and limits (its backlash values are ignored:
        they are what is estimated).
    data : PlantData
        The record.
    valve_model : {"backlash", "stiction"}
        Fit a backlash, or the two stiction bands ``f_s``, ``f_d``.

    Returns
    -------
    Identification

    Raises
    ------
    ValidationError
        An unknown ``valve_model``.

    See Also
    --------
    data_from_frame : the record from a table.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> found = identify(scenario, PlantData(run.time, run.c, run.y_measured, run.v, (), "record"))
    >>> found.backlash_estimate().round(3).tolist()
    [0.025, 0.0]
    """
    if valve_model not in VALVE_MODELS:
        raise ValidationError("valve_model", f"one of {', '.join(VALVE_MODELS)}", valve_model)
    m = len(scenario.input_names)
    vmin, vmax = scenario.command_min, scenario.command_max
    _check_command_limits(scenario, data)
    estimates: list[ValveEstimate | None] = [None] * m
    diagnostics: dict[str, FitDiagnostics] = {}
    read_back = [bool(np.all(np.isfinite(data.position[:, j]))) for j in range(m)]
    for j, name in enumerate(scenario.input_names):
        if read_back[j]:
            est, diag = fit_from_position(
                name,
                data.command[:, j],
                data.position[:, j],
                valve_model=valve_model,
                position_min=float(vmin[j]),
                position_max=float(vmax[j]),
            )
            estimates[j] = est
            if diag is not None:
                diagnostics[name] = diag
    if not all(read_back):
        out, diag = fit_from_outputs(
            scenario.model(),
            data.command,
            data.outputs,
            scenario.input_names,
            valve_model=valve_model,
            position_min=vmin,
            position_max=vmax,
            known_positions=data.position,
        )
        for j in range(m):
            if not read_back[j]:
                estimates[j] = out[j]
        if diag is not None:
            diagnostics["outputs"] = diag
    return Identification(scenario, data, valve_model, [e for e in estimates if e is not None], diagnostics)


# --- writing ----------------------------------------------------------------------------------------


def plot_identification(result: Identification) -> Any:
    """Command against position per valve: the measured position where read back (with the
    fitted model's), else the position the fitted valve model reconstructs.

    Parameters
    ----------
    result : Identification
        What :func:`identify` returned.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per valve.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> found = identify(scenario, PlantData(run.time, run.c, run.y_measured, run.v, (), "record"))
    >>> fig = plot_identification(found)
    >>> len(fig.axes)
    2
    """
    import matplotlib.pyplot as plt

    m = len(result.estimates)
    fig, axes = plt.subplots(1, m, figsize=(5.0 * m, 4.4), squeeze=False)
    unit = result.scenario.plant.sample_time_unit
    for j, (ax, est) in enumerate(zip(axes[0], result.estimates, strict=True)):
        c = result.data.command[:, j]
        measured = result.data.position[:, j]
        has_measured = bool(np.all(np.isfinite(measured)))
        if has_measured:
            ax.plot(c, measured, ".", ms=3, color="0.55", label="measured position")
        if est.position is not None:
            label = "fitted valve model" if has_measured else "reconstructed position (fitted valve model)"
            ax.plot(c, est.position, "-", lw=1.2, color="C0", label=label)
        lo, hi = float(np.min(c)), float(np.max(c))
        ax.plot([lo, hi], [lo, hi], ":", color="0.3", lw=0.8, label="position = command")
        if est.identifiable:
            lo_i, hi_i = est.intervals["backlash"] or (np.nan, np.nan)
            title = f"{est.name}: d = {est.values['backlash']:.4g}  [{lo_i:.3g}, {hi_i:.3g}]"
            if result.valve_model == "stiction":
                title += (
                    f"\nf_s = {est.values['stiction_static']:.3g}, f_d = {est.values['stiction_dynamic']:.3g}"
                )
        else:
            title = f"{est.name}: not identifiable"
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(f"command c.{est.name}")
        ax.set_ylabel(f"position v.{est.name}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.suptitle(
        f"{result.scenario.name}: command vs position ({result.data.samples} samples, {unit})", fontsize=11
    )
    fig.tight_layout()
    return fig


def report_markdown(result: Identification, figure: str = "identified.png") -> str:
    """The identification as a Markdown report (``report.md``).

    Parameters
    ----------
    result : Identification
        What :func:`identify` returned.
    figure : str
        The figure's file name, linked from the report.

    Returns
    -------
    str
        A table of the estimates and intervals per valve, with notes where a valve is not
        identifiable, and the figure.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> found = identify(scenario, PlantData(run.time, run.c, run.y_measured, run.v, (), "record"))
    >>> report_markdown(found).splitlines()[0]
    '# Valve identification: wood-berry-cycle'
    """
    model = result.valve_model
    head = ["valve", "source", "backlash d̂", f"{LEVEL:.0%} interval"]
    if model == "stiction":
        head += ["f_s", "f_s interval", "f_d", "f_d interval"]
    head += ["reversals", "note"]
    lines = [
        f"# Valve identification: {result.scenario.name}",
        "",
        f"Data: `{result.data.source}`, {result.data.samples} samples; valve model: {model}"
        + (" (d̂ is the backlash-equivalent (f_s + f_d)/2)" if model == "stiction" else "")
        + ".",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def fmt(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.4g}"

    def fmt_i(x: tuple[float, float] | None) -> str:
        return "n/a" if x is None else f"[{x[0]:.4g}, {x[1]:.4g}]"

    for est in result.estimates:
        src = "position" if est.method.startswith("position") else "outputs"
        row = [est.name, src, fmt(est.values.get("backlash")), fmt_i(est.intervals.get("backlash"))]
        if model == "stiction":
            for k in ("stiction_static", "stiction_dynamic"):
                row += [fmt(est.values.get(k)), fmt_i(est.intervals.get(k))]
        row += [str(est.reversals), est.reason or "identified"]
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "Methods: " + "; ".join(sorted({e.method for e in result.estimates})) + ".",
        "",
        f"![command vs position]({figure})",
        "",
    ]
    return "\n".join(lines)


def write_identification(result: Identification, directory: Path) -> list[Path]:
    """Write ``identified.json``, ``identified.png`` and ``report.md`` into ``directory``.

    Parameters
    ----------
    result : Identification
        What :func:`identify` returned.
    directory : pathlib.Path
        Created if missing (the command line passes a temporary directory that it renames
        into place).

    Returns
    -------
    list of pathlib.Path
        The three files.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> found = identify(scenario, PlantData(run.time, run.c, run.y_measured, run.v, (), "record"))
    >>> [p.name for p in write_identification(found, Path(tempfile.mkdtemp()))]
    ['identified.json', 'identified.png', 'report.md']
    """
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    write_json(directory / "identified.json", result.document())
    fig = plot_identification(result)
    fig.savefig(directory / "identified.png", dpi=110)
    plt.close(fig)
    write_text(directory / "report.md", report_markdown(result))
    return [directory / n for n in ("identified.json", "identified.png", "report.md")]
