"""Exhaustive-enumeration reference for the MIQP MPC (``docs/design.md``, the standard MPC and the MIQP).

Shares nothing with DAQP or with ``backlash_mpc.control.miqp``: the problem is rebuilt here from
its definition, using only what a controller exposes about itself.

* The cost ``J(z) = ½ zᵀ H z + gᵀ z + c`` over the moves is recovered exactly from
  :meth:`MPC.cost` (plain simulation of the internal model) by polarisation: ``J`` is a
  quadratic, so ``c = J(0)``, ``g_i = (J(e_i) − J(−e_i)) / 2``, ``H_ii = J(e_i) + J(−e_i) − 2c``
  and ``H_ij = J(e_i + e_j) − J(e_i) − J(e_j) + c``. The soft-limit penalty
  ``ρ₁ 1ᵀε + ρ₂ ‖ε‖²`` is added here, one slack per output with a finite soft limit.
* The predicted outputs ``ŷ = ŷ₀ + G z`` come from :meth:`MPC.predict` the same way (they
  are affine in the moves).
* The constraints are re-derived from docs/design.md, not read from the package's
  ``QPProblem``: move limits ``|Δu| ≤ Δu_max``, input limits ``u_min ≤ u(k+i) ≤ u_max`` for
  every ``i < M``, soft output limits ``y_min − ε ≤ ŷ ≤ y_max + ε`` with ``ε ≥ 0`` on the
  predictions some move can change (those inside the dead time are left out), and for
  each backlash input (``d̂ > 0``) and each move one of three *move patterns*:

  ``0``  hold, ``Δu = 0``;   ``+1``  ``Δu ≥ d̂``;   ``−1``  ``Δu ≤ −d̂``.

  The command sent at move ``i`` is ``c(k+i) = u(k+i) + d̂ s(k+i)`` where ``s`` is the sign of
  the last nonzero move up to ``i``. Before the plan's first nonzero move a zero move holds
  the command exactly, ``c(k+i) = c(k−1)`` — the last command actually sent, which is the
  current direction's ``u + d̂ s`` (or ``u`` itself when no direction is engaged yet); so no
  new limit applies there unless the last command was already out of range, in which case
  the pattern is infeasible. A zero move after a nonzero one repeats the previous command,
  which the limit has already been checked on; the row is kept, it is redundant.
  ``c_min ≤ c(k+i) ≤ c_max`` on every move.

Every pattern gives a convex QP in ``[Δu; ε]`` (the held moves eliminated), solved with
``quadprog``. Feasibility is settled independently of the QP solver: apart from the soft
output rows (always satisfiable through the slacks) the constraints are separable per
input, so a pattern is feasible exactly when every input's own small LP (its moves only) is
feasible. That LP is a chain of boxes on partial sums, decided exactly by interval
propagation (:func:`input_feasible`, cross-checked against ``scipy.optimize.linprog`` by
:func:`input_feasible_point` in the tests). If ``quadprog`` refuses a pattern that is
feasible (degenerate bounds, e.g. a dead band and a command limit both at exactly ``d̂``),
it is retried with the constraints relaxed by 1e-11 and 1e-9 (accepted only if the exact
ones hold to 1e-7), then re-solved with SciPy's SLSQP from linprog's feasible point
(counted in ``n_fallback``); a failure there raises rather than return a wrong optimum.

``relax > 0`` (see :func:`enumerate_miqp`) loosens every hard limit and the dead band, to
bracket what a solver with that primal tolerance may legitimately return.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import quadprog
from scipy.optimize import linprog, minimize

FEAS_TOL = 1e-9  # tolerance of constant-row checks and of the LP feasibility verdicts


@dataclass
class ProblemData:
    """Everything the reference needs about one step of a controller, read off its
    public attributes before the step is taken."""

    M: int
    P: int
    m: int
    p: int
    d: np.ndarray  # (m,) backlash estimate, 0 = no backlash
    u_prev: np.ndarray  # (m,) intended positions u(k−1)
    c_prev: np.ndarray  # (m,) last command c(k−1)
    s0: np.ndarray  # (m,) current direction: +1, −1, 0 (none engaged / no backlash)
    input_min: np.ndarray
    input_max: np.ndarray
    move_max: np.ndarray
    command_min: np.ndarray
    command_max: np.ndarray
    output_min: np.ndarray
    output_max: np.ndarray
    rho1: float
    rho2: float
    Hz: np.ndarray  # (nz, nz) Hessian of J over the moves
    gz: np.ndarray  # (nz,)
    const: float
    y0: np.ndarray  # (P, p) predicted outputs with no move
    G: np.ndarray  # (P, p, nz) output response to the moves
    soft: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # outputs with a slack

    @property
    def nz(self) -> int:
        return self.M * self.m

    @property
    def ns(self) -> int:
        return len(self.soft)

    @property
    def backlash_inputs(self) -> np.ndarray:
        return np.flatnonzero(self.d > 0)

    def influenced(self, o: int) -> np.ndarray:
        """Prediction steps of output ``o`` that some move changes (outside the dead time):
        the soft limits apply there only — a prediction no move can change would only fix
        the slack and let the rest of the horizon sit above the limit."""
        scale = max(1.0, float(np.max(np.abs(self.G), initial=0.0)))
        return np.flatnonzero(np.any(np.abs(self.G[:, o, :]) > 1e-12 * scale, axis=1))

    def cost(self, z: np.ndarray, eps: np.ndarray) -> float:
        """``J`` of moves ``z`` (move-major) and slacks ``eps``, from the recovered quadratic."""
        return float(
            0.5 * z @ self.Hz @ z
            + self.gz @ z
            + self.const
            + self.rho1 * np.sum(eps)
            + self.rho2 * float(eps @ eps)
        )


def probe_quadratic(
    J: Callable[[np.ndarray], float],
    predict: Callable[..., Any],
    shape: tuple[int, int, int, int],
    y: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The plan's cost as ``const + gzᵀz + ½zᵀHz z``, the free response ``y0`` and the outputs'
    response ``G`` (P × p × Mm) to each move, read off the plain-simulation cost ``J`` and
    ``predict`` by probing unit moves (exact for a quadratic cost and a linear model);
    ``shape = (M, m, P, p)``."""
    M, m, P, p = shape
    nz = M * m
    const = J(np.zeros(nz))
    E = np.eye(nz)
    Jp = np.array([J(E[i]) for i in range(nz)])
    Jm = np.array([J(-E[i]) for i in range(nz)])
    gz = (Jp - Jm) / 2
    Hz = np.zeros((nz, nz))
    for i in range(nz):
        Hz[i, i] = Jp[i] + Jm[i] - 2 * const
        for j in range(i):
            Hz[i, j] = Hz[j, i] = J(E[i] + E[j]) - Jp[i] - Jp[j] + const
    y0, _ = predict(np.zeros((M, m)), y)
    G = np.zeros((P, p, nz))
    for i in range(nz):
        yi, _ = predict(E[i].reshape(M, m), y)
        G[:, :, i] = yi - y0
    return const, gz, Hz, y0, G


