"""Benchmarks of the MIQP MPC step: ``backlash-mpc bench --out DIR [--quick]``.

Every figure is measured in one run, on one set of instances, and reported as a ratio to
a baseline measured in that same run. The instances are real closed-loop states: the MIQP
strategy runs on the Shell case (``shell-e1``), and before each step the controller's
:meth:`~backlash_mpc.control.mpc.MPC.current_problem` gives exactly the MIQP that step solves —
Hessian and linear term (including the binaries' regularisation ``ε (x² − x)``), rows,
bounds, binaries, and the constant of the cost. Every solver gets that MIQP and every
objective is compared on the cost the solver's own point achieves::

    J(z) = ½ zᵀHz + fᵀz + c − Σ_extras ε (x² − x)

(the regularisation is zero at integer points; only the direction σ = ½ of the tight
encoding, at start-up, sees it), which is what :attr:`StepResult.objective` reports.

Sections
--------
paper_size
    Shell, ``M = 1``, backlash on ``u2``: a few hundred consecutive steps. Our full
    ``MPC.step`` (wall time, everything: parameters, bounds, DAQP, command), DAQP's own
    reported solve time, and the same MIQP through Gurobi, CPLEX, SCIP (each on a model built
    once and updated per step, the typical fast use: the ratio uses that solve-only wall
    time; from-scratch build + solve is reported beside it), a typical cvxpy formulation
    (parameters, compiled once; the ratio uses the whole ``Problem.solve`` call, which is
    what a cvxpy user pays) and exhaustive enumeration of the binary patterns (each a QP
    with the binaries fixed through their bounds, solved by DAQP).
scaling
    ``M ∈ {1, 2, 4, 8}`` × backlash on 1, 2 or 3 inputs; our step against Gurobi (all
    instances), CPLEX, SCIP and the enumeration (a subset; the enumeration only where
    ``2^binaries`` is small), nodes explored and objective agreement. Rows with
    ``binary_horizon = 2`` show the shorter binary horizon (a smaller, approximate problem,
    given to Gurobi as well).
closed_loop
    Steps per second of the whole simulation loop (plant, valves, controller) for the
    standard and the MIQP MPC on ``shell-e1``.

``bench.md`` renders the same numbers and checks the targets; nothing in it is written by
hand.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import dataclasses
import io
import math
import os
import platform
import pstats
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import FloatArray
from ..control.solvers import BINARY, EQUALITY
from ..workflow.runner import scenario_strategy
from ..workflow.scenario import Scenario, load_scenario
from ..workflow.strategies import build_strategy

CASE = "shell-e1"
#: Inputs with backlash for 1, 2 and 3 backlash valves (the case's own valve first).
BACKLASH_INPUTS = {1: ("u2",), 2: ("u1", "u2"), 3: ("u1", "u2", "u3")}
#: Objectives agree when |J_a − J_b| ≤ REL_TOL · max(|J_a|, |J_b|, OBJ_FLOOR).
REL_TOL = 1e-6
OBJ_FLOOR = 1e-6  # costs below this (the loop at rest) are compared absolutely, to 1e-12
#: Stand-in for an infinite bound where a modelling layer needs a number (cvxpy parameters).
BIG = 1e9
#: Solver tolerances for the "same optimum": tight enough that objectives agree to 1e-6.
TOL = 1e-9

TARGETS = {
    "gurobi_speedup": 50.0,
    "scip_speedup": 500.0,
    "daqp_overhead": 5.0,
    "scaling_vs_gurobi": 1.0,
    "miqp_steps_per_s": 10_000.0,
}


@dataclass(frozen=True)
class Plan:
    """How much to run."""

    paper_steps: int
    scaling_cells: tuple[tuple[int, int, int | None], ...]  # (M, valves, binary_horizon)
    scaling_steps: Callable[[int], int]  # steps for a cell with this many binaries
    external_instances: Callable[[int], int]  # CPLEX/SCIP/enumeration subset per cell
    timing_repeats: int
    enum_max_patterns: int
    build_solve_instances: int
    closed_loop_steps: int
    closed_loop_repeats: int
    budget_s: float  # per backend and scaling cell: stop taking instances after this long


FULL = Plan(
    paper_steps=300,
    scaling_cells=tuple((M, v, None) for M in (1, 2, 4, 8) for v in (1, 2, 3))
    + ((4, 3, 2), (8, 2, 2), (8, 3, 2)),
    scaling_steps=lambda nbin: 150 if nbin <= 16 else (60 if nbin <= 32 else 30),
    external_instances=lambda nbin: 40 if nbin <= 16 else (20 if nbin <= 32 else 8),
    timing_repeats=3,
    enum_max_patterns=4096,
    build_solve_instances=100,
    closed_loop_steps=2000,
    closed_loop_repeats=3,
    budget_s=15.0,
)
QUICK = Plan(
    paper_steps=40,
    scaling_cells=((1, 1, None), (2, 1, None), (1, 3, None), (2, 2, None), (4, 3, 2)),
    scaling_steps=lambda nbin: 15,
    external_instances=lambda nbin: 5,
    timing_repeats=2,
    enum_max_patterns=256,
    build_solve_instances=10,
    closed_loop_steps=300,
    closed_loop_repeats=2,
    budget_s=3.0,
)


# --- instances ----------------------------------------------------------------------------


@dataclass
class Instances:
    """Consecutive closed-loop MIQPs of one configuration, with our step's results."""

    M: int
    valves: tuple[str, ...]
    binary_horizon: int | None
    encoding: str
    H: FloatArray
    A: FloatArray
    kind: np.ndarray
    extra_start: int  # first regularised (binary / direction) variable
    f: FloatArray  # (N, n)
    lower: FloatArray  # (N, n + rows)
    upper: FloatArray
    const: FloatArray  # (N,)
    ours_s: FloatArray  # wall time of our full MPC.step, the fastest of the timing runs
    daqp_s: FloatArray  # DAQP's own reported solve time
    objective: FloatArray  # StepResult.objective
    nodes: np.ndarray
    status: list[str]
    retimings_skipped: int = 0  # re-timing runs that did not repeat the recorded one

    @property
    def n(self) -> int:
        return int(self.H.shape[0])

    @property
    def steps(self) -> int:
        return len(self.const)

    @property
    def binaries(self) -> np.ndarray:
        return np.flatnonzero(self.kind[: self.n] == BINARY)

    def objective_of(self, k: int, z: FloatArray) -> float:
        """``J`` of point ``z`` on instance ``k`` (regularisation removed)."""
        z = np.asarray(z, dtype=float)
        f = self.f[k]
        e = slice(self.extra_start, self.n)
        reg = 0.5 * float(np.diag(self.H)[e] @ (z[e] * z[e])) + float(f[e] @ z[e])
        return float(0.5 * z @ self.H @ z + f @ z + self.const[k] - reg)

    def clip(self, k: int, z: FloatArray) -> FloatArray:
        """``z`` clipped to instance ``k``'s simple bounds: solvers meet bounds only to their
        tolerance, and a slack 1e-9 below zero, at ρ₁ = 1000, would be 1e-6 of cost."""
        n = self.n
        return np.clip(z, self.lower[k, :n], self.upper[k, :n])

    def unregularised(self) -> tuple[FloatArray, FloatArray]:
        """H and the f rows without the regularisation (the MIQP as first written)."""
        H = self.H.copy()
        e = np.arange(self.extra_start, self.n)
        H[e, e] = 0.0
        f = self.f.copy()
        f[:, self.extra_start :] = 0.0
        return H, f

    def row_sides(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """General rows (indices into the rows) with a lower side, an upper side (finite in
        some instance), and the equality rows."""
        n = self.n
        kr = self.kind[n:]
        lo_any = np.any(np.isfinite(self.lower[:, n:]), axis=0)
        hi_any = np.any(np.isfinite(self.upper[:, n:]), axis=0)
        eq = kr == EQUALITY
        return np.flatnonzero(lo_any & ~eq), np.flatnonzero(hi_any & ~eq), np.flatnonzero(eq)


def _cell_scenario(sc: Scenario, M: int, valves: tuple[str, ...]) -> tuple[Scenario, np.ndarray]:
    d = float(np.max(sc.backlash))
    backlash = np.array([d if name in valves else 0.0 for name in sc.input_names])
    settings = sc.settings.replace(control_horizon=M)
    return dataclasses.replace(sc, settings=settings, backlash=backlash), backlash


class _Recorder:
    """Sits between the simulator and the controller: takes the MIQP before each step and
    times the step."""

    def __init__(self, mpc: Any, record: bool) -> None:
        self.mpc = mpc
        self.record = record
        self.n_inputs, self.n_outputs = mpc.n_inputs, mpc.n_outputs
        self.problems: list[tuple[Any, float]] = []
        self.times: list[float] = []
        self.results: list[Any] = []

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        self.mpc.reset(u0, command0)

    def step(self, y: Any, r: Any = None, position: Any = None) -> Any:
        if self.record:
            self.problems.append(self.mpc.current_problem(y, r))
        t0 = time.perf_counter()
        res = self.mpc.step(y, r)
        self.times.append(time.perf_counter() - t0)
        self.results.append(res)
        return res


def _run_cell(sc: Scenario, steps: int, binary_horizon: int | None, record: bool) -> tuple[_Recorder, Any]:
    from ..sim.simulation import simulate

    model = sc.model()
    valve = sc.valve()
    strategy = build_strategy(
        "miqp", model, valve, sc.settings, encoding=sc.encoding, binary_horizon=binary_horizon
    )
    rec = _Recorder(strategy.controller, record)
    simulate(
        model,
        valve,
        rec,
        steps,
        disturbances=sc.disturbances,
        setpoint=sc.settings.setpoint,
        setpoint_changes=sc.setpoint_changes,
        noise_std=sc.noise_std,
        seed=sc.seed,
    )
    return rec, strategy.controller


def collect(
    base: Scenario, M: int, valves: tuple[str, ...], steps: int, binary_horizon: int | None, repeats: int
) -> Instances:
    """Run the MIQP closed loop ``repeats`` times (deterministic: the same states each time);
    the first run records the MIQPs, every run times the steps (the minimum is kept)."""
    sc, _ = _cell_scenario(base, M, valves)
    rec, mpc = _run_cell(sc, steps, binary_horizon, record=True)
    times = np.array(rec.times)
    objective = np.array([r.objective for r in rec.results])
    for _ in range(repeats - 1):
        again, _ = _run_cell(sc, steps, binary_horizon, record=False)
        obj2 = np.array([r.objective for r in again.results])
        if np.allclose(obj2, objective, rtol=1e-12, atol=0.0, equal_nan=True):
            times = np.minimum(times, np.array(again.times))
    probs = [p for p, _ in rec.problems]
    p0 = probs[0]
    return Instances(
        M=M,
        valves=valves,
        binary_horizon=binary_horizon,
        encoding=mpc.encoding,  # as resolved ("auto" → compact or tight)
        H=p0.H,
        A=p0.A,
        kind=p0.kind,
        extra_start=int(mpc._nz + mpc._ns),
        f=np.array([p.f for p in probs]),
        lower=np.array([p.lower for p in probs]),
        upper=np.array([p.upper for p in probs]),
        const=np.array([c for _, c in rec.problems]),
        ours_s=times,
        daqp_s=np.array([r.solve_time for r in rec.results]),
        objective=objective,
        nodes=np.array([r.nodes for r in rec.results]),
        status=[r.status for r in rec.results],
    )


def retime(base: Scenario, S: Instances) -> None:
    """Run the closed loop of ``S`` once more and keep each step's fastest time (ours and
    DAQP's own); the run must repeat the recorded one (same objectives)."""
    sc, _ = _cell_scenario(base, S.M, S.valves)
    again, _ = _run_cell(sc, S.steps, S.binary_horizon, record=False)
    obj = np.array([r.objective for r in again.results])
    if np.allclose(obj, S.objective, rtol=1e-12, atol=0.0, equal_nan=True):
        np.minimum(S.ours_s, np.array(again.times), out=S.ours_s)
        np.minimum(S.daqp_s, np.array([r.solve_time for r in again.results]), out=S.daqp_s)
    else:  # not the same run: its times are not the instances' (reported with the cell)
        S.retimings_skipped += 1


def _speedups(docs: list[dict[str, Any]], ours_median: float) -> None:
    """Ratios against our final median (after the re-timing between the passes)."""
    for d in docs:
        if d.get("median_s") and ours_median > 0:
            d["speedup"] = d["median_s"] / ours_median


# --- external solvers ---------------------------------------------------------------------


@dataclass
class Outcome:
    """One solve of one instance by one backend."""

    ok: bool
    z: FloatArray | None
    solve_s: float  # wall time of the solve call alone
    own_s: float | None  # the solver's own reported time
    nodes: float | None
    status: str = ""
    build_s: float | None = None  # build + solve, where the backend builds per instance


class Skip(Exception):
    """A backend that cannot run here (not installed, licence, size); the reason is kept."""


class Backend:
    """A solver holding one model of the instance set, updated per instance."""

    name = ""
    timing = ""

    def __init__(self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None) -> None:
        self.S = S
        self.H = S.H if H is None else H
        self.F = S.f if f is None else f
        self.lo_rows, self.hi_rows, self.eq_rows = S.row_sides()
        self.binary = S.kind[: S.n] == BINARY

    def solve(self, k: int) -> Outcome:  # pragma: no cover - overridden
        raise NotImplementedError

    def build_solve(self, k: int) -> float:
        """Wall time of building a fresh model of instance ``k`` and solving it."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the solver's resources."""


def _finite(a: FloatArray, big: float) -> FloatArray:
    return np.clip(np.asarray(a, dtype=float), -big, big)


class GurobiBackend(Backend):
    name = "gurobi"
    timing = (
        "solve-only: Model.optimize() on a model built once, updated per step (linear term, "
        "bounds, right-hand sides, MIP start from the previous solution)"
    )

    def __init__(
        self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None, *, tight: bool = True
    ) -> None:
        super().__init__(S, H, f)
        try:
            import gurobipy as gp
        except ImportError as exc:
            raise Skip(f"gurobipy is not installed ({exc}); pip install 'backlash-mpc[bench]'") from None
        self.gp = gp
        self.tight = tight
        try:
            self.env = gp.Env(empty=True)
            self.env.setParam("OutputFlag", 0)
            self.env.start()
            self.model, self.x, self.cons = self._build(0)
        except gp.GurobiError as exc:
            raise Skip(f"Gurobi: {exc}") from None
        self.prev: FloatArray | None = None

    def _params(self, m: Any) -> None:
        m.setParam("Threads", 1)
        if self.tight:
            for key, val in (
                ("MIPGap", TOL),
                ("MIPGapAbs", 0.0),
                ("FeasibilityTol", TOL),
                ("IntFeasTol", TOL),
                ("OptimalityTol", TOL),
            ):
                m.setParam(key, val)

    def _build(self, k: int) -> tuple[Any, Any, list[Any]]:
        gp = self.gp
        S, n = self.S, self.S.n
        inf = gp.GRB.INFINITY
        m = gp.Model(env=self.env)
        self._params(m)
        vtype = np.where(self.binary, gp.GRB.BINARY, gp.GRB.CONTINUOUS)
        x = m.addMVar(n, lb=_finite(S.lower[k, :n], inf), ub=_finite(S.upper[k, :n], inf), vtype=vtype)
        m.setObjective(x @ (0.5 * self.H) @ x + self.F[k] @ x)
        A, lo, hi = S.A, S.lower[k, n:], S.upper[k, n:]
        cons = [
            m.addMConstr(A[self.lo_rows], x, ">", _finite(lo[self.lo_rows], inf)),
            m.addMConstr(A[self.hi_rows], x, "<", _finite(hi[self.hi_rows], inf)),
            m.addMConstr(A[self.eq_rows], x, "=", lo[self.eq_rows]),
        ]
        return m, x, cons

    def solve(self, k: int) -> Outcome:
        gp, S, n = self.gp, self.S, self.S.n
        inf = gp.GRB.INFINITY
        m, x = self.model, self.x
        x.Obj = self.F[k]
        x.LB = _finite(S.lower[k, :n], inf)
        x.UB = _finite(S.upper[k, :n], inf)
        lo, hi = S.lower[k, n:], S.upper[k, n:]
        self.cons[0].RHS = _finite(lo[self.lo_rows], inf)
        self.cons[1].RHS = _finite(hi[self.hi_rows], inf)
        self.cons[2].RHS = lo[self.eq_rows]
        if self.prev is not None:
            x.Start = self.prev
        t0 = time.perf_counter()
        m.optimize()
        wall = time.perf_counter() - t0
        ok = m.Status == gp.GRB.OPTIMAL
        z = np.asarray(x.X, dtype=float) if m.SolCount > 0 else None
        self.prev = z
        return Outcome(ok, z, wall, float(m.Runtime), float(m.NodeCount), str(m.Status))

    def build_solve(self, k: int) -> float:
        t0 = time.perf_counter()
        m, _, _ = self._build(k)
        m.optimize()
        wall = time.perf_counter() - t0
        m.dispose()
        return wall

    def close(self) -> None:
        self.model.dispose()
        self.env.dispose()


class CplexBackend(Backend):
    name = "cplex"
    timing = (
        "solve-only: Cplex.solve() on a model built once, updated per step (linear term, bounds, "
        "right-hand sides; CPLEX's advanced start)"
    )

    def __init__(self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None) -> None:
        super().__init__(S, H, f)
        try:
            import cplex
        except ImportError as exc:
            raise Skip(f"cplex is not installed ({exc}); pip install 'backlash-mpc[bench]'") from None
        self.cplex = cplex
        try:
            self.c, self.row_ids = self._build(0)
        except cplex.exceptions.CplexError as exc:
            raise Skip(f"CPLEX: {exc}") from None

    def _build(self, k: int) -> tuple[Any, list[int]]:
        cplex = self.cplex
        S, n = self.S, self.S.n
        big = cplex.infinity
        c = cplex.Cplex()
        for stream in (c.set_log_stream, c.set_error_stream, c.set_warning_stream, c.set_results_stream):
            stream(None)
        p = c.parameters
        p.threads.set(1)
        p.mip.tolerances.mipgap.set(TOL)
        p.mip.tolerances.absmipgap.set(0.0)
        p.mip.tolerances.integrality.set(TOL)
        p.simplex.tolerances.feasibility.set(TOL)
        p.simplex.tolerances.optimality.set(TOL)
        types = ["B" if b else "C" for b in self.binary]
        c.variables.add(
            obj=self.F[k].tolist(),
            lb=_finite(S.lower[k, :n], big).tolist(),
            ub=_finite(S.upper[k, :n], big).tolist(),
            types=types,
        )
        H = self.H
        quad = []
        for j in range(n):
            nz = np.flatnonzero(H[:, j])
            quad.append(cplex.SparsePair(ind=nz.tolist(), val=H[nz, j].tolist()))
        c.objective.set_quadratic(quad)
        lin, senses, rhs = [], [], []
        for rows, sense, bound in (
            (self.lo_rows, "G", S.lower[k, n:]),
            (self.hi_rows, "L", S.upper[k, n:]),
            (self.eq_rows, "E", S.lower[k, n:]),
        ):
            for r in rows:
                nz = np.flatnonzero(S.A[r])
                lin.append(cplex.SparsePair(ind=nz.tolist(), val=S.A[r, nz].tolist()))
                senses.append(sense)
                rhs.append(float(np.clip(bound[r], -big, big)))
        c.linear_constraints.add(lin_expr=lin, senses="".join(senses), rhs=rhs)
        return c, list(range(len(rhs)))

    def _rhs(self, k: int) -> list[float]:
        S, n, big = self.S, self.S.n, self.cplex.infinity
        lo, hi = S.lower[k, n:], S.upper[k, n:]
        vals = np.concatenate([lo[self.lo_rows], hi[self.hi_rows], lo[self.eq_rows]])
        return _finite(vals, big).tolist()

    def solve(self, k: int) -> Outcome:
        S, n, big = self.S, self.S.n, self.cplex.infinity
        c = self.c
        idx = list(range(n))
        c.objective.set_linear(list(zip(idx, self.F[k].tolist(), strict=True)))
        c.variables.set_lower_bounds(list(zip(idx, _finite(S.lower[k, :n], big).tolist(), strict=True)))
        c.variables.set_upper_bounds(list(zip(idx, _finite(S.upper[k, :n], big).tolist(), strict=True)))
        c.linear_constraints.set_rhs(list(zip(self.row_ids, self._rhs(k), strict=True)))
        t_own = c.get_time()
        t0 = time.perf_counter()
        c.solve()
        wall = time.perf_counter() - t0
        own = c.get_time() - t_own
        status = c.solution.get_status()
        ok = status in (101, 102)  # MIP optimal, optimal within tolerance
        try:
            z = np.asarray(c.solution.get_values(), dtype=float)
        except self.cplex.exceptions.CplexError:
            z = None
        nodes = float(c.solution.progress.get_num_nodes_processed())
        return Outcome(ok and z is not None, z, wall, own, nodes, c.solution.get_status_string())

    def build_solve(self, k: int) -> float:
        t0 = time.perf_counter()
        c, _ = self._build(k)
        c.solve()
        wall = time.perf_counter() - t0
        c.end()
        return wall

    def close(self) -> None:
        self.c.end()


class ScipBackend(Backend):
    name = "scip"
    timing = (
        "solve-only: Model.optimize() on a model built for the instance (SCIP is not made for "
        "re-solving a modified model: the build is timed apart, build + solve beside it)"
    )

    def __init__(
        self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None, time_limit: float = 60.0
    ) -> None:
        super().__init__(S, H, f)
        self.time_limit = time_limit
        try:
            import pyscipopt
        except ImportError as exc:
            raise Skip(f"pyscipopt is not installed ({exc}); pip install 'backlash-mpc[bench]'") from None
        self.scip = pyscipopt

    @staticmethod
    def _b(v: float) -> float | None:
        return None if not np.isfinite(v) else float(v)

    def _build(self, k: int) -> tuple[Any, list[Any], list[tuple[Any, int]]]:
        scip = self.scip
        S, n = self.S, self.S.n
        m = scip.Model()
        m.hideOutput()
        m.setParam("limits/gap", 0.0)
        m.setParam("limits/absgap", 0.0)
        m.setParam("numerics/feastol", TOL)
        # SCIP's default zero tolerances leave its point ~1e-6 (relative) short of the optimum
        m.setParam("numerics/epsilon", 1e-12)
        m.setParam("numerics/sumepsilon", 1e-10)
        m.setParam("parallel/maxnthreads", 1)
        m.setParam("limits/time", self.time_limit)
        x = [
            m.addVar(
                lb=self._b(S.lower[k, i]),
                ub=self._b(S.upper[k, i]),
                vtype="B" if self.binary[i] else "C",
                obj=float(self.F[k, i]),
            )
            for i in range(n)
        ]
        t = m.addVar(lb=0.0, ub=None, obj=1.0)  # t ≥ ½ zᵀHz
        H = self.H
        quad = scip.quicksum(
            (0.5 * H[i, i] if i == j else H[i, j]) * x[i] * x[j]
            for i in range(n)
            for j in range(i, n)
            if H[i, j] != 0.0
        )
        m.addCons(quad <= t)
        rows: list[tuple[Any, int]] = []
        lo, hi = S.lower[k, n:], S.upper[k, n:]
        for r in sorted(set(self.lo_rows) | set(self.hi_rows) | set(self.eq_rows)):
            nz = np.flatnonzero(S.A[r])
            expr = scip.quicksum(float(S.A[r, j]) * x[j] for j in nz)
            cons = m.addCons(expr <= (hi[r] if np.isfinite(hi[r]) else 0.0))
            self._sides(m, cons, lo[r], hi[r])
            rows.append((cons, int(r)))
        return m, x, rows

    def _sides(self, m: Any, cons: Any, lo: float, hi: float) -> None:
        m.chgRhs(cons, self._b(hi))
        m.chgLhs(cons, self._b(lo))

    def solve(self, k: int) -> Outcome:
        t0 = time.perf_counter()
        m, x, _ = self._build(k)
        t1 = time.perf_counter()
        m.optimize()
        wall = time.perf_counter() - t1
        status = m.getStatus()
        z = np.array([m.getVal(v) for v in x]) if m.getNSols() > 0 else None
        out = Outcome(
            status == "optimal" and z is not None,
            z,
            wall,
            float(m.getSolvingTime()),
            float(m.getNNodes()),
            status,
            build_s=t1 - t0 + wall,
        )
        m.freeProb()
        return out


class CvxpyBackend(Backend):
    name = "cvxpy"
    timing = (
        "Problem.solve() with cp.Parameter data (compiled once), the whole call: parameter "
        "canonicalisation, solver, unpacking"
    )

    #: MIQP-capable cvxpy back ends, fastest first.
    PREFERRED = ("GUROBI", "CPLEX", "SCIP")

    def __init__(self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None) -> None:
        super().__init__(S, H, f)
        try:
            import cvxpy as cp
        except ImportError as exc:
            raise Skip(f"cvxpy is not installed ({exc}); pip install 'backlash-mpc[bench]'") from None
        self.cp = cp
        installed = set(cp.installed_solvers())
        choice = next((s for s in self.PREFERRED if s in installed), None)
        if choice is None:
            raise Skip(f"no MIQP-capable cvxpy solver installed (have {sorted(installed)})")
        self.solver = choice
        options: dict[str, dict[str, Any]] = {
            "GUROBI": {
                "Threads": 1,
                "MIPGap": TOL,
                "MIPGapAbs": 0.0,
                "FeasibilityTol": TOL,
                "IntFeasTol": TOL,
                "OptimalityTol": TOL,
            },
            "CPLEX": {"cplex_params": {"threads": 1, "mip.tolerances.mipgap": TOL}},
            "SCIP": {"scip_params": {"limits/gap": 0.0, "numerics/feastol": TOL}},
        }
        self.kwargs = options[choice]
        self.timing += f" (solver {choice})"
        n = S.n
        bins, cont = np.flatnonzero(self.binary), np.flatnonzero(~self.binary)
        # continuous and boolean variables, placed into z by constant selection matrices
        self.zc = cp.Variable(len(cont))
        self.zb = cp.Variable(len(bins), boolean=True) if len(bins) else None
        Pc = np.zeros((n, len(cont)))
        Pc[cont, np.arange(len(cont))] = 1.0
        z = Pc @ self.zc
        if self.zb is not None:
            Pb = np.zeros((n, len(bins)))
            Pb[bins, np.arange(len(bins))] = 1.0
            z = z + Pb @ self.zb
        self.z = z
        self.fp = cp.Parameter(n)
        lb_any = np.any(np.isfinite(S.lower[:, :n]), axis=0)
        ub_any = np.any(np.isfinite(S.upper[:, :n]), axis=0)
        self.lb_idx, self.ub_idx = np.flatnonzero(lb_any), np.flatnonzero(ub_any)
        self.params = {
            "lb": cp.Parameter(len(self.lb_idx)),
            "ub": cp.Parameter(len(self.ub_idx)),
            "lo": cp.Parameter(len(self.lo_rows)),
            "hi": cp.Parameter(len(self.hi_rows)),
            "eq": cp.Parameter(len(self.eq_rows)),
        }
        P = self.params
        cons = [z[self.lb_idx] >= P["lb"], z[self.ub_idx] <= P["ub"]]
        A = S.A
        if len(self.lo_rows):
            cons.append(A[self.lo_rows] @ z >= P["lo"])
        if len(self.hi_rows):
            cons.append(A[self.hi_rows] @ z <= P["hi"])
        if len(self.eq_rows):
            cons.append(A[self.eq_rows] @ z == P["eq"])
        Hs = (self.H + self.H.T) / 2
        obj = cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(Hs)) + self.fp @ z)
        self.prob = cp.Problem(obj, cons)
        self._set(0)
        t0 = time.perf_counter()
        self.prob.solve(solver=self.solver, **self.kwargs)
        self.compile_s = time.perf_counter() - t0

    def _set(self, k: int) -> None:
        S, n = self.S, self.S.n
        P = self.params
        self.fp.value = self.F[k]
        P["lb"].value = _finite(S.lower[k, :n][self.lb_idx], BIG)
        P["ub"].value = _finite(S.upper[k, :n][self.ub_idx], BIG)
        lo, hi = S.lower[k, n:], S.upper[k, n:]
        P["lo"].value = _finite(lo[self.lo_rows], BIG)
        P["hi"].value = _finite(hi[self.hi_rows], BIG)
        P["eq"].value = lo[self.eq_rows]

    def solve(self, k: int) -> Outcome:
        self._set(k)
        t0 = time.perf_counter()
        self.prob.solve(solver=self.solver, **self.kwargs)
        wall = time.perf_counter() - t0
        st = self.prob.solver_stats
        value = self.z.value
        z = None if value is None else np.asarray(value, dtype=float)
        ok = self.prob.status == "optimal" and z is not None
        own = None if st.solve_time is None else float(st.solve_time)
        return Outcome(ok, z, wall, own, None, str(self.prob.status))


