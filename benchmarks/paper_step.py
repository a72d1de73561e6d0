"""The paper-size step against DAQP's own solve and Gurobi, as the bench times it (issue 25):

    python benchmarks/paper_step.py [--case shell-strong-irv] [--steps 300] [--passes 5]
        [--kind miqp|hybrid] [--out FILE.json]

The bench's paper-size row on its own (``backlash-mpc bench`` runs it with the other solvers
and ``--passes 3``): the closed loop of the case under the MIQP MPC with M = 1 and the case's
largest backlash valve, each step's MIQP recorded; our full ``MPC.step`` and Gurobi (its model
built once and updated per step) timed alike, ``--passes`` passes interleaved, each instance
keeping its fastest time (which takes most of a shared machine's spikes out); DAQP's own
solve time is the fastest that step reported. ``--kind hybrid``: the hybrid MPC's problem
(``move_penalty = "command"``), as the bench's hybrid section times it.

Prints, in one run: our median step, DAQP's median solve, their ratio (target ≤ 2.5), Gurobi's
median and Gurobi / ours (target ≥ 150), with the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
from functools import partial
from pathlib import Path

import numpy as np

from backlash_mpc.bench.backends import GurobiBackend
from backlash_mpc.bench.hybrid import _retime, collect_hybrid
from backlash_mpc.bench.instances import collect, paper_valve
from backlash_mpc.bench.measure import run_backend, run_interleaved
from backlash_mpc.workflow.scenario import load_scenario


def main() -> None:
    """One paper-size measurement."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="shell-strong-irv")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--kind", choices=("miqp", "hybrid"), default="miqp")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    load0 = os.getloadavg()
    base = load_scenario(args.case)
    valves = paper_valve(base)
    every = list(range(args.steps))
    if args.kind == "miqp":
        S = collect(base, 1, valves, args.steps, None, 1)
        g = run_interleaved(partial(GurobiBackend, S), base, S, every, 0, None, args.passes)
    else:
        S, reported, _ = collect_hybrid(base, 1, valves, args.steps)
        g = run_backend(
            partial(GurobiBackend, S), S, every, 0, None, args.passes, partial(_retime, base, S, reported)
        )
    ours, daqp, gm = float(np.median(S.ours_s)), float(np.median(S.daqp_s)), g.get("median_s")
    doc = {
        "case": args.case,
        "kind": args.kind,
        "steps": args.steps,
        "passes": args.passes,
        "ours_median_s": ours,
        "ours_p95_s": float(np.percentile(S.ours_s, 95)),
        "daqp_median_s": daqp,
        "ours_over_daqp": ours / daqp,
        "gurobi_median_s": gm,
        "gurobi_over_ours": None if gm is None else gm / ours,
        "objective_max_rel_diff": g.get("objective_max_rel_diff"),
        "nodes_median": float(np.median(S.nodes)),
        "load": [load0, os.getloadavg()],
    }
    print(
        f"{args.case} {args.kind} paper size, {args.steps} steps, fastest of {args.passes} passes:"
        f" ours {ours * 1e6:.2f} us, DAQP's solve {daqp * 1e6:.2f} us ({ours / daqp:.2f}x),"
        f" Gurobi {(gm or 0) * 1e6:.1f} us ({doc['gurobi_over_ours'] or 0:.1f}x ours),"
        f" objectives within {doc['objective_max_rel_diff']}; load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}"
    )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
