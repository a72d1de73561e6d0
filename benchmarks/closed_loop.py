"""Closed-loop throughput: simulated steps per second of the whole loop (plant, valves,
controller) for the standard and the MIQP MPC on a shipped case.

    python benchmarks/closed_loop.py [--case shell-strong-irv] [--steps 2000] [--repeat 3]

Reports the best of ``--repeat`` runs per strategy and the ratio MIQP / standard measured
in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from backlash_mpc.workflow.runner import simulate_scenario
from backlash_mpc.workflow.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="shell-strong-irv")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sc = dataclasses.replace(load_scenario(args.case), steps=args.steps)
    out: dict[str, float] = {}
    for name in ("standard", "miqp"):
        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            simulate_scenario(sc, name)
            best = min(best, time.perf_counter() - t0)
        out[f"{name}_steps_per_s"] = args.steps / best
    out["miqp_over_standard_time"] = out["standard_steps_per_s"] / out["miqp_steps_per_s"]
    print(
        json.dumps(
            {"case": args.case, "steps": args.steps, "model_states": sc.model().n_states, **out}, indent=2
        )
    )


if __name__ == "__main__":
    main()
