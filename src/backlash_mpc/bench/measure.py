"""Measuring: a backend over the instances (timings, nodes, objective agreement; with
passes interleaved with our step's re-timing), medians, and the profile of our step."""

from __future__ import annotations

import contextlib
import cProfile
import io
import pstats
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ..workflow.scenario import Scenario
from .backends import Backend, Skip
from .instances import (
    Instances,
    Recorder,
    cell_scenario,
    paper_valve,
    retime,
    run_loop,
    runs_compiled,
    solver_of,
)

#: Objectives agree when |J_a − J_b| ≤ REL_TOL · max(|J_a|, |J_b|, OBJ_FLOOR).
REL_TOL = 1e-6
# costs below this (the loop at rest) are compared absolutely, to REL_TOL · OBJ_FLOOR = 1e-9:
# the feasibility tolerance every external solver is given (TOL); SCIP, whose cost is an
# epigraph variable over ½ zᵀHz, may leave its point's cost that far above a zero optimum
OBJ_FLOOR = 1e-3


def rel_diff(a: float, b: float) -> float:
    """|a − b| relative to the larger magnitude (floored at OBJ_FLOOR).

    Parameters
    ----------
    a, b : float
        The two values.

    Returns
    -------
    float
        The relative difference.

    Examples
    --------
    >>> rel_diff(2.0, 2.000002) <= REL_TOL, rel_diff(0.0, 2e-9) <= REL_TOL  # near 0: 1e-9 absolute
    (True, False)
    """
    return abs(a - b) / max(abs(a), abs(b), OBJ_FLOOR)


