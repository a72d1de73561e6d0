"""What the stiction hybrid misses on Wood–Berry is information about the disturbance, not a
limit of the valve alone: the true-band runs of ``stiction_horizons.py --shipped`` on the
Wood–Berry column (reflux valve ``f_s = 0.03``, ``f_d = 0`` and ``f_s/2``; no noise), each
with the ideal loop and the hybrid given the same disturbance model.

    python benchmarks/stiction_information.py [--all] [--unseen]

Three disturbance models, each for both loops: the case's DMC output bias (``estimator =
"bias"``, a constant disturbance at the outputs); an integrating disturbance at each input
(``estimator = "kalman_input"``, which predicts a step's effect growing through the plant's
dynamics); and the feed measured (``plant.disturbances.measured``: the controllers feed the
step forward through the plant's own disturbance dynamics from the sample it enters, which
no estimator from the outputs can know sooner). Each hybrid runs with and without the settled
tail. A ratio is to the ideal loop with the same disturbance model and, in the last column, to
the ideal loop as the case runs it (the bias). ``--all`` adds the shipped Shell runs, whose
step enters at an input (``kalman_input`` is then its exact disturbance model, and there is
no channel to measure). ``--unseen``: the 16 runs of ``stiction_horizons.py`` without
``--shipped`` instead (the plants, valves and tunings the studies do not use).
"""

from __future__ import annotations

import argparse

from stiction_horizons import SHIPPED, UNSEEN, scenario

from backlash_mpc.workflow.runner import run_scenario
from backlash_mpc.workflow.scenario import read_toml, resolve_case_path

#: label, controller settings, whether the disturbances are measured
MODELS = [
    ("output bias (the case's)", {}, False),
    ("input disturbance, Kalman", {"estimator": "kalman_input"}, False),
    ("feed measured", {}, True),
]


def _steps_a_channel(case: str) -> bool:
    """Whether one of the case's disturbance steps is on a channel of ``[plant.disturbances]``."""
    data = read_toml(resolve_case_path(case), "scenario")
    names = set(data["plant"].get("disturbances", {}).get("names", []))
    return any(d["channel"] in names for d in data["simulation"].get("disturbance", []))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--all", action="store_true", help="the shipped Shell runs too")
    ap.add_argument("--unseen", action="store_true", help="the runs the studies do not use instead")
    args = ap.parse_args()
    cells = SHIPPED if args.all else [c for c in SHIPPED if c[1] == "wood-berry-stiction"]
    if args.unseen:
        cells = UNSEEN
    print(
        "| run | f_d/f_s | disturbance model | ideal | hybrid | with the settled tail "
        "| hybrid with the tail / the case's ideal |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, case, f_s, ratio, j, tuning in cells:
        base = None
        for name, settings, measured in MODELS:
            if measured and not _steps_a_channel(case):
                continue  # (its disturbance steps enter at an input: nothing to measure)
            t = {**tuning, **settings}
            ideal = run_scenario(scenario(case, f_s, ratio, j, t, True, measured=measured), ["ideal"])
            i_iae = ideal.metrics["ideal"]["iae_weighted"]
            base = i_iae if base is None else base
            cols = []
            for tail in (False, True):
                sc = scenario(case, f_s, ratio, j, t, True, tail, measured=measured)
                me = run_scenario(sc, ["hybrid"]).metrics["hybrid"]
                cyc = ", cycle" if me["limit_cycle_verdict"] == "cycle" else ""
                iae = me["iae_weighted"]
                cols.append((iae, f"{iae:.3f} ({iae / i_iae:.2f}×{cyc})"))
            print(
                f"| {label} | {ratio:g} | {name} | {i_iae:.3f} | {cols[0][1]} | {cols[1][1]} "
                f"| {cols[1][0] / base:.2f}× |",
                flush=True,
            )


if __name__ == "__main__":
    main()
