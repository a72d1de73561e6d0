"""The hybrid MPC against the paper's MIQP and the inverse on Shell in the band of IRV
weights where the standard MPC limit-cycles, and on the Wood–Berry cycling case.

    python benchmarks/hybrid_compare.py [--steps N] [--figure docs/hybrid/shell-band.png]

Cases: ``shell-e1`` with ``irv_weight = [0, 0.5, 0.5]`` and ``wood-berry-cycle``; each with
the true backlash estimate, with ``d̂/d`` = 0.5 and 1.5, and with measurement noise. Per
strategy: the IAE of the first two outputs (y1 + y2 on Shell, xD + xB on Wood–Berry), the
backlash valve's reversals and travel, ``*`` where the project's detector finds a limit
cycle (the verdict of ``backlash-mpc simulate``). Prints markdown tables (the README's).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import numpy as np

from backlash_mpc.sim import metrics as mt
from backlash_mpc.workflow.runner import _summary, simulate_scenario
from backlash_mpc.workflow.scenario import Scenario, load_scenario

STRATEGIES: list[tuple[str, str, dict[str, Any]]] = [
    ("ideal", "ideal", {}),
    ("standard", "standard", {}),
    ("inverse", "inverse", {}),
    ("miqp", "miqp", {}),
    ("hybrid Δv", "hybrid", {}),
    ("hybrid Δc", "hybrid", {"move_penalty": "command"}),
    ("hybrid Δv, measured v", "hybrid", {"measured_position": True}),
    ("hybrid Δc, measured v", "hybrid", {"move_penalty": "command", "measured_position": True}),
]


def variants(sc: Scenario, noise: float) -> list[tuple[str, Scenario]]:
    d = sc.backlash
    out = [("d̂ = d", sc)]
    for ratio in (0.5, 1.5):
        out.append((f"d̂ = {ratio} d", dataclasses.replace(sc, backlash_estimate=ratio * d)))
    out.append((f"noise σ = {noise:g}", dataclasses.replace(sc, noise_std=np.full(len(sc.noise_std), noise))))
    return out


def table(title: str, sc: Scenario, noise: float, outputs: int = 2) -> str:
    j = int(np.argmax(sc.backlash))
    valve = sc.input_names[j]
    names = sc.output_names[:outputs]
    lines = [
        f"**{title}** — IAE {' + '.join(names)} / reversals of {valve} / travel of {valve}",
        "",
        "| strategy | " + " | ".join(v for v, _ in variants(sc, noise)) + " |",
        "|---|" + "---|" * len(variants(sc, noise)),
    ]
    for label, name, opts in STRATEGIES:
        cells = []
        for _, v in variants(sc, noise):
            if name in ("ideal", "standard") and v.backlash_estimate is not None:
                cells.append("(as d̂ = d)")
                continue
            res = simulate_scenario(v, name, **opts)
            s = _summary(v, res)  # the metrics as `backlash-mpc simulate` computes them
            iae = float(np.sum(mt.iae(res)[:outputs]))
            rev = s["valve_reversals"][valve]
            trav = s["valve_travel"][valve]
            cyc = "*" if s["limit_cycle"] else ""
            held = int(np.count_nonzero(~res.success))
            cells.append(f"{iae:.3g}{cyc} / {rev} / {trav:.3g}" + (f" ({held} held)" if held else ""))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(sc: Scenario, path: str) -> None:
    """y1 and the backlash valve's position and command on Shell, d̂ = d, for the ideal loop,
    the MIQP and the hybrid with each move penalty."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    j = int(np.argmax(sc.backlash))
    runs = [("ideal", "ideal", {}), ("miqp", "miqp", {}), ("hybrid Δv", "hybrid", {})]
    runs.append(("hybrid Δc", "hybrid", {"move_penalty": "command"}))
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for label, name, opts in runs:
        res = simulate_scenario(sc, name, **opts)
        t = res.time
        axes[0].plot(t, res.y[:, 0], label=label, lw=1.2)
        axes[1].plot(t, res.v[:, j], label=label, lw=1.2)
        axes[2].plot(t, res.c[:, j], label=label, lw=1.0)
    axes[0].set_ylabel(f"{sc.output_names[0]}")
    axes[1].set_ylabel(f"position of {sc.input_names[j]}")
    axes[2].set_ylabel(f"command of {sc.input_names[j]}")
    axes[2].set_xlabel("time [min]")
    axes[0].legend(ncol=4, fontsize=9)
    axes[0].set_title("shell-e1, irv_weight = [0, 0.5, 0.5], d̂ = d")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--figure", help="write the Shell figure (PNG) here")
    args = ap.parse_args()
    shell = load_scenario("shell-e1")
    shell = dataclasses.replace(
        shell, settings=shell.settings.replace(irv_weight=[0.0, 0.5, 0.5]), steps=args.steps
    )
    if args.figure:
        figure(shell, args.figure)
        return
    print(table(f"shell-e1, irv_weight = [0, 0.5, 0.5], {args.steps} samples", shell, 0.002))
    wb = load_scenario("wood-berry-cycle")
    print(table(f"wood-berry-cycle, {wb.steps} samples", wb, 0.002))


if __name__ == "__main__":
    main()
