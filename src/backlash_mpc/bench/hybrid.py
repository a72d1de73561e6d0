"""The bench's hybrid MPC rows: its mixed-integer case (the ``Δc`` move penalty) on the Shell
case, against Gurobi, CPLEX and SCIP on the same instances.

The instances are recorded as the MIQP's are (:mod:`.instances`): the hybrid strategy with
``move_penalty = "command"`` runs the closed loop of ``shell-e1`` and before each step
:meth:`~backlash_mpc.control.mpc.MPC.current_problem` gives exactly the problem that step
solves (commands, binaries, rows, bounds, the constant). The hybrid's regularisation couples
its commands with the moves (``ε (Δc − Δv)²``), so the objectives are compared on the problem
as solved, regularisation included, ``½ zᵀHz + fᵀz + c``, ours from the step's own point.

Sections: ``paper_size`` (M = 1, backlash on u2: our full step against Gurobi, CPLEX and SCIP,
each on a persistent model updated per step) and ``scaling`` (M ∈ {1, 2, 4, 8} × 1–3 backlash
valves, against Gurobi). The hybrid's mixed-integer step runs on its compiled kernel where
that applies (the section records the path its steps took).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from ..plant.plant import Plant
from ..workflow.scenario import Scenario
from ..workflow.strategies import build_strategy
from .backends import CplexBackend, GurobiBackend, ScipBackend
from .instances import (
    Instances,
    Recorder,
    backlash_inputs,
    cell_scenario,
    keep_fastest,
    paper_valve,
    simulate_recorded,
)
from .measure import REL_TOL, ours_summary, path_label, run_backend, speedups, subset
from .report import slowest_vs_gurobi, subset_cell, target_row
from .sections import QUICK, SCIP_SOLVE_LIMIT_S, Plan
from .valve_state import ESTIMATOR_BUDGET_S, estimator_cost

#: The hybrid's targets (issue 12): the same goals as the MIQP's.
HYBRID_TARGETS = {"gurobi_speedup": 50.0, "scaling_vs_gurobi": 1.0, "objective_agreement": REL_TOL}
#: Scaling cells (M, backlash valves) of the full and the quick run.
FULL_CELLS = tuple((M, v) for M in (1, 2, 4, 8) for v in (1, 2, 3))
QUICK_CELLS = ((1, 1), (2, 1), (1, 3))


class _PointRecorder(Recorder):
    """Records the problem before each step and the step's own point after it."""

    def __init__(self, mpc: Any, record: bool = False) -> None:
        super().__init__(mpc, record)
        self.points: list[Any] = []

    def step(self, y: Any, r: Any = None) -> Any:
        res = super().step(y, r)
        last = self.mpc._last  # (v(k−1), θ extras, point, convex) of the applied plan
        self.points.append(last[2] if res.success and last is not None else None)
        return res


#: The hybrid's mixed-integer case on a backlash valve: the ``Δc`` move penalty.
COMMAND_PENALTY: dict[str, Any] = {"move_penalty": "command"}


def _loop(sc: Scenario, steps: int, record: bool, options: dict[str, Any]) -> _PointRecorder:
    model, valve = sc.model(), sc.valve()
    strategy = build_strategy("hybrid", Plant(model, valve), sc.settings, **options)
    rec = _PointRecorder(strategy.controller, record)
    simulate_recorded(sc, model, valve, rec, steps)
    return rec


