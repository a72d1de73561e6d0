"""Does a stiction fit call a free valve sticky? The test of the free valve against the fit
(``ValveEstimate.stiction_p_value``, ``sim.valve_profile.shows_stiction``) beside the profile
interval alone, on three sets of records:

    python benchmarks/stiction_free_valve.py [--seeds 0 1] [--positioner] [--example]

- the ``stiction`` study's records (its 9 grid points on the seeds given: the standard loop,
  fitted from the outputs as the study does): per record, each valve's ``f̂_s``, whether its
  ``f_s`` interval leaves out 0 and the test's p-value; the reflux valve sticks, the steam
  valve does not;
- ``--positioner``: 10 records of a random-walk command and a positioner's readback (noise
  0.002) for a free valve and for one with ``f_s = 0.005``, fitted from the position;
- ``--example``: the study's run ``f_s = 0.0125``, ``f_d = f_s``, seed 0, the hybrid with the
  bands identified and with the steam valve's band set to 0 (its IAE and steam reversals).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
from typing import Any

import numpy as np

from backlash_mpc.sim.identification import fit_from_position
from backlash_mpc.sim.valve_profile import shows_stiction, valve_positions
from backlash_mpc.workflow import runner
from backlash_mpc.workflow.scenario import scenario_from_dict
from backlash_mpc.workflow.study import load_study, study_from_dict

GRID = [(f_s, ratio) for f_s in (0.0125, 0.025, 0.05) for ratio in (0.0, 0.5, 1.0)]


def study_scenario(f_s: float, ratio: float, seed: int) -> Any:
    """The ``stiction`` study's run at grid point ``(f_s, ratio)`` and ``seed``."""
    shipped = load_study("stiction")
    data = copy.deepcopy(shipped.data)
    data["base"] = copy.deepcopy(shipped.base)
    data["seed"], data["repetitions"] = seed, 1
    for run in study_from_dict(data, source="stiction").runs:
        if np.isclose(run.values[0], f_s) and np.isclose(run.values[1], ratio):
            return scenario_from_dict(run.data)
    raise ValueError(f"no grid point ({f_s}, {ratio})")


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def study_records(seeds: list[int]) -> None:
    print("| f_s | f_d/f_s | seed | valve | f̂_s | interval leaves out 0 | p | shows stiction |")
    print("|---|---|---|---|---|---|---|---|")
    counts: dict[str, list[int]] = {}
    for f_s, ratio in GRID:
        for seed in seeds:
            sc = study_scenario(f_s, ratio, seed)
            recorded = runner.simulate_scenario(sc, "standard")
            for est in runner._identified(sc, recorded, sc.identify, "stiction").estimates:
                told = (shows_stiction(est, test=False), shows_stiction(est))
                c = counts.setdefault(est.name, [0, 0, 0])
                c[0], c[1], c[2] = c[0] + 1, c[1] + told[0], c[2] + told[1]
                print(
                    f"| {f_s:g} | {ratio:g} | {seed} | {est.name} | {est.values['stiction_static'] or 0:.5f} "
                    f"| {_yes(told[0])} | {est.stiction_p_value} | {_yes(told[1])} |"
                )
    print()
    for name, (n, by_interval, by_test) in counts.items():
        print(f"- {name}: sticky by the interval alone in {by_interval} of {n}, by the test in {by_test}")


def positioner() -> None:
    for f_s in (0.0, 0.005):
        by_interval = by_test = 0
        for seed in range(10):
            rng = np.random.default_rng(seed)
            c = np.cumsum(0.01 * rng.standard_normal(400))
            v = valve_positions(c, np.array([f_s]), np.zeros(1), np.zeros(1))[:, 0]
            est, _ = fit_from_position("u", c, v + 0.002 * rng.standard_normal(400), valve_model="stiction")
            by_interval += shows_stiction(est, test=False)
            by_test += shows_stiction(est)
        print(
            f"- positioner, f_s = {f_s:g}: sticky by the interval alone in {by_interval} of 10, "
            f"by the test in {by_test}"
        )


def example() -> None:
    sc = study_scenario(0.0125, 1.0, 0)
    recorded = runner.simulate_scenario(sc, "standard")
    d_hat, _ = runner.identify_from_run(sc, recorded, sc.identify)
    sc = dataclasses.replace(sc, backlash_estimate=d_hat)
    with_bands, record = runner._hybrid_bands_identified(sc, recorded)
    own = with_bands.strategy_options["hybrid"]
    steam = sc.input_names.index("steam")
    zeroed = {
        k: np.array(own[k], dtype=float) for k in ("stiction_static_estimate", "stiction_dynamic_estimate")
    }
    for v in zeroed.values():
        v[steam] = 0.0
    for label, options in (("as identified", own), ("steam band set to 0", {**own, **zeroed})):
        scenario = dataclasses.replace(
            with_bands, strategy_options={**sc.strategy_options, "hybrid": options}
        )
        result = runner.simulate_scenario(scenario, "hybrid")
        summary = runner._summary(scenario, result)
        print(
            f"- hybrid, {label} (steam f̂_s {options['stiction_static_estimate'][steam]:.5f}, p "
            f"{record.get('steam.stiction_p_value')}): iae_weighted {summary['iae_weighted']:.3f}, "
            f"steam reversals {summary['valve_reversals']['steam']}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1], help="the study's seeds (0 and 1: shipped)"
    )
    ap.add_argument("--positioner", action="store_true", help="the positioner records instead")
    ap.add_argument(
        "--example", action="store_true", help="the study's one run, with and without the steam band"
    )
    args = ap.parse_args()
    if args.positioner:
        positioner()
    elif args.example:
        example()
    else:
        study_records(args.seeds)


if __name__ == "__main__":
    main()
