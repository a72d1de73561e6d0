"""Sweep scaling: runs per second of the same small study with 1 and 2 workers.

    python benchmarks/sweep_scaling.py [--steps 400 1200] [--repetitions 4] [--repeat 3]

The study is the shipped ``robustness`` study cut down: the ``wood-berry-cycle`` case,
strategies standard, inverse and miqp, backlash × estimate ratio × noise (12 points) and
``--repetitions`` seeds each, so 48 runs. With 1 worker the sweep runs in this process (no
Dask); with 2 it runs on a local Dask cluster of 2 single-threaded worker processes. It is
measured once per ``--steps`` value: 400 samples per run (as in the shipped study, about
65 ms per run for the three strategies) and 1200 (about 0.2 s), to show how the per-run
Dask overhead weighs on short runs.

``runs_per_s`` counts from the first submitted run to the last result (cluster start-up and
worker imports excluded: they are paid once per sweep, not per run); ``end_to_end_runs_per_s``
counts the whole ``run_sweep`` call, start-up and the summary and plots included. Sweeps
with 1 and 2 workers alternate ``--repeat`` times and the best of each is reported;
``ratio`` = runs_per_s(2) / runs_per_s(1) (target ≥ 1.8 on 2 cores). The results of the two
are checked to be identical (timing columns aside).

For context the same runs are also timed in a plain ``multiprocessing`` pool of 2 processes
(no Dask, no results written): ``pool_ratio`` is what two processes give on this machine at
that moment, and ``dask_efficiency`` = ``ratio / pool_ratio`` is the share of it the Dask
sweep achieves. On a 2-core machine the scheduler, the client and the writer share the two
cores with the workers, and on a shared host (virtual CPUs that are not free physical
cores) ``pool_ratio`` itself falls below 2.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import pandas as pd

from backlash_mpc.workflow.study import loads_study
from backlash_mpc.workflow.sweep import TIMING_COLUMNS, run_sweep, run_task

STUDY = """\
name = "scaling"
base = "wood-berry-cycle"
strategies = ["standard", "inverse", "miqp"]
repetitions = {repetitions}
[set]
"simulation.steps" = {steps}
[grid]
"valves.backlash[0]" = [0.0125, 0.025, 0.05]
"simulation.noise_std" = [0.0, 0.002]
"strategies.backlash_estimate[0] / valves.backlash[0]" = [0.75, 1.25]
"""


def _pool_rate(specs: list[dict[str, Any]]) -> float:
    """Runs per second of the same runs in a plain pool of 2 processes (after a warm-up)."""
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(run_task, specs[:2], chunksize=1)
        t0 = time.perf_counter()
        pool.map(run_task, specs, chunksize=1)
        return len(specs) / (time.perf_counter() - t0)


def measure(steps: int, repetitions: int, repeat: int) -> dict[str, Any]:
    study = loads_study(STUDY.format(steps=steps, repetitions=repetitions))
    specs = [{"run_id": r.run_id, "data": r.data} for r in study.runs]
    out: dict[str, Any] = {
        "study": f"wood-berry-cycle, {study.n_points} points x {study.repetitions} seeds, "
        f"{len(study.strategies)} strategies, {steps} steps per run",
        "runs": len(study.runs),
    }
    best: dict[int, float] = {1: 0.0, 2: 0.0}
    best_e2e: dict[int, float] = {1: 0.0, 2: 0.0}
    pool = 0.0
    frames = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(repeat):  # interleaved, so that a busy moment hurts both alike
            for workers in (1, 2):
                res = run_sweep(study, Path(tmp) / f"w{workers}-{rep}", workers=workers, progress=False)
                assert res.complete and res.ran == len(study.runs)
                best[workers] = max(best[workers], res.runs_per_second)
                best_e2e[workers] = max(best_e2e[workers], res.ran / res.elapsed_s)
                frames[workers] = res.frame.drop(columns=list(TIMING_COLUMNS))
            pool = max(pool, _pool_rate(specs))
    pd.testing.assert_frame_equal(frames[1], frames[2])
    for w in (1, 2):
        out[f"workers_{w}"] = {
            "runs_per_s": round(best[w], 2),
            "end_to_end_runs_per_s": round(best_e2e[w], 2),
        }
    out["ratio"] = round(best[2] / best[1], 3)
    out["end_to_end_ratio"] = round(best_e2e[2] / best_e2e[1], 3)
    out["pool_2_processes_runs_per_s"] = round(pool, 2)
    out["pool_ratio"] = round(pool / best[1], 3)
    out["dask_efficiency"] = round(out["ratio"] / out["pool_ratio"], 3)
    out["identical_results"] = True
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, nargs="+", default=[400, 1200], help="samples per run")
    ap.add_argument("--repetitions", type=int, default=4, help="seeds per grid point (12 points)")
    ap.add_argument("--repeat", type=int, default=3, help="sweeps per worker count; the best is reported")
    args = ap.parse_args()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    results = [measure(steps, args.repetitions, args.repeat) for steps in args.steps]
    print(json.dumps({"cores": cores, "target_ratio": 1.8, "studies": results}, indent=2))


if __name__ == "__main__":
    main()
