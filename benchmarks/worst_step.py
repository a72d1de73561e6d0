"""The worst closed-loop step against the median (issue 25), with where the time goes:

    python benchmarks/worst_step.py [--case shell-strong-irv] [--cell 1x0] [--steps 10000]

A cell ``MxV`` is control horizon ``M`` with ``V`` backlash valves (``V = 0``: the bench's
paper-size valve). Four runs of the MIQP closed loop, each timing every step by the wall clock
and by the thread's CPU time (which leaves out the time the operating system gave to other
processes): the compiled step's set-up left to the first step (as before issue 25) or made
after the reset (``ensure_prepared``, what the simulator does), each with Python's garbage
collector as it is and with the objects made before the loop frozen (``gc.freeze()``, which
spares the collector rescanning them). Prints median, first and worst step of each, and
the load average. Then the bench's own timing (``--bench-steps`` steps, each step's fastest of
three runs, as ``backlash-mpc bench`` times the paper-size row), set-up in the first step or
after the reset. Last, the garbage collector's runs during the loop, each timed
(``gc.callbacks``), with the bench's recorder and with one that keeps every step's
``StepResult`` (as the bench's did before: a tracked object left per step).
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from typing import Any

import numpy as np

from backlash_mpc.bench.instances import Recorder, backlash_inputs, cell_scenario, paper_valve, run_loop
from backlash_mpc.workflow.scenario import load_scenario


class Timed(Recorder):
    """Times each step by the wall clock and by the thread's CPU time."""

    def __init__(self, mpc: Any, record: bool = False) -> None:
        super().__init__(mpc, record)
        self.cpu: list[float] = []

    def step(self, y: Any, r: Any = None) -> Any:
        c0, t0 = time.thread_time(), time.perf_counter()
        res = self.mpc.step(y, r)
        self.times.append(time.perf_counter() - t0)
        self.cpu.append(time.thread_time() - c0)
        self.keep(res)
        return res


class Kept(Timed):
    """As :class:`Timed`, also keeping every step's result object."""

    def __init__(self, mpc: Any, record: bool = False) -> None:
        super().__init__(mpc, record)
        self.kept: list[Any] = []

    def step(self, y: Any, r: Any = None) -> Any:
        res = super().step(y, r)
        self.kept.append(res)
        return res


def collections(sc: Any, steps: int, cls: Any) -> str:
    """The collector's runs during a loop of ``steps``: count and longest per generation."""
    runs: list[tuple[int, float]] = []
    started: list[float] = []

    def timed(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started.append(time.perf_counter())
        elif started:
            runs.append((info["generation"], time.perf_counter() - started.pop()))

    gc.callbacks.append(timed)
    try:
        run_loop(sc, steps, cls)
    finally:
        gc.callbacks.remove(timed)
    per = []
    for g in (0, 1, 2):
        t = [d * 1e6 for gen, d in runs if gen == g]
        per.append(f"gen {g}: {len(t)}" + (f" (longest {max(t):.0f} us)" if t else ""))
    return ", ".join(per)


class Lazy(Timed):
    """As :class:`Timed`, the set-up left to the first step."""

    ensure_prepared = None  # (the simulator calls it only when it is callable)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="shell-strong-irv")
    ap.add_argument("--cell", default="1x0")
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--bench-steps", type=int, default=300)
    args = ap.parse_args()
    base = load_scenario(args.case)
    M, v = (int(t) for t in args.cell.split("x"))
    valves = paper_valve(base) if v == 0 else backlash_inputs(base, v)
    sc = cell_scenario(base, M, valves)
    run_loop(sc, 20, Recorder)  # numba's cache loaded once, before any timing
    print(f"load {os.getloadavg()}", flush=True)
    for frozen in (False, True):
        for cls in (Lazy, Timed):
            if frozen:
                gc.collect()
                gc.freeze()
            rec = run_loop(sc, args.steps, cls)
            gc.unfreeze()
            for clock, values in (("wall", rec.times), ("cpu", rec.cpu)):
                t = np.array(values) * 1e6
                med, rest = float(np.median(t)), float(t[1:].max())
                how = f"{'lazy' if cls is Lazy else 'prepared':8s} gc {'frozen' if frozen else 'as is':6s}"
                print(
                    f"{how} {clock:4s}: median {med:.1f} us, first {t[0]:.1f},"
                    f" worst {t.max():.1f} ({t.max() / med:.1f}x),"
                    f" worst after the first {rest:.1f} ({rest / med:.1f}x),"
                    f" p99.9 {np.percentile(t, 99.9):.1f}, over 5x the median {int(np.sum(t > 5 * med))}",
                    flush=True,
                )
    for cls in (Lazy, Timed, Lazy, Timed):  # the bench's timing: each step's fastest of three runs
        best = np.min([run_loop(sc, args.bench_steps, cls).times for _ in range(3)], axis=0) * 1e6
        med = float(np.median(best))
        print(
            f"bench timing, {'lazy' if cls is Lazy else 'prepared':8s}: median {med:.1f} us,"
            f" worst {best.max():.1f} ({best.max() / med:.1f}x, step {int(best.argmax())}),"
            f" worst after the first {best[1:].max():.1f} ({best[1:].max() / med:.1f}x)",
            flush=True,
        )
    for cls in (Timed, Kept):
        label = "results kept" if cls is Kept else "bench recorder"
        print(f"collections, {label:14s}: {collections(sc, args.steps, cls)}")
    print(f"load {os.getloadavg()}")


if __name__ == "__main__":
    main()
