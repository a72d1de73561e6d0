"""The stiction hybrid's stick-slip planning (two moves, a horizon until the plant settles, a
move limit of twice the slip) against the case's horizons, with the true bands and no noise,
on the shipped plants with bands, valves and tunings the studies do not use (and the
``stiction-true`` study's own five runs with ``--shipped``).

    python benchmarks/stiction_horizons.py [--shipped]

Each line is one run: the ideal loop's ``iae_weighted``, then the hybrid's with the case's
horizons (``stick_slip_planning = false``), with its own, and with its own and the settled
tail (``settled_tail = true``: the held offset counted for five settling times past the
horizon), each as a ratio to the ideal loop and with the limit-cycle verdict.
"""

from __future__ import annotations

import argparse
import copy
from typing import Any

from backlash_mpc.workflow.runner import run_scenario
from backlash_mpc.workflow.scenario import read_toml, resolve_case_path, scenario_from_dict

LIMIT = {"move_max": [0.03, 0.03]}
# label, case, f_s, f_d / f_s, the sticky valve, tuning overrides
UNSEEN: list[tuple[str, str, float, float, int, dict[str, Any]]] = [
    ("olr-column reflux 0.04", "olr-column", 0.04, 0.0, 0, {}),
    ("olr-column reflux 0.04", "olr-column", 0.04, 0.5, 0, {}),
    ("olr-column steam 0.02, M = 1", "olr-column", 0.02, 0.0, 2, {"control_horizon": 1}),
    ("wood-berry-cycle steam 0.02", "wood-berry-cycle", 0.02, 0.0, 1, {}),
    ("wood-berry-cycle steam 0.02", "wood-berry-cycle", 0.02, 0.5, 1, {}),
    ("wood-berry-cycle reflux 0.02, move_max 0.03", "wood-berry-cycle", 0.02, 0.0, 0, LIMIT),
    ("wood-berry-cycle reflux 0.02, move_max 0.03", "wood-berry-cycle", 0.02, 0.3, 0, LIMIT),
    ("wood-berry-e1 reflux 0.03 (M = 1)", "wood-berry-e1", 0.03, 0.0, 0, {}),
    ("wood-berry-e1 reflux 0.03 (M = 1)", "wood-berry-e1", 0.03, 0.5, 0, {}),
    ("shell-strong-irv u2 0.05", "shell-strong-irv", 0.05, 0.5, 1, {}),
    ("shell-strong-irv u2 0.03", "shell-strong-irv", 0.03, 0.0, 1, {}),
    ("shell-e1 u2 0.03", "shell-e1", 0.03, 0.5, 1, {}),
    ("shell-e1 u2 0.04", "shell-e1", 0.04, 0.0, 1, {}),
    ("shell-e1 u2 0.04", "shell-e1", 0.04, 0.25, 1, {}),
    ("shell-e1 u1 0.03", "shell-e1", 0.03, 0.0, 0, {}),
    ("shell-e1 u2 0.05, move_weight 0.1", "shell-e1", 0.05, 0.4, 1, {"move_weight": [0.1, 0.1, 0.1]}),
]
SHIPPED: list[tuple[str, str, float, float, int, dict[str, Any]]] = [
    ("wood-berry-stiction reflux 0.03", "wood-berry-stiction", 0.03, 0.0, 0, {}),
    ("wood-berry-stiction reflux 0.03", "wood-berry-stiction", 0.03, 0.5, 0, {}),
    ("shell-e1 u2 0.05", "shell-e1", 0.05, 0.0, 1, {}),
    ("shell-e1 u2 0.05", "shell-e1", 0.05, 0.4, 1, {}),
    ("shell-e1 u2 0.05", "shell-e1", 0.05, 0.5, 1, {}),
]


def scenario(
    case: str,
    f_s: float,
    ratio: float,
    j: int,
    tuning: dict[str, Any],
    planning: bool,
    tail: bool = False,
    measured: bool = False,
) -> Any:
    """The case with valve ``j`` sticky (``f_s``, ``f_d = ratio·f_s``), the others ideal, the
    true bands, no noise; ``tuning`` for every strategy; with ``measured`` every disturbance
    channel of the plant is measured (the controllers feed it forward)."""
    data = copy.deepcopy(read_toml(resolve_case_path(case), "scenario"))
    if measured:
        channels = data["plant"]["disturbances"]
        channels["measured"] = list(channels["names"])
    m = len(data["plant"]["inputs"])
    data["valves"]["backlash"] = [0.0] * m
    data["valves"]["stiction_static"] = [f_s if i == j else 0.0 for i in range(m)]
    data["valves"]["stiction_dynamic"] = [ratio * f_s if i == j else 0.0 for i in range(m)]
    data["simulation"]["noise_std"] = 0.0
    data["controller"].update(tuning)
    data["strategies"]["identify"] = "none"
    data["strategies"]["hybrid"] = {"stick_slip_planning": planning, "settled_tail": tail}
    return scenario_from_dict(data)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shipped", action="store_true", help="the stiction-true study's runs instead")
    args = ap.parse_args()
    cells = SHIPPED if args.shipped else UNSEEN
    print(
        "| run | f_d/f_s | ideal | hybrid, case's horizons | hybrid, stick-slip planning | and settled tail |"
    )
    print("|---|---|---|---|---|---|")
    n_cycles = [0, 0, 0]
    for label, case, f_s, ratio, j, tuning in cells:
        ideal = run_scenario(scenario(case, f_s, ratio, j, tuning, True), ["ideal"]).metrics["ideal"]
        cols = []
        for k, (planning, tail) in enumerate(((False, False), (True, False), (True, True))):
            me = run_scenario(scenario(case, f_s, ratio, j, tuning, planning, tail), ["hybrid"]).metrics[
                "hybrid"
            ]
            cyc = me["limit_cycle_verdict"] == "cycle"
            n_cycles[k] += cyc
            ratio_ideal = me["iae_weighted"] / ideal["iae_weighted"]
            cols.append(f"{me['iae_weighted']:.3f} ({ratio_ideal:.2f}×{', cycle' if cyc else ''})")
        print(f"| {label} | {ratio:g} | {ideal['iae_weighted']:.3f} | {' | '.join(cols)} |", flush=True)
    n = len(cells)
    print(
        f"\ncycling: {n_cycles[0]} of {n} with the case's horizons, {n_cycles[1]} with the planning, "
        f"{n_cycles[2]} with the planning and the settled tail"
    )


if __name__ == "__main__":
    main()
