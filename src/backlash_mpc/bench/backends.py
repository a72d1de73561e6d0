"""The solvers the bench compares our step with, each an adapter holding one model of an
instance set: Gurobi, CPLEX, SCIP, cvxpy (on the first MIQP-capable solver it has) and
exhaustive enumeration of the binary patterns (each a QP solved by DAQP)."""

from __future__ import annotations

import importlib
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray
from ..control.solvers import BINARY, DAQP_SENSE, EQUALITY
from .instances import Instances

#: Stand-in for an infinite bound where a modelling layer needs a number (cvxpy parameters).
BIG = 1e9
#: Solver tolerances for the "same optimum": tight enough that objectives agree to 1e-6.
TOL = 1e-9
#: Gurobi's parameters for the same optimum (directly and through cvxpy).
GUROBI_TIGHT = {
    "MIPGap": TOL,
    "MIPGapAbs": 0.0,
    "FeasibilityTol": TOL,
    "IntFeasTol": TOL,
    "OptimalityTol": TOL,
}


@dataclass
class Outcome:
    """One solve of one instance by one backend.

    Parameters
    ----------
    ok : bool
        Whether it gave a point.
    z : ndarray or None
        The point.
    solve_s : float
        The wall time of the solve call alone (seconds).
    own_s : float or None
        The solver's own reported time.
    nodes : float or None
        Its nodes (or QPs).
    status : str, default ""
        Its status.
    build_s : float or None, default None
        Build and solve, where the backend builds per instance.

    Examples
    --------
    >>> Outcome(True, None, 1e-3, None, None).status
    ''
    """

    ok: bool
    z: FloatArray | None
    solve_s: float  # wall time of the solve call alone
    own_s: float | None  # the solver's own reported time
    nodes: float | None
    status: str = ""
    build_s: float | None = None  # build + solve, where the backend builds per instance


class Skip(Exception):
    """A backend that cannot run here (not installed, licence, size); the reason is kept.

    Examples
    --------
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> S = collect(load_scenario(CASE), 1, ("u2",), 10, None, 1)
    >>> EnumerationBackend(S, max_patterns=2)
    Traceback (most recent call last):
    ...
    backlash_mpc.bench.backends.Skip: 2^2 binary patterns > 2
    """


