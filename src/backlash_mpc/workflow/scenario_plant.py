"""The scenario tables that describe models and trajectories: ``[plant]`` (with its
``[plant.disturbances]``), the controller's own model ``[controller.model]`` (model
mismatch), and sampled profiles ``[[simulation.profile]]`` (from CSV files, read and
inlined when the scenario loads, so that a scenario dict sent to a remote worker carries
its data). See ``docs/scenarios.md``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ValidationError, ValidationTypeError
from ..plant.transfer import TransferMatrix
from ..sim.simulation import Profile
from . import scenario_checks
from .files import read_csv

PLANT_KEYS = {
    "sample_time",
    "inputs",
    "outputs",
    "gain",
    "tau",
    "num",
    "den",
    "delay",
    "disturbances",
    "time_unit",
    "input_units",
    "output_units",
}
DIST_KEYS = {"names", "gain", "tau", "num", "den", "delay", "measured"}
_FORMS = ({"gain", "tau"}, {"num", "den"})
_PROFILE = {"file", "table", "interpolation"}


def _helpers() -> Any:
    return scenario_checks


def _polys(value: Any, path: str, shape: tuple[int, int]) -> list[list[list[float]]]:
    """A ``p x k`` nested list of coefficient lists (a number is a degree-0 polynomial)."""
    sc = _helpers()
    p, k = shape
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise sc.ScenarioError(path, f"a {p} x {k} array of coefficient lists (a list of rows)", value)
    lengths = {len(r) for r in value}
    if len(value) != p or lengths != {k}:
        got = f"<{len(value)} x {'/'.join(str(n) for n in sorted(lengths)) or 0}>"
        raise sc.ScenarioError(path, f"{p} x {k} elements", got)
    out: list[list[list[float]]] = []
    for i, row in enumerate(value):
        out.append([])
        for j, el in enumerate(row):
            coefs = el if isinstance(el, list) else [el]
            if not coefs:
                raise sc.ScenarioError(f"{path}[{i}][{j}]", "a non-empty list of coefficients", el)
            for c, x in enumerate(coefs):
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    raise sc.ScenarioError(f"{path}[{i}][{j}][{c}]", "a number", x)
            out[-1].append([float(x) for x in coefs])
    return out


def _elements(tab: Mapping[str, Any], path: str, shape: tuple[int, int]) -> dict[str, Any]:
    """``gain``/``tau`` or ``num``/``den``, and ``delay``, of one channel."""
    sc = _helpers()
    gt = {"gain", "tau"} & set(tab)
    nd = {"num", "den"} & set(tab)
    if gt and nd:
        raise sc.ScenarioError(
            f"{path}.{sorted(gt)[0]}", "either gain/tau or num/den, not both", "<both forms>"
        )
    if "delay" not in tab:
        raise sc.ScenarioError(f"{path}.delay", "this required key", "<nothing>")
    out: dict[str, Any] = {"delay": sc._matrix(tab["delay"], f"{path}.delay", shape, minimum=0.0)}
    if nd:
        for key in ("num", "den"):
            if key not in tab:
                raise sc.ScenarioError(
                    f"{path}.{key}", "this required key (num and den go together)", "<nothing>"
                )
            out[key] = _polys(tab[key], f"{path}.{key}", shape)
        return out
    for key in ("gain", "tau"):
        if key not in tab:
            raise sc.ScenarioError(f"{path}.{key}", "this required key (or num and den)", "<nothing>")
    out["gain"] = sc._matrix(tab["gain"], f"{path}.gain", shape)
    out["tau"] = sc._matrix(tab["tau"], f"{path}.tau", shape, minimum=0.0)
    return out


def _field(path: str, name: str) -> str:
    """A TransferMatrix argument's name as the scenario key under ``path``."""
    if name.startswith("measured_disturbances"):
        return f"{path}.disturbances.measured{name[len('measured_disturbances') :]}"
    if name.startswith("disturbance_"):
        return f"{path}.disturbances.{name[len('disturbance_') :]}"
    return f"{path}.{name}"


