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

For each it reports the median and mean nodes and the largest objective difference against
the recorded problem's own optimum (relative to ``max(|J|, 1e-6)``, as the bench compares).
Writes ``bnb_levers.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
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
    return out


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
                S = collect(base, M, valves, steps, None, 1) if kind == "miqp" else collect_hybrid(base, M, valves, steps)[0]
                doc = {"case": case, "kind": kind, "M": M, "valves": v, "binaries": len(S.binaries), "levers": cell(S)}
                out["cells"].append(doc)
                line = f"{case} {kind} M={M}x{v}:"
                for name, r in doc["levers"].items():
                    d = r["objective_max_rel_diff"]
                    line += f" | {name} {r['nodes_median']:.0f}/{r['nodes_mean']:.0f} d={d if d is None else f'{d:.0e}'}"
                print(line, flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "bnb_levers.json").write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
