"""The ``backlash-mpc diagnose`` subcommand (:mod:`backlash_mpc.workflow.diagnose`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import ValidationError


def cmd_diagnose(args: argparse.Namespace) -> int:
    """``backlash-mpc diagnose``: read every record, diagnose each loop, write the results.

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
        A bad ``--sample-time``, a bad file (nothing is written), or an output directory
        that is not empty without ``--force``.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np, pandas as pd
    >>> from backlash_mpc.cli import main
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> frame = pd.DataFrame({"time": np.arange(40.0), "op": 50.0, "pv": 50 + 0.1 * np.sin(np.arange(40))})
    >>> frame.to_csv(folder / "fc102.csv", index=False)
    >>> main(["diagnose", str(folder / "fc102.csv"), "--out", str(folder / "out")])
    fc102.csv ...cannot tell ...
    wrote .../out/diagnosis.json, summary.md and 1 figure(s)
    0
    """
    import matplotlib.pyplot as plt

    from .diagnose import diagnose_loop, figure_name, loop_json, plot_loop, summary_markdown
    from .diagnose_data import Columns, loop_files, read_loop
    from .io import write_json, write_text
    from .output import atomic_directory, check_output_directory

    check_output_directory(args.out, args.force)  # before any work
    if args.sample_time is not None and not args.sample_time > 0:
        raise ValidationError("--sample-time", "a positive number", args.sample_time)
    columns = Columns(args.op, args.pv, args.sp, args.mode, args.time)
    files, notes = loop_files(args.data, columns)
    loops = [read_loop(f, columns, args.sample_time) for f in files]  # every file read before any work
    for note in notes:
        print(note)
    diagnoses = []
    for loop in loops:
        d = diagnose_loop(loop)
        diagnoses.append(d)
        print(f"{Path(loop.file).name:40s} {d.verdict:12s} {d.reason}")
    figures = [figure_name(d, i) for i, d in enumerate(diagnoses)]
    with atomic_directory(args.out, force=args.force) as tmp:
        for d, name in zip(diagnoses, figures, strict=True):
            fig = plot_loop(d)
            fig.savefig(tmp / name, dpi=90)
            plt.close(fig)
        write_json(tmp / "diagnosis.json", {"loops": [loop_json(d) for d in diagnoses]})
        write_text(tmp / "summary.md", summary_markdown(diagnoses, figures))
    print(f"wrote {args.out}/diagnosis.json, summary.md and {len(figures)} figure(s)")
    return 0


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``diagnose`` to the command line's subcommands.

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
    >>> parser.parse_args(["diagnose", "a.csv", "--out", "out"]).op
    'op'
    """
    p: argparse.ArgumentParser = subparsers.add_parser(
        "diagnose",
        help="is a loop's valve sticky? from historian records alone, no model needed",
        description="Diagnose valve stiction in single-loop records (CSV: controller output, process "
        "value, optionally setpoint and mode, and time). Rows not in automatic mode are left out, a gap "
        "starts a new segment. Writes diagnosis.json, summary.md and one figure per loop into --out "
        "(completely or not at all). See docs/diagnosis.md.",
    )
    p.add_argument("data", nargs="+", help="CSV files, or folders of them")
    p.add_argument("--out", required=True, help="output directory (must be empty unless --force)")
    p.add_argument("--op", default="op", help="column of the controller output (default: op)")
    p.add_argument("--pv", default="pv", help="column of the process value (default: pv)")
    p.add_argument("--sp", default="sp", help="column of the setpoint, optional (default: sp)")
    p.add_argument("--mode", default="mode", help="column of the controller mode, optional (default: mode)")
    p.add_argument(
        "--time", default="time", help="column of the time: ISO timestamps or numbers (default: time)"
    )
    p.add_argument(
        "--sample-time",
        type=float,
        default=None,
        help="sample time in the time column's unit (default: inferred)",
    )
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=cmd_diagnose)
    return p
