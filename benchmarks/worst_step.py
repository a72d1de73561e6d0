"""The worst closed-loop step against the median (issue 25), with where the time goes:

    python benchmarks/worst_step.py [--case shell-strong-irv] [--cell 1x0] [--steps 10000]
        [--tail-only] [--out FILE.json]

First, the tail against the machine's floor, in one run: every step of the closed loop is
followed by a fixed piece of compiled arithmetic (a matrix-vector product repeated a fixed
number of times, no allocation and no Python objects, calibrated to take the step's median
time), and both are timed alike. The floor does the same work every time, so its tail is what
this machine (timer interrupts, the hypervisor, other processes) adds to any computation of
that length; a tail of the step beyond the floor's is ours. Each step's involuntary context
switches and page faults (``getrusage`` of the thread) and the garbage collector's runs
(``gc.callbacks``) are counted, and the steps over 5x the median are put down to each. Prints
the median, p99, p99.9, worst and worst / median of both (``--out``: also as JSON), by the
wall clock, by the thread's CPU time, and by the wall clock over the steps (floors) that had
no involuntary context switch ("unswitched": the tail without the scheduler's time slices). Then
DAQP's own solve time per step (its clock) in the closed loop compiled end to end, with no
Python between the steps, against sample by sample: whether the tail follows the Python
around the solve.

A cell ``MxV`` is control horizon ``M`` with ``V`` backlash valves (``V = 0``: the bench's
paper-size valve). Then, unless ``--tail-only``, four runs of the MIQP closed loop, each
timing every step by the wall clock and by the thread's CPU time (which leaves out the time
the operating system gave to other processes): the compiled step's set-up left to the first
step (as before issue 25) or made after the reset (``ensure_prepared``, what the simulator
does), each with Python's garbage collector as it is and with the objects made before the loop
frozen (``gc.freeze()``, which spares the collector rescanning them). Prints median, first and
worst step of each, and the load average. Then the bench's own timing (``--bench-steps``
steps, each step's fastest of three runs, as ``backlash-mpc bench`` times the paper-size row),
set-up in the first step or after the reset. Last, the garbage collector's runs during the
loop, each timed (``gc.callbacks``), with the bench's recorder and with one that keeps every
step's ``StepResult`` (as the bench's did before: a tracked object left per step).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np

from backlash_mpc.bench.instances import Recorder, backlash_inputs, cell_scenario, paper_valve, run_loop
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy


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


@numba.njit(cache=True)
def _floor_work(a: np.ndarray, x: np.ndarray, y: np.ndarray, reps: int) -> float:
    """``reps`` products ``y = a x`` (then ``x`` nudged by ``y``): fixed work, no allocation."""
    n = x.size
    for _ in range(reps):
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += a[i, j] * x[j]
            y[i] = s
        for i in range(n):
            x[i] = 0.5 * (x[i] + y[i])
    return x[0]


class Floor(Timed):
    """As :class:`Timed`, each step followed by the fixed work, timed the same way; each step's
    and each floor's involuntary context switches and page faults, and the collector's runs
    inside each step, counted."""

    reps = 1
    a = np.full((80, 80), 1.0 / 80)

    def __init__(self, mpc: Any, record: bool = False) -> None:
        super().__init__(mpc, record)
        self.x, self.y = np.ones(80), np.zeros(80)
        self.floor: list[float] = []
        self.starts: list[float] = []
        self.floor_cpu: list[float] = []
        self.switches: list[int] = []
        self.faults: list[int] = []
        self.floor_switches: list[int] = []
        self.collected: list[int] = []
        self.collections = 0  # (gc.callbacks adds to it)

    def step(self, y: Any, r: Any = None) -> Any:
        usage, thread_time, clock = resource.getrusage, time.thread_time, time.perf_counter
        who = resource.RUSAGE_THREAD
        u0, g0 = usage(who), self.collections
        c0, t0 = thread_time(), clock()
        res = self.mpc.step(y, r)
        t1 = clock()
        c1 = thread_time()
        u1 = usage(who)
        a, x, yy, reps = self.a, self.x, self.y, self.reps
        c2, t2 = thread_time(), clock()
        _floor_work(a, x, yy, reps)
        t3 = clock()
        c3 = thread_time()
        u2 = usage(who)
        self.times.append(t1 - t0)
        self.starts.append(t0)
        self.cpu.append(c1 - c0)
        self.floor.append(t3 - t2)
        self.floor_cpu.append(c3 - c2)
        self.switches.append(u1.ru_nivcsw - u0.ru_nivcsw)
        self.faults.append(u1.ru_minflt - u0.ru_minflt + u1.ru_majflt - u0.ru_majflt)
        self.floor_switches.append(u2.ru_nivcsw - u1.ru_nivcsw)
        self.collected.append(self.collections - g0)
        self.keep(res)
        return res


def _stats(values: list[float], kept: Any = None) -> dict[str, float]:
    """Median, p99, p99.9 and worst (µs); with ``kept`` (a mask), the tail of those values
    alone against the median of all (``worst_step``: its index among all)."""
    t = np.array(values) * 1e6
    med = float(np.median(t))
    at = np.arange(t.size)
    if kept is not None:
        t, at = t[kept], at[kept]
    return {
        "median_us": med,
        "p99_us": float(np.percentile(t, 99)),
        "p99_9_us": float(np.percentile(t, 99.9)),
        "worst_us": float(t.max()),
        "worst_step": int(at[t.argmax()]),
        "worst_over_median": float(t.max() / med),
        "p99_over_median": float(np.percentile(t, 99) / med),
        "over_5x": int(np.sum(t > 5 * med)),
    }


def on_the_tick(starts: np.ndarray, slow: np.ndarray, period: float = 4e-3) -> dict[str, float]:
    """How the slow steps are spaced in time: the share of the gaps between consecutive slow
    steps' starts within 0.25 ms of a multiple of ``period`` (the kernel's timer tick at 250 Hz),
    against that share for gaps spread at random (0.125)."""
    gaps = np.diff(starts[slow])
    if gaps.size == 0:
        return {"slow": int(slow.sum()), "on_the_tick": 0.0, "at_random": 0.125}
    off = np.abs(gaps / period - np.round(gaps / period)) * period
    return {
        "slow": int(slow.sum()),
        "on_the_tick": float(np.mean((off < 0.25e-3) & (gaps > 2e-3))),
        "at_random": 0.125,
    }


def tail(sc: Any, steps: int) -> dict[str, Any]:
    """The step's tail against the floor's (one closed loop, each step followed by the floor)."""
    rec = run_loop(sc, min(steps, 300), Timed)  # the step's median, to calibrate the floor
    target = float(np.median(rec.times))
    Floor.reps = 1
    x, y = np.ones(80), np.zeros(80)
    for _ in range(3):
        ts = []
        for _ in range(200):
            t0 = time.perf_counter()
            _floor_work(Floor.a, x, y, Floor.reps)
            ts.append(time.perf_counter() - t0)
        Floor.reps = max(1, round(Floor.reps * target / float(np.median(ts))))
    holder: list[Floor] = []

    def make(mpc: Any) -> Floor:
        holder.append(Floor(mpc))
        return holder[-1]

    def counted(phase: str, info: dict[str, Any]) -> None:
        if phase == "start" and holder:
            holder[-1].collections += 1

    gc.callbacks.append(counted)
    try:
        rec = run_loop(sc, steps, make)
    finally:
        gc.callbacks.remove(counted)
    out: dict[str, Any] = {"steps": steps, "floor_reps": Floor.reps, "load_before": os.getloadavg()}
    for name, values in (("step_wall", rec.times), ("step_cpu", rec.cpu), ("floor_wall", rec.floor)):
        out[name] = _stats(values)
    out["floor_cpu"] = _stats(rec.floor_cpu)
    t = np.array(rec.times)
    slow = t > 5 * np.median(t)
    sw, fl, gcs = (np.array(v) > 0 for v in (rec.switches, rec.faults, rec.collected))
    fsw = np.array(rec.floor_switches) > 0
    # the tails without the scheduler's share: the steps (floors) that had no involuntary
    # context switch, against the median of all
    out["step_wall_unswitched"] = _stats(rec.times, ~sw)
    out["floor_wall_unswitched"] = _stats(rec.floor, ~fsw)
    out["step_over_5x"] = {
        "all": int(slow.sum()),
        "context_switch": int(np.sum(slow & sw)),
        "page_faults": int(np.sum(slow & fl & ~sw)),
        "collection": int(np.sum(slow & gcs & ~sw & ~fl)),
        "none_of_these": int(np.sum(slow & ~sw & ~fl & ~gcs)),
        "first_step": bool(slow[0]),
    }
    out["slow_steps_spacing"] = on_the_tick(np.array(rec.starts), t > 3 * np.median(t))
    out["steps_with_context_switch"] = int(sw.sum())
    out["steps_with_page_fault"] = int(fl.sum())
    rows = getattr(getattr(rec.mpc, "_rows", None), "rows", 0)  # (a block of the step's out rows)
    out["new_block_steps_us"] = [float(t[k] * 1e6) for k in range(rows, steps, rows)] if rows else []
    out["floors_with_context_switch"] = int(np.sum(np.array(rec.floor_switches) > 0))
    out["daqp_solve"] = daqp_tails(sc, steps)
    out["hiccups"] = hiccups()
    out["load_after"] = os.getloadavg()
    return out


def hiccups(seconds: float = 1.0) -> dict[str, Any]:
    """The machine's own hiccups: the floor's work (one product) back to back for ``seconds``;
    a call more than 5 us over the median is a hiccup. Their rate, the typical interval between
    them (the timer interrupt's period shows as a peak) and their excess over the median."""
    a, x, y = Floor.a, np.ones(80), np.zeros(80)
    _floor_work(a, x, y, 1)
    starts, lengths = [], []
    end = time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        _floor_work(a, x, y, 1)
        t1 = time.perf_counter()
        starts.append(t0)
        lengths.append(t1 - t0)
        if t1 > end:
            break
    t, d = np.array(starts), np.array(lengths) * 1e6
    med = float(np.median(d))
    hit = d > med + 5.0
    excess = d[hit] - med if hit.any() else np.zeros(1)
    return {
        "calls": int(d.size),
        "median_us": med,
        "hiccups_per_ms": float(hit.sum() / ((t[-1] - t[0]) * 1e3)),
        "excess_us_p50_p90_max": [float(np.percentile(excess, q)) for q in (50, 90, 100)],
    }


def daqp_tails(sc: Any, steps: int) -> dict[str, Any]:
    """DAQP's own solve time per step (its clock, inside the step) in the closed loop compiled
    end to end (no Python between the steps) and sample by sample (``MPC.step`` and the
    simulator's Python between them), alternately twice; and each loop's wall time per sample."""
    out: dict[str, Any] = {}
    for rep in range(2):
        for compiled in (True, False):
            strategy = build_strategy(
                "miqp", Plant(sc.model(), sc.valve()), sc.settings, encoding=sc.encoding
            )
            t0 = time.perf_counter()
            res = simulate(
                strategy.plant.model,
                strategy.plant.valve,
                strategy.controller,
                steps,
                disturbances=sc.disturbances,
                setpoint=sc.settings.setpoint,
                setpoint_changes=sc.setpoint_changes,
                noise_std=sc.noise_std,
                seed=sc.seed,
                compiled_loop=compiled,
            )
            per = (time.perf_counter() - t0) / steps * 1e6
            key = f"{'compiled_loop' if compiled else 'sample_by_sample'}_{rep}"
            out[key] = {"loop_us_per_sample": per, "daqp": _stats(list(res.solve_time[1:]))}
    return out


def print_tail(out: dict[str, Any]) -> None:
    """The tail's table."""
    print(f"tail over {out['steps']} steps, each followed by the floor ({out['floor_reps']} products):")
    print("| | median | p99 | p99.9 | worst | worst / median | p99 / median | over 5x the median |")
    print("|---|---|---|---|---|---|---|---|")
    unswitched = ("step_wall_unswitched", "floor_wall_unswitched")
    for name in ("step_wall", "floor_wall", "step_cpu", "floor_cpu", *unswitched):
        s = out[name]
        print(
            f"| {name.replace('_', ' ')} | {s['median_us']:.1f} us | {s['p99_us']:.1f} us"
            f" | {s['p99_9_us']:.1f} us"
            f" | {s['worst_us']:.1f} us (step {s['worst_step']}) | {s['worst_over_median']:.1f}x"
            f" | {s['p99_over_median']:.2f}x | {s['over_5x']} |"
        )
    o = out["step_over_5x"]
    print(
        f"steps over 5x the median (wall): {o['all']}; with an involuntary context switch"
        f" {o['context_switch']}, page faults {o['page_faults']}, a garbage collection {o['collection']},"
        f" none of these {o['none_of_these']}"
        f" (the first step among them: {o['first_step']}); steps with a context switch"
        f" {out['steps_with_context_switch']}, floors with one {out['floors_with_context_switch']};"
        f" steps with a page fault {out['steps_with_page_fault']}"
    )
    if out["new_block_steps_us"]:
        at = ", ".join(f"{v:.0f}" for v in out["new_block_steps_us"])
        print(f"the steps that began a block of out rows (OutRows): {at} us")
    g = out["slow_steps_spacing"]
    print(
        f"the {g['slow']} steps over 3x the median: {g['on_the_tick']:.0%} of the gaps between them within"
        f" 0.25 ms of a multiple of 4 ms (the 250 Hz timer tick; {g['at_random']:.1%} if at random)"
    )
    for key, d in out["daqp_solve"].items():
        q = d["daqp"]
        print(
            f"DAQP's solve time, {key.replace('_', ' ')}: median {q['median_us']:.2f} us, p99"
            f" {q['p99_us']:.2f} ({q['p99_over_median']:.1f}x), p99.9 {q['p99_9_us']:.1f},"
            f" worst {q['worst_us']:.1f}"
            f" ({q['worst_over_median']:.1f}x); the loop {d['loop_us_per_sample']:.1f} us per sample"
        )
    h = out["hiccups"]
    e = h["excess_us_p50_p90_max"]
    print(
        f"the machine's hiccups (one product, {h['median_us']:.1f} us, back to back for 1 s):"
        f" {h['hiccups_per_ms']:.2f} per ms, excess over the median p50 {e[0]:.0f} us, p90 {e[1]:.0f} us,"
        f" worst {e[2]:.0f} us"
    )
    print(f"load {out['load_before']} -> {out['load_after']}", flush=True)


class Lazy(Timed):
    """As :class:`Timed`, the set-up left to the first step."""

    ensure_prepared = None  # (the simulator calls it only when it is callable)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="shell-strong-irv")
    ap.add_argument("--cell", default="1x0")
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--bench-steps", type=int, default=300)
    ap.add_argument("--tail-only", action="store_true", help="only the tail against the floor")
    ap.add_argument("--out", type=Path, help="write the tail's numbers to this JSON file")
    args = ap.parse_args()
    base = load_scenario(args.case)
    M, v = (int(t) for t in args.cell.split("x"))
    valves = paper_valve(base) if v == 0 else backlash_inputs(base, v)
    sc = cell_scenario(base, M, valves)
    run_loop(sc, 20, Recorder)  # numba's cache loaded once, before any timing
    out = tail(sc, args.steps)
    out.update(case=args.case, cell=args.cell)
    print_tail(out)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    if args.tail_only:
        return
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
