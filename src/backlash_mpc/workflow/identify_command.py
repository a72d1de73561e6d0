"""The ``backlash-mpc identify`` subcommand (:mod:`backlash_mpc.workflow.identify`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.identification import VALVE_MODELS


def cmd_identify(args: argparse.Namespace) -> int:
    from .identify import identify, load_data, write_identification
    from .runner import atomic_directory, check_output_directory
    from .scenario import load_scenario

    scenario = load_scenario(args.scenario)
    data = load_data(args.data, scenario, ignore_position=args.ignore_position)
    check_output_directory(Path(args.out), args.force)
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
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=cmd_identify)
    return p