def stats(values: Any) -> dict[str, float | None]:
    """Median, 95th percentile and largest of the values (Nones left out).

    Parameters
    ----------
    values : iterable of float or None
        The values.

    Returns
    -------
    dict
        ``median``, ``p95`` and ``max`` (None each when there is no value).

    Examples
    --------
    >>> stats([1.0, 2.0, None, 3.0])
    {'median': 2.0, 'p95': 2.9, 'max': 3.0}
    >>> stats([None])
    {'median': None, 'p95': None, 'max': None}
    """
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def run_backend(
    make: Callable[[], Backend],
    S: Instances,
    which: list[int],
    build_solve: int,
    budget_s: float | None = None,
    passes: int = 1,
    between: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Solve the instances ``which`` with one backend; timings, nodes and agreement. With a
    budget, no new instance is started once the backend has used that much time.

    With ``passes > 1`` the sequence is solved again (the same persistent model, as in the
    closed loop) and each instance keeps its fastest time, as our step does; ``between`` runs
    before each further pass (it re-times our step, so that both are timed alike and close
    together in time, through the same noise of the machine).

    Parameters
    ----------
    make : callable
        Builds the backend (a backend that raises ``Skip`` or fails to build is reported
        as skipped).
    S : Instances
        The instances.
    which : list of int
        The instances to solve, in order.
    build_solve : int
        Instances also timed with the model built per solve.
    budget_s : float, optional
        Start no new instance after this long (seconds).
    passes : int, default 1
        Passes over the instances (each keeps its fastest time).
    between : callable, optional
        Runs before each further pass.

    Returns
    -------
    dict
        ``status`` (``"ok"`` or ``"skipped"`` with a ``reason``), the instances solved, the
        failures, the times' statistics, the nodes and the largest relative objective
        difference against ours.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> from backlash_mpc.bench.backends import EnumerationBackend
    >>> row = run_backend(partial(EnumerationBackend, S, 16), S, [0, 1, 2], 0)
    >>> row["status"], row["instances"], row["objective_max_rel_diff"] <= REL_TOL
    ('ok', 3, True)
    """
    try:
        be = make()
    except Skip as exc:
        return {"status": "skipped", "reason": str(exc)}
    except Exception as exc:  # noqa: BLE001 - a backend failing to build is reported, not fatal
        return {"status": "skipped", "reason": f"{type(exc).__name__}: {exc}"}
    solve_s: list[float] = []
    solved: list[int] = []  # the instance of each entry of solve_s
    own_s: list[float | None] = []
    nodes: list[float | None] = []
    diffs: list[float] = []
    built: list[float] = []
    failures = 0
    worst = None
    done = 0
    started = time.perf_counter()
    try:
        for k in which:
            if budget_s is not None and done and time.perf_counter() - started > budget_s:
                break
            done += 1
            try:
                out = be.solve(k)
            except Exception as exc:  # noqa: BLE001
                failures += 1
                worst = f"{type(exc).__name__}: {exc}"
                continue
            solve_s.append(out.solve_s)
            solved.append(k)
            own_s.append(out.own_s)
            nodes.append(out.nodes)
            if out.build_s is not None:
                built.append(out.build_s)
            if not out.ok or out.z is None:
                failures += 1
                worst = f"status {out.status}"
                continue
            if S.status[k] in ("optimal", "feasible"):
                diffs.append(rel_diff(S.objective_of(k, S.clip(k, out.z)), float(S.objective[k])))
        bs = built
        for k in which[:build_solve] if not built else []:
            try:
                bs.append(be.build_solve(k))
            except NotImplementedError:
                break
            except Exception:  # noqa: BLE001
                break
        compile_s = getattr(be, "compile_s", None)
        for _ in range(passes - 1):
            if between is not None:
                between()
            for i, k in enumerate(solved):
                try:
                    out = be.solve(k)
                except Exception:  # noqa: BLE001 - counted on the first pass
                    continue
                solve_s[i] = min(solve_s[i], out.solve_s)
                prev = own_s[i]
                if out.own_s is not None and prev is not None:
                    own_s[i] = min(prev, out.own_s)
    finally:
        with contextlib.suppress(Exception):
            be.close()
    st = stats(solve_s)
    own = stats(own_s)
    b = stats(bs)
    out_doc: dict[str, Any] = {
        "status": "ok",
        "reason": None,
        "instances": done,
        "instances_planned": len(which),
        "failures": failures,
        "timing": be.timing,
        "median_s": st["median"],
        "p95_s": st["p95"],
        "max_s": st["max"],
        "own_median_s": own["median"],
        "build_solve_median_s": b["median"],
        "build_solve_max_s": b["max"],
        "build_solve_instances": len(bs),
        "nodes_median": stats(nodes)["median"],
        "objective_max_rel_diff": max(diffs) if diffs else None,
        "objective_compared": len(diffs),
        "speedup": None,  # set by speedups() once our step's timing is final
    }
    if compile_s is not None:
        out_doc["compile_s"] = compile_s
    if failures:
        out_doc["last_failure"] = worst
    return out_doc


def run_interleaved(
    make: Callable[[], Backend],
    base: Scenario,
    S: Instances,
    which: list[int],
    build_solve: int,
    budget_s: float | None,
    passes: int,
) -> dict[str, Any]:
    """:func:`run_backend` with our step and the backend timed alike: ``passes`` passes
    interleaved (our step re-timed by :func:`retime` before each further pass of the
    backend), each instance keeping its fastest time.

    Parameters
    ----------
    make : callable
        Builds the backend.
    base : Scenario
        The bench's case (for the re-timing).
    S : Instances
        The instances (our times updated by the re-timing).
    which : list of int
        The instances to solve.
    build_solve : int
        Instances also timed with the model built per solve.
    budget_s : float or None
        Start no new instance after this long (seconds).
    passes : int
        Passes over the instances.

    Returns
    -------
    dict
        As :func:`run_backend`.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> from backlash_mpc.bench.backends import EnumerationBackend
    >>> row = run_interleaved(partial(EnumerationBackend, S, 16), base, S, [0, 1], 0, None, 2)
    >>> row["status"], row["instances"], S.retimings_skipped
    ('ok', 2, 0)
    """
    return run_backend(make, S, which, build_solve, budget_s, passes, partial(retime, base, S))


def speedups(docs: list[dict[str, Any]], ours_median: float) -> None:
    """Ratios against our final median (after the re-timing between the passes), set as each
    row's ``speedup`` (rows without a median keep None).

    Parameters
    ----------
    docs : list of dict
        Backend rows (:func:`run_backend`).
    ours_median : float
        Our step's median time (seconds).

    Examples
    --------
    >>> rows = [{"median_s": 2e-3, "speedup": None}, {"status": "skipped"}]
    >>> speedups(rows, 1e-4)
    >>> round(rows[0]["speedup"], 6), rows[1].get("speedup")
    (20.0, None)
    """
    for d in docs:
        if d.get("median_s") and ours_median > 0:
            d["speedup"] = d["median_s"] / ours_median


def subset(N: int, count: int) -> list[int]:
    """``count`` instances spread over the run (always including the first steps' transient).

    Parameters
    ----------
    N : int
        The number of instances.
    count : int
        How many to take.

    Returns
    -------
    list of int
        The instances, in order.

    Examples
    --------
    >>> subset(10, 3), subset(3, 5)
    ([0, 4, 9], [0, 1, 2])
    """
    if count >= N:
        return list(range(N))
    return sorted({int(round(i)) for i in np.linspace(0, N - 1, count)})


def ours_summary(S: Instances) -> dict[str, Any]:
    """Our step's statistics over the instances: its times, DAQP's own solve times, the
    nodes, the statuses and the re-timings skipped.

    Parameters
    ----------
    S : Instances
        The instances.

    Returns
    -------
    dict
        The summary.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> ours_summary(S)["statuses"]
    {'optimal': 10}
    """
    st, dq = stats(S.ours_s), stats(S.daqp_s)
    return {
        "ours_step_median_s": st["median"],
        "ours_step_p95_s": st["p95"],
        "ours_step_max_s": st["max"],
        "daqp_solve_median_s": dq["median"],
        "daqp_solve_p95_s": dq["p95"],
        "daqp_solve_max_s": dq["max"],
        "nodes_median": float(np.median(S.nodes)),
        "nodes_max": int(np.max(S.nodes)),
        "statuses": {s: S.status.count(s) for s in sorted(set(S.status))},
        "retimings_skipped": S.retimings_skipped,
    }


class TimedCalls:
    """Wraps the controller's DAQP adapter: wall time of its calls into DAQP (the update and
    the raw solve, through whichever binding the adapter uses).

    Parameters
    ----------
    solver : DaqpSolver
        The adapter (wrapped by :meth:`install`).

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> from backlash_mpc.bench.instances import Recorder, cell_scenario, run_loop, solver_of
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder, compiled=False)
    >>> timed = TimedCalls(solver_of(rec.mpc))
    >>> timed.install()
    >>> _ = rec.mpc.step(np.zeros(rec.mpc.n_outputs))
    >>> timed.wall > 0
    True
    """

    def __init__(self, solver: Any) -> None:
        self.wall = 0.0
        self._update, self._raw = solver.update, solver.raw_solve
        self.solver = solver

    def install(self) -> None:
        """Put the timed calls in place of the adapter's ``update`` and ``raw_solve``."""
        self.solver.update, self.solver.raw_solve = self.update, self.raw_solve

    def update(self, *args: Any, **kw: Any) -> Any:
        """The adapter's ``update``, timed.

        Parameters
        ----------
        *args, **kw
            Passed on.

        Returns
        -------
        object
            What the adapter returns.
        """
        t0 = time.perf_counter()
        try:
            return self._update(*args, **kw)
        finally:
            self.wall += time.perf_counter() - t0

    def raw_solve(self) -> Any:
        """The adapter's ``raw_solve``, timed.

        Returns
        -------
        object
            What the adapter returns.
        """
        t0 = time.perf_counter()
        try:
            return self._raw()
        finally:
            self.wall += time.perf_counter() - t0


