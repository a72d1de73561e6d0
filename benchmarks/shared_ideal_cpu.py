"""A sweep worker's CPU time per run of the cycle map, with the ideal loop shared and without
(issue 25), interleaved in one process:

    python benchmarks/shared_ideal_cpu.py [EVERY]

Every EVERY-th task group of each study of the cycle map (default 6: 14 groups of 3 runs
per plant): the group through ``sweep.run_group`` (one ideal loop for its runs, as a sweep
runs it) and its runs one by one through ``run_scenario`` on their own scenarios (the ideal
loop run for each, as before), alternately; prints the CPU time per run of each and their
ratio. BLAS runs on one thread, as in a Dask worker (``OPENBLAS_NUM_THREADS=1``): with its
threads, the process's CPU time also counts what they spin after a large product.
"""

from __future__ import annotations

import sys
import time

from threadpoolctl import threadpool_limits

from backlash_mpc.workflow.cluster import group_spec
from backlash_mpc.workflow.runner import run_scenario
from backlash_mpc.workflow.scenario import scenario_from_dict
from backlash_mpc.workflow.studyset import load_study_set
from backlash_mpc.workflow.sweep import run_group, task_groups


def main() -> None:
    """Each study's sampled groups both ways, alternately; the CPU time per run of each."""
    every = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    for label, st in load_study_set("cycle-map").studies:
        groups = task_groups(st, list(st.runs))[::every]
        run_group(group_spec(groups[0]))  # (warm: the kernels loaded)
        alone = grouped = 0.0
        n = 0
        for g in groups:
            t = time.process_time()
            for r in g:
                run_scenario(scenario_from_dict(r.data))
            alone += time.process_time() - t
            t = time.process_time()
            run_group(group_spec(g))
            grouped += time.process_time() - t
            n += len(g)
        print(
            f"{label}: {n} runs, alone {alone / n * 1000:.1f} ms/run, grouped {grouped / n * 1000:.1f}"
            f" ms/run, ratio {alone / grouped:.2f}"
        )


if __name__ == "__main__":
    with threadpool_limits(1, user_api="blas"):
        main()
