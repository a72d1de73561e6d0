"""The bench's stiction-hybrid rows: the hybrid MPC with the stiction rule in its prediction
(:class:`~backlash_mpc.control.valve_models.stiction.StictionOperator`, a mixed logical
dynamical model: a command and two mode binaries per move of the sticky valve) against
Gurobi, CPLEX, SCIP and the enumeration of its mode patterns, on the same instances.

The case's paper-size valve (its largest backlash ``d``) is made sticky instead, with the
static band ``f_s = 2d`` (on ``shell-strong-irv`` 0.05, the stiction-true study's Shell band)
and the dynamic band ``f_d = r f_s`` for each ratio ``r`` of :data:`BAND_RATIOS`: pure
stick-slip and ``f_d = f_s/2``. The hybrid strategy runs as a study runs it (default options:
the true bands, the ``Δv`` move penalty, the stick-slip planning rules, which raise the
control horizon to two moves and the prediction horizon to the plant's settling time), but
for the noise hold (off, :data:`DEFAULTS`), and
before each step :meth:`~backlash_mpc.control.mpc.MPC.current_problem` gives the problem that
step solves. As for the backlash hybrid (:mod:`.hybrid`) the objectives are compared on the
problem as solved, regularisation included, ours from the step's own point; our step and
Gurobi are timed in interleaved passes, each instance keeping its fastest time.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from ..workflow.scenario import Scenario
from .backends import Backend, CplexBackend, EnumerationBackend, GurobiBackend, ScipBackend
from .hybrid import _t, collect_loop, retime_loop
from .instances import paper_valve
from .measure import REL_TOL, ours_summary, path_label, run_backend, speedups, subset
from .report import target_row
from .sections import QUICK, Plan

#: The stiction hybrid's targets (issue 22).
STICTION_TARGETS = {"gurobi_speedup": 20.0, "objective_agreement": REL_TOL}
#: The rows' dynamic bands, as fractions of the static band: pure stick-slip and f_d = f_s/2.
BAND_RATIOS = (0.0, 0.5)
#: The backends whose objectives the agreement target takes (as the MIQP's: CPLEX and SCIP,
#: at their own tolerances, are reported beside them).
AGREEMENT = ("gurobi", "enumeration")
#: The hybrid strategy's options: the study's defaults but the noise hold, off (it has no
#: compiled step, which the rows time; in the bench's noise-free loop it holds nothing after
#: its first samples, and those it holds by a step bound the problem as compared leaves out).
DEFAULTS: dict[str, Any] = {"noise_hold": 0.0}


def sticky_case(base: Scenario, ratio: float) -> tuple[Scenario, str]:
    """``base`` with its paper-size valve sticky instead of backlashed: ``f_s`` twice the
    valve's backlash, ``f_d = ratio · f_s``; the other valves keep their backlash.

    Parameters
    ----------
    base : Scenario
        The bench's case (with a backlash valve).
    ratio : float
        ``f_d / f_s``, in [0, 1].

    Returns
    -------
    scenario : Scenario
        The sticky case.
    valve : str
        The sticky input's name.

    Examples
    --------
    >>> from backlash_mpc.bench.command import bench_case
    >>> sc, name = sticky_case(bench_case(None), 0.5)
    >>> name, sc.backlash.tolist(), sc.stiction_static.tolist(), sc.stiction_dynamic.tolist()
    ('u2', [0.0, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.025, 0.0])
    """
    (name,) = paper_valve(base)
    j = base.input_names.index(name)
    f_s = np.zeros(len(base.input_names))
    f_s[j] = 2.0 * float(base.backlash[j])
    backlash = np.where(np.arange(len(f_s)) == j, 0.0, base.backlash)
    sc = dataclasses.replace(
        base, backlash=backlash, stiction_static=f_s, stiction_dynamic=ratio * f_s, valve_changes=()
    )
    return sc, name


def stiction_row(base: Scenario, ratio: float, plan: Plan, say: Callable[[str], None]) -> dict[str, Any]:
    """One row: the stiction hybrid's closed loop on :func:`sticky_case` (``ratio``), our full
    step against Gurobi (every instance, interleaved passes), CPLEX, SCIP and the enumeration
    (a subset in the quick run); a backend not installed is reported as skipped.

    Parameters
    ----------
    base : Scenario
        The bench's case.
    ratio : float
        ``f_d / f_s``.
    plan : Plan
        How much to run (its ``paper_steps``, ``timing_repeats``, ``build_solve_instances``).
    say : callable
        Takes a progress message.

    Returns
    -------
    dict
        The bands, the horizons planned with, the instances' sizes, our step's timing, the
        path and a row per backend.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.bench.command import bench_case
    >>> tiny = dataclasses.replace(QUICK, paper_steps=6, timing_repeats=1, budget_s=0.2)
    >>> row = stiction_row(bench_case(None), 0.0, tiny, lambda msg: None)
    >>> row["f_s"], row["f_d"], row["M"], row["binaries"], sorted(row["solvers"])
    (0.05, 0.0, 2, 4, ['cplex', 'enumeration', 'gurobi', 'scip'])
    """
    sc, name = sticky_case(base, ratio)
    j = base.input_names.index(name)
    f_s = 2.0 * float(base.backlash[j])
    f_d = ratio * f_s
    say(f"stiction hybrid: f_s = {f_s:g}, f_d = {f_d:g}, {plan.paper_steps} closed-loop steps")
    S, reported, mpc = collect_loop(sc, (name,), plan.paper_steps, DEFAULTS)
    every = list(range(S.steps))
    some = subset(S.steps, plan.external_instances(len(S.binaries)))  # SCIP: ~0.1 s an instance
    nb = plan.build_solve_instances if plan is not QUICK else 0
    between = partial(retime_loop, sc, S, reported, DEFAULTS)
    say("stiction hybrid: gurobi")
    solvers: dict[str, Any] = {
        "gurobi": run_backend(partial(GurobiBackend, S), S, every, nb, None, plan.timing_repeats, between)
    }
    makers: dict[str, tuple[Callable[[], Backend], list[int], int]] = {
        "cplex": (partial(CplexBackend, S), every, nb),
        "scip": (partial(ScipBackend, S), some, 0),
        "enumeration": (partial(EnumerationBackend, S, plan.enum_max_patterns), every, 0),
    }
    for other, (make, which, build) in makers.items():
        say(f"stiction hybrid: {other}")
        solvers[other] = run_backend(make, S, which, build)
    doc = ours_summary(S)
    speedups(list(solvers.values()), doc["ours_step_median_s"])
    doc.update(
        {
            "case": base.name,
            "valve": name,
            "f_s": f_s,
            "f_d": f_d,
            "M": S.M,
            "case_M": int(base.settings.control_horizon),
            "P": int(mpc.P),
            "path": path_label(mpc),
            "binaries": int(len(S.binaries)),
            "variables": S.n,
            "rows": int(S.A.shape[0]),
            "steps": S.steps,
            "solvers": solvers,
        }
    )
    return doc


def stiction_targets(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The stiction hybrid's targets (:data:`STICTION_TARGETS`) judged from its rows: the
    smallest Gurobi/ours ratio of the rows, and the largest objective difference of Gurobi and
    the enumeration (:data:`AGREEMENT`).

    Parameters
    ----------
    rows : list of dict
        The rows (:func:`stiction_row`).

    Returns
    -------
    list of dict
        A target row per target.

    Examples
    --------
    >>> import json, pathlib, backlash_mpc
    >>> root = pathlib.Path(backlash_mpc.__file__).resolve().parents[2]  # (a source checkout)
    >>> doc = json.loads((root / "docs" / "bench" / "stiction" / "stiction.json").read_text())
    >>> [row["target"] for row in stiction_targets(doc["rows"])]
    ['stiction_gurobi_speedup', 'stiction_objective_agreement']
    >>> stiction_targets(doc["rows"]) == doc["targets"]  # judged again, the same verdicts
    True
    """
    ratios = [(r["solvers"]["gurobi"].get("speedup"), f"f_d = {r['f_d']:g}") for r in rows]
    timed = [x for x in ratios if x[0] is not None]
    slowest = min(timed) if timed else (None, "")
    skipped = [r["solvers"]["gurobi"].get("reason") for r in rows if r["solvers"]["gurobi"]["status"] != "ok"]
    diffs = [
        (e["objective_max_rel_diff"], f"f_d = {r['f_d']:g}/{name}")
        for r in rows
        for name, e in r["solvers"].items()
        if name in AGREEMENT and e.get("objective_max_rel_diff") is not None
    ]
    top = max(diffs) if diffs else (None, "")
    return [
        target_row(
            "stiction_gurobi_speedup",
            "stiction hybrid, paper size: our full step ≥ 20× faster than Gurobi on the same problem",
            slowest[0],
            STICTION_TARGETS["gurobi_speedup"],
            True,
            f"Gurobi median solve-only (persistent model) / our median full step; smallest at {slowest[1]}"
            if timed
            else f"gurobi skipped: {skipped[0] if skipped else 'no row'}",
        ),
        target_row(
            "stiction_objective_agreement",
            f"stiction hybrid: the objectives of Gurobi and the enumeration within {REL_TOL:g} "
            "(relative) of ours, every instance",
            top[0],
            STICTION_TARGETS["objective_agreement"],
            False,
            f"largest at {top[1]}" if diffs else "nothing compared",
        ),
    ]