def collect_loop(
    sc: Scenario, valves: tuple[str, ...], steps: int, options: dict[str, Any]
) -> tuple[Instances, list[float], Any]:
    """The hybrid strategy's closed-loop problems on ``sc`` (strategy options ``options``),
    as :func:`collect_hybrid` gives them; ``Instances.M`` is the control horizon the
    controller planned with (the stiction hybrid may raise the case's).

    Parameters
    ----------
    sc : Scenario
        The cell's scenario.
    valves : tuple of str
        The valves the cell is about (recorded with the instances).
    steps : int
        The closed loop's samples.
    options : dict
        The hybrid strategy's options (:data:`COMMAND_PENALTY` for the backlash rows).

    Returns
    -------
    instances, reported
        As :func:`collect_hybrid`.
    controller : HybridMPC
        The controller that ran (its horizons, its path: :func:`~.measure.path_label`).

    Examples
    --------
    >>> from backlash_mpc.bench.command import bench_case
    >>> S, _, _ = collect_loop(bench_case(None), ("u2",), 8, COMMAND_PENALTY)
    >>> S.M, S.steps, len(S.binaries)
    (1, 8, 2)
    """
    rec = _loop(sc, steps, True, options)
    probs = [p for p, _ in rec.problems]
    p0 = probs[0]
    n = p0.H.shape[0]
    S = Instances(
        M=int(rec.mpc.M),
        valves=valves,
        binary_horizon=None,
        encoding="hybrid",
        H=p0.H,
        A=p0.A,
        kind=p0.kind,
        extra_start=n,  # nothing removed: the objectives are those of the problem as solved
        f=np.array([p.f for p in probs]),
        lower=np.array([p.lower for p in probs]),
        upper=np.array([p.upper for p in probs]),
        const=np.array([c for _, c in rec.problems]),
        ours_s=np.array(rec.times),
        daqp_s=np.array(rec.solve_times),
        objective=np.full(len(probs), np.nan),
        nodes=np.array(rec.nodes),
        status=list(rec.statuses),
    )
    for k, z in enumerate(rec.points):
        if z is not None:
            S.objective[k] = S.objective_of(k, z)
    return S, list(rec.objectives), rec.mpc


def retime_loop(sc: Scenario, S: Instances, reported: list[float], options: dict[str, Any]) -> None:
    """Run the closed loop of :func:`collect_loop` again and keep each step's fastest time
    (if it repeats the recorded run: the same reported objectives).

    Parameters
    ----------
    sc : Scenario
        The cell's scenario.
    S : Instances
        The instances (their times updated in place).
    reported : list of float
        The objectives the recorded run's steps reported.
    options : dict
        The hybrid strategy's options, as recorded.

    Examples
    --------
    >>> from backlash_mpc.bench.command import bench_case
    >>> sc = bench_case(None)
    >>> S, reported, _ = collect_loop(sc, ("u2",), 8, COMMAND_PENALTY)
    >>> retime_loop(sc, S, reported, COMMAND_PENALTY)
    >>> S.retimings_skipped  # (the second run repeated the first)
    0
    """
    keep_fastest(S, _loop(sc, S.steps, False, options), reported)


def collect_hybrid(
    base: Scenario, M: int, valves: tuple[str, ...], steps: int
) -> tuple[Instances, list[float], str]:
    """The hybrid's closed-loop problems of one cell, with our step's times and the
    regularised objective of our own point (and the objectives the step reported, to check
    a re-timing run repeats the recorded one, and how the steps ran).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    M : int
        The control horizon.
    valves : tuple of str
        The backlash valves.
    steps : int
        The closed loop's samples.

    Returns
    -------
    instances : Instances
        The problems as solved (regularisation included) and our step's results.
    reported : list of float
        The objectives the steps reported.
    path : str
        How the steps ran (:func:`~backlash_mpc.bench.measure.path_label`).

    Examples
    --------
    >>> from backlash_mpc.bench.command import bench_case
    >>> base = bench_case(None)  # shell-strong-irv
    >>> S, reported, path = collect_hybrid(base, 1, ("u2",), 10)
    >>> S.steps, len(S.binaries), S.encoding, len(reported)
    (10, 2, 'hybrid', 10)
    """
    S, reported, mpc = collect_loop(cell_scenario(base, M, valves), valves, steps, COMMAND_PENALTY)
    return S, reported, path_label(mpc)


def _retime(base: Scenario, S: Instances, reported: list[float]) -> None:
    retime_loop(cell_scenario(base, S.M, S.valves), S, reported, COMMAND_PENALTY)


