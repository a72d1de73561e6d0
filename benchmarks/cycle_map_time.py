"""The cycle-map study's wall time (issue 25), in one run:

    python benchmarks/cycle_map_time.py [--workers 2] [--quick] [--out DIR]
        [--order compiled,reference] [--baseline SRC] [--repeat N]

Runs ``backlash-mpc sweep cycle-map`` (504 runs of 3000 samples, three strategies each: 4.5
million closed-loop steps) in a fresh process per variant, with ``--workers`` worker
processes. The variants: ``compiled`` (the default: the closed loop compiled end to end),
``reference`` (``BACKLASH_MPC_COMPILED_LOOP=0``: each sample through ``MPC.step``, the
compiled step included) and, with ``--baseline SRC``, ``baseline``: the package from another
source tree (``SRC`` holds ``backlash_mpc/``, e.g. ``git archive COMMIT src | tar -x -C DIR``
gives ``DIR/src``; first put on ``PYTHONPATH``, so that this run and its workers import it).
``--repeat N`` runs the order N times, interleaved (``baseline,compiled,baseline,compiled``…),
so that the machine's load falls on both alike. Prints each run's wall time and CPU time (its
processes and theirs) with the load average, each variant's median, the ratios of the medians
against ``compiled``, and whether each variant's last ``results.parquet`` holds the same
metrics as ``compiled``'s (every column; the solve-time columns, which differ run to run, left
out).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

TIMING = ("solve_time", "time_s", "wall", "seconds")


def run(variant: str, out: Path, workers: int, quick: bool, baseline: Path | None) -> dict[str, float]:
    """One sweep in a fresh process; its wall and CPU time (children included)."""
    env = dict(os.environ)
    if variant == "reference":
        env["BACKLASH_MPC_COMPILED_LOOP"] = "0"
    if variant == "baseline" and baseline is not None:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(baseline), env.get("PYTHONPATH", "")) if p)
    if out.exists():
        shutil.rmtree(out)
    # each tree's own command (``python -m backlash_mpc.cli`` runs what ``backlash-mpc`` runs)
    cmd = [sys.executable, "-m", "backlash_mpc.cli", "sweep", "cycle-map", "--out", str(out)]
    cmd += ["--workers", str(workers)]
    if quick:
        cmd.append("--quick")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu}


def same_metrics(a: Path, b: Path) -> tuple[bool, str]:
    """Whether two sweeps' results hold the same metrics (timing columns left out)."""
    fa, fb = pd.read_parquet(a / "results.parquet"), pd.read_parquet(b / "results.parquet")
    keys = [c for c in ("study", "run_id", "strategy") if c in fa.columns]
    fa, fb = fa.sort_values(keys).reset_index(drop=True), fb.sort_values(keys).reset_index(drop=True)
    cols = [c for c in fa.columns if not any(t in c for t in TIMING)]
    if list(fa.columns) != list(fb.columns) or len(fa) != len(fb):
        return False, "different columns or rows"
    worst, where = 0.0, ""
    for c in cols:
        x, y = fa[c].to_numpy(), fb[c].to_numpy()
        if x.dtype.kind in "fc":
            d = np.abs(x - y)
            d = np.where(np.isnan(x) & np.isnan(y), 0.0, d)
            d = np.where(np.isnan(x) ^ np.isnan(y), np.inf, d)
            if d.size and float(np.nanmax(d)) > worst:
                worst, where = float(np.nanmax(d)), c
        elif not all(str(p) == str(q) for p, q in zip(x, y, strict=True)):
            return False, f"column {c} differs"
    return worst <= 1e-9, f"largest difference {worst:.3g}" + (f" ({where})" if where else "")


def main() -> None:
    """Every variant (interleaved when repeated), then the ratios of their medians."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the study set's quick version")
    ap.add_argument("--out", type=Path, default=Path("out/cycle-map-time"))
    ap.add_argument("--order", default="compiled,reference")
    ap.add_argument("--baseline", type=Path, default=None, help="a source tree holding backlash_mpc/")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    print(f"load before {os.getloadavg()}")
    variants = args.order.split(",")
    if "baseline" in variants and args.baseline is None:  # (before any variant has run)
        ap.error("the baseline variant needs --baseline SRC")
    times: dict[str, list[dict[str, float]]] = {v: [] for v in variants}
    for i in range(args.repeat):
        for variant in variants:
            t = run(variant, args.out / variant, args.workers, args.quick, args.baseline)
            times[variant].append(t)
            load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
            wall, cpu = t["wall_s"], t["cpu_s"]
            print(f"{i + 1}. {variant:9s}: wall {wall:.1f} s, CPU {cpu:.1f} s, load ({load})", flush=True)
    med = {
        v: {k: statistics.median(t[k] for t in ts) for k in ("wall_s", "cpu_s")} for v, ts in times.items()
    }
    for v, m in med.items():
        print(f"{v:9s}: median wall {m['wall_s']:.1f} s, CPU {m['cpu_s']:.1f} s over {len(times[v])} runs")
    if "compiled" in med:
        c = med["compiled"]
        for v in variants:
            if v == "compiled":
                continue
            ok, how = same_metrics(args.out / "compiled", args.out / v)
            print(
                f"{v} / compiled: wall {med[v]['wall_s'] / c['wall_s']:.2f}x,"
                f" CPU {med[v]['cpu_s'] / c['cpu_s']:.2f}x; the same metrics: {ok} ({how})"
            )
    print(f"load after {os.getloadavg()}")


if __name__ == "__main__":
    main()