class EnumerationBackend(Backend):
    name = "enumeration"
    timing = (
        "every binary pattern of the instance (binaries fixed through their bounds), each QP "
        "solved by DAQP on one warm-started workspace; the wall time of the whole instance"
    )

    def __init__(self, S: Instances, max_patterns: int) -> None:
        super().__init__(S)
        nb = len(S.binaries)
        if 2**nb > max_patterns:
            raise Skip(f"2^{nb} binary patterns > {max_patterns}")
        import daqp

        from ..control.solvers import DAQP_SENSE

        self.daqp = daqp
        kind = S.kind.copy()
        kind[S.binaries] = EQUALITY  # fixed per pattern
        self.sense = np.array([DAQP_SENSE[int(q)] for q in kind], dtype=np.int32)
        self.patterns = ((np.arange(2**nb)[:, None] >> np.arange(nb)) & 1).astype(float)

    def solve(self, k: int) -> Outcome:
        S = self.S
        t0 = time.perf_counter()
        model = self.daqp.Model()
        lo, hi = S.lower[k].copy(), S.upper[k].copy()
        bins = S.binaries
        lo[bins] = hi[bins] = self.patterns[0]
        H, f, A = (np.ascontiguousarray(a) for a in (S.H, S.f[k], S.A))
        flag, _ = model.setup(H, f, A, hi, lo, self.sense)
        best, best_z = math.inf, None
        own = 0.0
        for pat in self.patterns:  # the same (regularised) MIQP: compare DAQP's objective
            lo[bins] = hi[bins] = pat
            model.update(bupper=hi, blower=lo)
            x, fval, flag, info = model.solve()
            own += float(info.get("solve_time", 0.0))
            if flag > 0 and fval < best:
                best, best_z = fval, np.array(x, dtype=float)
        wall = time.perf_counter() - t0
        return Outcome(best_z is not None, best_z, wall, own, float(len(self.patterns)))


