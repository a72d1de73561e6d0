"""The ``stiction`` study's grid points on seeds given on the command line: the ideal loop and
the hybrid (bands identified from each run's own record, ``identify = "outputs"``), through
the sweep machinery, with the ratio of their mean ``iae_weighted`` and the limit-cycle
verdicts. The shipped study runs seeds 0 and 1; any others are runs it does not ship.

    python benchmarks/stiction_seeds.py --seeds 2 3 [--workers 2] [--valve-state tracked]
                                        [--noise-hold K] [--identify none] [--out DIR] [--runs]

``--valve-state`` sets the hybrid's ``valve_state`` (default: the strategy's own default), so
that the tracked stick-slip position and the one estimated from the outputs can be compared on
the same seeds; ``--noise-hold`` sets the hybrid's ``noise_hold`` (0: off); ``--identify
none`` gives the hybrid the valve's true bands (no fit from the record: the reference the
identified bands are measured against); ``--runs`` prints one line per run as well. The seeds
are run as one study per
stretch of consecutive seeds (``seed`` and ``repetitions`` of the study file), into ``--out``
(default a temporary directory, removed afterwards).
"""

from __future__ import annotations

import argparse
import copy
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd

from backlash_mpc.workflow.study import load_study, study_from_dict
from backlash_mpc.workflow.sweep import run_sweep

STRATEGIES = ["ideal", "hybrid"]


def stretches(seeds: list[int]) -> list[tuple[int, int]]:
    """``(first seed, count)`` per stretch of consecutive seeds (sorted, without repeats)."""
    out: list[tuple[int, int]] = []
    for s in sorted(set(seeds)):
        if out and out[-1][0] + out[-1][1] == s:
            out[-1] = (out[-1][0], out[-1][1] + 1)
        else:
            out.append((s, 1))
    return out


def study_for(first: int, count: int, hybrid: dict[str, Any], identify: str | None = None) -> Any:
    """The shipped ``stiction`` study on seeds ``first … first + count − 1``, ideal and hybrid
    only; the hybrid's options ``hybrid`` (``valve_state``, ``noise_hold``) and ``identify`` (the
    base's ``[strategies]``) as given, else the study's."""
    shipped = load_study("stiction")
    data: dict[str, Any] = copy.deepcopy(shipped.data)
    data["base"] = copy.deepcopy(shipped.base)  # (the resolved base scenario, not its name)
    data["seed"], data["repetitions"], data["strategies"] = first, count, STRATEGIES
    if hybrid:
        data["base"].setdefault("strategies", {}).setdefault("hybrid", {}).update(hybrid)
    if identify is not None:
        data["base"].setdefault("strategies", {})["identify"] = identify
    return study_from_dict(data, source=f"stiction, seeds {first}-{first + count - 1}")


def run(
    seeds: list[int], workers: int, hybrid: dict[str, Any], identify: str | None, out: Path
) -> pd.DataFrame:
    """Every stretch's sweep into ``out/seeds-FIRST-LAST``; their frames, concatenated."""
    frames = []
    for first, count in stretches(seeds):
        where = out / f"seeds-{first}-{first + count - 1}"
        result = run_sweep(
            study_for(first, count, hybrid, identify), where, workers=workers, progress=False, force=True
        )
        frames.append(result.frame)
    return pd.concat(frames, ignore_index=True)


def report(frame: pd.DataFrame, show_runs: bool) -> str:
    """The runs (with ``show_runs``) and the summary: mean IAE per strategy, their ratio, cycles."""
    fs, ratio = "valves.stiction_static[0]", "valves.stiction_dynamic[0] / valves.stiction_static[0]"
    wide = frame.pivot_table(index=[fs, ratio, "seed"], columns="strategy", values="iae_weighted")
    verdict = frame.pivot_table(
        index=[fs, ratio, "seed"], columns="strategy", values="limit_cycle_verdict", aggfunc="first"
    )
    lines = []
    if show_runs:
        lines += [
            "| f_s | f_d/f_s | seed | ideal | hybrid | hybrid / ideal | hybrid's verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for key, row in wide.iterrows():
            lines.append(
                f"| {key[0]:g} | {key[1]:g} | {key[2]} | {row['ideal']:.3f} | {row['hybrid']:.3f} | "
                f"{row['hybrid'] / row['ideal']:.2f} | {verdict.loc[key, 'hybrid']} |"
            )
        lines.append("")
    seeds = sorted(frame["seed"].unique().tolist())
    mean = wide.mean()
    lines.append(f"seeds {seeds}: {len(wide)} runs")
    for name in STRATEGIES:
        counts = verdict[name].value_counts().to_dict()
        told = ", ".join(f"{v}: {n}" for v, n in sorted(counts.items()))
        lines.append(f"  {name:7s} mean iae_weighted {mean[name]:.3f}  ({told})")
    lines.append(f"  hybrid / ideal of the means: {mean['hybrid'] / mean['ideal']:.3f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", required=True, help="the noise seeds (0 and 1: shipped)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--valve-state", choices=["tracked", "estimated"], default=None)
    ap.add_argument("--noise-hold", type=float, default=None, help="the hybrid's noise_hold (0: off)")
    ap.add_argument(
        "--identify",
        choices=["outputs", "none"],
        default=None,
        help="none: the true bands (default: the study's own)",
    )
    ap.add_argument(
        "--out", type=Path, default=None, help="keep the sweeps here (default: a temporary directory)"
    )
    ap.add_argument("--runs", action="store_true", help="one line per run too")
    args = ap.parse_args()
    if any(s < 0 for s in args.seeds):
        ap.error(f"--seeds: whole numbers >= 0, got {args.seeds}")
    if args.noise_hold is not None and not args.noise_hold >= 0:
        ap.error(f"--noise-hold: a number >= 0, got {args.noise_hold}")
    hybrid: dict[str, Any] = {}
    if args.valve_state is not None:
        hybrid["valve_state"] = args.valve_state
    if args.noise_hold is not None:
        hybrid["noise_hold"] = args.noise_hold
    if args.out is not None:
        frame = run(args.seeds, args.workers, hybrid, args.identify, args.out)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            frame = run(args.seeds, args.workers, hybrid, args.identify, Path(tmp))
    print(report(frame, args.runs))


if __name__ == "__main__":
    main()
