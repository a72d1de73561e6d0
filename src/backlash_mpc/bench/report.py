"""The bench's report: the machine and versions it ran on, the targets judged from the
measurements, ``bench.md`` rendered from the JSON document (nothing in it written by hand)."""

from __future__ import annotations

import contextlib
import math
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .backends import TOL
from .measure import OBJ_FLOOR, REL_TOL

TARGETS = {
    "gurobi_speedup": 50.0,
    "scip_speedup": 500.0,
    "daqp_overhead": 5.0,
    "scaling_vs_gurobi": 1.0,
    "miqp_steps_per_s": 10_000.0,
}


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, Any]:
    """The versions the bench ran with: Python, ours, numpy, scipy, DAQP and the external
    solvers' packages (None: not installed) and their libraries where they say.

    Returns
    -------
    dict
        Version by distribution name.

    Examples
    --------
    >>> v = versions()
    >>> v["numpy"] == np.__version__, "gurobipy" in v
    (True, True)
    """
    out: dict[str, Any] = {"python": platform.python_version()}
    for dist in ("backlash-mpc", "numpy", "scipy", "daqp", "gurobipy", "cplex", "pyscipopt", "cvxpy"):
        out[dist] = _version(dist)
    with contextlib.suppress(Exception):
        import gurobipy

        out["gurobi_library"] = ".".join(str(v) for v in gurobipy.gurobi.version())
    with contextlib.suppress(Exception):
        import pyscipopt

        out["scip_library"] = str(pyscipopt.Model().version())
    return out


def load_average() -> float | None:
    """The machine's 1-minute load average now.

    Returns
    -------
    float or None
        The load average, ``None`` where the system does not say.

    Examples
    --------
    >>> load = load_average()
    >>> load is None or load >= 0.0
    True
    """
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def machine() -> dict[str, Any]:
    """The machine the bench ran on: platform, CPU, cores (all and available to us), the load
    at the start and the timer.

    Returns
    -------
    dict
        The description.

    Examples
    --------
    >>> m = machine()
    >>> m["cores_available"] <= m["cores"]
    True
    """
    cpu = platform.processor() or None
    mhz = None
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and cpu in (None, "", "x86_64"):
                cpu = value.strip()
            if key.strip() == "cpu MHz" and mhz is None:
                mhz = float(value)
    available: int | None
    try:
        available = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        available = os.cpu_count()
    load = load_average()
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu,
        "cpu_mhz": mhz,
        "cores": os.cpu_count(),
        "cores_available": available,
        "load_average_1min_at_start": load,
        "timer": "time.perf_counter, single thread (every solver set to one thread)",
    }


def target_row(
    key: str, text: str, value: float | None, goal: float, higher: bool, detail: str
) -> dict[str, Any]:
    """One row of the targets table: ``met`` is ``None`` when nothing was measured.

    Parameters
    ----------
    key : str
        The target's key.
    text : str
        Its description.
    value : float or None
        What was measured (None: nothing).
    goal : float
        The goal.
    higher : bool
        Whether higher is better (``value >= goal`` meets it; else ``value <= goal``).
    detail : str
        Where the value comes from.

    Returns
    -------
    dict
        ``target``, ``description``, ``measured``, ``goal``, ``met`` and ``detail``.

    Examples
    --------
    >>> target_row("gurobi_speedup", "faster than Gurobi", 62.0, 50.0, True, "median")["met"]
    True
    >>> print(target_row("gurobi_speedup", "faster than Gurobi", None, 50.0, True, "")["met"])
    None
    """
    met = None if value is None else (value >= goal if higher else value <= goal)
    return {"target": key, "description": text, "measured": value, "goal": goal, "met": met, "detail": detail}


