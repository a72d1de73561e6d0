"""Solver adapters: one small interface between the controllers and QP/MIQP engines.

A controller describes its problem once as a :class:`QPProblem`::

    minimise   ½ zᵀ H z + fᵀ z
    subject to lower[:n] ≤ z ≤ upper[:n]                 (simple bounds)
               lower[n:] ≤ A z ≤ upper[n:]               (general rows)
               kind[i] = EQUALITY  →  lower[i] = upper[i] holds
               kind[i] = BINARY    →  the value sits at lower[i] or at upper[i]

then per step changes only ``f`` and the bounds and calls :meth:`QPSolver.solve`. A
backend is registered in :data:`SOLVERS` only when it imports, and :func:`make_solver`
says how to install a missing one. No backend's own exception reaches the caller.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .._validation import FloatArray
from ..errors import SolverError, ValidationError

INEQUALITY = 0
EQUALITY = 1
BINARY = 2

#: The mixed-integer searches :class:`SolverOptions` knows (DAQP's own first: the default)
BRANCH_AND_BOUND = ("daqp", "best-first")


class SolveStatus(enum.Enum):
    """What a solve ended with.

    Only ``OPTIMAL`` and ``FEASIBLE`` solutions are applied (:attr:`usable`); on any other
    status a controller holds its last command and says why.

    Examples
    --------
    >>> SolveStatus("infeasible"), SolveStatus.FEASIBLE.usable, SolveStatus.TIME_LIMIT.usable
    (<SolveStatus.INFEASIBLE: 'infeasible'>, True, False)
    """

    OPTIMAL = "optimal"
    FEASIBLE = "feasible"  # a feasible point, optimality not proven (time or node limit)
    INFEASIBLE = "infeasible"
    TIME_LIMIT = "time_limit"  # stopped on time with no feasible point
    FAILED = "failed"  # iteration limit, cycling, numerical trouble, solver exception

    @property
    def usable(self) -> bool:
        """True when the solution may be applied to the plant."""
        return self in (SolveStatus.OPTIMAL, SolveStatus.FEASIBLE)


#: The statuses whose solution may be applied, as a set (``status in USABLE`` is a hash
#: lookup, cheaper on the per-step path than the property).
USABLE = frozenset(s for s in SolveStatus if s.usable)


@dataclass(frozen=True)
class QPProblem:
    """A (mixed-binary) QP in the layout described in the module docstring.

    Parameters
    ----------
    H : ndarray, shape (n, n)
        The Hessian (positive definite on the continuous variables).
    f : ndarray, shape (n,)
        The linear term.
    A : ndarray, shape (r, n)
        The general rows.
    lower, upper : ndarray, shape (n + r,)
        The simple bounds, then the rows' bounds.
    kind : ndarray of int8, shape (n + r,)
        ``INEQUALITY``, ``EQUALITY`` or ``BINARY`` per bound and row.

    Examples
    --------
    >>> import numpy as np
    >>> problem = QPProblem(  # minimise z² − 2z subject to −1 ≤ z ≤ 0.5
    ...     np.array([[2.0]]), np.array([-2.0]), np.zeros((0, 1)), np.array([-1.0]), np.array([0.5]),
    ...     np.array([INEQUALITY], dtype=np.int8),
    ... )
    >>> problem.n, problem.n_binary
    (1, 0)
    """

    H: FloatArray
    f: FloatArray
    A: FloatArray
    lower: FloatArray
    upper: FloatArray
    kind: np.ndarray  # int8 per bound/row: INEQUALITY, EQUALITY or BINARY

    @property
    def n(self) -> int:
        return int(self.H.shape[0])

    @property
    def n_binary(self) -> int:
        return int(np.count_nonzero(self.kind == BINARY))


@dataclass(slots=True)
class SolveOutcome:
    """One solve: the point, its QP objective ``½zᵀHz + fᵀz`` and the status.

    ``x`` is the caller's to keep (a fresh array, not the adapter's buffer).

    Parameters
    ----------
    x : ndarray, shape (n,)
        The point (not to be applied unless ``status`` is usable).
    objective : float
        ``½zᵀHz + fᵀz`` at ``x`` (NaN without a solution).
    status : SolveStatus
        What the solve ended with.
    solve_time : float
        Seconds.
    nodes : int, default 0
        Branch-and-bound nodes (0 for a QP).
    iterations : int, default 0
        Active-set iterations.
    message : str, default ""
        The solver's account, in words.
    raw_status : int, optional
        The backend's own exit flag.

    Examples
    --------
    >>> import numpy as np
    >>> problem = QPProblem(  # minimise z² − 2z subject to −1 ≤ z ≤ 0.5
    ...     np.array([[2.0]]), np.array([-2.0]), np.zeros((0, 1)), np.array([-1.0]), np.array([0.5]),
    ...     np.array([INEQUALITY], dtype=np.int8),
    ... )
    >>> solver = make_solver("daqp")
    >>> solver.setup(problem)
    >>> outcome = solver.solve()
    >>> outcome.x.tolist(), round(outcome.objective, 6), outcome.status, outcome.message
    ([0.5], -0.75, <SolveStatus.OPTIMAL: 'optimal'>, 'optimal')
    """

    x: FloatArray
    objective: float
    status: SolveStatus
    solve_time: float
    nodes: int = 0
    iterations: int = 0
    message: str = ""
    raw_status: int | None = None


@dataclass
class SolverOptions:
    """Settings every adapter understands (each maps them to its own).

    Parameters
    ----------
    time_limit : float, optional
        Seconds per solve; default no limit. A branch and bound stopped on time applies
        its best point if it has one (status ``feasible``) and holds otherwise.
    rel_subopt : float, default 0.0
        Relative suboptimality branch and bound may accept (0: prove the optimum).
    abs_subopt : float, default 0.0
        Absolute suboptimality it may accept.
    iter_limit : int, optional
        Iteration limit of each solve; default the solver's.
    extra : dict, optional
        Solver-specific settings, passed through unchanged.
    branch_and_bound : {"daqp", "best-first"}, default "daqp"
        The mixed-integer search: DAQP's own depth-first branch and bound, or ours
        (``backlash_mpc.fast.bnb.search``: the root's relaxation rounded as a first
        incumbent, else a dive, then best first on a bound that takes the binaries'
        regularisation back, branching by pseudo-costs the controller keeps learning, each
        node a relaxation solved by DAQP, warm from its parent's working set). Ours needs
        numba and DAQP's C path; without them the adapter keeps DAQP's (its
        ``branch_and_bound`` attribute says which runs). Ours has no time limit of its own
        (``time_limit`` bounds each relaxation) and no suboptimality.

    Raises
    ------
    ValidationError
        A time limit that is not positive, a negative suboptimality, or an unknown
        ``branch_and_bound``.

    Examples
    --------
    >>> SolverOptions(time_limit=0.05).time_limit
    0.05
    """

    time_limit: float | None = None  # seconds per solve; None = no limit
    rel_subopt: float = 0.0  # relative suboptimality accepted by branch and bound
    abs_subopt: float = 0.0
    iter_limit: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    branch_and_bound: str = "daqp"

    def __post_init__(self) -> None:
        from .._validation import as_int, as_scalar

        if self.time_limit is not None:
            self.time_limit = as_scalar("time_limit", self.time_limit, minimum=0.0, strict_minimum=True)
        self.rel_subopt = as_scalar("rel_subopt", self.rel_subopt, minimum=0.0)
        self.abs_subopt = as_scalar("abs_subopt", self.abs_subopt, minimum=0.0)
        if self.iter_limit is not None:
            self.iter_limit = as_int("iter_limit", self.iter_limit, minimum=1)
        if not isinstance(self.extra, dict):
            raise ValidationError("extra", "a dict of backend settings", self.extra)
        if self.branch_and_bound not in BRANCH_AND_BOUND:
            raise ValidationError(
                "branch_and_bound", f"one of {list(BRANCH_AND_BOUND)}", self.branch_and_bound
            )


class QPSolver(Protocol):
    """What a controller needs from a QP/MIQP engine.

    An adapter of another engine implements these three methods and is registered in
    :data:`SOLVERS` under its name (``solver = NAME`` in the settings then selects it).

    Parameters
    ----------
    *args, **kwargs
        A protocol is not instantiated.

    Examples
    --------
    >>> isinstance(make_solver("daqp"), DaqpSolver), sorted(SOLVERS)
    (True, ['daqp'])
    """

    name: str

    def setup(self, problem: QPProblem) -> None:
        """Build the workspace for ``problem``.

        Parameters
        ----------
        problem : QPProblem
            The problem; later steps change only its ``f`` and bounds.
        """
        ...

    def update(
        self, f: FloatArray | None = None, lower: FloatArray | None = None, upper: FloatArray | None = None
    ) -> None:
        """Change the linear term and the bounds (an argument left out keeps its value).

        Parameters
        ----------
        f : ndarray, shape (n,), optional
        lower, upper : ndarray, shape (n + r,), optional
        """
        ...

    def solve(self) -> SolveOutcome:
        """Solve the problem as it stands; never raises the backend's own exceptions.

        Returns
        -------
        SolveOutcome
        """
        ...


# --- DAQP --------------------------------------------------------------------------------

DAQP_SENSE = {INEQUALITY: 0, EQUALITY: 5, BINARY: 16}
DAQP_STATUS = {
    5: (SolveStatus.FEASIBLE, "stopped early (time limit or cycling); best point found, not proven optimal"),
    4: (
        SolveStatus.FEASIBLE,
        "optimal but inexact (found after cycling; a constraint may be violated beyond the tolerance)",
    ),
    1: (SolveStatus.OPTIMAL, "optimal"),
    2: (SolveStatus.OPTIMAL, "optimal (a soft constraint is violated)"),
    -1: (SolveStatus.INFEASIBLE, "the problem is infeasible"),
    -2: (SolveStatus.FAILED, "the active-set iterations cycled"),
    -3: (SolveStatus.FAILED, "the problem is unbounded"),
    -4: (SolveStatus.FAILED, "iteration limit reached"),
    -5: (SolveStatus.FAILED, "the Hessian is not positive definite"),
    -6: (SolveStatus.FAILED, "overdetermined initial working set"),
    -7: (SolveStatus.TIME_LIMIT, "time limit reached"),
    -8: (SolveStatus.FAILED, "unsupported problem"),
}


def _data(problem: QPProblem) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """``H, f, A, upper, lower``: the order DAQP's C API takes them in."""
    return problem.H, problem.f, problem.A, problem.upper, problem.lower


def _update_vector(given: FloatArray, size: int) -> FloatArray:
    """An update's vector as the solver reads it in place: contiguous float64 of length ``size``
    (a copy only where it is not already)."""
    a = np.asarray(given)
    if a.shape != (size,):
        raise SolverError(f"DAQP update: a vector of length {size} expected, got shape {a.shape}")
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        a = np.ascontiguousarray(a, dtype=np.float64)
    return a


class DaqpSolver:
    """DAQP (dual active-set QP, with branch and bound for binary constraints).

    The workspace is built once in :meth:`setup`; :meth:`update` rewrites vectors only,
    and DAQP warm-starts each solve from the previous working set. Where the installed DAQP
    release is one whose C structs :mod:`._daqp_c` was checked against, the per-step calls
    go straight to DAQP's C API (same library, same answers, about 3 µs less per step);
    otherwise through ``daqp.Model``. :attr:`binding` says which.

    The arrays given to :meth:`update` are read by the solve that follows (not copied):
    do not change them in between.

    Parameters
    ----------
    options : SolverOptions, optional
        Time and iteration limits, suboptimality, DAQP's own settings (``extra``).
    binding : {"auto", "model"}, default "auto"
        ``"auto"``: DAQP's C API where checked, else ``daqp.Model``; ``"model"``: always
        ``daqp.Model``.

    Raises
    ------
    ValidationError
        An unknown ``binding``.
    ImportError
        DAQP is not installed.

    Examples
    --------
    >>> import numpy as np
    >>> problem = QPProblem(  # minimise z² − 2z subject to −1 ≤ z ≤ 0.5
    ...     np.array([[2.0]]), np.array([-2.0]), np.zeros((0, 1)), np.array([-1.0]), np.array([0.5]),
    ...     np.array([INEQUALITY], dtype=np.int8),
    ... )
    >>> solver = DaqpSolver()
    >>> solver.setup(problem)
    >>> solver.solve().x.tolist()
    [0.5]
    >>> solver.update(upper=np.array([2.0]))  # the bound no longer binds
    >>> solver.solve().x.round(9).tolist()
    [1.0]
    """

    name = "daqp"

    def __init__(self, options: SolverOptions | None = None, binding: str = "auto") -> None:
        import daqp  # noqa: F401  (fails here, not mid-run, when DAQP is missing)

        if binding not in ("auto", "model"):
            raise ValidationError("binding", "'auto' (the C path where checked) or 'model'", binding)
        self.options = options or SolverOptions()
        self._want = binding
        self._model: Any = None
        self._ws: Any = None
        self._n = 0
        self._has_binary = False
        self.binding = "none"
        self._search: Any = None  # our branch and bound's data (None: DAQP's own)
        self._s_data: list[Any] = []  # the search's f, lower and upper (numpy path)
        self.branch_and_bound = "daqp"  # the search in use (see SolverOptions)
        self.branch_and_bound_note = ""  # why not the one asked for

    def _settings(self) -> dict[str, Any]:
        import daqp

        # DAQP's presolve of mixed-integer problems runs on every update: on our MPC problems
        # it found nothing to remove (the same nodes) and cost 2-15 µs per step
        settings: dict[str, Any] = {"presolve": 0}
        if self.options.time_limit is not None:
            settings["time_limit"] = float(self.options.time_limit)
        if self.options.rel_subopt:
            settings["rel_subopt"] = float(self.options.rel_subopt)
        if self.options.abs_subopt:
            settings["abs_subopt"] = float(self.options.abs_subopt)
        if self.options.iter_limit is not None:
            settings["iter_limit"] = int(self.options.iter_limit)
        known = daqp.Model().settings
        for key, value in self.options.extra.items():
            if key not in known:
                raise ValidationError("solver_options.extra", f"DAQP settings among {sorted(known)}", key)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ValidationError(f"solver_options.extra.{key}", "a number", value)
            settings[key] = value
        return settings

    def setup(self, problem: QPProblem) -> None:
        """Build DAQP's workspace for ``problem``.

        Parameters
        ----------
        problem : QPProblem
            The problem.

        Raises
        ------
        SolverError
            DAQP refused it (e.g. a Hessian that is not positive definite), or an unknown
            or non-numeric setting in ``options.extra``.
        """
        from ..fast import daqp_c as _daqp_c

        self._n = problem.n
        self._has_binary = problem.n_binary > 0
        sense = np.array([DAQP_SENSE[int(k)] for k in problem.kind], dtype=np.intc)
        settings = self._settings()
        on, _why = _daqp_c.available()
        if on and self._want == "auto":
            try:
                ws = _daqp_c.CWorkspace(_daqp_c.library(), *_data(problem), sense, settings)
            except Exception as exc:  # noqa: BLE001 - wrap whatever the backend raises
                raise SolverError(f"DAQP setup failed: {exc}") from exc
            if ws.setup_flag < 0:
                raise SolverError(
                    f"DAQP setup failed with exit flag {ws.setup_flag} (is H positive definite?)"
                )
            self._ws, self.binding = ws, "c"
            self._setup_search(problem, sense, settings)
            return
        if self.options.branch_and_bound != "daqp" and self._has_binary:
            self.branch_and_bound_note = f"DAQP's C path is off ({_why}): DAQP's own branch and bound"
        import daqp

        self._model = daqp.Model()
        try:
            self._model.settings = settings  # before setup, which then uses them (presolve)
            flag, _ = self._model.setup(
                np.ascontiguousarray(problem.H),
                np.ascontiguousarray(problem.f),
                np.ascontiguousarray(problem.A),
                np.ascontiguousarray(problem.upper, dtype=float),
                np.ascontiguousarray(problem.lower, dtype=float),
                sense,
            )
        except Exception as exc:  # noqa: BLE001 - wrap whatever the backend raises
            raise SolverError(f"DAQP setup failed: {exc}") from exc
        if flag < 0:
            raise SolverError(f"DAQP setup failed with exit flag {flag} (is H positive definite?)")
        self.binding = "model"

    def _setup_search(self, problem: QPProblem, sense: np.ndarray, settings: dict[str, Any]) -> None:
        """Our branch and bound's relaxation and arrays, where asked for and possible."""
        self._search = None
        self.branch_and_bound = "daqp"
        if self.options.branch_and_bound == "daqp" or not self._has_binary:
            return
        from ..fast import loader

        ok, why = loader.available()
        if not ok:
            self.branch_and_bound_note = f"the compiled search is unavailable ({why}): DAQP's own"
            return
        if np.any(np.flatnonzero(problem.kind == BINARY) >= problem.n):
            self.branch_and_bound_note = "a binary on a general row: DAQP's own branch and bound"
            return
        from ..fast import daqp_c as _daqp_c
        from ..fast.search import SearchSpace

        try:
            self._search = SearchSpace(_daqp_c.library(), *_data(problem), sense, settings)
        except Exception as exc:  # noqa: BLE001 - wrap whatever the backend raises
            raise SolverError(f"DAQP setup of the relaxation failed: {exc}") from exc
        self._s_data = [self._search.ws.f, self._search.bl.copy(), self._search.bu.copy()]
        self.branch_and_bound = self.options.branch_and_bound

    @property
    def search_space(self) -> Any:
        """Our branch and bound's data (``backlash_mpc.fast.search.SearchSpace``) when
        it runs, else ``None`` (DAQP's own)."""
        return self._search

    @property
    def has_binary(self) -> bool:
        """The problem set up has binary variables (an MIQP)."""
        return self._has_binary

    @property
    def c_workspace(self) -> Any:
        """The DAQP workspace behind the C path (:class:`~backlash_mpc.fast.daqp_c.CWorkspace`),
        for a compiled caller that drives it directly; ``None`` when the C path is not in use
        or when :meth:`update` or :meth:`solve` has been replaced on this object (a wrapper
        that a compiled caller would bypass)."""
        if self.binding != "c" or {"update", "raw_solve", "solve"} & set(vars(self)):
            return None
        return self._ws

    def update(
        self, f: FloatArray | None = None, lower: FloatArray | None = None, upper: FloatArray | None = None
    ) -> None:
        """Change the linear term and the bounds (an argument left out keeps its value).

        Parameters
        ----------
        f : ndarray, shape (n,), optional
        lower, upper : ndarray, shape (n + r,), optional

        Raises
        ------
        SolverError
            DAQP refused the update (e.g. crossed bounds), or a vector of the wrong length.
        """
        ws = self._ws
        if ws is None:
            self._model.update(f=f, bupper=upper, blower=lower)
            return
        if self._search is not None:
            self._update_search(f, lower, upper)
            return
        src = ws.sources()
        if f is not src[0] or lower is not src[1] or upper is not src[2]:
            self._point(f, lower, upper)
        flag = ws.update()
        # a refused update (e.g. crossed bounds) leaves the old data in: never solve that.
        # -6 (no initial working set from the new equalities) comes after the data is in,
        # and the solve then decides (it reports the problem infeasible)
        if flag < 0 and flag != -6:
            raise SolverError(f"DAQP refused the update (exit flag {flag})")

    def _update_search(
        self, f: FloatArray | None, lower: FloatArray | None, upper: FloatArray | None
    ) -> None:
        """The data our search reads at the next solve (contiguous float64 of the right
        sizes; an argument left out keeps its value)."""
        sizes = (self._n, len(self._s_data[1]), len(self._s_data[1]))
        for i, (given, size) in enumerate(zip((f, lower, upper), sizes, strict=True)):
            if given is None:
                continue
            self._s_data[i] = _update_vector(given, size)
        lo, up = self._s_data[1], self._s_data[2]
        if np.any(lo > up + 1e-6):  # (DAQP's own update refuses crossed bounds the same way)
            raise SolverError("DAQP refused the update (exit flag -1)")

    def _point(self, f: FloatArray | None, lower: FloatArray | None, upper: FloatArray | None) -> None:
        """New arrays: read them in place if they are contiguous float64 of the right sizes,
        else through copies (an argument left out keeps what the solver had)."""
        ws = self._ws
        old = ws.sources()
        new = []
        for given, prev, size in zip((f, lower, upper), old, (ws.qp.n, ws.qp.m, ws.qp.m), strict=True):
            if given is None:
                new.append(prev)
                continue
            new.append(_update_vector(given, size))
        ws.point(*new)

    def raw_solve(self) -> tuple[FloatArray, float, int, int, int, float]:
        """DAQP's own answer: ``(x, objective, exit flag, nodes, iterations, solve time)``.

        Returns
        -------
        tuple
            ``x`` (ndarray), the objective, DAQP's exit flag, nodes, iterations and the
            solve time in seconds, as DAQP reports them.
        """
        ws = self._ws
        if self._search is not None:
            x = np.zeros(self._n)
            f, lo, up = self._s_data
            flag, fval, nodes, iterations, solve_time = self._search.run(f, lo, up, x)
            return x, fval, flag, nodes, iterations, solve_time
        if ws is not None:
            flag, fval, nodes, iterations, solve_time = ws.solve()
            return ws.x.copy(), fval, flag, nodes, iterations, solve_time
        x, fval, flag, info = self._model.solve()
        return x, fval, flag, info["nodes"], info["iterations"], info["solve_time"]

    def solve(self) -> SolveOutcome:
        """Solve; DAQP's exit flag mapped to a :class:`SolveStatus` (a non-finite point is
        ``FAILED``, an exception of DAQP's a ``FAILED`` outcome, never raised).

        Returns
        -------
        SolveOutcome
        """
        try:
            x, fval, flag, nodes, iterations, solve_time = self.raw_solve()
        except Exception as exc:  # noqa: BLE001
            return SolveOutcome(
                np.zeros(self._n), float("nan"), SolveStatus.FAILED, 0.0, message=f"DAQP raised: {exc}"
            )
        entry = DAQP_STATUS.get(flag)
        if entry is None:
            status, message = SolveStatus.FAILED, f"DAQP exit flag {flag}"
        else:
            status, message = entry
        # DAQP >= 0.11 reports an early stop *with* an integer-feasible point as exit flag 5;
        # at -7 (time limit) it has none, and x is a relaxation's point: never apply it.
        # (x·x is finite exactly when x is, short of overflow, which takes the exact test)
        if status in (SolveStatus.OPTIMAL, SolveStatus.FEASIBLE) and not (
            math.isfinite(x @ x) or np.isfinite(x).all()
        ):
            status, message = SolveStatus.FAILED, "solver returned a non-finite point"
        return SolveOutcome(
            x,
            fval if flag > 0 else math.nan,  # DAQP defines it only for a solution
            status,
            solve_time,
            nodes if self._has_binary else 0,
            iterations,
            message,
            flag,
        )


SOLVERS: dict[str, Callable[[SolverOptions | None], QPSolver]] = {}

try:  # registered only when the backend imports
    import daqp as _daqp  # noqa: F401

    SOLVERS["daqp"] = DaqpSolver
except ImportError:  # pragma: no cover
    pass

_INSTALL_HINT = {"daqp": "pip install daqp"}


def make_solver(name: str = "daqp", options: SolverOptions | None = None) -> QPSolver:
    """Create a registered solver adapter by name.

    Parameters
    ----------
    name : str, default "daqp"
        A name in :data:`SOLVERS`.
    options : SolverOptions, optional
        Passed to the adapter.

    Returns
    -------
    QPSolver

    Raises
    ------
    SolverError
        A known backend that is not installed (the message says how to install it).
    ValidationError
        An unknown name.

    Examples
    --------
    >>> make_solver("daqp").name
    'daqp'
    >>> make_solver("gurobi")
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: solver: expected one of ['daqp'], got 'gurobi'
    """
    if name not in SOLVERS:
        hint = _INSTALL_HINT.get(name)
        if hint:
            raise SolverError(f"solver {name!r} is not installed: {hint}")
        raise ValidationError("solver", f"one of {sorted(SOLVERS)}", name)
    return SOLVERS[name](options)
