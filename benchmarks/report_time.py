"""The CPU time of a study set's figures (issue 25, the cycle map's wall time), in one process:

    backlash-mpc sweep cycle-map --out DIR --workers 2
    python benchmarks/report_time.py DIR [--set cycle-map] [--repeat 3]

Draws, from the finished results in ``DIR``, each study's figures (``plot_metric``, as its
report does) and the set's combined heat maps (``plot_by_study``) into a temporary directory,
after one warm-up drawing; prints the least CPU time of ``--repeat`` drawings of each, and of
writing each one's ``summary.md`` text. To compare two trees, run it with ``PYTHONPATH=SRC`` for the other (``SRC`` from
``git archive COMMIT src | tar -x -C DIR``), alternately.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import pandas as pd

from backlash_mpc.workflow.studyset import load_study_set, plot_by_study, summary_markdown
from backlash_mpc.workflow.sweep_report import plot_metric
from backlash_mpc.workflow.sweep_report import summary_markdown as study_summary


def least_cpu(draw, repeat: int) -> float:
    """The least CPU time of ``repeat`` calls of ``draw()``."""
    best = float("inf")
    for _ in range(repeat):
        t = time.process_time()
        draw()
        best = min(best, time.process_time() - t)
    return best


def main() -> None:
    """Each study's figures and the combined ones, timed."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="a finished sweep of the set (its --out)")
    parser.add_argument("--set", default="cycle-map", help="the study set (default cycle-map)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    sset = load_study_set(args.set)
    metric = sset.metric
    print(f"load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        total = 0.0
        for label, study in sset.studies:
            frame = pd.read_parquet(args.results / label / "results.parquet")
            plots = Path(tmp) / label
            n = len(plot_metric(study, frame, metric, plots))  # (warm: fonts, the first figure)
            cpu = least_cpu(lambda: plot_metric(study, frame, metric, plots), args.repeat)  # noqa: B023
            total += cpu
            text = least_cpu(lambda: study_summary(study, frame, metric), args.repeat)  # noqa: B023
            print(f"{label}: {n} figures, {cpu:.2f} s of CPU; its summary.md {text * 1e3:.0f} ms")
        combined = pd.read_parquet(args.results / "results.parquet")
        n = len(plot_by_study(sset, combined, metric, Path(tmp) / "set"))
        cpu = least_cpu(lambda: plot_by_study(sset, combined, metric, Path(tmp) / "set"), args.repeat)
        total += cpu
        text = least_cpu(lambda: summary_markdown(sset, combined, metric, []), args.repeat)
        print(f"the set: {n} figures, {cpu:.2f} s of CPU; its summary.md {text * 1e3:.0f} ms")
        print(f"all: {total:.2f} s of CPU")


if __name__ == "__main__":
    main()
