"""The MIQP encodings against each other on the Shell cells of ``backlash-mpc bench``:
branch-and-bound nodes and wall time per step, and the agreement of the objectives.

    python benchmarks/encodings.py [--quick]

Every encoding runs the same closed loop (``shell-strong-irv``, control horizon M, backlash on the
first ``valves`` of u2, u3, u1, as in the bench), each step timed, the fastest of two runs
kept. The commands of the runs must agree (the encodings have the same optimum).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from backlash_mpc.bench.instances import BACKLASH_INPUTS, cell_scenario
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy

CELLS = [(1, 1, 300), (2, 2, 150), (4, 3, 60), (8, 2, 60), (8, 3, 30)]
QUICK = [(1, 1, 100), (2, 2, 60), (4, 3, 20)]


def run(sc: object, steps: int, encoding: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    model, valve = sc.model(), sc.valve()  # type: ignore[attr-defined]
    strategy = build_strategy("miqp", Plant(model, valve), sc.settings, encoding=encoding)  # type: ignore[attr-defined]
    ctrl = strategy.controller
    times: list[float] = []
    results = []

    class Timed:
        n_inputs, n_outputs = ctrl.n_inputs, ctrl.n_outputs

        def reset(self, u0: object = None, command0: object = None) -> None:
            ctrl.reset(u0, command0)

        def step(self, y: object, r: object = None) -> object:
            t0 = time.perf_counter()
            res = ctrl.step(y, r)
            times.append(time.perf_counter() - t0)
            results.append(res)
            return res

    out = simulate(model, valve, Timed(), steps, disturbances=sc.disturbances, setpoint=sc.settings.setpoint)  # type: ignore[attr-defined]
    nodes = np.array([r.nodes for r in results])
    objective = np.array([r.objective for r in results])
    return np.array(times), nodes, objective, out.c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="three small cells")
    args = ap.parse_args()
    base = load_scenario("shell-strong-irv")
    rows = []
    for M, nval, steps in QUICK if args.quick else CELLS:
        sc = cell_scenario(base, M, BACKLASH_INPUTS[nval])
        cell: dict[str, object] = {"M": M, "valves": nval, "steps": steps}
        ref_c = ref_obj = None
        for encoding in ("compact", "tight", "paper"):
            if encoding == "paper" and 4 * nval * M > 24:
                continue  # the paper encoding's four binaries per move: too slow to wait for
            best = None
            for _ in range(2):
                t, nodes, obj, c = run(sc, steps, encoding)
                best = t if best is None else np.minimum(best, t)
            assert best is not None
            if ref_c is None:
                ref_c, ref_obj = c, obj
            agree = float(np.max(np.abs(c - ref_c)))
            rel = float(np.nanmax(np.abs(obj - ref_obj) / np.maximum(np.abs(ref_obj), 1e-6)))
            cell[encoding] = {
                "median_s": float(np.median(best)),
                "nodes_median": float(np.median(nodes)),
                "max_command_diff": agree,
                "max_objective_rel_diff": rel,
            }
            print(
                f"M={M} valves={nval} {encoding:8s} median {np.median(best) * 1e3:9.3f} ms  nodes "
                f"{np.median(nodes):7.1f}  commands vs compact {agree:.1e}  objectives {rel:.1e}",
                flush=True,
            )
        rows.append(cell)
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