def slowest_vs_gurobi(cells: list[dict[str, Any]]) -> tuple[float | None, str]:
    """The smallest Gurobi/ours ratio of the scaling ``cells`` that ran Gurobi, and the
    detail naming its cell and every cell slower than Gurobi.

    Parameters
    ----------
    cells : list of dict
        Scaling rows with ``M``, ``valves`` and ``gurobi_speedup``.

    Returns
    -------
    ratio : float or None
        The smallest ratio (None: no cell).
    detail : str
        Its cell, and the cells slower than Gurobi.

    Examples
    --------
    >>> slowest_vs_gurobi([{"M": 1, "valves": 1, "gurobi_speedup": 40.0},
    ...                    {"M": 8, "valves": 3, "gurobi_speedup": 0.5}])
    (0.5, 'smallest Gurobi/ours ratio: M=8, 3 valves; slower in M=8×3')
    """
    worst = min(cells, key=lambda r: r["gurobi_speedup"]) if cells else None
    slower = [f"M={r['M']}×{r['valves']}" for r in cells if r["gurobi_speedup"] < 1.0]
    detail = (
        f"smallest Gurobi/ours ratio: M={worst['M']}, {worst['valves']} valves" if worst else "no cell ran"
    ) + (f"; slower in {', '.join(slower)}" if slower else "")
    return (worst["gurobi_speedup"] if worst else None), detail