def stiction_section(base: Scenario, plan: Plan, say: Callable[[str], None]) -> dict[str, Any]:
    """The stiction hybrid's rows of the bench (``doc["stiction"]``): one per band ratio.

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
        ``rows``, ``targets`` and ``elapsed_s``.
    """
    t0 = time.perf_counter()
    rows = [stiction_row(base, r, plan, say) for r in BAND_RATIOS]
    return {"rows": rows, "targets": stiction_targets(rows), "elapsed_s": time.perf_counter() - t0}


def stiction_markdown(doc: dict[str, Any]) -> str:
    """The stiction hybrid's section of ``bench.md``.

    Parameters
    ----------
    doc : dict
        The section (:func:`stiction_section`).

    Returns
    -------
    str
        The Markdown.

    Examples
    --------
    >>> import json, pathlib, backlash_mpc
    >>> root = pathlib.Path(backlash_mpc.__file__).resolve().parents[2]  # (a source checkout)
    >>> doc = json.loads((root / "docs" / "bench" / "stiction" / "stiction.json").read_text())
    >>> stiction_markdown(doc).splitlines()[1]
    '## Stiction hybrid MPC (the stiction rule in the prediction)'
    """
    rows = doc["rows"]
    first = rows[0]
    L = [
        "",
        "## Stiction hybrid MPC (the stiction rule in the prediction)",
        "",
        f"Closed loop of {first['case']} with {first['valve']} sticky instead of backlashed "
        f"(f_s = {first['f_s']:g}, twice its backlash), the hybrid strategy with its defaults but "
        "the noise hold, off (it has no compiled step, and the noise-free loop gives it nothing to "
        "hold); the stick-slip planning rules raise the control horizon from "
        f"{first['case_M']} to {first['M']}, the prediction horizon to {first['P']}. Every solver "
        "gets the problem each step solved (regularisation included) and objectives are compared "
        f"on it. Our step: {first['path']}. {doc['elapsed_s']:.0f} s.",
        "",
        "| target | goal | measured | verdict | detail |",
        "|---|---|---|---|---|",
    ]
    for t in doc["targets"]:
        verdict = "–" if t["met"] is None else ("met" if t["met"] else "NOT met")
        agree = "agreement" in t["target"]
        goal = f"{t['goal']:.1e}" if agree else f"{t['goal']:g}×"
        meas = (
            "–" if t["measured"] is None else (f"{t['measured']:.1e}" if agree else f"{t['measured']:.3g}×")
        )
        L.append(f"| {t['description']} | {goal} | {meas} | {verdict} | {t['detail']} |")
    L += [
        "",
        "| f_d | binaries | variables | rows | steps | ours median (p95) | nodes median | solver "
        "| its median (p95) | ratio to ours | objective max rel. diff | instances |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        head = [
            f"{r['f_d']:g}",
            str(r["binaries"]),
            str(r["variables"]),
            str(r["rows"]),
            str(r["steps"]),
            f"{_t(r['ours_step_median_s'])} ({_t(r['ours_step_p95_s'])})",
            f"{r['nodes_median']:g}",
        ]
        for name, e in r["solvers"].items():
            if e.get("status") != "ok":
                tail = [name, "skipped", "", "", e.get("reason", "")]
            else:
                diff = e["objective_max_rel_diff"]
                tail = [
                    name,
                    f"{_t(e['median_s'])} ({_t(e['p95_s'])})",
                    "–" if e["speedup"] is None else f"{e['speedup']:,.3g}×",
                    "–" if diff is None else f"{diff:.1e}",
                    f"{e['instances']}" + (f", {e['failures']} failed" if e["failures"] else ""),
                ]
            L.append("| " + " | ".join(head + tail) + " |")
            head = [""] * len(head)
    L += ["", "What each solver's time is:", ""]
    for name, e in first["solvers"].items():
        if e.get("status") == "ok":
            L.append(f"- **{name}**: {e['timing']}.")
    return "\n".join(L) + "\n"


__all__ = [
    "BAND_RATIOS",
    "STICTION_TARGETS",
    "sticky_case",
    "stiction_markdown",
    "stiction_row",
    "stiction_section",
    "stiction_targets",
]
