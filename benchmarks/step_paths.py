"""Each strategy's controller step in the closed loop, on the compiled step and on the numpy
path, one after the other in the same run:

    python benchmarks/step_paths.py [--case shell-e2] [--steps 1000]

Prints a markdown table of the median wall time of ``controller.step`` per path (the plant and
valve simulation between the steps is not timed) and the ratio of the two.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from backlash_mpc.bench.instances import Recorder, simulate_recorded
from backlash_mpc.plant.plant import Plant
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy

STRATEGIES: list[tuple[str, str, dict[str, Any]]] = [
    ("standard", "standard", {}),
    ("miqp", "miqp", {}),
    ("hybrid Δv", "hybrid", {}),
    ("hybrid Δc", "hybrid", {"move_penalty": "command"}),
]


def median_step(
    case: str, strategy: str, options: dict[str, Any], steps: int, compiled: bool
) -> tuple[float, bool]:
    """Median seconds per controller step, and whether the steps ran compiled."""
    sc = load_scenario(case)
    model, valve = sc.model(), sc.valve()
    ctrl = build_strategy(strategy, Plant(model, valve), sc.settings, **options).controller
    ctrl.compiled = compiled  # type: ignore[attr-defined]
    rec = Recorder(ctrl)
    simulate_recorded(sc, model, valve, rec, steps)
    return float(np.median(rec.times)), bool(ctrl.runs_compiled)  # type: ignore[attr-defined]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="shell-e2")
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args()
    print(f"**{args.case}, {args.steps} closed-loop steps**: median controller step\n")
    print("| strategy | compiled step | numpy path | numpy / compiled |")
    print("|---|---|---|---|")
    for label, name, options in STRATEGIES:
        fast, ran = median_step(args.case, name, options, args.steps, True)
        slow, _ = median_step(args.case, name, options, args.steps, False)
        shown = f"{fast * 1e6:.1f} µs" if ran else "(not compiled)"
        print(f"| {label} | {shown} | {slow * 1e6:.1f} µs | {slow / fast:.1f}× |")


if __name__ == "__main__":
    main()
