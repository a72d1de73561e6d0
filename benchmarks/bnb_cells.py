"""The issue-25 cells on their own: our step against Gurobi (median time and nodes, same run,
same instances) for the MIQP and the hybrid MPC on chosen cases and cells:

    python benchmarks/bnb_cells.py --out DIR [--cases shell-e1,...] [--cells 1x1,8x3,...]
        [--steps 30] [--regularisation 1e-8] [--searches daqp,best-first]

A cell ``MxV`` is control horizon ``M`` with ``V`` backlash valves (cells with more valves than
the case has inputs are skipped). Our times are those of the full closed-loop step (the
fastest of two runs), Gurobi's the fastest of two passes over the same instances (its model
built once and updated per step, as in the bench). ``--regularisation`` replaces the
controllers' default ``ε`` (for the study of its size in ``docs/bench/bnb.md``).
``--searches`` lists the branch and bounds to measure (``SolverOptions.branch_and_bound``),
each on its own closed loop of the cell, in the same run; Gurobi runs on the last one's
instances, and each other search's objectives are compared with the last one's step by step.
Every search's loop runs twice, each step keeping its fastest time: the last one's second run
between Gurobi's two passes, the others' right after all are recorded. A search may carry
settings of ours after ``@`` (``best-first@rounding=0``: the keyword-only arguments of
``SearchSpace``, joined by ``+``), to compare variants of it in one run.
Writes ``bnb_cells.json`` into ``--out`` and prints a row per cell and search with the load
average.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from backlash_mpc.bench.backends import GurobiBackend
from backlash_mpc.bench.hybrid import _retime, collect_hybrid
from backlash_mpc.bench.instances import backlash_inputs, collect, retime
from backlash_mpc.bench.measure import ours_summary, rel_diff, run_backend, run_interleaved
from backlash_mpc.control.hybrid import HybridMPC
from backlash_mpc.control.miqp import MIQPMPC
from backlash_mpc.fast.search import SearchSpace
from backlash_mpc.workflow.scenario import load_scenario


@contextlib.contextmanager
def search_knobs(knobs: str) -> Iterator[None]:
    """Our search's keyword-only settings (``SearchSpace``'s, e.g. ``rounding=0``, several
    joined by ``+``) in force for the searches set up inside."""
    defaults = SearchSpace.__init__.__kwdefaults__
    before = dict(defaults)
    for knob in filter(None, knobs.split("+")):
        key, _, value = knob.partition("=")
        if key not in defaults:
            raise SystemExit(f"--searches: {key!r} is not one of {sorted(defaults)}")
        defaults[key] = type(before[key])(value)  # (int or float, as the default)
    try:
        yield
    finally:
        defaults.update(before)


def row(case: str, kind: str, M: int, v: int, steps: int, searches: list[str]) -> list[dict[str, Any]] | None:
    """One cell: ours (each search) and Gurobi's on the same closed-loop instances."""
    base = load_scenario(case)
    valves = backlash_inputs(base, v)
    if valves is None:
        return None
    every = list(range(steps))
    out: list[dict[str, Any]] = []
    runs = []
    for search in searches:
        name, _, knobs = search.partition("@")
        options = dataclasses.replace(base.settings.solver_options, branch_and_bound=name)
        sc = dataclasses.replace(base, settings=base.settings.replace(solver_options=options))
        with search_knobs(knobs):
            if kind == "miqp":
                S = collect(sc, M, valves, steps, None, 1)
                reported: list[float] = []
            else:
                S, reported, _ = collect_hybrid(sc, M, valves, steps)
        runs.append((search, sc, S, reported, os.getloadavg()))
    for search, sc, S, reported, _ in runs[:-1]:  # (the last is re-timed between Gurobi's passes)
        with search_knobs(search.partition("@")[2]):
            if kind == "miqp":
                retime(sc, S)
            else:
                _retime(sc, S, reported)
    search, sc, S, reported, _ = runs[-1]
    if kind == "miqp":
        g = run_interleaved(partial(GurobiBackend, S), sc, S, every, 0, 60.0, 2)
    else:
        g = run_backend(partial(GurobiBackend, S), S, every, 0, 60.0, 2, partial(_retime, sc, S, reported))
    gm = g.get("median_s")
    last = S
    for search, _, S, _, load in runs:
        o = ours_summary(S)
        same = [rel_diff(a + 0.0, b + 0.0) for a, b in zip(S.objective, last.objective, strict=True)]
        out.append(
            {
                "case": case,
                "kind": kind,
                "M": M,
                "valves": v,
                "binaries": int(len(S.binaries)),
                "search": search,
                "ours_median_s": o["ours_step_median_s"],
                "ours_max_s": o["ours_step_max_s"],
                "nodes_median": o["nodes_median"],
                "daqp_median_s": float(np.median(S.daqp_s)),
                "gurobi_median_s": gm,
                "gurobi_nodes_median": g.get("nodes_median"),
                "gurobi_over_ours": None if gm is None else gm / o["ours_step_median_s"],
                "objective_max_rel_diff": g.get("objective_max_rel_diff") if S is last else None,
                "objective_max_rel_diff_to_last_search": max(same),
                "statuses": o["statuses"],
                "load": load,
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", default="shell-strong-irv,shell-e1,wood-berry-cycle")
    ap.add_argument("--cells", default="1x1,4x3,8x2,8x3")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--regularisation", type=float, default=None)
    ap.add_argument("--searches", default="daqp,best-first")
    args = ap.parse_args()
    if args.regularisation is not None:
        for cls in (MIQPMPC, HybridMPC):
            cls.__init__.__kwdefaults__["regularisation"] = args.regularisation  # type: ignore[index]
    rows = []
    for case in args.cases.split(","):
        for c in args.cells.split(","):
            M, v = (int(t) for t in c.split("x"))
            for kind in ("miqp", "hybrid"):
                cell = row(case, kind, M, v, args.steps, args.searches.split(","))
                if cell is None:
                    continue
                for r in cell:
                    rows.append(r)
                    gn, gs = r["gurobi_nodes_median"], (r["gurobi_median_s"] or 0) * 1e6
                    print(
                        f"{case} {kind} M={M}x{v} ({r['binaries']} binaries) {r['search']}:"
                        f" ours {r['ours_median_s'] * 1e6:.1f} us ({r['nodes_median']:g} nodes,"
                        f" DAQP {r['daqp_median_s'] * 1e6:.1f} us),"
                        f" gurobi {gs:.1f} us ({gn} nodes), {r['gurobi_over_ours'] or 0:.2f}x,"
                        f" objectives within {r['objective_max_rel_diff']} of Gurobi,"
                        f" {r['objective_max_rel_diff_to_last_search']:.1e} of the last search,"
                        f" load {r['load'][0]:.1f}",
                        flush=True,
                    )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    doc = {
        "regularisation": args.regularisation,
        "steps": args.steps,
        "searches": args.searches,
        "cells": rows,
    }
    (Path(args.out) / "bnb_cells.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
