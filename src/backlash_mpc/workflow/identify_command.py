"""The ``backlash-mpc identify`` subcommand (:mod:`backlash_mpc.workflow.identify`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.identification import VALVE_MODELS


def cmd_identify(args: argparse.Namespace) -> int:
    """``backlash-mpc identify``: estimate each valve's band from a record, write the results.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line (:func:`register`).

    Returns
    -------
    int
        0.

    Raises
    ------
    ValidationError
        A bad scenario or data file, or an output directory that is not empty without
        ``--force`` (nothing is written).

    Examples
    --------
    >>> import dataclasses, pathlib, tempfile
    >>> import pandas as pd
    >>> from backlash_mpc.cli import main
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> run = simulate_scenario(scenario, "standard")  # a record of the standard loop
    >>> columns = {"time": run.time}
    >>> for i, name in enumerate(scenario.plant.input_names):
    ...     columns[f"c.{name}"], columns[f"v.{name}"] = run.c[:, i], run.v[:, i]
    >>> for i, name in enumerate(scenario.plant.output_names):
    ...     columns[f"ym.{name}"] = run.y_measured[:, i]
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> pd.DataFrame(columns).to_csv(folder / "record.csv", index=False)
    >>> main(["identify", "wood-berry-cycle", str(folder / "record.csv"), "--out", str(folder / "out")])
    reflux       d = 0.02499  [0.02496, 0.02503]
    steam        d = 0  [0, ...]
    wrote .../out/identified.json, identified.png, report.md
    0
    """
    from .identify import identify, load_data, write_identification
    from .runner import atomic_directory, check_output_directory
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    data = load_data(args.data, scenario, ignore_position=args.ignore_position)
    check_output_directory(Path(args.out), args.force)
    if args.refine_model:
        from .identify_refine import refine_model

        result, refinement = refine_model(scenario, data, valve_model=args.valve_model)
        print(
            f"model refined: {refinement.evaluations} models fitted, {refinement.accepted} within the bound"
        )
        for key, value in refinement.parameters.items():
            lo, hi = refinement.intervals.get(key, (np.nan, np.nan))
            print(f"  {key:22s} {value:.4g}  [{lo:.4g}, {hi:.4g}]")
    else:
        result = identify(scenario, data, valve_model=args.valve_model)
    with atomic_directory(Path(args.out), force=args.force) as tmp:
        write_identification(result, tmp)
    for est in result.estimates:
        if est.identifiable:
            lo, hi = est.intervals["backlash"] or (np.nan, np.nan)
            text = f"d = {est.values['backlash']:.4g}  [{lo:.4g}, {hi:.4g}]"
            if result.valve_model == "stiction":
                text += (
                    f"  f_s = {est.values['stiction_static']:.4g}  f_d = {est.values['stiction_dynamic']:.4g}"
                )
        else:
            text = f"not identifiable: {est.reason}"
        print(f"{est.name:12s} {text}")
    print(f"wrote {args.out}/identified.json, identified.png, report.md")
    return 0


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``identify`` to the command line's subcommands.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The command line's subcommands.

    Returns
    -------
    argparse.ArgumentParser
        The subcommand's parser.

    Examples
    --------
    >>> import argparse
    >>> parser = argparse.ArgumentParser(prog="backlash-mpc")
    >>> sub = register(parser.add_subparsers())
    >>> args = parser.parse_args(["identify", "case.toml", "data.csv", "--out", "out"])
    >>> args.valve_model, args.ignore_position, args.force
    ('backlash', False, False)
    """
    p: argparse.ArgumentParser = subparsers.add_parser(
        "identify",
        help="estimate each valve's backlash (or stiction) from recorded data",
        description="Estimate each valve's backlash (or stiction) from a CSV of commands, measured "
        "outputs and optionally positions (columns time, c.NAME, y.NAME or ym.NAME, v.NAME), using the "
        "scenario's plant model and valve limits. Writes identified.json, identified.png and "
        "report.md into --out (completely or not at all).",
    )
    p.add_argument("scenario", help="scenario TOML file, or the name of a shipped case")
    p.add_argument("data", help="CSV data file (e.g. simulate's trajectories.csv filtered to one strategy)")
    p.add_argument("--out", required=True, help="output directory (must be empty unless --force)")
    p.add_argument(
        "--ignore-position",
        action="store_true",
        help="use commands and outputs only, even where v.NAME is given",
    )
    p.add_argument(
        "--valve-model",
        choices=list(VALVE_MODELS),
        default="backlash",
        help="valve model to fit (default: backlash)",
    )
    p.add_argument(
        "--refine-model",
        action="store_true",
        help="treat the scenario's model as a starting point: refine its gains, time constants and "
        "dead times jointly with the valves (intervals over the models the data do not reject)",
    )
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=cmd_identify)
    return p
