"""The cycle-map study's wall time with the closed loop compiled end to end against sample
by sample (issue 25), in one run:

    python benchmarks/cycle_map_time.py [--workers 2] [--quick] [--out DIR] [--order compiled,reference]

Runs ``backlash-mpc sweep cycle-map`` (504 runs of 3000 samples, three strategies each: 4.5
million closed-loop steps) in a fresh process per variant, with ``--workers`` worker
processes: the default (compiled loop) and with ``BACKLASH_MPC_COMPILED_LOOP=0`` (each sample
through ``MPC.step``, the compiled step included: the reference). Prints each variant's wall
time and CPU time (its processes and theirs), the ratio, the load average before and after,
and whether the two ``results.parquet`` hold the same metrics (every column; the solve-time
columns, which differ run to run, left out).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

TIMING = ("solve_time", "time_s", "wall", "seconds")


def run(variant: str, out: Path, workers: int, quick: bool) -> dict[str, float]:
    """One sweep in a fresh process; its wall and CPU time (children included)."""
    env = dict(os.environ)
    if variant == "reference":
        env["BACKLASH_MPC_COMPILED_LOOP"] = "0"
    if out.exists():
        shutil.rmtree(out)
    cli = str(Path(sys.executable).parent / "backlash-mpc")  # (the venv's command)
    cmd = [cli, "sweep", "cycle-map", "--out", str(out), "--workers", str(workers)]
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
    keys = [c for c in ("run_id", "strategy") if c in fa.columns]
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
    """Both variants, then their ratio."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the study set's quick version")
    ap.add_argument("--out", type=Path, default=Path("out/cycle-map-time"))
    ap.add_argument("--order", default="compiled,reference")
    args = ap.parse_args()
    print(f"load before {os.getloadavg()}")
    times = {}
    for variant in args.order.split(","):
        times[variant] = run(variant, args.out / variant, args.workers, args.quick)
        t = times[variant]
        print(
            f"{variant:9s}: wall {t['wall_s']:.1f} s, CPU {t['cpu_s']:.1f} s, load {os.getloadavg()}",
            flush=True,
        )
    if {"compiled", "reference"} <= set(times):
        c, r = times["compiled"], times["reference"]
        ok, how = same_metrics(args.out / "compiled", args.out / "reference")
        print(
            f"reference / compiled: wall {r['wall_s'] / c['wall_s']:.2f}x,"
            f" CPU {r['cpu_s'] / c['cpu_s']:.2f}x; the same metrics: {ok} ({how})"
        )
    print(f"load after {os.getloadavg()}")


if __name__ == "__main__":
    main()