#: plant_from_table's plants by their table (a study reads the same [plant] in every run; a
#: TransferMatrix is immutable and keeps its discretisations, so the runs share them too)
_PLANTS: dict[tuple[str, str], tuple[TransferMatrix, float]] = {}
_PLANTS_KEPT = 16


def plant_from_table(pl_raw: Any, path: str = "plant") -> tuple[TransferMatrix, float]:
    """The plant of a ``[plant]`` table (or a merged ``[controller.model]``) and its sample time.

    The same table (by its ``repr``) gives the same plant object: it is made once per process.

    Parameters
    ----------
    pl_raw : object
        The table as read from the scenario file (a mapping with ``sample_time``, ``inputs``,
        ``outputs``, the elements as ``gain``/``tau`` or ``num``/``den``, and ``delay``;
        optionally ``time_unit`` and ``[plant.disturbances]``).
    path : str, optional
        The table's path in the file, for error messages (default ``"plant"``).

    Returns
    -------
    plant : TransferMatrix
        The plant, checked to be realisable at its sample time.
    sample_time : float
        ``sample_time``, in the plant's time unit.

    Raises
    ------
    ScenarioError
        A key is unknown, missing or malformed (the message names its path).

    Examples
    --------
    >>> table = {"sample_time": 1.0, "inputs": ["u"], "outputs": ["y"],
    ...          "gain": [[2.0]], "tau": [[5.0]], "delay": [[1.0]]}
    >>> plant, ts = plant_from_table(table)
    >>> plant.input_names, plant.output_names, ts
    (('u',), ('y',), 1.0)
    >>> plant_from_table({**table, "tau": [[-1.0]]})
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: plant.tau[0][0]: expected a value >= 0, got -1.0
    """
    key = (repr(pl_raw), path)
    known = _PLANTS.get(key)
    if known is None:
        known = _plant_from_table(pl_raw, path)
        if len(_PLANTS) >= _PLANTS_KEPT:
            _PLANTS.pop(next(iter(_PLANTS)))
        _PLANTS[key] = known
    return known


def _plant_from_table(pl_raw: Any, path: str) -> tuple[TransferMatrix, float]:
    sc = _helpers()
    pl = sc._table(pl_raw, path)
    sc._keys(pl, path, PLANT_KEYS, {"sample_time", "inputs", "outputs"})
    inputs = sc._names(pl["inputs"], f"{path}.inputs")
    outputs = sc._names(pl["outputs"], f"{path}.outputs")
    m, p = len(inputs), len(outputs)
    if m == 0 or p == 0:
        raise sc.ScenarioError(
            f"{path}.inputs" if m == 0 else f"{path}.outputs", "at least one name", "<none>"
        )
    sample_time = sc._number(pl["sample_time"], f"{path}.sample_time", minimum=0.0, strict_minimum=True)
    time_unit = sc._str(pl, "time_unit", f"{path}.", default="min")
    kw = _elements(pl, path, (p, m))
    dist_names: tuple[str, ...] = ()
    if "disturbances" in pl:
        dpath = f"{path}.disturbances"
        dd = sc._table(pl["disturbances"], dpath)
        sc._keys(dd, dpath, DIST_KEYS, {"names", "delay"})
        dist_names = sc._names(dd["names"], f"{dpath}.names")
        kw.update({f"disturbance_{k}": v for k, v in _elements(dd, dpath, (p, len(dist_names))).items()})
        kw["disturbance_names"] = list(dist_names)
        if "measured" in dd:
            if not isinstance(dd["measured"], list):
                raise sc.ScenarioError(f"{dpath}.measured", "a list of disturbance names", dd["measured"])
            kw["measured_disturbances"] = list(dd["measured"])
    clash = set(inputs) & set(outputs) | set(inputs) & set(dist_names) | set(outputs) & set(dist_names)
    if clash:
        raise sc.ScenarioError(path, "distinct names for inputs, outputs and disturbances", sorted(clash)[0])
    try:
        plant = TransferMatrix(
            input_names=list(inputs), output_names=list(outputs), sample_time_unit=time_unit, **kw
        )
        plant.discretize(sample_time)  # realisability at this sample time (dead times, feedthrough)
    except (ValidationError, ValidationTypeError) as exc:
        raise sc.ScenarioError(_field(path, exc.field), exc.expected, exc.got) from None
    return plant, sample_time


