"""The bench's sections and how much of each a run takes: ``paper_size``, ``scaling`` and
``closed_loop`` (the profile of our step is :func:`.measure.profile_step`)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

from ..workflow.runner import scenario_strategy
from ..workflow.scenario import Scenario
from .backends import Backend, CplexBackend, CvxpyBackend, EnumerationBackend, GurobiBackend, ScipBackend
from .instances import Instances, backlash_inputs, collect, paper_valve
from .measure import ours_summary, run_backend, run_interleaved, speedups, subset

#: SCIP's limit per solve, at least: a runaway guard, not the cell's budget (the budget stops
#: new instances; a limit as short as the quick plan's 3 s fails solves on a loaded machine)
SCIP_SOLVE_LIMIT_S = 60.0


@dataclass(frozen=True)
class Plan:
    """How much to run (:data:`FULL` and :data:`QUICK` are the bench's).

    Parameters
    ----------
    paper_steps : int
        Closed-loop steps of the paper-size instances.
    scaling_cells : tuple of (int, int, int or None)
        The scaling cells: (control horizon ``M``, backlash valves, binary horizon or None
        for ``M``).
    scaling_steps : callable
        Steps for a scaling cell with this many binaries.
    external_instances : callable
        The CPLEX/SCIP/enumeration subset per cell, by the number of binaries.
    timing_repeats : int
        Repeats of each timing (the best is kept).
    enum_max_patterns : int
        The enumeration's largest number of binary patterns.
    build_solve_instances : int
        Instances timed with the model built per solve.
    closed_loop_steps : int
        Steps of the closed-loop throughput run.
    closed_loop_repeats : int
        Its repeats.
    budget_s : float
        Per backend and scaling cell: stop taking instances after this long (seconds).

    Examples
    --------
    >>> QUICK.paper_steps, FULL.paper_steps, QUICK.scaling_steps(16)
    (40, 300, 15)
    """

    paper_steps: int
    scaling_cells: tuple[tuple[int, int, int | None], ...]  # (M, valves, binary_horizon)
    scaling_steps: Callable[[int], int]  # steps for a cell with this many binaries
    external_instances: Callable[[int], int]  # CPLEX/SCIP/enumeration subset per cell
    timing_repeats: int
    enum_max_patterns: int
    build_solve_instances: int
    closed_loop_steps: int
    closed_loop_repeats: int
    budget_s: float  # per backend and scaling cell: stop taking instances after this long


FULL = Plan(
    paper_steps=300,
    scaling_cells=tuple((M, v, None) for M in (1, 2, 4, 8) for v in (1, 2, 3))
    + ((4, 3, 2), (8, 2, 2), (8, 3, 2)),
    scaling_steps=lambda nbin: 150 if nbin <= 16 else (60 if nbin <= 32 else 30),
    external_instances=lambda nbin: 40 if nbin <= 16 else (20 if nbin <= 32 else 8),
    timing_repeats=3,
    enum_max_patterns=4096,
    build_solve_instances=100,
    closed_loop_steps=2000,
    closed_loop_repeats=3,
    budget_s=15.0,
)
QUICK = Plan(
    paper_steps=40,
    scaling_cells=((1, 1, None), (2, 1, None), (1, 3, None), (2, 2, None), (4, 3, 2)),
    scaling_steps=lambda nbin: 15,
    external_instances=lambda nbin: 5,
    timing_repeats=2,
    enum_max_patterns=256,
    build_solve_instances=10,
    closed_loop_steps=300,
    closed_loop_repeats=2,
    budget_s=3.0,
)


def paper_size(base: Scenario, plan: Plan, say: Callable[[str], None]) -> tuple[dict[str, Any], Instances]:
    """The paper-size rows: our step against Gurobi, CPLEX, SCIP, cvxpy and enumeration on the
    closed loop's instances with M = 1 and the case's valve (a backend that is not installed
    is reported as skipped).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    plan : Plan
        How much to run.
    say : callable
        Takes a progress message.

    Returns
    -------
    doc : dict
        Our step's timing, the instances' sizes and a row per backend (with its speed-up).
    instances : Instances
        The instances.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> base = bench_case(None)  # shell-strong-irv
    >>> tiny = dataclasses.replace(QUICK, paper_steps=10, build_solve_instances=0, timing_repeats=1,
    ...                            enum_max_patterns=16, closed_loop_steps=20, closed_loop_repeats=1,
    ...                            scaling_cells=((1, 1, None),), scaling_steps=lambda nbin: 10,
    ...                            external_instances=lambda nbin: 2, budget_s=0.5)
    >>> doc, S = paper_size(base, tiny, lambda msg: None)
    >>> doc["steps"], doc["binaries"], doc["solvers"]["enumeration"]["status"]
    (10, 2, 'ok')
    """
    say(f"paper size: {plan.paper_steps} closed-loop steps")
    S = collect(base, 1, paper_valve(base), plan.paper_steps, None, 1)
    every = list(range(S.steps))
    nb = plan.build_solve_instances
    gurobi = run_interleaved(partial(GurobiBackend, S), base, S, every, nb, None, plan.timing_repeats)
    doc = ours_summary(S)
    doc.update(
        {
            "case": base.name,
            "M": 1,
            "valves": list(S.valves),
            "encoding": S.encoding,
            "binaries": int(len(S.binaries)),
            "variables": S.n,
            "rows": int(S.A.shape[0]),
            "steps": S.steps,
            "ours_over_daqp": doc["ours_step_median_s"] / doc["daqp_solve_median_s"],
        }
    )
    ours = doc["ours_step_median_s"]
    say("paper size: gurobi")
    solvers: dict[str, Any] = {"gurobi": gurobi}
    makers: list[tuple[str, Callable[[], Backend]]] = [
        ("cplex", partial(CplexBackend, S)),
        ("scip", partial(ScipBackend, S)),
        ("cvxpy", partial(CvxpyBackend, S)),
        ("enumeration", partial(EnumerationBackend, S, plan.enum_max_patterns)),
    ]
    for name, make in makers:
        say(f"paper size: {name}")
        solvers[name] = run_backend(make, S, every, nb)
    say("paper size: gurobi with default tolerances")
    gd = run_backend(partial(GurobiBackend, S, tight=False), S, every, 0)
    if gd.get("status") == "ok":
        gd["timing"] = "as gurobi, with Gurobi's default tolerances (MIPGap 1e-4, FeasibilityTol 1e-6)"
    speedups([*solvers.values(), gd], ours)
    doc["solvers"] = solvers
    doc["gurobi_default_tolerances"] = gd
    return doc, S


def scaling(base: Scenario, plan: Plan, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """The scaling rows: one per cell of ``plan.scaling_cells`` (cells with more valves than
    the plant has inputs are skipped), our step against the backends on that cell's instances.

    Parameters
    ----------
    base : Scenario
        The bench's case.
    plan : Plan
        How much to run.
    say : callable
        Takes a progress message.

    Returns
    -------
    list of dict
        A row per cell: sizes, our timing, the backends' and the objectives' agreement.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> base = bench_case(None)  # shell-strong-irv
    >>> tiny = dataclasses.replace(QUICK, paper_steps=10, build_solve_instances=0, timing_repeats=1,
    ...                            enum_max_patterns=16, closed_loop_steps=20, closed_loop_repeats=1,
    ...                            scaling_cells=((1, 1, None),), scaling_steps=lambda nbin: 10,
    ...                            external_instances=lambda nbin: 2, budget_s=0.5)
    >>> rows = scaling(base, tiny, lambda msg: None)
    >>> [(row["M"], row["valves"], row["binaries"], row["steps"]) for row in rows]
    [(1, 1, 2, 10)]
    """
    rows = []
    for M, nval, K in plan.scaling_cells:
        valves = backlash_inputs(base, nval)
        if valves is None:  # the plant has fewer inputs than the cell's valves
            say(f"skipped M={M} valves={nval}: {base.name} has {len(base.input_names)} inputs")
            continue
        nbin = 2 * nval * (M if K is None else K)  # δ1, δ2 per input and move
        steps = plan.scaling_steps(nbin)
        say(f"scaling: M={M} valves={nval} binary_horizon={K or M} ({steps} steps)")
        S = collect(base, M, valves, steps, K, 1)
        every = list(range(S.steps))
        sub = subset(S.steps, plan.external_instances(len(S.binaries)))
        B = plan.budget_s
        g = run_interleaved(partial(GurobiBackend, S), base, S, every, 0, 4 * B, plan.timing_repeats)
        ours = ours_summary(S)
        om = ours["ours_step_median_s"]
        c = run_backend(partial(CplexBackend, S), S, sub, 0, B)
        s = run_backend(partial(ScipBackend, S, time_limit=max(B, SCIP_SOLVE_LIMIT_S)), S, sub, 0, B)
        e = run_backend(partial(EnumerationBackend, S, plan.enum_max_patterns), S, sub, 0, B)
        Hu, fu = S.unregularised()
        u = run_backend(partial(GurobiBackend, S, Hu, fu), S, sub, 0, B)
        speedups([g, c, s, e, u], om)
        rows.append(
            {
                "M": M,
                "valves": nval,
                "backlash_inputs": list(valves),
                "binary_horizon": M if K is None else K,
                "exact": K is None or K >= M,
                "binaries": int(len(S.binaries)),
                "variables": S.n,
                "rows": int(S.A.shape[0]),
                "steps": S.steps,
                "ours_median_s": om,
                "ours_p95_s": ours["ours_step_p95_s"],
                "ours_max_s": ours["ours_step_max_s"],
                "daqp_solve_median_s": ours["daqp_solve_median_s"],
                "nodes_median": ours["nodes_median"],
                "nodes_max": ours["nodes_max"],
                "gurobi_median_s": g.get("median_s"),
                "gurobi_max_s": g.get("max_s"),
                "gurobi_nodes_median": g.get("nodes_median"),
                "gurobi_speedup": g.get("speedup"),
                "objective_max_rel_diff": g.get("objective_max_rel_diff"),
                "enumeration_max_rel_diff": e.get("objective_max_rel_diff"),
                "unregularised_max_rel_diff": u.get("objective_max_rel_diff"),
                "statuses": ours["statuses"],
                "solvers": {"gurobi": g, "cplex": c, "scip": s, "enumeration": e, "gurobi_unregularised": u},
            }
        )
    return rows


def closed_loop(base: Scenario, plan: Plan, say: Callable[[str], None]) -> dict[str, Any]:
    """Steps per second of the whole loop: ``Strategy.run`` (plant, valves, controller), the
    controller built beforehand (its one-off setup is not a step).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    plan : Plan
        How much to run (``closed_loop_steps``, ``closed_loop_repeats``).
    say : callable
        Takes a progress message.

    Returns
    -------
    dict
        Steps per second of the standard and the MIQP MPC and their ratio.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> base = bench_case(None)  # shell-strong-irv
    >>> tiny = dataclasses.replace(QUICK, paper_steps=10, build_solve_instances=0, timing_repeats=1,
    ...                            enum_max_patterns=16, closed_loop_steps=20, closed_loop_repeats=1,
    ...                            scaling_cells=((1, 1, None),), scaling_steps=lambda nbin: 10,
    ...                            external_instances=lambda nbin: 2, budget_s=0.5)
    >>> doc = closed_loop(base, tiny, lambda msg: None)
    >>> doc["steps"], doc["miqp_steps_per_s"] > 0
    (20, True)
    """
    say(f"closed loop: {plan.closed_loop_steps} steps x {plan.closed_loop_repeats}")
    model = base.model()
    out: dict[str, Any] = {
        "case": base.name,
        "M": int(base.settings.control_horizon),
        "steps": plan.closed_loop_steps,
        "repeats": plan.closed_loop_repeats,
        "timing": "best of the repeats; Strategy.run only (controller construction excluded)",
    }
    for name in ("standard", "miqp"):
        best = math.inf
        for _ in range(plan.closed_loop_repeats):
            strategy = scenario_strategy(base, name, model)
            t0 = time.perf_counter()
            strategy.run(
                plan.closed_loop_steps,
                disturbances=base.disturbances,
                setpoint=base.settings.setpoint,
                setpoint_changes=base.setpoint_changes,
                noise_std=base.noise_std,
                seed=base.seed,
            )
            best = min(best, time.perf_counter() - t0)
        out[f"{name}_steps_per_s"] = plan.closed_loop_steps / best
    out["miqp_over_standard_time"] = out["standard_steps_per_s"] / out["miqp_steps_per_s"]
    return out


__all__ = ["FULL", "QUICK", "Plan", "closed_loop", "paper_size", "scaling"]
