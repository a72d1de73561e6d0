"""The ``backlash-mpc`` command line.

Exit codes: 0 success, 2 bad input (one line naming the field), 1 anything unexpected.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import BacklashMPCError

#: Modules that add their own subcommands through ``register(subparsers)``.
PLUGINS: tuple[str, ...] = (
    "backlash_mpc.workflow.sweep_command",  # the sweep subcommand, studies and study sets
    "backlash_mpc.workflow.identify_command",
    "backlash_mpc.workflow.diagnose_command",
    "backlash_mpc.bench.command",
    "backlash_mpc.workflow.live.command",
)


def _progress(total: int, description: str) -> Any:
    """A live bar on a terminal; one line per step on stderr otherwise (CI, logs)."""
    from .workflow.progress import progress

    return progress("now")


def cmd_simulate(args: argparse.Namespace) -> int:
    """``backlash-mpc simulate SCENARIO --out DIR``: every strategy of a scenario; writes
    ``metrics.json``, ``trajectories.csv``, the figures and ``report.md`` (completely or not
    at all) and prints the metrics table.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line (:func:`build_parser`).

    Returns
    -------
    int
        0.

    Raises
    ------
    BacklashMPCError
        A bad scenario or output directory, or a run in which every step fell back
        (:func:`main` prints it as one line).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> tmp = tempfile.TemporaryDirectory()  # removed when the example ends
    >>> folder = pathlib.Path(tmp.name)
    >>> _ = (folder / "one.toml").write_text('''
    ... name = "one loop"
    ... [plant]
    ... sample_time = 1.0
    ... inputs = ["u"]
    ... outputs = ["y"]
    ... gain = [[2.0]]
    ... tau = [[10.0]]
    ... delay = [[1.0]]
    ... [valves]
    ... backlash = 0.02
    ... command_min = -1.0
    ... command_max = 1.0
    ... [controller]
    ... prediction_horizon = 10
    ... control_horizon = 1
    ... [simulation]
    ... steps = 20
    ... [strategies]
    ... run = ["standard"]
    ... ''')
    >>> main(["simulate", str(folder / "one.toml"), "--out", str(folder / "out")])
    | strategy | IAE (weighted outputs) | ...
    |---|...
    | standard | 0 | 0 | 0 | 0 | no cycle | 0 | ... |
    wrote .../out/metrics.json, .../out/trajectories.csv, ..., .../out/report.md
    0
    """
    from .workflow.run_output import write_run
    from .workflow.runner import (
        atomic_directory,
        check_output_directory,
        refuse_failed_run,
        run_scenario,
    )
    from .workflow.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    check_output_directory(Path(args.out), args.force)
    with _progress(len(scenario.strategies), scenario.name) as bar:
        task = bar.add_task(scenario.name, total=len(scenario.strategies), now="")

        def tick(name: str) -> None:
            bar.update(task, advance=0 if name == scenario.strategies[0] else 1, now=name)

        run = run_scenario(scenario, progress=tick)
        bar.update(task, completed=len(scenario.strategies), now="done")
        refuse_failed_run(run)
        with atomic_directory(Path(args.out), force=args.force) as tmp:
            written = write_run(run, tmp)
    from .workflow.run_output import metrics_table

    print(metrics_table(run))
    print(f"wrote {', '.join(f'{args.out}/{p.name}' for p in written)}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``backlash-mpc reproduce --out DIR``: the paper's experiments, judged; writes
    ``report.md``, ``claims.json`` and each experiment's results, and prints each claim's
    verdict.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line (:func:`build_parser`).

    Returns
    -------
    int
        0.

    Raises
    ------
    BacklashMPCError
        A bad output directory (checked before any run).

    Examples
    --------
    The output directory is checked before the runs (the error goes to stderr):

    >>> main(["reproduce", "--out", "/etc"])
    2
    """
    from .workflow.experiments import EXPERIMENTS, PLANTS, run_experiments, write_experiments
    from .workflow.runner import atomic_directory, check_output_directory
    from .workflow.scenario import case_names

    plants = list(PLANTS) if args.case == "all" else [args.case]
    check_output_directory(Path(args.out), args.force)
    total = sum(f"{p}-{e}" in case_names() for p in plants for e in EXPERIMENTS)
    with _progress(total, "reproduce") as bar:
        task = bar.add_task("reproduce", total=total, now="")
        seen: set[tuple[str, str]] = set()

        def tick(label: str) -> None:
            plant, exp, _ = label.split(" ", 2)
            if (plant, exp) not in seen:
                if seen:
                    bar.update(task, advance=1)
                seen.add((plant, exp))
            bar.update(task, now=label)

        runs = run_experiments(plants, quick=args.quick, progress=tick)
        bar.update(task, completed=total, now="writing")
        with atomic_directory(Path(args.out), force=args.force) as tmp:
            claims = write_experiments(runs, tmp)
    wide = max((len(e) for exps in claims.values() for e in exps), default=0)
    for plant, exps in claims.items():
        for exp, c in exps.items():
            print(f"{plant:11s} {exp.upper():{wide}s}  {c['verdict']:16s}  {c['evidence']}")
    print(f"wrote {args.out}/report.md")
    return 0