# --- measurement --------------------------------------------------------------------------


def rel_diff(a: float, b: float) -> float:
    """|a − b| relative to the larger magnitude (floored at OBJ_FLOOR)."""
    return abs(a - b) / max(abs(a), abs(b), OBJ_FLOOR)


def _stats(values: Any) -> dict[str, float | None]:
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
    together in time, through the same noise of the machine)."""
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
    st = _stats(solve_s)
    own = _stats(own_s)
    b = _stats(bs)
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
        "nodes_median": _stats(nodes)["median"],
        "objective_max_rel_diff": max(diffs) if diffs else None,
        "objective_compared": len(diffs),
        "speedup": None,  # set by _speedups once our step's timing is final
    }
    if compile_s is not None:
        out_doc["compile_s"] = compile_s
    if failures:
        out_doc["last_failure"] = worst
    return out_doc


def _subset(N: int, count: int) -> list[int]:
    """``count`` instances spread over the run (always including the first steps' transient)."""
    if count >= N:
        return list(range(N))
    return sorted({int(round(i)) for i in np.linspace(0, N - 1, count)})


def _ours(S: Instances) -> dict[str, Any]:
    st, dq = _stats(S.ours_s), _stats(S.daqp_s)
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


def paper_size(base: Scenario, plan: Plan, say: Callable[[str], None]) -> tuple[dict[str, Any], Instances]:
    say(f"paper size: {plan.paper_steps} closed-loop steps")
    S = collect(base, 1, BACKLASH_INPUTS[1], plan.paper_steps, None, 1)
    # our step and Gurobi's timed alike: passes interleaved, each keeping its fastest time
    gurobi = run_backend(
        lambda: GurobiBackend(S),
        S,
        list(range(S.steps)),
        plan.build_solve_instances,
        passes=plan.timing_repeats,
        between=partial(retime, base, S),
    )
    doc = _ours(S)
    doc.update(
        {
            "case": base.name,
            "M": 1,
            "valves": list(S.valves),
            "encoding": S.encoding,
            "binaries": int(len(S.binaries)),
            "variables": S.n,
            "rows": int(S.A.shape[0]),
            "steps": S.steps,
            "ours_over_daqp": doc["ours_step_median_s"] / doc["daqp_solve_median_s"],
        }
    )
    ours = doc["ours_step_median_s"]
    every = list(range(S.steps))
    nb = plan.build_solve_instances
    solvers: dict[str, Any] = {}
    makers: list[tuple[str, Callable[[], Backend]]] = [
        ("gurobi", lambda: GurobiBackend(S)),
        ("cplex", lambda: CplexBackend(S)),
        ("scip", lambda: ScipBackend(S)),
        ("cvxpy", lambda: CvxpyBackend(S)),
        ("enumeration", lambda: EnumerationBackend(S, plan.enum_max_patterns)),
    ]
    for name, make in makers:
        say(f"paper size: {name}")
        solvers[name] = gurobi if name == "gurobi" else run_backend(make, S, every, nb)
    say("paper size: gurobi with default tolerances")
    gd = run_backend(lambda: GurobiBackend(S, tight=False), S, every, 0)
    if gd.get("status") == "ok":
        gd["timing"] = "as gurobi, with Gurobi's default tolerances (MIPGap 1e-4, FeasibilityTol 1e-6)"
    _speedups([*solvers.values(), gd], ours)
    doc["solvers"] = solvers
    doc["gurobi_default_tolerances"] = gd
    return doc, S


def scaling(base: Scenario, plan: Plan, say: Callable[[str], None]) -> list[dict[str, Any]]:
    rows = []
    for M, nval, K in plan.scaling_cells:
        valves = BACKLASH_INPUTS[nval]
        nbin = 2 * nval * (M if K is None else K)  # δ1, δ2 per input and move
        steps = plan.scaling_steps(nbin)
        say(f"scaling: M={M} valves={nval} binary_horizon={K or M} ({steps} steps)")
        S = collect(base, M, valves, steps, K, 1)
        every = list(range(S.steps))
        sub = _subset(S.steps, plan.external_instances(len(S.binaries)))
        B = plan.budget_s
        # our step and Gurobi's timed alike: passes interleaved, each keeping its fastest time
        g = run_backend(
            partial(GurobiBackend, S), S, every, 0, 4 * B, plan.timing_repeats, partial(retime, base, S)
        )
        ours = _ours(S)
        om = ours["ours_step_median_s"]
        c = run_backend(partial(CplexBackend, S), S, sub, 0, B)
        s = run_backend(partial(ScipBackend, S, time_limit=B), S, sub, 0, B)
        e = run_backend(partial(EnumerationBackend, S, plan.enum_max_patterns), S, sub, 0, B)
        Hu, fu = S.unregularised()
        u = run_backend(partial(GurobiBackend, S, Hu, fu), S, sub, 0, B)
        _speedups([g, c, s, e, u], om)
        rows.append(
            {
                "M": M,
                "valves": nval,
                "backlash_inputs": list(valves),
                "binary_horizon": M if K is None else K,
                "exact": K is None or K >= M,
                "binaries": int(len(S.binaries)),
                "variables": S.n,
                "rows": int(S.A.shape[0]),
                "steps": S.steps,
                "ours_median_s": om,
                "ours_p95_s": ours["ours_step_p95_s"],
                "ours_max_s": ours["ours_step_max_s"],
                "daqp_solve_median_s": ours["daqp_solve_median_s"],
                "nodes_median": ours["nodes_median"],
                "nodes_max": ours["nodes_max"],
                "gurobi_median_s": g.get("median_s"),
                "gurobi_max_s": g.get("max_s"),
                "gurobi_nodes_median": g.get("nodes_median"),
                "gurobi_speedup": g.get("speedup"),
                "objective_max_rel_diff": g.get("objective_max_rel_diff"),
                "enumeration_max_rel_diff": e.get("objective_max_rel_diff"),
                "unregularised_max_rel_diff": u.get("objective_max_rel_diff"),
                "statuses": ours["statuses"],
                "solvers": {"gurobi": g, "cplex": c, "scip": s, "enumeration": e, "gurobi_unregularised": u},
            }
        )
    return rows


def closed_loop(base: Scenario, plan: Plan, say: Callable[[str], None]) -> dict[str, Any]:
    """Steps per second of the whole loop: ``Strategy.run`` (plant, valves, controller), the
    controller built beforehand (its one-off setup is not a step)."""
    say(f"closed loop: {plan.closed_loop_steps} steps x {plan.closed_loop_repeats}")
    model = base.model()
    out: dict[str, Any] = {
        "case": base.name,
        "M": int(base.settings.control_horizon),
        "steps": plan.closed_loop_steps,
        "repeats": plan.closed_loop_repeats,
        "timing": "best of the repeats; Strategy.run only (controller construction excluded)",
    }
    for name in ("standard", "miqp"):
        best = math.inf
        for _ in range(plan.closed_loop_repeats):
            strategy = scenario_strategy(base, name, model)
            t0 = time.perf_counter()
            strategy.run(
                model,
                plan.closed_loop_steps,
                disturbances=base.disturbances,
                setpoint=base.settings.setpoint,
                setpoint_changes=base.setpoint_changes,
                noise_std=base.noise_std,
                seed=base.seed,
            )
            best = min(best, time.perf_counter() - t0)
        out[f"{name}_steps_per_s"] = plan.closed_loop_steps / best
    out["miqp_over_standard_time"] = out["standard_steps_per_s"] / out["miqp_steps_per_s"]
    return out


class _TimedCalls:
    """Wraps the controller's DAQP adapter: wall time of its calls into DAQP (the update and
    the raw solve, through whichever binding the adapter uses)."""

    def __init__(self, solver: Any) -> None:
        self.wall = 0.0
        self._update, self._raw = solver.update, solver.raw_solve
        self.solver = solver

    def install(self) -> None:
        self.solver.update, self.solver.raw_solve = self.update, self.raw_solve

    def update(self, *args: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self._update(*args, **kw)
        finally:
            self.wall += time.perf_counter() - t0

    def raw_solve(self) -> Any:
        t0 = time.perf_counter()
        try:
            return self._raw()
        finally:
            self.wall += time.perf_counter() - t0


class _SplitRecorder(_Recorder):
    """Times each step and, inside it, DAQP's Python calls; optionally profiles the step."""

    def __init__(self, mpc: Any, profiler: cProfile.Profile | None) -> None:
        super().__init__(mpc, record=False)
        self.timed = _TimedCalls(mpc._solver)
        if profiler is None:  # time DAQP's calls; the profiled replay runs unwrapped
            self.timed.install()
        self.profiler = profiler
        self.binding: list[float] = []

    def step(self, y: Any, r: Any = None, position: Any = None) -> Any:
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
        self.results.append(res)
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
    """
    from ..sim.simulation import simulate

    sc, _ = _cell_scenario(base, 1, BACKLASH_INPUTS[1])
    model = sc.model()

    def replay(recorder: Any, compiled: bool) -> Any:
        valve = sc.valve()
        strategy = build_strategy("miqp", model, valve, sc.settings, encoding=sc.encoding)
        strategy.controller.compiled = compiled  # type: ignore[attr-defined]
        rec = recorder(strategy.controller)
        simulate(model, valve, rec, steps, disturbances=sc.disturbances, setpoint=sc.settings.setpoint)
        return rec

    as_run = replay(lambda c: _Recorder(c, record=False), True)
    t = np.array(as_run.times)
    solve = np.array([r.solve_time for r in as_run.results])
    split: dict[str, Any] = {
        "step_median_s": float(np.median(t)),
        "daqp_solve_median_s": float(np.median(solve)),
        "compiled": as_run.mpc._fast is not None,
        "path": _path_label(as_run.mpc),
    }
    rec = replay(lambda c: _SplitRecorder(c, None), False)
    t = np.array(rec.times)
    binding = np.array(rec.binding)
    solve = np.array([r.solve_time for r in rec.results])
    split["numpy_path"] = {
        "step_median_s": float(np.median(t)),
        "daqp_solve_median_s": float(np.median(solve)),
        "daqp_binding_median_s": float(np.median(binding - solve)),
        "ours_median_s": float(np.median(t - binding)),
        "binding": _binding_label(rec.timed.solver),
    }
    profiler = cProfile.Profile()
    replay(lambda c: _SplitRecorder(c, profiler), False)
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


def _path_label(mpc: Any) -> str:
    from ..fast import loader as _compiled

    if mpc._fast is not None:
        return "compiled step (numba), DAQP through its C API"
    ok, why = _compiled.available()
    return f"numpy path ({'compiled step not applicable' if ok else why})"


# --- environment --------------------------------------------------------------------------


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _binding_label(solver: Any) -> str:
    from ..fast import daqp_c as _daqp_c

    if getattr(solver, "binding", None) == "c":
        return "ctypes to DAQP's C API"
    return f"daqp.Model (C path off: {_daqp_c.available()[1]})"


def versions() -> dict[str, Any]:
    out: dict[str, Any] = {"python": platform.python_version()}
    for dist in ("backlash-mpc", "numpy", "scipy", "daqp", "gurobipy", "cplex", "pyscipopt", "cvxpy"):
        out[dist] = _version(dist)
    with contextlib.suppress(Exception):
        import gurobipy

        out["gurobi_library"] = ".".join(str(v) for v in gurobipy.gurobi.version())
    with contextlib.suppress(Exception):
        import pyscipopt

        out["scip_library"] = str(pyscipopt.Model().version())
    return out


def machine() -> dict[str, Any]:
    cpu = platform.processor() or None
    mhz = None
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and cpu in (None, "", "x86_64"):
                cpu = value.strip()
            if key.strip() == "cpu MHz" and mhz is None:
                mhz = float(value)
    available: int | None
    try:
        available = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        available = os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": cpu,
        "cpu_mhz": mhz,
        "cores": os.cpu_count(),
        "cores_available": available,
        "load_average_1min_at_start": load,
        "timer": "time.perf_counter, single thread (every solver set to one thread)",
    }


# --- targets and report -------------------------------------------------------------------


def targets(doc: dict[str, Any]) -> list[dict[str, Any]]:
    ps = doc["paper_size"]
    sv = ps["solvers"]
    out = []

    def add(key: str, text: str, value: float | None, goal: float, higher: bool, detail: str) -> None:
        met = None if value is None else (value >= goal if higher else value <= goal)
        out.append(
            {"target": key, "description": text, "measured": value, "goal": goal}
            | {"met": met, "detail": detail}
        )

    g = sv["gurobi"]
    add(
        "gurobi_speedup",
        "paper size: our full step ≥ 50× faster than Gurobi on the same MIQP",
        g.get("speedup"),
        TARGETS["gurobi_speedup"],
        True,
        "Gurobi median solve-only (persistent model) / our median full step"
        if g["status"] == "ok"
        else f"gurobi skipped: {g.get('reason')}",
    )
    s = sv["scip"]
    add(
        "scip_speedup",
        "paper size: our full step ≥ 500× faster than SCIP",
        s.get("speedup"),
        TARGETS["scip_speedup"],
        True,
        "SCIP median solve-only (model built per instance, build excluded) / our median full step"
        if s["status"] == "ok"
        else f"scip skipped: {s.get('reason')}",
    )
    add(
        "daqp_overhead",
        "paper size: our full step ≤ 5× DAQP's own solve time",
        ps["ours_over_daqp"],
        TARGETS["daqp_overhead"],
        False,
        "our median full step / DAQP's median reported solve_time",
    )
    exact = [r for r in doc["scaling"] if r["exact"] and r["gurobi_speedup"] is not None]
    worst = min(exact, key=lambda r: r["gurobi_speedup"]) if exact else None
    slower = [f"M={r['M']}×{r['valves']}" for r in exact if r["gurobi_speedup"] < 1.0]
    add(
        "scaling_vs_gurobi",
        "scaling: never slower than Gurobi (exact MIQP, every cell, medians)",
        worst["gurobi_speedup"] if worst else None,
        TARGETS["scaling_vs_gurobi"],
        True,
        (f"smallest Gurobi/ours ratio: M={worst['M']}, {worst['valves']} valves" if worst else "no cell ran")
        + (f"; slower in {', '.join(slower)}" if slower else ""),
    )
    cl = doc["closed_loop"]
    add(
        "miqp_steps_per_s",
        "closed loop: ≥ 10,000 MIQP steps per second on one core",
        cl["miqp_steps_per_s"],
        TARGETS["miqp_steps_per_s"],
        True,
        f"{cl['case']}, M = {cl['M']}, best of {cl['repeats']} runs of {cl['steps']} steps",
    )
    diffs = []
    judged = ("gurobi", "enumeration")  # the references of the issue; the others are reported
    for name, e in sv.items():
        if name in judged and e.get("objective_max_rel_diff") is not None:
            diffs.append((e["objective_max_rel_diff"], f"paper/{name}"))
    for r in doc["scaling"]:
        for name, e in r["solvers"].items():
            if name in judged and e.get("objective_max_rel_diff") is not None:
                where = f"M={r['M']}×{r['valves']}/K={r['binary_horizon']}/{name}"
                diffs.append((e["objective_max_rel_diff"], where))
    top = max(diffs) if diffs else (None, "")
    add(
        "objective_agreement",
        f"objectives of Gurobi and the enumeration within {REL_TOL:g} (relative) of ours, every instance",
        top[0],
        REL_TOL,
        False,
        f"largest at {top[1]}" if diffs else "nothing compared",
    )
    return out


def _f(x: Any, unit: str = "s", digits: int = 3) -> str:
    if x is None:
        return "–"
    if unit == "s":
        if x < 1e-3:
            return f"{x * 1e6:.{digits}g} µs"
        if x < 1:
            return f"{x * 1e3:.{digits}g} ms"
        return f"{x:.{digits}g} s"
    if unit == "x":
        return f"{x:,.{digits}g}×" if x < 1000 else f"{x:,.0f}×"
    if unit == "e":
        return f"{x:.1e}"
    return f"{x:.{digits}g}"


def _sub(e: dict[str, Any]) -> str:
    """Median of a subset run, with the number of instances solved."""
    if e.get("status") != "ok":
        return "skipped"
    fails = f", {e['failures']} failed" if e.get("failures") else ""
    return f"{_f(e.get('median_s'))} ({e['instances']}{fails})"


def markdown(doc: dict[str, Any]) -> str:
    ps = doc["paper_size"]
    mc, vs = doc["machine"], doc["versions"]
    L = [
        "# backlash-mpc benchmarks",
        "",
        f"`{doc['command']}` — {doc['mode']} run, {doc['elapsed_s']:.0f} s, {doc['date']}.",
        "",
        f"Machine: {mc['cpu']} ({mc['cores']} cores, {mc['cores_available']} available; load "
        f"{_f(mc['load_average_1min_at_start'], '', 2)} at start), {mc['platform']}. ",
        "Versions: "
        + ", ".join(f"{k} {v}" for k, v in vs.items() if v is not None)
        + ". Every solver runs single-threaded.",
        "",
        "Every figure is a ratio to a baseline measured in the same run on the same instances: real "
        f"consecutive closed-loop states of `{ps['case']}` under the MIQP MPC, the MIQP of each step taken "
        "from `MPC.current_problem` just before `MPC.step` solves it. Objectives are compared on the cost "
        "each solver's point achieves (regularisation of the binaries removed), relative difference "
        f"|a − b| / max(|a|, |b|, {OBJ_FLOOR:g}). External solvers run with tolerances {TOL:g} "
        "(gap, feasibility, integrality) so that they find the same optimum. Our step and Gurobi are "
        f"timed alike: {doc.get('timing_repeats', '?')} passes over the instances, ours and Gurobi's "
        "interleaved, each instance keeping its fastest pass (the other solvers: one pass).",
        "",
        "## Targets",
        "",
        "| target | measured | goal | met |",
        "|---|---|---|---|",
    ]
    for t in doc["targets"]:
        unit = "x" if t["target"].endswith(("speedup", "gurobi")) else ""
        if t["target"] == "daqp_overhead":
            meas = f"{t['measured']:.1f}× DAQP" if t["measured"] is not None else "–"
            goal = f"≤ {t['goal']:g}×"
        elif t["target"] == "miqp_steps_per_s":
            meas = f"{t['measured']:,.0f} steps/s" if t["measured"] is not None else "–"
            goal = f"≥ {t['goal']:,.0f}"
        elif t["target"] == "objective_agreement":
            meas = _f(t["measured"], "e")
            goal = f"≤ {t['goal']:g}"
        else:
            meas = _f(t["measured"], unit)
            goal = f"≥ {t['goal']:g}×"
        met = "–" if t["met"] is None else ("**met**" if t["met"] else "**not met**")
        L.append(f"| {t['description']} ({t['detail']}) | {meas} | {goal} | {met} |")
    L += [
        "",
        f"## Paper size: Shell, M = 1, backlash on {', '.join(ps['valves'])}",
        "",
        f"{ps['steps']} consecutive closed-loop steps; {ps['variables']} variables, {ps['rows']} rows, "
        f"{ps['binaries']} binaries ({ps['encoding']} encoding). Ours: statuses {ps['statuses']}.",
        "",
        "| solver | median | p95 | max | own time (median) | build + solve (median) | nodes (median) "
        "| max rel. objective diff | ours faster by |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| **ours: full `MPC.step`** | {_f(ps['ours_step_median_s'])} | {_f(ps['ours_step_p95_s'])} | "
        f"{_f(ps['ours_step_max_s'])} | – | – | {ps['nodes_median']:g} | – | 1× |",
        f"| DAQP's own solve time (inside our step) | {_f(ps['daqp_solve_median_s'])} | "
        f"{_f(ps['daqp_solve_p95_s'])} | {_f(ps['daqp_solve_max_s'])} | – | – | – | – | "
        f"(our step = {ps['ours_over_daqp']:.1f}× this) |",
    ]
    entries = dict(ps["solvers"])
    entries["gurobi, default tolerances"] = ps["gurobi_default_tolerances"]
    for name, e in entries.items():
        if e["status"] != "ok":
            L.append(f"| {name} | skipped: {e['reason']} | | | | | | | |")
            continue
        L.append(
            f"| {name} | {_f(e['median_s'])} | {_f(e['p95_s'])} | {_f(e['max_s'])} | "
            f"{_f(e['own_median_s'])} | {_f(e['build_solve_median_s'])} | {_f(e['nodes_median'], '')} | "
            f"{_f(e['objective_max_rel_diff'], 'e')} | {_f(e['speedup'], 'x')} |"
        )
    L += ["", "What each solver's time is:", ""]
    for name, e in entries.items():
        if e["status"] == "ok":
            extra = f" First solve (compile): {_f(e['compile_s'])}." if "compile_s" in e else ""
            fails = f" Failures: {e['failures']} ({e.get('last_failure')})." if e["failures"] else ""
            L.append(f"- **{name}**: {e['timing']}.{extra}{fails}")
    L += [
        "",
        "## Scaling: Shell, control horizon M × backlash valves",
        "",
        "Ours (full step) against Gurobi on every instance; CPLEX, SCIP and the enumeration on a subset "
        "spread over the run (instances solved in brackets; each stops taking instances after "
        f"{doc['budget_s']:g} s), the enumeration where 2^binaries is small. "
        "`K` is the binary horizon: K = M is the exact MIQP; "
        "K < M (binaries on the first K moves only) is a smaller problem, solved by Gurobi too. "
        "'unreg.' is the gap to the MIQP without the regularisation of the binaries (Gurobi), "
        "i.e. how far the regularisation moves the optimum.",
        "",
        "| M | valves | K | binaries | steps | ours median | ours max | nodes (median) | Gurobi median "
        "| Gurobi nodes | Gurobi / ours | CPLEX median | SCIP median | rel. diff vs Gurobi "
        "| vs enumeration | unreg. |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["scaling"]:
        c, s = r["solvers"]["cplex"], r["solvers"]["scip"]
        enum_ok = r["solvers"]["enumeration"]["status"] == "ok"
        L.append(
            f"| {r['M']} | {r['valves']} | {r['binary_horizon']} | {r['binaries']} | {r['steps']} | "
            f"{_f(r['ours_median_s'])} | {_f(r['ours_max_s'])} | {r['nodes_median']:g} | "
            f"{_f(r['gurobi_median_s'])} | {_f(r['gurobi_nodes_median'], '')} | "
            f"{_f(r['gurobi_speedup'], 'x')} | "
            f"{_sub(c)} | {_sub(s)} | {_f(r['objective_max_rel_diff'], 'e')} | "
            f"{_f(r['enumeration_max_rel_diff'], 'e') if enum_ok else 'n/a'} | "
            f"{_f(r['unregularised_max_rel_diff'], 'e')} |"
        )
    skipped = sorted(
        {
            f"{n}: {e['reason']}"
            for r in doc["scaling"]
            for n, e in r["solvers"].items()
            if e["status"] != "ok" and n != "enumeration"
        }
    )
    if skipped:
        L += ["", "Skipped in scaling: " + "; ".join(skipped) + "."]
    cl = doc["closed_loop"]
    L += [
        "",
        "## Closed loop",
        "",
        f"Whole simulation loop (plant, valves, controller; `Strategy.run`, construction excluded) on "
        f"`{cl['case']}`, M = {cl['M']}, best of {cl['repeats']} runs of {cl['steps']} steps.",
        "",
        "| strategy | steps per second |",
        "|---|---|",
        f"| standard | {cl['standard_steps_per_s']:,.0f} |",
        f"| miqp | {cl['miqp_steps_per_s']:,.0f} |",
        "",
        f"MIQP / standard time per step: {cl['miqp_over_standard_time']:.2f}.",
    ]
    pr = doc.get("profile")
    if pr:
        st = pr["step_median_s"]
        L += [
            "",
            "## Profile of our paper-size step",
            "",
            f"As it runs ({pr.get('path', '?')}): {_f(st)} per step (median), of which DAQP's own "
            f"solve {_f(pr['daqp_solve_median_s'])} ({pr['daqp_solve_median_s'] / st:.0%}).",
        ]
        npp = pr.get("numpy_path")
        if npp:
            st = npp["step_median_s"]
            L += [
                "",
                "The numpy path (`compiled = False`, what runs without numba), each step split "
                "(medians) into DAQP's own solve, the calls into DAQP (update + solve wall time "
                f"minus the solve; binding: {npp.get('binding', '?')}) and the rest, our code "
                "(parameters and bounds, one matrix-vector product; command, objective, state update):",
                "",
                "| part | median | share |",
                "|---|---|---|",
                f"| DAQP's own solve | {_f(npp['daqp_solve_median_s'])} | "
                f"{npp['daqp_solve_median_s'] / st:.0%} |",
                f"| calls into DAQP | {_f(npp['daqp_binding_median_s'])} | "
                f"{npp['daqp_binding_median_s'] / st:.0%} |",
                f"| our code | {_f(npp['ours_median_s'])} | {npp['ours_median_s'] / st:.0%} |",
                f"| whole step | {_f(st)} | 100% |",
                "",
                "cProfile inside the steps of the numpy path, own time (shares are indicative: the "
                "profiler's per-call cost inflates functions that are called often):",
                "",
                "| function | calls per step | share |",
                "|---|---|---|",
            ]
            for row in npp.get("profile_top", []):
                L.append(f"| `{row['function']}` | {row['calls_per_step']:g} | {row['share']:.0%} |")
    L.append("")
    return "\n".join(L)


# --- entry points -------------------------------------------------------------------------


def run_bench(
    out: Path, quick: bool = False, force: bool = False, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Run the benchmarks and write ``out/bench.json`` and ``out/bench.md`` (completely or
    not at all). Returns the JSON document."""
    from ..workflow.runner import atomic_directory, check_output_directory, write_json, write_text

    out = Path(out)
    check_output_directory(out, force)
    plan = QUICK if quick else FULL
    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    doc: dict[str, Any] = {
        "command": "backlash-mpc bench --out DIR" + (" --quick" if quick else ""),
        "mode": "quick" if quick else "full",
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": machine(),
        "versions": versions(),
        "timing_repeats": plan.timing_repeats,
    }
    base = load_scenario(CASE)
    doc["paper_size"], _ = paper_size(base, plan, say)
    doc["scaling"] = scaling(base, plan, say)
    doc["closed_loop"] = closed_loop(base, plan, say)
    say("profile")
    doc["profile"] = profile_step(base, plan.paper_steps)
    doc["budget_s"] = plan.budget_s
    doc["elapsed_s"] = time.perf_counter() - t0
    doc["targets"] = targets(doc)
    doc = _clean(doc)
    with atomic_directory(out, force=force) as tmp:
        write_json(tmp / "bench.json", doc)
        write_text(tmp / "bench.md", markdown(doc))
    return doc


def _clean(x: Any) -> Any:
    """JSON-safe: NaN/inf → None, numpy scalars → Python."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _cmd_bench(args: argparse.Namespace) -> int:
    def say(msg: str) -> None:
        print(f"bench: {msg}", file=sys.stderr, flush=True)

    doc = run_bench(Path(args.out), quick=args.quick, force=args.force, progress=say)
    for t in doc["targets"]:
        verdict = "–" if t["met"] is None else ("met" if t["met"] else "NOT met")
        print(f"{verdict:8s} {t['description']}: {t['measured']!r} ({t['detail']})")
    print(f"wrote {args.out}/bench.json, bench.md")
    return 0


def register(subparsers: Any) -> None:
    """Add the ``bench`` subcommand to the CLI's subparsers."""
    p = subparsers.add_parser(
        "bench",
        help="benchmark the MIQP step against Gurobi, CPLEX, SCIP, cvxpy and enumeration",
        description="Benchmark the MIQP MPC step on real closed-loop instances of the Shell case: paper "
        "size against Gurobi, CPLEX, SCIP, cvxpy and enumeration, scaling with horizon and valves, "
        "closed-loop throughput. Writes bench.json and bench.md into --out (completely or not at all).",
    )
    p.add_argument("--out", required=True, help="output directory (must be empty unless --force)")
    p.add_argument("--quick", action="store_true", help="a short run (~30 s; what the test suite uses)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    p.set_defaults(func=_cmd_bench)


__all__ = ["run_bench", "register", "collect", "Instances", "rel_diff", "targets", "markdown"]
