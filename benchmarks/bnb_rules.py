"""Our best-first search's settings, each on the same recorded closed-loop instances of the
issue-25 cells (``docs/bench/bnb.md``), in nodes (deterministic) and time:

    python benchmarks/bnb_rules.py --out DIR [--cases shell-e1,...] [--cells 4x3,8x3,...]
        [--steps 30] [--variants rounding=0+branching=0,rounding=1+branching=1]

Each cell's instances are recorded once (the MIQP's or the hybrid's closed loop, as the bench
does); each variant (``SearchSpace``'s keyword-only settings, joined by ``+``) then solves them
in order on one search space of its own, so that what a search learns (the pseudo-costs) is
carried from step to step as in a controller. Per variant: the nodes' median, mean and
largest, the median and total time of the search (one run per step: read them loosely on a
shared machine), DAQP's own time in it, and the largest objective difference to the first
variant's (relative to ``max(|J|, 1e-6)``). Writes ``bnb_rules.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from backlash_mpc.bench.hybrid import collect_hybrid
from backlash_mpc.bench.instances import Instances, backlash_inputs, collect
from backlash_mpc.control.solvers import DAQP_SENSE
from backlash_mpc.fast import daqp_c
from backlash_mpc.fast.search import SearchSpace
from backlash_mpc.workflow.scenario import load_scenario


def variant(S: Instances, settings: dict[str, float]) -> dict[str, Any]:
    """The instances of ``S`` in order on one search space with these settings."""
    sense = np.array([DAQP_SENSE[int(x)] for x in S.kind], dtype=np.intc)
    space = SearchSpace(
        daqp_c.library(), S.H, S.f[0].copy(), S.A, S.upper[0].copy(), S.lower[0].copy(), sense, {}, **settings
    )
    nodes, objective, seconds, daqp_s = [], [], [], []
    for k in range(len(S.f)):
        f = np.ascontiguousarray(S.f[k], dtype=float)
        lo = np.ascontiguousarray(S.lower[k], dtype=float)
        up = np.ascontiguousarray(S.upper[k], dtype=float)
        x = np.zeros(len(f))
        t0 = time.perf_counter()
        flag, fval, n, _, dt = space.run(f, lo, up, x)
        seconds.append(time.perf_counter() - t0)
        nodes.append(n)
        objective.append(fval if flag in (1, 2) else np.nan)
        daqp_s.append(dt)
    space.close()
    return {"nodes": nodes, "objective": objective, "seconds": seconds, "daqp_s": daqp_s}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", default="shell-strong-irv,shell-e1,wood-berry-cycle")
    ap.add_argument("--cells", default="4x3,8x2,8x3")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument(
        "--variants",
        default="rounding=0+branching=0,rounding=1+branching=0,rounding=0+branching=1,rounding=1+branching=1",
    )
    args = ap.parse_args()
    variants = args.variants.split(",")
    rows = []
    for case in args.cases.split(","):
        base = load_scenario(case)
        for c in args.cells.split(","):
            M, v = (int(t) for t in c.split("x"))
            valves = backlash_inputs(base, v)
            if valves is None:
                continue
            for kind in ("miqp", "hybrid"):
                if kind == "miqp":
                    S = collect(base, M, valves, args.steps, None, 1)
                else:
                    S = collect_hybrid(base, M, valves, args.steps)[0]
                ref = None
                for name in variants:
                    settings = {
                        k: float(x) if k == "scale" else int(x)
                        for k, x in (kv.split("=") for kv in name.split("+"))
                    }
                    r = variant(S, settings)
                    obj = np.array(r["objective"])
                    ref = obj if ref is None else ref
                    d = float(np.nanmax(np.abs(obj - ref) / np.maximum(np.abs(ref), 1e-6)))
                    n, s = np.array(r["nodes"]), np.array(r["seconds"])
                    row = {
                        "case": case,
                        "kind": kind,
                        "M": M,
                        "valves": v,
                        "variant": name,
                        **r,
                        "max_rel_diff_to_first": d,
                        "load": os.getloadavg(),
                    }
                    rows.append(row)
                    print(
                        f"{case} {kind} {M}x{v} {name}: nodes median {np.median(n):g} mean {n.mean():.0f}"
                        f" max {n.max()}, time median {np.median(s) * 1e6:.0f} us,"
                        f" total {s.sum() * 1e3:.1f} ms"
                        f" (DAQP's {np.sum(r['daqp_s']) * 1e3:.1f} ms), objectives within {d:.0e} of the"
                        f" first variant's, load {row['load'][0]:.1f}",
                        flush=True,
                    )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    doc = {"steps": args.steps, "variants": variants, "rows": rows}
    (Path(args.out) / "bnb_rules.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