def plant_units(pl: Mapping[str, Any], key: str, count: int) -> tuple[str, ...]:
    """``plant.KEY`` (``input_units`` / ``output_units``): one unit string per signal, or one
    string for all; for the figures' labels only.

    Parameters
    ----------
    pl : Mapping
        The ``[plant]`` table.
    key : str
        ``"input_units"`` or ``"output_units"``.
    count : int
        The number of signals (inputs or outputs).

    Returns
    -------
    tuple of str
        One unit per signal; ``()`` when the key is not given.

    Raises
    ------
    ScenarioError
        The value is neither a string nor a list of ``count`` strings.

    Examples
    --------
    >>> plant_units({"input_units": "%"}, "input_units", 2)
    ('%', '%')
    >>> plant_units({"output_units": ["degC", ""]}, "output_units", 2)
    ('degC', '')
    >>> plant_units({}, "input_units", 2)
    ()
    """
    sc = _helpers()
    if key not in pl:
        return ()
    value = pl[key]
    if isinstance(value, str):
        return (value,) * count
    if not isinstance(value, list) or len(value) != count:
        raise sc.ScenarioError(f"plant.{key}", f"a unit string or a list of {count} strings", value)
    for n, unit in enumerate(value):
        if not isinstance(unit, str):
            raise sc.ScenarioError(f"plant.{key}[{n}]", 'a string ("" for none)', unit)
    return tuple(value)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with the keys of ``over``; an element form in ``over`` that ``base`` does
    not use replaces ``base``'s elements."""
    out = dict(base)
    for form, other in (_FORMS, _FORMS[::-1]):
        if form & set(over) and not form & set(base):
            for key in other:
                out.pop(key, None)
    out.update({k: v for k, v in over.items() if k != "disturbances"})
    return out


def controller_model(model_raw: Any, plant_raw: Mapping[str, Any], plant: TransferMatrix) -> TransferMatrix:
    """The controller's model from ``[controller.model]``: any subset of the ``[plant]`` keys,
    the rest from the plant; same signals and sample time as the plant.

    An element form the plant does not use (``num``/``den`` over a plant given by
    ``gain``/``tau``, or the reverse) replaces the plant's elements.

    Parameters
    ----------
    model_raw : object
        The ``[controller.model]`` table as read from the file.
    plant_raw : Mapping
        The ``[plant]`` table as read from the file.
    plant : TransferMatrix
        The plant built from ``plant_raw`` (its disturbance names are checked against).

    Returns
    -------
    TransferMatrix
        The controller's model.

    Raises
    ------
    ScenarioError
        A key is unknown or malformed, changes the plant's signals, sample time or time
        unit, or gives disturbances to a plant without any.

    Examples
    --------
    >>> table = {"sample_time": 1.0, "inputs": ["u"], "outputs": ["y"],
    ...          "gain": [[2.0]], "tau": [[5.0]], "delay": [[1.0]]}
    >>> plant, _ = plant_from_table(table)
    >>> model = controller_model({"gain": [[2.5]]}, table, plant)
    >>> model.gain.tolist(), model.tau.tolist()
    ([[2.5]], [[5.0]])
    """
    sc = _helpers()
    path = "controller.model"
    over = sc._table(model_raw, path)
    sc._keys(over, path, PLANT_KEYS, set())
    merged = _merge(plant_raw, over)
    if "disturbances" in over:
        dpath = f"{path}.disturbances"
        d_over = sc._table(over["disturbances"], dpath)
        sc._keys(d_over, dpath, DIST_KEYS - {"measured"}, set())
        if "disturbances" not in plant_raw:
            raise sc.ScenarioError(dpath, "no table: the plant has no disturbance channels", "<a table>")
        merged["disturbances"] = _merge(plant_raw["disturbances"], d_over)
    for key in ("sample_time", "inputs", "outputs", "time_unit"):
        if key in over and over[key] != plant_raw.get(key, "min" if key == "time_unit" else None):
            raise sc.ScenarioError(
                f"{path}.{key}", f"the plant's ({plant_raw.get(key, 'min')!r}) or nothing", over[key]
            )
    names = merged.get("disturbances", {}).get("names")
    if names is not None and list(names) != list(plant.disturbance_names):
        raise sc.ScenarioError(
            f"{path}.disturbances.names", f"the plant's {list(plant.disturbance_names)}", names
        )
    model, _ = plant_from_table(merged, path)
    return model