class Backend:
    """A solver holding one model of the instance set, updated per instance.

    Parameters
    ----------
    S : Instances
        The instances.
    H : ndarray, optional
        A Hessian in place of the instances' (the unregularised one, :meth:`Instances.unregularised`).
    f : ndarray, optional
        Linear terms in place of the instances'.

    Examples
    --------
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> S = collect(load_scenario(CASE), 1, ("u2",), 10, None, 1)
    >>> backend = Backend(S)
    >>> lower, upper = backend.bounds(0, 1e6)
    >>> len(lower) == S.n, float(upper.max()) <= 1e6
    (True, True)
    """

    name = ""
    timing = ""

    def __init__(self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None) -> None:
        self.S = S
        self.H = S.H if H is None else H
        self.F = S.f if f is None else f
        self.lo_rows, self.hi_rows, self.eq_rows = S.row_sides()
        self.binary = S.kind[: S.n] == BINARY

    def bounds(self, k: int, big: float) -> tuple[FloatArray, FloatArray]:
        """Instance ``k``'s bounds on the variables, infinities as ±``big``.

        Parameters
        ----------
        k : int
            The instance.
        big : float
            What infinities become.

        Returns
        -------
        lower, upper : ndarray
            The bounds.
        """
        n = self.S.n
        return _finite(self.S.lower[k, :n], big), _finite(self.S.upper[k, :n], big)

    def sides(self, k: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Instance ``k``'s sides of the rows with a lower side, of those with an upper side,
        and of the equality rows (infinities kept).

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        lower, upper, equality : ndarray
            The sides.
        """
        n = self.S.n
        lo, hi = self.S.lower[k, n:], self.S.upper[k, n:]
        return lo[self.lo_rows], hi[self.hi_rows], lo[self.eq_rows]

    def solve(self, k: int) -> Outcome:  # pragma: no cover - overridden
        """Solve instance ``k`` (each backend's own).

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        Outcome
            The point, the times, the nodes and the status.

        Raises
        ------
        NotImplementedError
            Always: each backend has its own.
        """
        raise NotImplementedError

    def build_solve(self, k: int) -> float:
        """Wall time of building a fresh model of instance ``k`` and solving it.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        float
            Seconds.

        Raises
        ------
        NotImplementedError
            Where the backend does not time a build (the default).
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release the solver's resources."""


def _finite(a: FloatArray, big: float) -> FloatArray:
    return np.clip(np.asarray(a, dtype=float), -big, big)


def _require(module: str) -> Any:
    """A solver's Python package, or :class:`Skip` saying how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise Skip(f"{module} is not installed ({exc}); pip install 'backlash-mpc[bench]'") from None


def _quiet_env(gp: Any) -> Any:
    """A Gurobi environment started with its output off: Gurobi prints its licence banner
    when an environment starts, unless it is told not to first."""
    env = gp.Env(empty=True)
    env.setParam("OutputFlag", 0)
    env.start()
    return env


class GurobiBackend(Backend):
    """Gurobi on one persistent model, updated per instance (with a MIP start).

    Parameters
    ----------
    S : Instances
        The instances.
    H : ndarray, optional
        A Hessian in place of the instances' (the unregularised one, :meth:`Instances.unregularised`).
    f : ndarray, optional
        Linear terms in place of the instances'.
    tight : bool, default True
        Tight tolerances (else Gurobi's defaults).

    Raises
    ------
    Skip
        If gurobipy is not installed or Gurobi refuses (licence, size).

    Examples
    --------
    Needs gurobipy and a licence (not installed on every machine: the bench then reports it as skipped):

    >>> GurobiBackend.name
    'gurobi'
    """

    name = "gurobi"
    timing = (
        "solve-only: Model.optimize() on a model built once, updated per step (linear term, "
        "bounds, right-hand sides, MIP start from the previous solution)"
    )

    def __init__(
        self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None, *, tight: bool = True
    ) -> None:
        super().__init__(S, H, f)
        self.gp = gp = _require("gurobipy")
        self.tight = tight
        try:
            self.env = _quiet_env(gp)
            self.model, self.x, self.cons = self._build(0)
        except gp.GurobiError as exc:
            raise Skip(f"Gurobi: {exc}") from None
        self.prev: FloatArray | None = None

    def _params(self, m: Any) -> None:
        m.setParam("Threads", 1)
        if self.tight:
            for key, val in GUROBI_TIGHT.items():
                m.setParam(key, val)

    def _build(self, k: int) -> tuple[Any, Any, list[Any]]:
        gp = self.gp
        inf = gp.GRB.INFINITY
        m = gp.Model(env=self.env)
        self._params(m)
        vtype = np.where(self.binary, gp.GRB.BINARY, gp.GRB.CONTINUOUS)
        lb, ub = self.bounds(k, inf)
        x = m.addMVar(self.S.n, lb=lb, ub=ub, vtype=vtype)
        m.setObjective(x @ (0.5 * self.H) @ x + self.F[k] @ x)
        A = self.S.A
        lo, hi, eq = self.sides(k)
        cons = [
            m.addMConstr(A[self.lo_rows], x, ">", _finite(lo, inf)),
            m.addMConstr(A[self.hi_rows], x, "<", _finite(hi, inf)),
            m.addMConstr(A[self.eq_rows], x, "=", eq),
        ]
        return m, x, cons

    def solve(self, k: int) -> Outcome:
        """Solve instance ``k`` on the persistent model.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        Outcome
            The point, the times, the nodes and the status.
        """
        gp = self.gp
        inf = gp.GRB.INFINITY
        m, x = self.model, self.x
        x.Obj = self.F[k]
        x.LB, x.UB = self.bounds(k, inf)
        lo, hi, eq = self.sides(k)
        self.cons[0].RHS = _finite(lo, inf)
        self.cons[1].RHS = _finite(hi, inf)
        self.cons[2].RHS = eq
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
        """Wall time of building a fresh model of instance ``k`` and solving it.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        float
            Seconds.
        """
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
    """CPLEX on one persistent model, updated per instance.

    Parameters
    ----------
    S : Instances
        The instances.
    H : ndarray, optional
        A Hessian in place of the instances' (the unregularised one, :meth:`Instances.unregularised`).
    f : ndarray, optional
        Linear terms in place of the instances'.

    Raises
    ------
    Skip
        If cplex is not installed or CPLEX refuses (licence, size).

    Examples
    --------
    Needs the cplex package (not installed on every machine: the bench then reports it as skipped):

    >>> CplexBackend.name
    'cplex'
    """

    name = "cplex"
    timing = (
        "solve-only: Cplex.solve() on a model built once, updated per step (linear term, bounds, "
        "right-hand sides; CPLEX's advanced start)"
    )

    def __init__(self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None) -> None:
        super().__init__(S, H, f)
        self.cplex = cplex = _require("cplex")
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
        lb, ub = self.bounds(k, big)
        c.variables.add(obj=self.F[k].tolist(), lb=lb.tolist(), ub=ub.tolist(), types=types)
        H = self.H
        quad = []
        for j in range(n):
            nz = np.flatnonzero(H[:, j])
            quad.append(cplex.SparsePair(ind=nz.tolist(), val=H[nz, j].tolist()))
        c.objective.set_quadratic(quad)
        lin, senses = [], []
        for rows, sense in ((self.lo_rows, "G"), (self.hi_rows, "L"), (self.eq_rows, "E")):
            for r in rows:
                nz = np.flatnonzero(S.A[r])
                lin.append(cplex.SparsePair(ind=nz.tolist(), val=S.A[r, nz].tolist()))
                senses.append(sense)
        rhs = self._rhs(k)
        c.linear_constraints.add(lin_expr=lin, senses="".join(senses), rhs=rhs)
        return c, list(range(len(rhs)))

    def _rhs(self, k: int) -> list[float]:
        """The rows' right-hand sides, in the order :meth:`_build` adds the rows."""
        return _finite(np.concatenate(self.sides(k)), self.cplex.infinity).tolist()

    def solve(self, k: int) -> Outcome:
        """Solve instance ``k`` on the persistent model.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        Outcome
            The point, the times, the nodes and the status.
        """
        c = self.c
        idx = list(range(self.S.n))
        lb, ub = self.bounds(k, self.cplex.infinity)
        c.objective.set_linear(list(zip(idx, self.F[k].tolist(), strict=True)))
        c.variables.set_lower_bounds(list(zip(idx, lb.tolist(), strict=True)))
        c.variables.set_upper_bounds(list(zip(idx, ub.tolist(), strict=True)))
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
        """Wall time of building a fresh model of instance ``k`` and solving it.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        float
            Seconds.
        """
        t0 = time.perf_counter()
        c, _ = self._build(k)
        c.solve()
        wall = time.perf_counter() - t0
        c.end()
        return wall

    def close(self) -> None:
        self.c.end()


class ScipBackend(Backend):
    """SCIP with a model built per instance (the build timed apart).

    Parameters
    ----------
    S : Instances
        The instances.
    H : ndarray, optional
        A Hessian in place of the instances' (the unregularised one, :meth:`Instances.unregularised`).
    f : ndarray, optional
        Linear terms in place of the instances'.
    time_limit : float, default 60.0
        SCIP's time limit per instance (seconds).

    Raises
    ------
    Skip
        If pyscipopt is not installed.

    Examples
    --------
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> S = collect(load_scenario(CASE), 1, ("u2",), 10, None, 1)
    >>> out = ScipBackend(S, time_limit=5.0).solve(3)
    >>> out.status, bool(abs(S.objective_of(3, S.clip(3, out.z)) - S.objective[3]) < 1e-6)
    ('optimal', True)
    """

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
        self.scip = _require("pyscipopt")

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
        """Solve instance ``k`` on the persistent model.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        Outcome
            The point, the times, the nodes and the status.
        """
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
    """cvxpy with parameters (compiled once), on the fastest MIQP solver it has.

    Parameters
    ----------
    S : Instances
        The instances.
    H : ndarray, optional
        A Hessian in place of the instances' (the unregularised one, :meth:`Instances.unregularised`).
    f : ndarray, optional
        Linear terms in place of the instances'.

    Raises
    ------
    Skip
        If cvxpy or an MIQP-capable solver for it is not installed.

    Examples
    --------
    Needs cvxpy and one of Gurobi, CPLEX or SCIP for it (not installed on every machine: the
    bench then reports it as skipped):

    >>> CvxpyBackend.name
    'cvxpy'
    """

    name = "cvxpy"
    timing = (
        "Problem.solve() with cp.Parameter data (compiled once), the whole call: parameter "
        "canonicalisation, solver, unpacking"
    )

    #: MIQP-capable cvxpy back ends, fastest first.
    PREFERRED = ("GUROBI", "CPLEX", "SCIP")

    def __init__(self, S: Instances, H: FloatArray | None = None, f: FloatArray | None = None) -> None:
        super().__init__(S, H, f)
        self.cp = cp = _require("cvxpy")
        installed = set(cp.installed_solvers())
        choice = next((s for s in self.PREFERRED if s in installed), None)
        if choice is None:
            raise Skip(f"no MIQP-capable cvxpy solver installed (have {sorted(installed)})")
        self.solver = choice
        options: dict[str, dict[str, Any]] = {
            "GUROBI": {"Threads": 1, **GUROBI_TIGHT},
            "CPLEX": {"cplex_params": {"threads": 1, "mip.tolerances.mipgap": TOL}},
            "SCIP": {"scip_params": {"limits/gap": 0.0, "numerics/feastol": TOL}},
        }
        self.kwargs = options[choice]
        if choice == "GUROBI":  # an environment of its own, started quietly (no licence banner)
            gp = _require("gurobipy")
            try:
                self.kwargs = {**self.kwargs, "env": _quiet_env(gp)}
            except gp.GurobiError as exc:
                raise Skip(f"cvxpy's Gurobi: {exc}") from None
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
        P = self.params
        self.fp.value = self.F[k]
        lb, ub = self.bounds(k, BIG)
        P["lb"].value, P["ub"].value = lb[self.lb_idx], ub[self.ub_idx]
        lo, hi, eq = self.sides(k)
        P["lo"].value, P["hi"].value, P["eq"].value = _finite(lo, BIG), _finite(hi, BIG), eq

    def solve(self, k: int) -> Outcome:
        """Solve instance ``k`` on the persistent model.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        Outcome
            The point, the times, the nodes and the status.
        """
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
    """Every binary pattern, each QP solved by DAQP (pure numpy and DAQP: runs everywhere).

    Parameters
    ----------
    S : Instances
        The instances.
    max_patterns : int
        The largest number of patterns it takes on.

    Raises
    ------
    Skip
        If the instances have more than ``max_patterns`` patterns.

    Examples
    --------
    >>> from backlash_mpc.bench.instances import CASE, collect
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> S = collect(load_scenario(CASE), 1, ("u2",), 10, None, 1)
    >>> out = EnumerationBackend(S, 16).solve(3)
    >>> out.nodes, bool(np.isclose(S.objective_of(3, out.z), S.objective[3]))
    (4.0, True)
    """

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

        self.daqp = daqp
        kind = S.kind.copy()
        kind[S.binaries] = EQUALITY  # fixed per pattern
        self.sense = np.array([DAQP_SENSE[int(q)] for q in kind], dtype=np.int32)
        self.patterns = ((np.arange(2**nb)[:, None] >> np.arange(nb)) & 1).astype(float)

    def solve(self, k: int) -> Outcome:
        """Solve instance ``k`` on the persistent model.

        Parameters
        ----------
        k : int
            The instance.

        Returns
        -------
        Outcome
            The point, the times, the nodes and the status.
        """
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


__all__ = [
    "Backend",
    "CplexBackend",
    "CvxpyBackend",
    "EnumerationBackend",
    "GurobiBackend",
    "Outcome",
    "ScipBackend",
    "Skip",
]
