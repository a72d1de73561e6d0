"""The issue-25 cells on their own: our step against Gurobi (median time and nodes, same run,
same instances) for the MIQP and the hybrid MPC on chosen cases and cells:

    python benchmarks/bnb_cells.py --out DIR [--cases shell-e1,...] [--cells 1x1,8x3,...]
        [--steps 30] [--regularisation 1e-8]

A cell ``MxV`` is control horizon ``M`` with ``V`` backlash valves (cells with more valves than
the case has inputs are skipped). Our times are those of the full closed-loop step (the
fastest of two runs), Gurobi's the fastest of two passes over the same instances (its model
built once and updated per step, as in the bench). ``--regularisation`` replaces the
controllers' default ``ε`` (for the study of its size in ``docs/bench/bnb.md``). Writes
``bnb_cells.json`` into ``--out`` and prints a row per cell with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
from functools import partial
from pathlib import Path
from typing import Any

from backlash_mpc.bench.backends import GurobiBackend
from backlash_mpc.bench.hybrid import _retime, collect_hybrid
from backlash_mpc.bench.instances import backlash_inputs, collect
from backlash_mpc.bench.measure import ours_summary, run_backend, run_interleaved
from backlash_mpc.control.hybrid import HybridMPC
from backlash_mpc.control.miqp import MIQPMPC
from backlash_mpc.workflow.scenario import load_scenario


def row(case: str, kind: str, M: int, v: int, steps: int) -> dict[str, Any] | None:
    """One cell: ours and Gurobi's on the same closed-loop instances."""
    base = load_scenario(case)
    valves = backlash_inputs(base, v)
    if valves is None:
        return None
    every = list(range(steps))
    if kind == "miqp":
        S = collect(base, M, valves, steps, None, 1)
        g = run_interleaved(partial(GurobiBackend, S), base, S, every, 0, 60.0, 2)
    else:
        S, reported, _ = collect_hybrid(base, M, valves, steps)
        g = run_backend(partial(GurobiBackend, S), S, every, 0, 60.0, 2, partial(_retime, base, S, reported))
    o = ours_summary(S)
    gm = g.get("median_s")
    return {
        "case": case,
        "kind": kind,
        "M": M,
        "valves": v,
        "binaries": int(len(S.binaries)),
        "ours_median_s": o["ours_step_median_s"],
        "ours_max_s": o["ours_step_max_s"],
        "nodes_median": o["nodes_median"],
        "gurobi_median_s": gm,
        "gurobi_nodes_median": g.get("nodes_median"),
        "gurobi_over_ours": None if gm is None else gm / o["ours_step_median_s"],
        "objective_max_rel_diff": g.get("objective_max_rel_diff"),
        "statuses": o["statuses"],
        "load": os.getloadavg(),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", default="shell-strong-irv,shell-e1,wood-berry-cycle")
    ap.add_argument("--cells", default="1x1,4x3,8x2,8x3")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--regularisation", type=float, default=None)
    args = ap.parse_args()
    if args.regularisation is not None:
        for cls in (MIQPMPC, HybridMPC):
            cls.__init__.__kwdefaults__["regularisation"] = args.regularisation  # type: ignore[index]
    rows = []
    for case in args.cases.split(","):
        for c in args.cells.split(","):
            M, v = (int(t) for t in c.split("x"))
            for kind in ("miqp", "hybrid"):
                r = row(case, kind, M, v, args.steps)
                if r is None:
                    continue
                rows.append(r)
                gn, gs = r["gurobi_nodes_median"], (r["gurobi_median_s"] or 0) * 1e6
                print(
                    f"{case} {kind} M={M}x{v} ({r['binaries']} binaries):"
                    f" ours {r['ours_median_s'] * 1e6:.1f} us ({r['nodes_median']:g} nodes),"
                    f" gurobi {gs:.1f} us ({gn} nodes), {r['gurobi_over_ours'] or 0:.2f}x,"
                    f" objectives within {r['objective_max_rel_diff']}, load {r['load'][0]:.1f}",
                    flush=True,
                )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    doc = {"regularisation": args.regularisation, "steps": args.steps, "cells": rows}
    (Path(args.out) / "bnb_cells.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