def problem_data(mpc: Any, y: np.ndarray, r: np.ndarray) -> ProblemData:
    """Rebuild the step's problem from ``mpc.cost``/``mpc.predict`` and the limits."""
    M, m, p, P = mpc.M, mpc.n_inputs, mpc.n_outputs, mpc.P
    d = np.asarray(getattr(mpc, "backlash_estimate", np.zeros(m)), dtype=float).copy()
    bl = np.flatnonzero(d > 0)
    s0 = np.zeros(m)
    if len(bl):
        direction = np.asarray(mpc.direction, dtype=float)
        s0[bl] = np.where(direction == 1.0, 1.0, np.where(direction == 0.0, -1.0, 0.0))

    const, gz, Hz, y0, G = probe_quadratic(
        lambda z: float(mpc.cost(z.reshape(M, m), y, r)), mpc.predict, (M, m, P, p), y
    )
    omin = np.asarray(mpc.output_min, dtype=float).copy()
    omax = np.asarray(mpc.output_max, dtype=float).copy()
    soft = np.flatnonzero(np.isfinite(omin) | np.isfinite(omax))
    return ProblemData(
        M=M,
        P=P,
        m=m,
        p=p,
        d=d,
        u_prev=np.asarray(mpc.last_intended, dtype=float).copy(),
        c_prev=np.asarray(mpc.last_command, dtype=float).copy(),
        s0=s0,
        input_min=np.asarray(mpc.input_min, dtype=float).copy(),
        input_max=np.asarray(mpc.input_max, dtype=float).copy(),
        move_max=np.asarray(mpc.move_max, dtype=float).copy(),
        command_min=np.asarray(mpc.command_min, dtype=float).copy(),
        command_max=np.asarray(mpc.command_max, dtype=float).copy(),
        output_min=omin,
        output_max=omax,
        rho1=float(mpc.rho1),
        rho2=float(mpc.rho2),
        Hz=Hz,
        gz=gz,
        const=const,
        y0=y0,
        G=G,
        soft=soft,
    )