# --- profiles ------------------------------------------------------------------------------------


def read_profile_csv(path: Path, where: str) -> dict[str, list[float]]:
    """A CSV file's columns (a header row; ``time`` first, then one column per channel).

    Parameters
    ----------
    path : Path
        The CSV file.
    where : str
        The scenario key that names the file, for error messages.

    Returns
    -------
    dict of str to list of float
        Each column's values, by its header.

    Raises
    ------
    ScenarioError
        The file cannot be read, its first column is not ``time``, or a cell is not a
        finite number (the message names the row).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = (folder / "load.csv").write_text("time,load\\n0,0.0\\n5,1.5\\n")
    >>> read_profile_csv(folder / "load.csv", "simulation.profile[0].file")
    {'time': [0.0, 5.0], 'load': [0.0, 1.5]}
    """
    import pandas as pd

    sc = _helpers()
    df = read_csv(path, where, "CSV file", error=sc.ScenarioError)
    if not len(df.columns) or df.columns[0] != "time":
        raise sc.ScenarioError(where, "a first column named 'time'", list(df.columns)[:1])
    out: dict[str, list[float]] = {}
    for col in df.columns:
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(values)):
            row = int(np.flatnonzero(~np.isfinite(values))[0]) + 2  # (1-based, after the header)
            raise sc.ScenarioError(
                where, f"numbers in column {col!r}", f"<row {row}: {df[col].iloc[row - 2]!r}>"
            )
        out[str(col)] = values.tolist()
    return out


def inline_profiles(data: dict[str, Any], base_dir: Path | None) -> dict[str, Any]:
    """A copy of a scenario dict whose ``[[simulation.profile]]`` files (relative to
    ``base_dir``, default the current directory) are read into ``table`` entries.

    Parameters
    ----------
    data : dict
        The scenario as read from its file.
    base_dir : Path or None
        The folder relative file names are read from (``None``: the current directory).

    Returns
    -------
    dict
        ``data`` itself when it names no profile file, otherwise a copy with every
        ``file`` replaced by its ``table``.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = (folder / "load.csv").write_text("time,load\\n0,0.0\\n5,1.5\\n")
    >>> data = {"simulation": {"profile": [{"file": "load.csv"}]}}
    >>> inline_profiles(data, folder)["simulation"]["profile"]
    [{'table': {'time': [0.0, 5.0], 'load': [0.0, 1.5]}}]
    >>> data["simulation"]["profile"]  # (the original is left as it was)
    [{'file': 'load.csv'}]
    """
    si = data.get("simulation")
    if not isinstance(si, Mapping) or not isinstance(si.get("profile"), list):
        return data
    if not any(isinstance(it, Mapping) and "file" in it for it in si["profile"]):
        return data
    out = copy.deepcopy(data)
    for n, item in enumerate(out["simulation"]["profile"]):
        if (
            isinstance(item, dict)
            and "file" in item
            and isinstance(item["file"], str)
            and "table" not in item
        ):
            file = Path(item["file"])
            full = file if file.is_absolute() else (base_dir or Path.cwd()) / file
            item["table"] = read_profile_csv(full, f"simulation.profile[{n}].file")
            del item["file"]
    return out