def hybrid_paper_size(base: Scenario, plan: Plan, say: Callable[[str], None]) -> dict[str, Any]:
    """The hybrid's paper-size rows: M = 1, the case's valve, our full step against Gurobi,
    CPLEX and SCIP (each on a persistent model; one not installed is reported as skipped).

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
    dict
        Our step's timing, the instances' sizes, the path and a row per backend.

    Examples
    --------
    Ten steps of the Shell case's closed loop (a backend not installed is skipped):

    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> tiny = dataclasses.replace(QUICK, paper_steps=10, timing_repeats=1, budget_s=0.2)
    >>> doc = hybrid_paper_size(bench_case(None), tiny, lambda msg: None)
    >>> doc["M"], doc["valves"], doc["binaries"], doc["steps"], sorted(doc["solvers"])
    (1, ['u2'], 2, 10, ['cplex', 'gurobi', 'scip'])
    """
    say(f"hybrid paper size: {plan.paper_steps} closed-loop steps")
    S, reported, path = collect_hybrid(base, 1, paper_valve(base), plan.paper_steps)
    every = list(range(S.steps))
    nb = plan.build_solve_instances
    between = partial(_retime, base, S, reported)
    say("hybrid paper size: gurobi")
    gurobi = run_backend(partial(GurobiBackend, S), S, every, nb, None, plan.timing_repeats, between)
    solvers: dict[str, Any] = {"gurobi": gurobi}
    some = every if plan is not QUICK else subset(S.steps, plan.external_instances(2))
    for name, make in (("cplex", partial(CplexBackend, S)), ("scip", partial(ScipBackend, S))):
        say(f"hybrid paper size: {name}")
        solvers[name] = run_backend(make, S, some, nb if plan is not QUICK else 0)
    doc = ours_summary(S)
    speedups(list(solvers.values()), doc["ours_step_median_s"])
    doc.update(
        {
            "case": base.name,
            "M": 1,
            "valves": list(S.valves),
            "move_penalty": "command",
            "path": path,
            "binaries": int(len(S.binaries)),
            "variables": S.n,
            "rows": int(S.A.shape[0]),
            "steps": S.steps,
            "ours_over_daqp": doc["ours_step_median_s"] / doc["daqp_solve_median_s"],
            "solvers": solvers,
        }
    )
    return doc


def hybrid_scaling(
    base: Scenario, plan: Plan, cells: tuple[tuple[int, int], ...], say: Callable[[str], None]
) -> list[dict[str, Any]]:
    """The hybrid's scaling rows: one per cell (M, backlash valves), against Gurobi and SCIP.

    Parameters
    ----------
    base : Scenario
        The bench's case.
    plan : Plan
        How much to run.
    cells : tuple of (int, int)
        The cells (:data:`FULL_CELLS`, :data:`QUICK_CELLS`).
    say : callable
        Takes a progress message.

    Returns
    -------
    list of dict
        A row per cell that exists for the case.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> base = bench_case(None)  # shell-strong-irv
    >>> tiny = dataclasses.replace(QUICK, scaling_steps=lambda nbin: 10, timing_repeats=1,
    ...                            external_instances=lambda nbin: 1, budget_s=0.2)
    >>> rows = hybrid_scaling(base, tiny, ((1, 1), (1, 4)), lambda msg: None)
    >>> [(row["M"], row["valves"], row["binaries"], row["steps"]) for row in rows]  # no 4th input
    [(1, 1, 2, 10)]
    """
    rows = []
    for M, nval in cells:
        valves = backlash_inputs(base, nval)
        if valves is None:  # the plant has fewer inputs than the cell's valves
            say(f"skipped M={M} valves={nval}: {base.name} has {len(base.input_names)} inputs")
            continue
        nbin = 2 * nval * M
        steps = plan.scaling_steps(nbin)
        say(f"hybrid scaling: M={M} valves={nval} ({steps} steps)")
        S, reported, path = collect_hybrid(base, M, valves, steps)
        every = list(range(S.steps))
        B = plan.budget_s
        between = partial(_retime, base, S, reported)
        g = run_backend(partial(GurobiBackend, S), S, every, 0, 4 * B, plan.timing_repeats, between)
        sub = subset(S.steps, plan.external_instances(nbin))
        s = run_backend(partial(ScipBackend, S, time_limit=max(B, SCIP_SOLVE_LIMIT_S)), S, sub, 0, B)
        ours = ours_summary(S)
        speedups([g, s], ours["ours_step_median_s"])
        rows.append(
            {
                "M": M,
                "valves": nval,
                "backlash_inputs": list(valves),
                "binaries": int(len(S.binaries)),
                "variables": S.n,
                "rows": int(S.A.shape[0]),
                "steps": S.steps,
                "path": path,
                "ours_median_s": ours["ours_step_median_s"],
                "ours_max_s": ours["ours_step_max_s"],
                "daqp_solve_median_s": ours["daqp_solve_median_s"],
                "nodes_median": ours["nodes_median"],
                "nodes_max": ours["nodes_max"],
                "gurobi_median_s": g.get("median_s"),
                "gurobi_speedup": g.get("speedup"),
                "objective_max_rel_diff": g.get("objective_max_rel_diff"),
                "statuses": ours["statuses"],
                "solvers": {"gurobi": g, "scip": s},
            }
        )
    return rows