def targets(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The MIQP step's targets judged from a bench document (:data:`TARGETS`).

    Parameters
    ----------
    doc : dict
        The bench's JSON document (its ``paper_size``, ``scaling`` and ``closed_loop``).

    Returns
    -------
    list of dict
        A :func:`target_row` per target.

    Examples
    --------
    >>> import json, pathlib, backlash_mpc
    >>> root = pathlib.Path(backlash_mpc.__file__).resolve().parents[2]  # (a source checkout)
    >>> doc = json.loads((root / "docs" / "bench" / "bench.json").read_text())  # the shipped run
    >>> [row["target"] for row in targets(doc)][:3]
    ['gurobi_speedup', 'scip_speedup', 'daqp_overhead']
    >>> targets(doc) == doc["targets"]  # judged again, the same verdicts
    True
    """
    ps = doc["paper_size"]
    sv = ps["solvers"]
    out = []

    def add(key: str, text: str, value: float | None, goal: float, higher: bool, detail: str) -> None:
        out.append(target_row(key, text, value, goal, higher, detail))

    g = sv["gurobi"]
    add(
        "gurobi_speedup",
        "paper size: our full step ≥ 50× faster than Gurobi on the same MIQP",
        g.get("speedup"),
        TARGETS["gurobi_speedup"],
        True,
        "Gurobi median solve-only (persistent model) / our median full step"
        if g["status"] == "ok"
        else f"gurobi skipped: {g.get('reason')}",
    )
    s = sv["scip"]
    add(
        "scip_speedup",
        "paper size: our full step ≥ 500× faster than SCIP",
        s.get("speedup"),
        TARGETS["scip_speedup"],
        True,
        "SCIP median solve-only (model built per instance, build excluded) / our median full step"
        if s["status"] == "ok"
        else f"scip skipped: {s.get('reason')}",
    )
    add(
        "daqp_overhead",
        "paper size: our full step ≤ 5× DAQP's own solve time",
        ps["ours_over_daqp"],
        TARGETS["daqp_overhead"],
        False,
        "our median full step / DAQP's median reported solve_time",
    )
    exact = [r for r in doc["scaling"] if r["exact"] and r["gurobi_speedup"] is not None]
    worst, detail = slowest_vs_gurobi(exact)
    add(
        "scaling_vs_gurobi",
        "scaling: never slower than Gurobi (exact MIQP, every cell, medians)",
        worst,
        TARGETS["scaling_vs_gurobi"],
        True,
        detail,
    )
    cl = doc["closed_loop"]
    add(
        "miqp_steps_per_s",
        "closed loop: ≥ 10,000 MIQP steps per second on one core",
        cl["miqp_steps_per_s"],
        TARGETS["miqp_steps_per_s"],
        True,
        f"{cl['case']}, M = {cl['M']}, best of {cl['repeats']} runs of {cl['steps']} steps",
    )
    diffs = []
    judged = ("gurobi", "enumeration")  # the references of the issue; the others are reported
    for name, e in sv.items():
        if name in judged and e.get("objective_max_rel_diff") is not None:
            diffs.append((e["objective_max_rel_diff"], f"paper/{name}"))
    for r in doc["scaling"]:
        for name, e in r["solvers"].items():
            if name in judged and e.get("objective_max_rel_diff") is not None:
                where = f"M={r['M']}×{r['valves']}/K={r['binary_horizon']}/{name}"
                diffs.append((e["objective_max_rel_diff"], where))
    top = max(diffs) if diffs else (None, "")
    add(
        "objective_agreement",
        f"objectives of Gurobi and the enumeration within {REL_TOL:g} (relative) of ours, every instance",
        top[0],
        REL_TOL,
        False,
        f"largest at {top[1]}" if diffs else "nothing compared",
    )
    return out


def _f(x: Any, unit: str = "s", digits: int = 3) -> str:
    if x is None:
        return "–"
    if unit == "s":
        if x < 1e-3:
            return f"{x * 1e6:.{digits}g} µs"
        if x < 1:
            return f"{x * 1e3:.{digits}g} ms"
        return f"{x:.{digits}g} s"
    if unit == "x":
        return f"{x:,.{digits}g}×" if x < 1000 else f"{x:,.0f}×"
    if unit == "e":
        return f"{x:.1e}"
    return f"{x:.{digits}g}"


def subset_cell(e: dict[str, Any]) -> str:
    """Median of a subset run, with the number of instances solved.

    Parameters
    ----------
    e : dict
        A backend's row (``status``, ``median_s``, ``instances``, ``failures``).

    Returns
    -------
    str
        The table cell.

    Examples
    --------
    >>> subset_cell({"status": "ok", "median_s": 0.0012, "instances": 5})
    '1.2 ms (5)'
    >>> subset_cell({"status": "skipped"})
    'skipped'
    """
    if e.get("status") != "ok":
        return "skipped"
    fails = f", {e['failures']} failed" if e.get("failures") else ""
    return f"{_f(e.get('median_s'))} ({e['instances']}{fails})"


def markdown(doc: dict[str, Any]) -> str:
    """``bench.md`` (all but the hybrid's section) rendered from the bench's document.

    Parameters
    ----------
    doc : dict
        The bench's JSON document.

    Returns
    -------
    str
        The Markdown.

    Examples
    --------
    >>> import json, pathlib, backlash_mpc
    >>> root = pathlib.Path(backlash_mpc.__file__).resolve().parents[2]  # (a source checkout)
    >>> doc = json.loads((root / "docs" / "bench" / "bench.json").read_text())  # the shipped run
    >>> markdown(doc).splitlines()[0]
    '# backlash-mpc benchmarks'
    """
    ps = doc["paper_size"]
    mc, vs = doc["machine"], doc["versions"]
    L = [
        "# backlash-mpc benchmarks",
        "",
        f"`{doc['command']}` — {doc['mode']} run, {doc['elapsed_s']:.0f} s, {doc['date']}.",
        "",
        f"Machine: {mc['cpu']} ({mc['cores']} cores, {mc['cores_available']} available; load "
        f"{_f(mc['load_average_1min_at_start'], '', 2)} at start"
        + (
            f", at most {_f(mc['load_average_1min_most'], '', 2)} between its sections"
            if mc.get("load_average_1min_most") is not None
            else ""
        )
        + f"), {mc['platform']}. ",
        "Versions: "
        + ", ".join(f"{k} {v}" for k, v in vs.items() if v is not None)
        + ". Every solver runs single-threaded.",
        "",
        "Every figure is a ratio to a baseline measured in the same run on the same instances: real "
        f"consecutive closed-loop states of `{ps['case']}` under the MIQP MPC, the MIQP of each step taken "
        "from `MPC.current_problem` just before `MPC.step` solves it. Objectives are compared on the cost "
        "each solver's point achieves (regularisation of the binaries removed), relative difference "
        f"|a − b| / max(|a|, |b|, {OBJ_FLOOR:g}). External solvers run with tolerances {TOL:g} "
        "(gap, feasibility, integrality) so that they find the same optimum. Our step and Gurobi are "
        f"timed alike: {doc.get('timing_repeats', '?')} passes over the instances, ours and Gurobi's "
        "interleaved, each instance keeping its fastest pass (the other solvers: one pass).",
        "",
        "## Targets",
        "",
        "| target | measured | goal | met |",
        "|---|---|---|---|",
    ]
    for t in doc["targets"]:
        unit = "x" if t["target"].endswith(("speedup", "gurobi")) else ""
        if t["target"] == "daqp_overhead":
            meas = f"{t['measured']:.1f}× DAQP" if t["measured"] is not None else "–"
            goal = f"≤ {t['goal']:g}×"
        elif t["target"] == "miqp_steps_per_s":
            meas = f"{t['measured']:,.0f} steps/s" if t["measured"] is not None else "–"
            goal = f"≥ {t['goal']:,.0f}"
        elif t["target"] == "objective_agreement":
            meas = _f(t["measured"], "e")
            goal = f"≤ {t['goal']:g}"
        else:
            meas = _f(t["measured"], unit)
            goal = f"≥ {t['goal']:g}×"
        met = "–" if t["met"] is None else ("**met**" if t["met"] else "**not met**")
        L.append(f"| {t['description']} ({t['detail']}) | {meas} | {goal} | {met} |")
    L += [
        "",
        f"## Paper size: {ps.get('case', 'shell-strong-irv')}, M = 1, backlash on {', '.join(ps['valves'])}",
        "",
        f"{ps['steps']} consecutive closed-loop steps; {ps['variables']} variables, {ps['rows']} rows, "
        f"{ps['binaries']} binaries ({ps['encoding']} encoding). Ours: statuses {ps['statuses']}.",
        "",
        "| solver | median | p95 | max | own time (median) | build + solve (median) | nodes (median) "
        "| max rel. objective diff | ours faster by |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| **ours: full `MPC.step`** | {_f(ps['ours_step_median_s'])} | {_f(ps['ours_step_p95_s'])} | "
        f"{_f(ps['ours_step_max_s'])} | – | – | {ps['nodes_median']:g} | – | 1× |",
        f"| DAQP's own solve time (inside our step) | {_f(ps['daqp_solve_median_s'])} | "
        f"{_f(ps['daqp_solve_p95_s'])} | {_f(ps['daqp_solve_max_s'])} | – | – | – | – | "
        f"(our step = {ps['ours_over_daqp']:.1f}× this) |",
    ]
    entries = dict(ps["solvers"])
    entries["gurobi, default tolerances"] = ps["gurobi_default_tolerances"]
    for name, e in entries.items():
        if e["status"] != "ok":
            L.append(f"| {name} | skipped: {e['reason']} | | | | | | | |")
            continue
        L.append(
            f"| {name} | {_f(e['median_s'])} | {_f(e['p95_s'])} | {_f(e['max_s'])} | "
            f"{_f(e['own_median_s'])} | {_f(e['build_solve_median_s'])} | {_f(e['nodes_median'], '')} | "
            f"{_f(e['objective_max_rel_diff'], 'e')} | {_f(e['speedup'], 'x')} |"
        )
    L += ["", "What each solver's time is:", ""]
    for name, e in entries.items():
        if e["status"] == "ok":
            extra = f" First solve (compile): {_f(e['compile_s'])}." if "compile_s" in e else ""
            fails = f" Failures: {e['failures']} ({e.get('last_failure')})." if e["failures"] else ""
            L.append(f"- **{name}**: {e['timing']}.{extra}{fails}")
    L += [
        "",
        f"## Scaling: {ps.get('case', 'shell-strong-irv')}, control horizon M × backlash valves",
        "",
        "Ours (full step) against Gurobi on every instance; CPLEX, SCIP and the enumeration on a subset "
        "spread over the run (instances solved in brackets; each stops taking instances after "
        f"{doc['budget_s']:g} s), the enumeration where 2^binaries is small. "
        "`K` is the binary horizon: K = M is the exact MIQP; "
        "K < M (binaries on the first K moves only) is a smaller problem, solved by Gurobi too. "
        "'unreg.' is the gap to the MIQP without the regularisation of the binaries (Gurobi), "
        "i.e. how far the regularisation moves the optimum.",
        "",
        "| M | valves | K | binaries | steps | ours median | ours max | nodes (median) | Gurobi median "
        "| Gurobi nodes | Gurobi / ours | CPLEX median | SCIP median | rel. diff vs Gurobi "
        "| vs enumeration | unreg. |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["scaling"]:
        c, s = r["solvers"]["cplex"], r["solvers"]["scip"]
        enum_ok = r["solvers"]["enumeration"]["status"] == "ok"
        L.append(
            f"| {r['M']} | {r['valves']} | {r['binary_horizon']} | {r['binaries']} | {r['steps']} | "
            f"{_f(r['ours_median_s'])} | {_f(r['ours_max_s'])} | {r['nodes_median']:g} | "
            f"{_f(r['gurobi_median_s'])} | {_f(r['gurobi_nodes_median'], '')} | "
            f"{_f(r['gurobi_speedup'], 'x')} | "
            f"{subset_cell(c)} | {subset_cell(s)} | {_f(r['objective_max_rel_diff'], 'e')} | "
            f"{_f(r['enumeration_max_rel_diff'], 'e') if enum_ok else 'n/a'} | "
            f"{_f(r['unregularised_max_rel_diff'], 'e')} |"
        )
    skipped = sorted(
        {
            f"{n}: {e['reason']}"
            for r in doc["scaling"]
            for n, e in r["solvers"].items()
            if e["status"] != "ok" and n != "enumeration"
        }
    )
    if skipped:
        L += ["", "Skipped in scaling: " + "; ".join(skipped) + "."]
    cl = doc["closed_loop"]
    L += [
        "",
        "## Closed loop",
        "",
        f"Whole simulation loop (plant, valves, controller; `Strategy.run`, construction excluded) on "
        f"`{cl['case']}`, M = {cl['M']}, best of {cl['repeats']} runs of {cl['steps']} steps.",
        "",
        "| strategy | steps per second |",
        "|---|---|",
        f"| standard | {cl['standard_steps_per_s']:,.0f} |",
        f"| miqp | {cl['miqp_steps_per_s']:,.0f} |",
        "",
        f"MIQP / standard time per step: {cl['miqp_over_standard_time']:.2f}.",
    ]
    pr = doc.get("profile")
    if pr:
        st = pr["step_median_s"]
        L += [
            "",
            "## Profile of our paper-size step",
            "",
            f"As it runs ({pr.get('path', '?')}): {_f(st)} per step (median), of which DAQP's own "
            f"solve {_f(pr['daqp_solve_median_s'])} ({pr['daqp_solve_median_s'] / st:.0%}).",
        ]
        npp = pr.get("numpy_path")
        if npp:
            st = npp["step_median_s"]
            L += [
                "",
                "The numpy path (`compiled = False`, what runs without numba), each step split "
                "(medians) into DAQP's own solve, the calls into DAQP (update + solve wall time "
                f"minus the solve; binding: {npp.get('binding', '?')}) and the rest, our code "
                "(parameters and bounds, one matrix-vector product; command, objective, state update):",
                "",
                "| part | median | share |",
                "|---|---|---|",
                f"| DAQP's own solve | {_f(npp['daqp_solve_median_s'])} | "
                f"{npp['daqp_solve_median_s'] / st:.0%} |",
                f"| calls into DAQP | {_f(npp['daqp_binding_median_s'])} | "
                f"{npp['daqp_binding_median_s'] / st:.0%} |",
                f"| our code | {_f(npp['ours_median_s'])} | {npp['ours_median_s'] / st:.0%} |",
                f"| whole step | {_f(st)} | 100% |",
                "",
                "cProfile inside the steps of the numpy path, own time (shares are indicative: the "
                "profiler's per-call cost inflates functions that are called often):",
                "",
                "| function | calls per step | share |",
                "|---|---|---|",
            ]
            for row in npp.get("profile_top", []):
                L.append(f"| `{row['function']}` | {row['calls_per_step']:g} | {row['share']:.0%} |")
    L.append("")
    return "\n".join(L)


def clean(x: Any) -> Any:
    """JSON-safe: NaN/inf → None, numpy scalars → Python.

    Parameters
    ----------
    x : object
        A value, or dicts and lists of them.

    Returns
    -------
    object
        The same with the replacements (tuples become lists, keys strings).

    Examples
    --------
    >>> clean({"a": np.float64(1.5), "b": (float("nan"), np.int64(3))})
    {'a': 1.5, 'b': [None, 3]}
    """
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


__all__ = [
    "TARGETS",
    "clean",
    "machine",
    "markdown",
    "slowest_vs_gurobi",
    "subset_cell",
    "target_row",
    "targets",
    "versions",
]
