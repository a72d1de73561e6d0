"""One cycle-map point's closed loop, its cost a sample (issue 25): callgrind's instructions or
the CPU time, of the compiled loop alone or of the loop sample by sample.

    valgrind --tool=callgrind --instr-atstart=no --collect-atstart=no \\
        --callgrind-out-file=/tmp/loop.cg python benchmarks/loop_instructions.py \\
        [--study shell] [--strategy standard] [--runs 2]
    python benchmarks/step_instructions.py --summarize /tmp/loop.cg.1 --per 6000
    python benchmarks/loop_instructions.py --time [--study shell] [--strategy standard]
        [--sample-by-sample] [--repeat 7]

The point is the middle of the study's grid (as ``tests/test_compiled_loop.py`` takes it), run
as a sweep runs it (``runner.simulate_scenario``, 3000 samples). Under valgrind, after one run
to warm up, callgrind collects only ``simulation._compiled_samples`` over ``--runs`` runs
(``--per`` is then ``runs × 3000``); its client requests come from
``step_instructions.py``'s helper. ``--time`` prints the least CPU time of ``--repeat`` runs
of the compiled loop (``_compiled_samples``), or with ``--sample-by-sample`` of the whole
run with ``compiled_loop=False``, a sample; BLAS on one thread, as in a sweep's worker. To
compare two trees, run it with ``PYTHONPATH=DIR/src`` for the other, alternately.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from threadpoolctl import threadpool_limits


def main() -> None:
    """Collect (under valgrind) or time one cycle-map point's loop."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", choices=("shell", "wood-berry"), default="shell")
    ap.add_argument("--strategy", choices=("ideal", "standard", "miqp"), default="standard")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--time", action="store_true", help="CPU time, not callgrind's requests")
    ap.add_argument("--sample-by-sample", action="store_true", help="with --time: compiled_loop=False")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()

    from backlash_mpc.sim import simulation
    from backlash_mpc.workflow.runner import scenario_strategy, simulate_scenario
    from backlash_mpc.workflow.scenario import scenario_from_dict
    from backlash_mpc.workflow.studyset import load_study_set

    study = dict(load_study_set("cycle-map").studies)[args.study]
    sc = scenario_from_dict(study.runs[len(study.runs) // 2 + 1].data)
    original = simulation._compiled_samples
    with threadpool_limits(1, user_api="blas"):
        if args.time:
            print(f"load {os.getloadavg()[0]:.2f}")
            spent = [0.0]

            def timed(*a: Any) -> Any:
                t = time.process_time()
                try:
                    return original(*a)
                finally:
                    spent[0] += time.process_time() - t

            simulation._compiled_samples = timed
            took = []
            for _ in range(args.repeat + 1):  # (the first to warm up)
                t, spent[0] = time.process_time(), 0.0
                if args.sample_by_sample:
                    st = scenario_strategy(sc, args.strategy)
                    t = time.process_time()
                    simulation.simulate(
                        st.plant.model,
                        st.plant.valve,
                        st.controller,
                        sc.steps,
                        disturbances=sc.disturbances,
                        compiled_loop=False,
                    )
                    took.append(time.process_time() - t)
                else:
                    simulate_scenario(sc, args.strategy)
                    took.append(spent[0])
            best = min(took[1:])
            how = "sample by sample" if args.sample_by_sample else "compiled loop"
            print(f"{args.study} {args.strategy}, {how}: {best * 1e6 / sc.steps:.2f} µs a sample")
            return
        from step_instructions import client_requests

        cg = client_requests()
        on = [False]

        def collected(*a: Any) -> Any:
            if on[0] and cg is not None:
                cg.cg_toggle()
            try:
                return original(*a)
            finally:
                if on[0] and cg is not None:
                    cg.cg_toggle()

        simulation._compiled_samples = collected
        simulate_scenario(sc, args.strategy)  # (warm)
        on[0] = True
        if cg is not None:
            cg.cg_instr()
        for _ in range(args.runs):
            simulate_scenario(sc, args.strategy)
        if cg is not None:
            cg.cg_dump()
        note = "" if cg is not None else " (no client requests: the helper could not be built)"
        print(f"{args.study} {args.strategy}: {args.runs} x {sc.steps} samples collected{note}")


if __name__ == "__main__":
    main()