class SplitRecorder(Recorder):
    """Times each step and, inside it, DAQP's Python calls; optionally profiles the step.

    Parameters
    ----------
    mpc : MPC
        The controller.
    profiler : cProfile.Profile or None
        Switched on inside each step (None: time DAQP's calls instead).

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> from backlash_mpc.bench.instances import cell_scenario, run_loop
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, partial(SplitRecorder, profiler=None),
    ...                compiled=False)
    >>> len(rec.times), all(t >= b >= 0 for t, b in zip(rec.times, rec.binding))
    (10, True)
    """

    def __init__(self, mpc: Any, profiler: cProfile.Profile | None) -> None:
        super().__init__(mpc)
        self.timed = TimedCalls(solver_of(mpc))
        if profiler is None:  # time DAQP's calls; the profiled replay runs unwrapped
            self.timed.install()
        self.profiler = profiler
        self.binding: list[float] = []

    def step(self, y: Any, r: Any = None) -> Any:
        """One step of the controller, timed (and profiled, with a profiler).

        Parameters
        ----------
        y : array_like
            The measurement.
        r : array_like, optional
            The setpoint.

        Returns
        -------
        StepResult
            The controller's result.
        """
        before = self.timed.wall
        if self.profiler is not None:
            self.profiler.enable()
        t0 = time.perf_counter()
        res = self.mpc.step(y, r)
        t = time.perf_counter() - t0
        if self.profiler is not None:
            self.profiler.disable()
        self.times.append(t)
        self.binding.append(self.timed.wall - before)
        self.keep(res)
        return res


