"""Benchmarks of the MIQP MPC step: ``backlash-mpc bench --out DIR [--quick]``.

Every figure is measured in one run, on one set of instances, and reported as a ratio to
a baseline measured in that same run. The instances are real closed-loop states: the MIQP
strategy runs on the Shell case (``shell-strong-irv``), and before each step the controller's
:meth:`~backlash_mpc.control.mpc.MPC.current_problem` gives exactly the MIQP that step solves —
Hessian and linear term (including the binaries' regularisation ``ε (x² − x)``), rows,
bounds, binaries, and the constant of the cost. Every solver gets that MIQP and every
objective is compared on the cost the solver's own point achieves::

    J(z) = ½ zᵀHz + fᵀz + c − Σ_extras ε (x² − x)

(the regularisation is zero at integer points; only the direction σ = ½ of the tight
encoding, at start-up, sees it), which is what :attr:`StepResult.objective` reports.

Sections
--------
paper_size
    Shell, ``M = 1``, backlash on ``u2``: a few hundred consecutive steps. Our full
    ``MPC.step`` (wall time, everything: parameters, bounds, DAQP, command), DAQP's own
    reported solve time, and the same MIQP through Gurobi, CPLEX, SCIP (each on a model built
    once and updated per step, the typical fast use: the ratio uses that solve-only wall
    time; from-scratch build + solve is reported beside it), a typical cvxpy formulation
    (parameters, compiled once; the ratio uses the whole ``Problem.solve`` call, which is
    what a cvxpy user pays) and exhaustive enumeration of the binary patterns (each a QP
    with the binaries fixed through their bounds, solved by DAQP).
scaling
    ``M ∈ {1, 2, 4, 8}`` × backlash on 1, 2 or 3 inputs; our step against Gurobi (all
    instances), CPLEX, SCIP and the enumeration (a subset; the enumeration only where
    ``2^binaries`` is small), nodes explored and objective agreement. Rows with
    ``binary_horizon = 2`` show the shorter binary horizon (a smaller, approximate problem,
    given to Gurobi as well).
closed_loop
    Steps per second of the whole simulation loop (plant, valves, controller) for the
    standard and the MIQP MPC on ``shell-strong-irv``.
hybrid, stiction
    The hybrid MPC's rows (:mod:`.hybrid`: the play operator with the ``Δc`` penalty;
    :mod:`.stiction`: the stiction rule, the case's valve made sticky) against Gurobi and the
    others on the problems its own closed loop solves.

``bench.md`` renders the same numbers and checks the targets; nothing in it is written by
hand.

The package: :mod:`.instances` (the recorded MIQPs), :mod:`.backends` (the other solvers),
:mod:`.measure` (timing, interleaved passes, the profile), :mod:`.sections` (the sections
and how much of each a run takes), :mod:`.report` (targets, ``bench.md``) and this module
(the ``bench`` command, plugged into the CLI through ``cli.PLUGINS``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..workflow.scenario import Scenario, ScenarioError, load_scenario
from .hybrid import hybrid_markdown, hybrid_section
from .instances import CASE
from .measure import profile_step
from .report import clean, load_average, machine, markdown, targets, versions
from .sections import FULL, QUICK, closed_loop, paper_size, scaling
from .stiction import stiction_markdown, stiction_section


def bench_case(case: str | Path | None) -> Scenario:
    """The scenario the bench runs on: a shipped case's name or a scenario file (default
    ``shell-strong-irv``). It must have a backlash valve: every cell puts the case's largest
    backlash on its valves.

    Parameters
    ----------
    case : str or pathlib.Path, optional
        A shipped case or a scenario file.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        The file is not a valid scenario, or none of its valves has backlash.

    Examples
    --------
    >>> bench_case("wood-berry-cycle").name
    'wood-berry-cycle'
    >>> bench_case("wood-berry-stiction")
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: --case: expected a scenario with a backlash ...
    """
    base = load_scenario(CASE if case is None else case)
    if not np.any(base.backlash > 0):
        raise ScenarioError(
            "--case", "a scenario with a backlash valve (valves.backlash > 0 on some input)", base.name
        )
    return base


def run_bench(
    out: Path,
    quick: bool = False,
    force: bool = False,
    progress: Callable[[str], None] | None = None,
    case: str | Path | None = None,
) -> dict[str, Any]:
    """Run the benchmarks on ``case`` (default ``shell-strong-irv``) and write
    ``out/bench.json`` and ``out/bench.md`` (completely or not at all).

    Parameters
    ----------
    out : pathlib.Path
        The output directory (empty unless ``force``).
    quick : bool, default False
        The short run (:data:`~backlash_mpc.bench.sections.QUICK`, about 30 s) instead of the
        full one.
    force : bool, default False
        Replace a non-empty output directory.
    progress : callable, optional
        Takes a progress message.
    case : str or pathlib.Path, optional
        The scenario (:func:`bench_case`).

    Returns
    -------
    dict
        The JSON document.

    Raises
    ------
    ScenarioError
        If the case is not a valid scenario or has no backlash valve (before anything runs).
    OutputError
        If ``out`` cannot be written, or is not empty and ``force`` is not given
        (``OutputExistsError``).

    Examples
    --------
    A full run takes minutes (``backlash-mpc bench --quick`` half a minute); the case is
    checked first:

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     run_bench(Path(tmp) / "bench", case="wood-berry-stiction")
    Traceback (most recent call last):
    ...
    backlash_mpc.workflow.scenario_checks.ScenarioError: --case: expected a scenario with a backlash ...
    """
    from ..workflow.runner import atomic_directory, check_output_directory, write_json, write_text

    out = Path(out)
    base = bench_case(case)
    check_output_directory(out, force)
    plan = QUICK if quick else FULL
    loads: list[float] = []

    def say(msg: str) -> None:
        # the load between sections too: processes started during the run show only there
        load = load_average()
        if load is not None:
            loads.append(load)
        if progress is not None:
            progress(msg)

    t0 = time.perf_counter()
    doc: dict[str, Any] = {
        "command": "backlash-mpc bench --out DIR"
        + (f" --case {case}" if case is not None else "")
        + (" --quick" if quick else ""),
        "case": base.name,
        "mode": "quick" if quick else "full",
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": machine(),
        "versions": versions(),
        "timing_repeats": plan.timing_repeats,
    }
    doc["paper_size"], _ = paper_size(base, plan, say)
    doc["scaling"] = scaling(base, plan, say)
    doc["closed_loop"] = closed_loop(base, plan, say)
    doc["hybrid"] = hybrid_section(base, plan, quick, say)  # the hybrid MPC's rows (.hybrid)
    doc["stiction"] = stiction_section(base, plan, say)  # the stiction hybrid's rows (.stiction)
    say("profile")
    doc["profile"] = profile_step(base, plan.paper_steps)
    doc["budget_s"] = plan.budget_s
    doc["elapsed_s"] = time.perf_counter() - t0
    end = load_average()
    doc["machine"]["load_average_1min_most"] = max(
        [*loads, *([end] if end is not None else [])], default=None
    )
    doc["targets"] = targets(doc)
    doc = clean(doc)
    with atomic_directory(out, force=force) as tmp:
        write_json(tmp / "bench.json", doc)
        md = markdown(doc) + hybrid_markdown(doc["hybrid"]) + stiction_markdown(doc["stiction"])
        write_text(tmp / "bench.md", md)
    return doc


def _cmd_bench(args: argparse.Namespace) -> int:
    def say(msg: str) -> None:
        print(f"bench: {msg}", file=sys.stderr, flush=True)

    doc = run_bench(Path(args.out), quick=args.quick, force=args.force, progress=say, case=args.case)
    for t in doc["targets"] + doc["hybrid"]["targets"] + doc["stiction"]["targets"]:
        verdict = "–" if t["met"] is None else ("met" if t["met"] else "NOT met")
        print(f"{verdict:8s} {t['description']}: {t['measured']!r} ({t['detail']})")
    print(f"wrote {args.out}/bench.json, bench.md")
    return 0


def register(subparsers: Any) -> None:
    """Add the ``bench`` subcommand to the CLI's subparsers.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The CLI's subparsers.

    Examples
    --------
    >>> import argparse
    >>> parser = argparse.ArgumentParser(prog="backlash-mpc")
    >>> register(parser.add_subparsers())
    >>> args = parser.parse_args(["bench", "--out", "out/bench", "--quick"])
    >>> args.out, args.quick, args.case
    ('out/bench', True, None)
    """
    p = subparsers.add_parser(
        "bench",
        help="benchmark the MIQP and hybrid steps against Gurobi, CPLEX, SCIP, cvxpy and enumeration",
        description="Benchmark the MIQP MPC step on real closed-loop instances of the Shell case: paper "
        "size against Gurobi, CPLEX, SCIP, cvxpy and enumeration, scaling with horizon and valves, "
        "closed-loop throughput; the hybrid MPC's rows, with the play operator and with the stiction "
        "rule. Writes bench.json and bench.md into --out (completely or not at all).",
    )
    p.add_argument("--out", required=True, help="output directory (must be empty unless --force)")
    p.add_argument(
        "--case",
        default=None,
        help="the scenario whose closed loop gives the instances: a shipped case or a scenario file "
        f"with a backlash valve (default {CASE})",
    )
    p.add_argument("--quick", action="store_true", help="a short run (~30 s; what the test suite uses)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=_cmd_bench)


__all__ = ["register", "run_bench"]