# --- constraints of one input ----------------------------------------------------------


def input_rows(
    data: ProblemData, j: int, pattern: tuple[int, ...] | None, relax: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Constraints on input ``j``'s own moves ``(Δu_j(k), …, Δu_j(k+M−1))``.

    ``pattern`` is the tuple of move signs (``None`` for an input without backlash, whose
    moves are free). Returns ``(lb, ub, A, lo, hi)`` — box bounds and rows
    ``lo ≤ A x ≤ hi`` over the ``M`` moves — or ``None`` when a constant row (a held
    command out of range) already makes the pattern infeasible. ``relax > 0`` loosens every
    limit and the dead band by that much (a zero move stays exactly zero).
    """
    M = data.M
    mm = data.move_max[j] + relax
    lb = np.full(M, -mm)
    ub = np.full(M, mm)
    if pattern is not None:
        dj = data.d[j] - relax
        for i, sgn in enumerate(pattern):
            if sgn == 0:
                lb[i] = ub[i] = 0.0
            elif sgn > 0:
                lb[i] = max(lb[i], dj)
            else:
                ub[i] = min(ub[i], -dj)
    cum = np.tril(np.ones((M, M)))  # u(k+i) − u(k−1) = Σ_{l ≤ i} Δu(k+l)
    rows = [cum]
    lo = [np.full(M, data.input_min[j] - data.u_prev[j] - relax)]
    hi = [np.full(M, data.input_max[j] - data.u_prev[j] + relax)]
    if pattern is not None:
        last = 0
        for i, sgn in enumerate(pattern):
            if sgn != 0:
                last = sgn
            if last == 0:
                # the held command, unchanged: a constant row
                c = data.c_prev[j]
                tol = max(FEAS_TOL, relax)
                if not (data.command_min[j] - tol <= c <= data.command_max[j] + tol):
                    return None
                continue
            off = data.u_prev[j] + data.d[j] * last
            rows.append(cum[i : i + 1])
            lo.append(np.array([data.command_min[j] - off - relax]))
            hi.append(np.array([data.command_max[j] - off + relax]))
    return lb, ub, np.vstack(rows), np.concatenate(lo), np.concatenate(hi)


def input_feasible(data: ProblemData, j: int, pattern: tuple[int, ...] | None, relax: float = 0.0) -> bool:
    """Exact feasibility of input ``j``'s constraints under ``pattern``.

    The constraints of one input form a chain: a box on each move and a box on each partial
    sum ``S_i = Σ_{l ≤ i} Δu_l``, so the reachable set of ``S_i`` is an interval,
    ``R_i = (R_{i−1} + [lb_i, ub_i]) ∩ [lo_i, hi_i]`` with ``R_{−1} = {0}``; the pattern is
    feasible iff no ``R_i`` is empty. (Cross-checked against :func:`input_feasible_point`.)
    """
    rows = input_rows(data, j, pattern, relax)
    if rows is None:
        return False
    lb, ub, A, lo, hi = rows
    M = data.M
    slo = np.full(M, -np.inf)
    shi = np.full(M, np.inf)
    for r in range(A.shape[0]):  # every row is a partial sum: ones on 0..i
        i = int(np.flatnonzero(A[r])[-1])
        slo[i] = max(slo[i], lo[r])
        shi[i] = min(shi[i], hi[r])
    a = b = 0.0
    for i in range(M):
        a, b = max(a + lb[i], slo[i]), min(b + ub[i], shi[i])
        if a > b + FEAS_TOL:
            return False
    return True


def input_feasible_point(
    data: ProblemData, j: int, pattern: tuple[int, ...] | None, relax: float = 0.0
) -> np.ndarray | None:
    """A feasible point of input ``j``'s constraints under ``pattern`` (an LP with
    ``scipy.optimize.linprog``), or None when the LP is infeasible."""
    rows = input_rows(data, j, pattern, relax)
    if rows is None:
        return None
    lb, ub, A, lo, hi = rows
    if np.any(lb > ub + FEAS_TOL):
        return None
    ub = np.maximum(ub, lb)
    fin_hi = np.isfinite(hi)
    fin_lo = np.isfinite(lo)
    # relax by the same hair as the interval test so that both give the same verdicts
    A_ub = np.vstack([A[fin_hi], -A[fin_lo]])
    b_ub = np.concatenate([hi[fin_hi], -lo[fin_lo]]) + FEAS_TOL / 2
    bounds = [
        (None if not np.isfinite(a) else a - FEAS_TOL / 4, None if not np.isfinite(b) else b + FEAS_TOL / 4)
        for a, b in zip(lb, ub, strict=True)
    ]
    res = linprog(np.zeros(data.M), A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0:
        return None
    return np.asarray(res.x, dtype=float)


# --- the enumeration ---------------------------------------------------------------------


@dataclass
class ReferenceResult:
    """Best plan over all move patterns (``objective`` is ``inf`` when none is feasible)."""

    objective: float
    moves: np.ndarray | None  # (M, m)
    slack: np.ndarray | None
    pattern: dict[int, tuple[int, ...]] | None  # backlash input -> move signs
    n_patterns: int
    n_feasible: int
    n_fallback: int
    command_binds: bool = False  # a compensated command limit is active at the optimum

    @property
    def feasible(self) -> bool:
        return np.isfinite(self.objective)


def _full_constraints(data: ProblemData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Soft output rows over x = [z; ε]: ``lo ≤ A x ≤ hi``."""
    nz, ns = data.nz, data.ns
    rows, lo, hi = [], [], []
    for k, o in enumerate(data.soft):
        t = data.influenced(o)
        Go = data.G[t, o, :]
        nt = len(t)
        if np.isfinite(data.output_max[o]):  # ŷ − ε ≤ y_max
            A = np.zeros((nt, nz + ns))
            A[:, :nz] = Go
            A[:, nz + k] = -1.0
            rows.append(A)
            lo.append(np.full(nt, -np.inf))
            hi.append(data.output_max[o] - data.y0[t, o])
        if np.isfinite(data.output_min[o]):  # ŷ + ε ≥ y_min
            A = np.zeros((nt, nz + ns))
            A[:, :nz] = Go
            A[:, nz + k] = 1.0
            rows.append(A)
            lo.append(data.output_min[o] - data.y0[t, o])
            hi.append(np.full(nt, np.inf))
    if not rows:
        return np.zeros((0, nz + ns)), np.zeros(0), np.zeros(0)
    return np.vstack(rows), np.concatenate(lo), np.concatenate(hi)