def profile_step(base: Scenario, steps: int) -> dict[str, Any]:
    """Where our paper-size step spends its time.

    First the step as it runs (the compiled step where it applies): its wall time against
    DAQP's own solve (reported ``solve_time``) inside it. Then the numpy path
    (``compiled = False``), each step split into DAQP's own solve, the calls into DAQP (the
    wall time of the adapter's update and raw solve minus the solve: ctypes to DAQP's C API,
    or ``daqp.Model``) and everything else (our code: parameters, bounds, command,
    bookkeeping); and a replay of it under cProfile, switched on inside the steps only,
    ranking our functions by own time (the profiler's per-call overhead inflates those
    figures; the shares are indicative).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    steps : int
        The closed loop's samples.

    Returns
    -------
    dict
        The step's median and DAQP's inside it, the path, and the numpy path's split and
        profile.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> doc = profile_step(base, 10)
    >>> doc["compiled"], doc["step_median_s"] >= doc["daqp_solve_median_s"]
    (True, True)
    """
    sc = cell_scenario(base, 1, paper_valve(base))
    as_run = run_loop(sc, steps, Recorder)
    t = np.array(as_run.times)
    solve = np.array(as_run.solve_times)
    split: dict[str, Any] = {
        "step_median_s": float(np.median(t)),
        "daqp_solve_median_s": float(np.median(solve)),
        "compiled": runs_compiled(as_run.mpc),
        "path": path_label(as_run.mpc),
    }
    rec = run_loop(sc, steps, partial(SplitRecorder, profiler=None), compiled=False)
    t = np.array(rec.times)
    binding = np.array(rec.binding)
    solve = np.array(rec.solve_times)
    split["numpy_path"] = {
        "step_median_s": float(np.median(t)),
        "daqp_solve_median_s": float(np.median(solve)),
        "daqp_binding_median_s": float(np.median(binding - solve)),
        "ours_median_s": float(np.median(t - binding)),
        "binding": _binding_label(rec.timed.solver),
    }
    profiler = cProfile.Profile()
    run_loop(sc, steps, partial(SplitRecorder, profiler=profiler), compiled=False)
    stats = pstats.Stats(profiler, stream=io.StringIO())
    raw = stats.stats  # type: ignore[attr-defined]
    total = sum(tt for (_cc, _nc, tt, _ct, _callers) in raw.values())
    rows = []
    for (file, _line, func), (_cc, nc, tt, _ct, _callers) in raw.items():
        name = func if file == "~" else f"{Path(file).name}:{func}"
        rows.append({"function": name, "calls_per_step": nc / steps, "share": tt / total})
    rows.sort(key=lambda r: -float(r["share"]))
    split["numpy_path"]["profile_top"] = rows[:12]
    return split


def path_label(mpc: Any) -> str:
    """How the controller's steps ran: the compiled step or the numpy path (and why).

    Parameters
    ----------
    mpc : MPC
        The controller (after a step).

    Returns
    -------
    str
        The label.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> base = load_scenario(CASE)
    >>> from backlash_mpc.bench.instances import Recorder, cell_scenario, run_loop
    >>> path_label(run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder, compiled=False).mpc)
    'numpy path (compiled step not applicable)'
    """
    from ..fast import loader as _compiled

    if runs_compiled(mpc):
        return "compiled step (numba), DAQP through its C API"
    ok, why = _compiled.available()
    return f"numpy path ({'compiled step not applicable' if ok else why})"


def _binding_label(solver: Any) -> str:
    from ..fast import daqp_c as _daqp_c

    if getattr(solver, "binding", None) == "c":
        return "ctypes to DAQP's C API"
    return f"daqp.Model (C path off: {_daqp_c.available()[1]})"


__all__ = [
    "OBJ_FLOOR",
    "REL_TOL",
    "ours_summary",
    "path_label",
    "profile_step",
    "rel_diff",
    "run_backend",
    "run_interleaved",
    "speedups",
    "stats",
    "subset",
]