def hybrid_targets(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The hybrid's targets (:data:`HYBRID_TARGETS`) judged from its section of the bench.

    Parameters
    ----------
    doc : dict
        The section (``paper_size``, ``scaling`` and, where measured, ``valve_state``).

    Returns
    -------
    list of dict
        A target row per target.

    Examples
    --------
    >>> import json, pathlib, backlash_mpc
    >>> root = pathlib.Path(backlash_mpc.__file__).resolve().parents[2]  # (a source checkout)
    >>> doc = json.loads((root / "docs" / "bench" / "bench.json").read_text())["hybrid"]
    >>> for row in hybrid_targets(doc):  # (the shipped run measured the estimator too)
    ...     print(row["target"])
    hybrid_gurobi_speedup
    hybrid_scaling_vs_gurobi
    valve_state_estimator_s
    hybrid_objective_agreement
    >>> hybrid_targets(doc) == doc["targets"]  # judged again, the same verdicts
    True
    """
    out = []

    def add(key: str, text: str, value: float | None, goal: float, higher: bool, detail: str) -> None:
        out.append(target_row(key, text, value, goal, higher, detail))

    g = doc["paper_size"]["solvers"]["gurobi"]
    add(
        "hybrid_gurobi_speedup",
        "hybrid, paper size: our full step ≥ 50× faster than Gurobi on the same problem",
        g.get("speedup"),
        HYBRID_TARGETS["gurobi_speedup"],
        True,
        "Gurobi median solve-only (persistent model) / our median full step"
        if g["status"] == "ok"
        else f"gurobi skipped: {g.get('reason')}",
    )
    worst, detail = slowest_vs_gurobi([r for r in doc["scaling"] if r["gurobi_speedup"] is not None])
    add(
        "hybrid_scaling_vs_gurobi",
        "hybrid, scaling: never slower than Gurobi (every cell, medians)",
        worst,
        HYBRID_TARGETS["scaling_vs_gurobi"],
        True,
        detail,
    )
    diffs = (
        [(g["objective_max_rel_diff"], "paper/gurobi")] if g.get("objective_max_rel_diff") is not None else []
    )
    for r in doc["scaling"]:
        e = r["solvers"]["gurobi"]
        if e.get("objective_max_rel_diff") is not None:
            diffs.append((e["objective_max_rel_diff"], f"M={r['M']}×{r['valves']}/gurobi"))
    top = max(diffs) if diffs else (None, "")
    if "valve_state" in doc:
        vs = doc["valve_state"]
        add(
            "valve_state_estimator_s",
            "hybrid, valve_state = estimated: the estimator adds at most 1 ms per step (median update)",
            vs["update_median_s"],
            ESTIMATOR_BUDGET_S,
            False,
            f"{vs['hypotheses']} candidate bands, {vs['model_states']} model states, p99 "
            f"{_t(vs['update_p99_s'])}, {vs['steps']} steps",
        )
    add(
        "hybrid_objective_agreement",
        f"hybrid: Gurobi's objectives within {REL_TOL:g} (relative) of ours, every instance",
        top[0],
        HYBRID_TARGETS["objective_agreement"],
        False,
        f"largest at {top[1]}" if diffs else "nothing compared",
    )
    return out


def hybrid_section(base: Scenario, plan: Plan, quick: bool, say: Callable[[str], None]) -> dict[str, Any]:
    """The hybrid's rows of the bench (``doc["hybrid"]``).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    plan : Plan
        How much to run.
    quick : bool
        The quick run's scaling cells (:data:`QUICK_CELLS`) instead of :data:`FULL_CELLS`.
    say : callable
        Takes a progress message.

    Returns
    -------
    dict
        ``paper_size``, ``scaling``, ``valve_state``, ``targets`` and ``elapsed_s``.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> tiny = dataclasses.replace(QUICK, paper_steps=10, scaling_steps=lambda nbin: 10,
    ...                            timing_repeats=1, external_instances=lambda nbin: 1, budget_s=0.2)
    >>> doc = hybrid_section(bench_case(None), tiny, True, lambda msg: None)
    >>> sorted(doc), "valve_state_estimator_s" in [t["target"] for t in doc["targets"]]
    (['elapsed_s', 'paper_size', 'scaling', 'targets', 'valve_state'], True)
    """
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"paper_size": hybrid_paper_size(base, plan, say)}
    doc["scaling"] = hybrid_scaling(base, plan, QUICK_CELLS if quick else FULL_CELLS, say)
    say("hybrid: the valve-state estimator")
    doc["valve_state"] = estimator_cost(base, plan.paper_steps)
    doc["targets"] = hybrid_targets(doc)
    doc["elapsed_s"] = time.perf_counter() - t0
    return doc


def _t(x: Any) -> str:
    if x is None:
        return "–"
    if x < 1e-3:
        return f"{x * 1e6:.3g} µs"
    if x < 1:
        return f"{x * 1e3:.3g} ms"
    return f"{x:.3g} s"


def _r(x: Any) -> str:
    return "–" if x is None else (f"{x:,.3g}×" if x < 1000 else f"{x:,.0f}×")


def _e(x: Any) -> str:
    return "–" if x is None else f"{x:.1e}"


def hybrid_markdown(doc: dict[str, Any]) -> str:
    """The hybrid's section of ``bench.md``.

    Parameters
    ----------
    doc : dict
        The hybrid's section of the bench's document.

    Returns
    -------
    str
        The Markdown.

    Examples
    --------
    >>> import json, pathlib, backlash_mpc
    >>> root = pathlib.Path(backlash_mpc.__file__).resolve().parents[2]  # (a source checkout)
    >>> doc = json.loads((root / "docs" / "bench" / "bench.json").read_text())["hybrid"]
    >>> hybrid_markdown(doc).splitlines()[1]
    '## Hybrid MPC (Δc penalty, the mixed-integer case)'
    """
    ps = doc["paper_size"]
    L = [
        "",
        "## Hybrid MPC (Δc penalty, the mixed-integer case)",
        "",
        f'Closed loop of {ps["case"]} with the hybrid strategy, `move_penalty = "command"`; every '
        "solver gets the problem each step solved (regularisation included) and objectives are "
        f"compared on it. Our step: {ps.get('path', 'not recorded')}. {doc['elapsed_s']:.0f} s.",
        "",
        "| target | goal | measured | verdict | detail |",
        "|---|---|---|---|---|",
    ]
    for t in doc["targets"]:
        verdict = "–" if t["met"] is None else ("met" if t["met"] else "NOT met")
        fmt = _e if "agreement" in t["target"] else (_t if t["target"].endswith("_s") else _r)
        goal, meas = fmt(t["goal"]), fmt(t["measured"])
        L.append(f"| {t['description']} | {goal} | {meas} | {verdict} | {t['detail']} |")
    L += [
        "",
        f"Paper size: M = 1, backlash on {', '.join(ps['valves'])}, {ps['binaries']} binaries, "
        f"{ps['variables']} variables, {ps['rows']} rows, {ps['steps']} steps. Our full step "
        f"{_t(ps['ours_step_median_s'])} median ({_t(ps['ours_step_p95_s'])} p95), DAQP's own solve "
        f"{_t(ps['daqp_solve_median_s'])}, nodes {ps['nodes_median']:g} median.",
        "",
        "| solver | median | p95 | ratio to ours | objective max rel. diff | timing |",
        "|---|---|---|---|---|---|",
    ]
    for name, e in ps["solvers"].items():
        if e.get("status") != "ok":
            L.append(f"| {name} | skipped | | | | {e.get('reason')} |")
            continue
        L.append(
            f"| {name} | {_t(e['median_s'])} | {_t(e['p95_s'])} | {_r(e['speedup'])} | "
            f"{_e(e['objective_max_rel_diff'])} | {e['timing']} |"
        )
    L += [
        "",
        "| M | valves | binaries | ours median | ours max | nodes median / max | Gurobi median "
        "| Gurobi / ours | SCIP median (instances solved) | objective max rel. diff |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["scaling"]:
        cells = [
            str(r["M"]),
            str(r["valves"]),
            str(r["binaries"]),
            _t(r["ours_median_s"]),
            _t(r["ours_max_s"]),
            f"{r['nodes_median']:g} / {r['nodes_max']}",
            _t(r["gurobi_median_s"]),
            _r(r["gurobi_speedup"]),
            subset_cell(r["solvers"]["scip"]),
            _e(r["objective_max_rel_diff"]),
        ]
        L.append("| " + " | ".join(cells) + " |")
    return "\n".join(L) + "\n"


__all__ = [
    "COMMAND_PENALTY",
    "HYBRID_TARGETS",
    "collect_hybrid",
    "collect_loop",
    "retime_loop",
    "hybrid_markdown",
    "hybrid_section",
    "hybrid_targets",
]