def profiles(
    si: Mapping[str, Any], outputs: tuple[str, ...], channels: set[str]
) -> tuple[tuple[Profile, ...], tuple[Profile, ...]]:
    """``[[simulation.profile]]``: disturbance/input profiles and setpoint profiles.

    Parameters
    ----------
    si : Mapping
        The ``[simulation]`` table.
    outputs : tuple of str
        The plant's outputs (a column named after one is a setpoint profile).
    channels : set of str
        The disturbances and inputs a column may name.

    Returns
    -------
    disturbances : tuple of Profile
        The profiles of disturbances and inputs.
    setpoints : tuple of Profile
        The setpoint profiles.

    Raises
    ------
    ScenarioError
        A profile is malformed: both or neither of ``file`` and ``table``, an unknown
        interpolation, no or non-increasing times, a column naming no channel, or a
        channel in two profiles.

    Examples
    --------
    >>> si = {"profile": [{"table": {"time": [0.0, 10.0], "y": [1.0, 2.0]},
    ...                    "interpolation": "step"}]}
    >>> dist, setpoints = profiles(si, ("y",), {"d"})
    >>> dist, setpoints[0].channel, setpoints[0].values
    ((), 'y', (1.0, 2.0))
    """
    sc = _helpers()
    raw = si.get("profile", [])
    if not isinstance(raw, list):
        raise sc.ScenarioError("simulation.profile", "an array of tables ([[simulation.profile]])", raw)
    dist: list[Profile] = []
    setp: list[Profile] = []
    seen: set[str] = set()
    for n, item in enumerate(raw):
        path = f"simulation.profile[{n}]"
        it = sc._table(item, path)
        sc._keys(it, path, _PROFILE, set())
        if ("file" in it) == ("table" in it):
            raise sc.ScenarioError(
                f"{path}.file", "a CSV file path, or an inline table (one of the two)", "<both or none>"
            )
        if "file" in it:  # (load_scenario reads files relative to the scenario file first)
            table = read_profile_csv(Path(sc._str(it, "file", f"{path}.")), f"{path}.file")
        else:
            table = sc._table(it["table"], f"{path}.table")
        interp = sc._str(it, "interpolation", f"{path}.", default="linear")
        if interp not in ("linear", "step"):
            raise sc.ScenarioError(f"{path}.interpolation", "'linear' or 'step'", interp)
        if "time" not in table:
            raise sc.ScenarioError(
                f"{path}.table.time", "a time column (in the plant's time unit)", "<nothing>"
            )
        times = sc._vector(table["time"], f"{path}.table.time", len(table["time"]), scalar_ok=False)
        if len(times) == 0 or np.any(np.diff(times) <= 0):
            raise sc.ScenarioError(f"{path}.table.time", "increasing times", times.tolist())
        for col, values in table.items():
            if col == "time":
                continue
            cpath = f"{path}.table.{col}"
            if col not in channels and col not in outputs:
                known = ", ".join(sorted(channels | set(outputs)))
                raise sc.ScenarioError(
                    cpath, f"a column named after a disturbance, input or output ({known})", col
                )
            if col in seen:
                raise sc.ScenarioError(cpath, "each channel in one profile only", col)
            seen.add(col)
            vals = sc._vector(values, cpath, len(times), scalar_ok=False)
            prof = Profile(str(col), tuple(times.tolist()), tuple(vals.tolist()), interp)
            (setp if col in outputs else dist).append(prof)
    return tuple(dist), tuple(setp)


__all__ = ["controller_model", "inline_profiles", "plant_from_table", "profiles", "read_profile_csv"]
