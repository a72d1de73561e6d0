"""Levers on DAQP's branch and bound, counted in nodes (deterministic) on recorded closed-loop
instances of the bench's cells (issue 25; the study is written up in ``docs/bench/bnb.md``):

    python benchmarks/bnb_levers.py --out DIR [--quick] [--cases shell-e1,...] [--cells 8x3,...]

Each instance is solved with a fresh ``daqp.Model`` (presolve off, as the controllers run it)
as recorded, and again with one lever at a time:

``cutoff``
    DAQP's ``fval_bound`` set to the best of three incumbents (all binaries 0, the previous
    step's binaries shifted one move with the last move repeated or zeroed), each solved as a
    QP with its binaries fixed; DAQP's "infeasible" then means the incumbent is optimal.
``reg/10``, ``reg/100``
    The binaries' regularisation ``ε (x² − x)`` ten and a hundred times smaller.
``hold proof``
    No branch and bound when the best incumbent's cost is at most the root relaxation's bound
    ``J_relax + ε Σ dist(z_b, {0, 1})²`` (a valid bound: the Hessian less the binaries' 2ε is
    positive semidefinite, so every integral point costs at least that); the nodes counted
    are then the relaxation and the incumbents' QPs.

``search``, ``search+bound``, ``best-first+bound``
    Our own branch and bound in Python around DAQP's QP relaxations (binaries as plain
    bounds, fixed by equal bounds per node): depth first with DAQP's own rule (the first
    fractional binary in index order, its nearer end first), without and with that bound at
    every node (a node is pruned when its bound is within 1e-9, relative, of the incumbent's
    cost), and best first with the bound. A node is one relaxation solved.

For each it reports the median and mean nodes and the largest objective difference against
the recorded problem's own optimum (relative to ``max(|J|, 1e-6)``, as the bench compares).
Writes ``bnb_levers.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
from pathlib import Path
from typing import Any

import daqp
import numpy as np

from backlash_mpc.bench.hybrid import collect_hybrid
from backlash_mpc.bench.instances import Instances, backlash_inputs, collect
from backlash_mpc.control.solvers import BINARY, DAQP_SENSE
from backlash_mpc.workflow.scenario import load_scenario


def solve(S: Instances, k: int, settings: dict[str, Any] | None = None, **over: Any) -> tuple[Any, ...]:
    """Instance ``k`` of ``S`` by a fresh DAQP model, with data replaced by ``over``."""
    H, f = over.get("H", S.H), over.get("f", S.f[k])
    lo, up = over.get("lower", S.lower[k]), over.get("upper", S.upper[k])
    sense = over.get("sense", np.array([DAQP_SENSE[int(x)] for x in S.kind], dtype=np.intc))
    m = daqp.Model()
    m.settings = {"presolve": 0, **(settings or {})}
    m.setup(*(np.ascontiguousarray(a, dtype=float) for a in (H, f, S.A, up, lo)), sense)
    x, fval, flag, info = m.solve()
    return x, fval, flag, int(info["nodes"])


def incumbents(S: Instances, k: int, prev: Any) -> tuple[Any, float, int]:
    """The best of the hold and the shifted previous plans: point, cost, QPs solved."""
    b = S.binaries
    per = len(b) // S.M
    pats = [np.zeros(len(b))]
    if prev is not None:
        pb = np.round(prev[b])
        pats += [np.concatenate([pb[per:], pb[-per:]]), np.concatenate([pb[per:], np.zeros(per)])]
    best: tuple[Any, float] = (None, np.inf)
    for pat in pats:
        lo, up = S.lower[k].copy(), S.upper[k].copy()
        lo[b], up[b] = pat, pat
        x, fval, flag, _ = solve(S, k, lower=lo, upper=up)
        if flag > 0 and fval < best[1]:
            best = (x, fval)
    return best[0], best[1], len(pats)


def levers(S: Instances, k: int, prev: Any) -> dict[str, tuple[int, float]]:
    """Nodes and objective (of the problem as recorded) per lever on instance ``k``."""
    b = S.binaries
    eps = S.H[b[0], b[0]] / 2
    x0, f0, _, n0 = solve(S, k)
    out = {"recorded": (n0, f0)}
    xi, fi, nq = incumbents(S, k, prev)
    half_v2 = 0.5 * S.f[k] @ np.linalg.solve(S.H, S.f[k])  # DAQP's bound is on J + ½ fᵀH⁻¹f
    x, fval, flag, nodes = solve(S, k, {"fval_bound": fi + half_v2 + 1e-9 * max(1.0, abs(fi))})
    out["cutoff"] = (nodes + nq, fi if flag == -1 or fi < fval else fval)
    for name, scale in (("reg/10", 0.1), ("reg/100", 0.01)):
        H, f = S.H.copy(), S.f[k].copy()
        H[b, b], f[b] = 2 * eps * scale, -eps * scale
        x, fval, flag, nodes = solve(S, k, H=H, f=f)
        xr = x.copy()
        xr[b] = np.round(x[b])
        out[name] = (nodes, 0.5 * xr @ S.H @ xr + S.f[k] @ xr if flag > 0 else np.nan)
    relax = np.array([0 if int(x) == BINARY else DAQP_SENSE[int(x)] for x in S.kind], dtype=np.intc)
    xr, fr, _, _ = solve(S, k, sense=relax)
    zb = xr[b]
    bound = fr + eps * float(np.sum(np.clip(np.minimum(zb, 1 - zb), 0, None) ** 2))
    if fi <= bound + 1e-9 * max(abs(fi), 1e-3):
        out["hold proof"] = (1 + nq, fi)
    else:
        out["hold proof"] = (1 + nq + n0, f0)
    for name, strengthen, best_first in (
        ("search", False, False),
        ("search+bound", True, False),
        ("best-first+bound", True, True),
    ):
        fval, nodes = search(S, k, strengthen, best_first)
        out[name] = (nodes, fval)
    return out


def search(S: Instances, k: int, strengthen: bool, best_first: bool) -> tuple[float, int]:
    """Our branch and bound on instance ``k``: the optimum's cost and the nodes."""
    b = S.binaries
    eps = S.H[b[0], b[0]] / 2
    sense = np.array([0 if int(x) == BINARY else DAQP_SENSE[int(x)] for x in S.kind], dtype=np.intc)
    model = daqp.Model()
    model.settings = {"presolve": 0}
    lo0, up0 = S.lower[k].copy(), S.upper[k].copy()
    model.setup(*(np.ascontiguousarray(a, dtype=float) for a in (S.H, S.f[k], S.A, up0, lo0)), sense)
    best, nodes, count = np.inf, 0, 0
    open_: list[tuple[float, int, dict[int, float]]] = [(-np.inf, 0, {})]
    while open_:
        bound, _, fixed = heapq.heappop(open_) if best_first else open_.pop()
        cut = best - 1e-9 * max(1e-3, abs(best))
        if bound >= cut:
            continue
        lo, up = lo0.copy(), up0.copy()
        for i, value in fixed.items():
            lo[i] = up[i] = value
        model.update(bupper=up, blower=lo)
        x, fval, flag, _ = model.solve()
        nodes += 1
        if flag <= 0:
            continue
        free = [int(i) for i in b if int(i) not in fixed]
        gap = [min(x[i], 1 - x[i]) for i in free]
        if strengthen:
            fval_b = fval + eps * sum(max(g, 0.0) ** 2 for g in gap)
        else:
            fval_b = fval
        if fval_b >= cut:
            continue
        frac = [i for i, g in zip(free, gap, strict=True) if g > 1e-6]
        if not frac:
            best = min(best, fval)
            continue
        i = frac[0]
        near = 1.0 if x[i] > 0.5 else 0.0
        children = [{**fixed, i: 1.0 - near}, {**fixed, i: near}]  # (the nearer end popped first)
        for child in children:
            count += 1
            if best_first:
                heapq.heappush(open_, (fval_b, count, child))
            else:
                open_.append((fval_b, count, child))
    return best, nodes