def cmd_cases(args: argparse.Namespace) -> int:
    """``backlash-mpc cases``: the shipped cases, studies and experiments, one line each.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line (:func:`build_parser`).

    Returns
    -------
    int
        0.

    Examples
    --------
    >>> main(["cases"])
    Shipped cases (use the name wherever a scenario path is expected):
    ...
      wood-berry-cycle    Beyond E1–E3
    ...
    Experiments run by `backlash-mpc reproduce`:
    ...
    0
    """
    from .workflow.experiments import EXPERIMENTS, PLANTS
    from .workflow.scenario import case_names, load_scenario
    from .workflow.study import load_study, study_names

    print("Shipped cases (use the name wherever a scenario path is expected):")
    names = case_names()
    width = max(map(len, names), default=0)
    for name in names:
        sc = load_scenario(name)
        first = sc.description.split(":")[0] if sc.description else ""
        print(f"  {name:{width}s} {first}")
    print("\nShipped studies (`backlash-mpc sweep NAME --out DIR`):")
    from .workflow.studyset import is_study_set, load_study_set

    for name in study_names():
        if is_study_set(name):
            sset = load_study_set(name)
            parts = ", ".join(f"{label}: {st.name}" for label, st in sset.studies)
            print(f"  {name:20s} a study set of {sset.total_runs} runs ({parts})")
            continue
        st = load_study(name)
        first = re.split(r" \(|: |\. ", st.description)[0] if st.description else ""
        print(f"  {name:20s} {len(st.runs)} runs; {first}")
    print("\nExperiments run by `backlash-mpc reproduce`:")
    for exp, text in EXPERIMENTS.items():
        cases = [f"{p}-{exp}" for p in PLANTS if f"{p}-{exp}" in case_names()]
        print(f"  {exp.upper()}  {text}  (cases: {', '.join(cases)})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``backlash-mpc`` command line: every subcommand and its options.

    Returns
    -------
    argparse.ArgumentParser

    Examples
    --------
    >>> args = build_parser().parse_args(["simulate", "wood-berry-cycle", "--out", "out"])
    >>> args.command, args.scenario, args.force
    ('simulate', 'wood-berry-cycle', False)
    """
    from .workflow.experiments import PLANTS

    parser = argparse.ArgumentParser(
        prog="backlash-mpc",
        description="MPC for plants whose valves have "
        "backlash and saturation: simulate scenarios, reproduce the paper.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"backlash-mpc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "simulate",
        help="run every strategy of a scenario file",
        description="Run every strategy in a scenario file and write metrics.json, "
        "trajectories.csv, a figure and report.md into --out (completely or not at all).",
    )
    p.add_argument("scenario", help="scenario TOML file, or the name of a shipped case")
    p.add_argument("--out", required=True, help="output directory (must be empty unless --force)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments E1–E3 on the shipped plants",
        description="Run E1–E3 on the shipped cases and write figures, metrics and one combined report.md.",
    )
    p.add_argument("--out", required=True, help="output directory (must be empty unless --force)")
    p.add_argument("--case", default="all", choices=["all", *PLANTS], help="which plant (default: all)")
    p.add_argument("--quick", action="store_true", help="shorter runs (what the test suite uses)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=cmd_reproduce)
    p = sub.add_parser("cases", help="list the shipped cases, experiments and studies")
    p.set_defaults(func=cmd_cases)
    for module in PLUGINS:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``backlash-mpc`` with ``argv`` (default the process's arguments).

    A project error is one line on stderr, ``backlash-mpc: error: ...``, and exit status 2;
    Ctrl-C is status 130 and says that nothing was written.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments, without the program's name.

    Returns
    -------
    int
        The exit status.

    Examples
    --------
    >>> main(["simulate", "no-such-case", "--out", "out"])  # the error is on stderr
    2
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except BacklashMPCError as exc:
        print(f"backlash-mpc: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `backlash-mpc cases | head`
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("backlash-mpc: interrupted; nothing was written", file=sys.stderr)
        return 130


def run() -> int:
    """The ``backlash-mpc`` command: :func:`main` on the process's arguments, then the
    objects it leaves set aside from the garbage collector (``gc.freeze``), so that the
    interpreter's exit does not search them for cycles (about 0.4 s of every command's end,
    with numpy, pandas, matplotlib and Dask loaded). Everything is written by then; the
    modules' and ``atexit``'s clean-up still runs.

    Returns
    -------
    int
        The exit status.

    Examples
    --------
    It ends its process's collection of cycles, so it runs in a process of its own:

    >>> import subprocess, sys
    >>> code = "import sys; from backlash_mpc.cli import run; raise SystemExit(run())"
    >>> args = ["simulate", "no-such-case", "--out", "out"]
    >>> done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    >>> done.returncode, done.stderr.startswith("backlash-mpc: error:")
    (2, True)
    """
    status = main()
    import gc

    gc.freeze()
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(run())
