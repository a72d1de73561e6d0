"""Where a sweep worker's CPU time goes on a run of the cycle map (issue 25), in one process:

    python benchmarks/cycle_map_parts.py [EVERY]

Every EVERY-th task group of each study of the cycle map (default 6: 14 groups of 3 runs per
plant) through ``sweep.run_group``, as a worker runs it, after one group to warm up; prints
the CPU time per run and its parts: the controllers' construction
(``runner.scenario_strategy``), the closed loops (``simulation._compiled_samples``: the
compiled loop and its packing), the metrics (``runner._summary``) and the rest. BLAS runs on
one thread, as in a Dask worker (``distributed`` starts its workers with
``OPENBLAS_NUM_THREADS=1``): with its threads, the process's CPU time also counts what they
spin after a large product, about as much again as the runs' own. To compare two trees, run
it with ``PYTHONPATH=DIR/src`` for the other, alternately.
"""

from __future__ import annotations

import collections
import sys
import time
from collections.abc import Callable
from typing import Any

from threadpoolctl import threadpool_limits

from backlash_mpc.sim import simulation
from backlash_mpc.workflow import runner
from backlash_mpc.workflow.cluster import group_spec
from backlash_mpc.workflow.studyset import load_study_set
from backlash_mpc.workflow.sweep import run_group, task_groups

PARTS = (
    ("build", runner, "scenario_strategy"),
    ("loop", simulation, "_compiled_samples"),
    ("metrics", runner, "_summary"),
)


def timed(spent: collections.Counter[str], label: str, f: Callable[..., Any]) -> Callable[..., Any]:
    """``f``, adding its CPU time to ``spent[label]``."""

    def g(*args: Any, **kwargs: Any) -> Any:
        t = time.process_time()
        try:
            return f(*args, **kwargs)
        finally:
            spent[label] += time.process_time() - t

    return g


def main() -> None:
    """Each study's sampled groups; the CPU time per run and its parts."""
    every = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    spent: collections.Counter[str] = collections.Counter()
    for label, module, name in PARTS:
        setattr(module, name, timed(spent, label, getattr(module, name)))
    with threadpool_limits(1, user_api="blas"):
        for study_label, st in load_study_set("cycle-map").studies:
            groups = task_groups(st, list(st.runs))
            specs = [group_spec(g) for g in groups]
            run_group(specs[0])  # (warm: the kernels loaded, the plant read)
            spent.clear()
            t = time.process_time()
            n = 0
            for spec in specs[1::every]:
                run_group(spec)
                n += len(spec["runs"])
            total = time.process_time() - t
            parts = ", ".join(f"{p} {spent[p] / n * 1000:.1f}" for p, _, _ in PARTS)
            rest = (total - sum(spent.values())) / n * 1000
            print(f"{study_label}: {n} runs, {total / n * 1000:.1f} ms/run ({parts}, rest {rest:.1f})")


if __name__ == "__main__":
    main()