def cell(S: Instances) -> dict[str, Any]:
    """Every lever on every instance of ``S``."""
    rows: dict[str, list[tuple[int, float]]] = {}
    prev = None
    for k in range(S.steps):
        for name, value in levers(S, k, prev).items():
            rows.setdefault(name, []).append(value)
        prev = solve(S, k)[0]
    ref = np.array([f for _, f in rows["recorded"]]) + S.const
    doc: dict[str, Any] = {}
    for name, vals in rows.items():
        nodes = np.array([n for n, _ in vals])
        obj = np.array([f for _, f in vals]) + S.const
        diff = np.abs(obj - ref) / np.maximum(np.maximum(np.abs(obj), np.abs(ref)), 1e-6)
        doc[name] = {
            "nodes_median": float(np.median(nodes)),
            "nodes_mean": float(np.mean(nodes)),
            "objective_max_rel_diff": float(np.nanmax(diff)) if np.isfinite(diff).any() else None,
            "failed": int(np.sum(~np.isfinite(obj))),
        }
    return doc


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cases", default="shell-strong-irv,shell-e1,wood-berry-cycle")
    ap.add_argument("--cells", default="4x3,8x2,8x3")
    args = ap.parse_args()
    steps = 15 if args.quick else 30
    out: dict[str, Any] = {"steps": steps, "load": os.getloadavg(), "cells": []}
    for case in args.cases.split(","):
        base = load_scenario(case)
        for c in args.cells.split(","):
            M, v = (int(t) for t in c.split("x"))
            valves = backlash_inputs(base, v)
            if valves is None:
                continue
            for kind in ("miqp", "hybrid"):
                S = (
                    collect(base, M, valves, steps, None, 1)
                    if kind == "miqp"
                    else collect_hybrid(base, M, valves, steps)[0]
                )
                doc = {
                    "case": case,
                    "kind": kind,
                    "M": M,
                    "valves": v,
                    "binaries": len(S.binaries),
                    "levers": cell(S),
                }
                out["cells"].append(doc)
                line = f"{case} {kind} M={M}x{v}:"
                for name, r in doc["levers"].items():
                    d = r["objective_max_rel_diff"]
                    diff = "-" if d is None else f"{d:.0e}"
                    line += f" | {name} {r['nodes_median']:.0f}/{r['nodes_mean']:.0f} d={diff}"
                print(line, flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "bnb_levers.json").write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
