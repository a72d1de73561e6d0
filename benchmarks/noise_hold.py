"""The estimating hybrid's noise hold against the MIQP under measurement noise, over seeds and
the hold's ``κ``: the band valve's reversals and ``iae_weighted`` per run (issue 23's noise
target, beyond the one seed of the ``valve-state`` study).

    python benchmarks/noise_hold.py [--case wood-berry-cycle] [--ratios 1.0 1.25]
                                    [--seeds 0 1 2] [--kappas 3 4] [--noise 0.002]

Each line is one case, ``d̂/d`` and seed: the MIQP's and the ideal loop's IAE and reversals,
then the estimating hybrid's for each ``κ`` (``noise_hold``; 3 is its default), marked ``*``
where it misses the target (more reversals than the MIQP, or a higher IAE). The last lines
count, per ``κ``, the seed-cells that meet it.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from backlash_mpc.workflow.runner import run_scenario
from backlash_mpc.workflow.scenario import load_scenario


def cell(metrics: dict, valve: str) -> str:
    return f"{metrics['iae_weighted']:.3f} / {metrics['valve_reversals'][valve]}"


def meets(hybrid: dict, miqp: dict, valve: str) -> bool:
    """Issue 23's noise target: no more reversals than the MIQP, at no higher IAE."""
    fewer = hybrid["valve_reversals"][valve] <= miqp["valve_reversals"][valve]
    return bool(fewer and hybrid["iae_weighted"] <= miqp["iae_weighted"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="wood-berry-cycle")
    ap.add_argument("--ratios", type=float, nargs="+", default=[1.0, 1.25])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--kappas", type=float, nargs="+", default=[3.0, 4.0])
    ap.add_argument("--noise", type=float, default=0.002)
    args = ap.parse_args()
    base = load_scenario(args.case)
    d = base.valve().backlash
    j = int(np.argmax(d))  # the band valve
    valve = base.input_names[j]
    noisy = dataclasses.replace(base, noise_std=np.full(len(base.output_names), args.noise))
    print(f"{args.case}, band valve {valve}, noise {args.noise}: IAE / reversals of {valve}")
    met = {kappa: 0 for kappa in args.kappas}
    for ratio in args.ratios:
        for seed in args.seeds:
            sc = dataclasses.replace(noisy, seed=seed, backlash_estimate=ratio * d)
            ref = run_scenario(dataclasses.replace(sc, valve_state="measured"), ["ideal", "miqp"]).metrics
            line = f"d̂/d {ratio:g} seed {seed}: ideal {cell(ref['ideal'], valve)}"
            line += f"  miqp {cell(ref['miqp'], valve)}"
            for kappa in args.kappas:
                est = dataclasses.replace(sc, valve_state="estimated", noise_hold=kappa)
                hybrid = run_scenario(est, ["hybrid"]).metrics["hybrid"]
                ok = meets(hybrid, ref["miqp"], valve)
                met[kappa] += ok
                line += f"  hybrid κ={kappa:g} {cell(hybrid, valve)}{'' if ok else ' *'}"
            print(line, flush=True)
    cells = len(args.ratios) * len(args.seeds)
    for kappa, n in met.items():
        print(f"κ={kappa:g}: {n} of {cells} seed-cells meet the target (reversals and IAE ≤ the MIQP's)")


if __name__ == "__main__":
    main()