def _embed(data: ProblemData, j: int, rows: tuple) -> tuple:
    """Input ``j``'s constraints lifted to x = [z; ε]."""
    lb, ub, A, lo, hi = rows
    nv = data.nz + data.ns
    cols = np.arange(data.M) * data.m + j
    Af = np.zeros((A.shape[0], nv))
    Af[:, cols] = A
    return cols, lb, ub, Af, lo, hi


def _solve_pattern(
    data: ProblemData,
    lb: np.ndarray,
    ub: np.ndarray,
    A: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    feasible_point: Callable[[], np.ndarray],
) -> tuple[np.ndarray, bool]:
    """Minimise the cost over x = [z; ε] with box ``lb ≤ x ≤ ub`` and rows ``lo ≤ Ax ≤ hi``;
    variables with ``lb == ub`` are eliminated. Returns (x, used_fallback)."""
    nz, ns = data.nz, data.ns
    nv = nz + ns
    H = np.zeros((nv, nv))
    H[:nz, :nz] = data.Hz
    H[nz:, nz:] = 2 * data.rho2 * np.eye(ns)
    g = np.concatenate([data.gz, np.full(ns, data.rho1)])
    fixed = lb == ub
    free = np.flatnonzero(~fixed)
    x = np.where(fixed, lb, 0.0)
    if free.size == 0:
        return x, False
    x0 = x.copy()
    x0[free] = 0.0
    Hf = H[np.ix_(free, free)]
    gf = g[free] + H[np.ix_(free, np.flatnonzero(fixed))] @ x[fixed]
    Af = A[:, free]
    shift = A[:, fixed] @ x[fixed]
    # quadprog: min ½xᵀGx − aᵀx s.t. Cᵀx ≥ b
    C_cols, b = [], []
    n = free.size
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        if np.isfinite(lb[free[i]]):
            C_cols.append(e)
            b.append(lb[free[i]])
        if np.isfinite(ub[free[i]]):
            C_cols.append(-e)
            b.append(-ub[free[i]])
    for r in range(Af.shape[0]):
        if np.isfinite(lo[r]):
            C_cols.append(Af[r])
            b.append(lo[r] - shift[r])
        if np.isfinite(hi[r]):
            C_cols.append(-Af[r])
            b.append(shift[r] - hi[r])
    Cmat = np.array(C_cols).T if C_cols else np.zeros((n, 0))
    bvec = np.array(b, dtype=float)
    Hs = (Hf + Hf.T) / 2
    scale = np.maximum(1.0, np.abs(bvec))
    # Degenerate patterns are common (e.g. a bound of exactly d̂ from both the dead band and
    # a command limit); rounding can make them look empty to quadprog, so relax every
    # constraint by a hair first and accept the point only if it meets the exact ones.
    for relax in (1e-11, 1e-9):
        try:
            sol = quadprog.solve_qp(Hs, -gf, Cmat, bvec - relax * scale, 0)[0]
        except ValueError:
            continue
        if np.max(bvec - Cmat.T @ sol, initial=0.0) <= 1e-7:
            x[free] = sol
            return x, False
    # fallback: SLSQP from a feasible point found by linprog
    x_feas = feasible_point()
    cons = [{"type": "ineq", "fun": lambda v: Cmat.T @ v - bvec, "jac": lambda v: Cmat.T}] if C_cols else []
    res = minimize(
        lambda v: 0.5 * v @ Hs @ v + gf @ v,
        x_feas[free],
        jac=lambda v: Hs @ v + gf,
        constraints=cons,
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    # status 8 ("positive directional derivative in line search") is SLSQP stalling at
    # round-off level, at the optimum in practice; the point is kept only if feasible
    if res.status not in (0, 8) or np.max(bvec - Cmat.T @ res.x, initial=0.0) > 1e-7:
        raise RuntimeError(f"reference QP failed on a feasible pattern: {res.message}")
    x[free] = res.x
    return x, True


def enumerate_miqp(data: ProblemData, relax: float = 0.0) -> ReferenceResult:
    """Best plan over every move pattern of the backlash inputs.

    ``relax > 0`` solves the problem with every hard limit and the dead band loosened by
    ``relax``: a lower bound that brackets what a solver with primal tolerance ``relax`` may
    return where a pattern's feasibility flips within that tolerance.
    """
    M, m, nz, ns = data.M, data.m, data.nz, data.ns
    bl = [int(j) for j in data.backlash_inputs]
    nonbl = [j for j in range(m) if j not in bl]
    per_input = list(itertools.product((0, 1, -1), repeat=M))
    # feasibility, input by input (the soft rows are always satisfiable through ε)
    feas: dict[tuple[int, tuple[int, ...] | None], bool] = {}
    for j in nonbl:
        feas[(j, None)] = input_feasible(data, j, None, relax)
    for j in bl:
        for pat in per_input:
            feas[(j, pat)] = input_feasible(data, j, pat, relax)
    A_soft, lo_soft, hi_soft = _full_constraints(data)
    n_patterns = len(per_input) ** len(bl)
    best = ReferenceResult(np.inf, None, None, None, n_patterns, 0, 0)
    if not all(feas[(j, None)] for j in nonbl):
        return best
    base_parts = {j: _embed(data, j, input_rows(data, j, None, relax)) for j in nonbl}
    n_feasible = 0
    n_fallback = 0
    nv = nz + ns
    for combo in itertools.product(per_input, repeat=len(bl)):
        pattern = dict(zip(bl, combo, strict=True))
        if not all(feas[(j, pat)] for j, pat in pattern.items()):
            continue
        n_feasible += 1
        lb = np.full(nv, -np.inf)
        ub = np.full(nv, np.inf)
        lb[nz:] = 0.0
        As, los, his = [A_soft], [lo_soft], [hi_soft]
        parts = dict(base_parts)
        for j, pat in pattern.items():
            parts[j] = _embed(data, j, input_rows(data, j, pat, relax))
        for cols, lbj, ubj, Aj, loj, hij in parts.values():
            lb[cols], ub[cols] = lbj, np.maximum(ubj, lbj)
            As.append(Aj)
            los.append(loj)
            his.append(hij)
        A = np.vstack(As)
        lo = np.concatenate(los)
        hi = np.concatenate(his)

        def feasible_point(pattern: dict[int, tuple[int, ...]] = pattern, parts: dict = parts) -> np.ndarray:
            x_feas = np.zeros(nv)
            for j, part in parts.items():
                pt = input_feasible_point(data, j, pattern.get(j), relax)
                if pt is None:
                    raise RuntimeError(f"interval test and LP disagree on input {j}, {pattern.get(j)}")
                x_feas[part[0]] = pt
            z = x_feas[:nz]
            for k, o in enumerate(data.soft):  # a slack large enough for the soft rows
                t = data.influenced(o)
                yhat = data.y0[t, o] + data.G[t, o, :] @ z
                over = np.max(yhat - data.output_max[o], initial=0.0)
                need = max(0.0, over, np.max(data.output_min[o] - yhat, initial=0.0))
                x_feas[nz + k] = need + 1.0
            return x_feas

        x, fb = _solve_pattern(data, lb, ub, A, lo, hi, feasible_point)
        n_fallback += fb
        J = data.cost(x[:nz], x[nz:])
        if J < best.objective:
            best = ReferenceResult(
                J,
                x[:nz].reshape(M, m).copy(),
                x[nz:].copy(),
                pattern,
                n_patterns,
                0,
                0,
                command_binds=_command_binds(data, x[:nz].reshape(M, m), pattern),
            )
    best.n_feasible = n_feasible
    best.n_fallback = n_fallback
    return best


def _command_binds(data: ProblemData, moves: np.ndarray, pattern: dict[int, tuple[int, ...]]) -> bool:
    """True when a compensated command of the plan sits on a command limit (and the
    uncompensated one, u, does not — i.e. the offset d̂ is what binds)."""
    for j, pat in pattern.items():
        u = data.u_prev[j] + np.cumsum(moves[:, j])
        last = 0
        for i, sgn in enumerate(pat):
            if sgn != 0:
                last = sgn
            if last == 0:
                continue
            c = u[i] + data.d[j] * last
            tol = 1e-7
            if last > 0 and abs(c - data.command_max[j]) < tol and u[i] < data.input_max[j] - tol:
                return True
            if last < 0 and abs(c - data.command_min[j]) < tol and u[i] > data.input_min[j] + tol:
                return True
    return False


# --- checking a plan -------------------------------------------------------------------------


def plan_violations(
    data: ProblemData, moves: np.ndarray, tol: float = 1e-6, deadband_tol: float = 1e-7
) -> list[str]:
    """Every hard constraint of the problem definition that ``moves`` (M, m) breaks: move,
    input and compensated command limits by more than ``tol``; the dead band on every
    backlash move — the applied one (``i = 0``) to ``deadband_tol`` (a zero move is exactly
    zero, otherwise ``|Δu| ≥ d̂ − deadband_tol``), the planned later ones to ``tol`` (a
    solver's primal tolerance applies to them: ``|Δu| ≤ tol`` counts as zero). Soft output
    limits are not hard and are not checked."""
    out: list[str] = []
    mv = np.asarray(moves, dtype=float)
    for j in range(data.m):
        u = data.u_prev[j] + np.cumsum(mv[:, j])
        last = 0
        for i in range(data.M):
            du = mv[i, j]
            if abs(du) > data.move_max[j] + tol:
                out.append(f"move limit: |Δu[{i},{j}]| = {abs(du):.9g} > {data.move_max[j]:.9g}")
            if u[i] < data.input_min[j] - tol or u[i] > data.input_max[j] + tol:
                out.append(f"input limit: u[{i},{j}] = {u[i]:.9g}")
            if data.d[j] > 0:
                band = deadband_tol if i == 0 else tol
                zero = du == 0.0 if i == 0 else abs(du) <= band
                if zero:
                    sgn = 0
                elif abs(du) >= data.d[j] - band:
                    sgn = 1 if du > 0 else -1
                else:
                    out.append(f"dead band: Δu[{i},{j}] = {du:.9g}, d̂ = {data.d[j]:.9g}")
                    sgn = 1 if du > 0 else -1
                if sgn != 0:
                    last = sgn
                c = data.c_prev[j] if last == 0 else u[i] + data.d[j] * last
                if c < data.command_min[j] - tol or c > data.command_max[j] + tol:
                    out.append(f"command limit: c[{i},{j}] = {c:.9g}")
    return out
