"""Exhaustive-enumeration reference for the hybrid MPC (``docs/design.md``, "The exact hybrid MPC").

Shares nothing with DAQP or with ``backlash_mpc.control.hybrid``'s formulation: the problem
is rebuilt from its definition, using only what the controller exposes.

* The quadratic over the position moves ``J(z) = ½ zᵀ H z + gᵀ z + c`` is recovered from
  :meth:`MPC.cost` (plain simulation of the internal model, driven by the positions) by
  polarisation, and the predicted outputs ``ŷ = ŷ₀ + G z`` from :meth:`MPC.predict`;
  ``MPC.cost`` puts the move weight ``R`` on every position move, so with the ``"command"``
  penalty ``R_j Δv²`` is taken off again for the backlash valves and ``R_j (c_i − c_{i−1})²``
  added instead.
* Each backlash valve and move is in one of three *modes*: ``0`` held (``Δv = 0``, the
  command unchanged), ``+1`` engaged up (``Δv ≥ 0``, ``c = V + d̂``), ``−1`` engaged down
  (``Δv ≤ 0``, ``c = V − d̂``), with ``V_i = v(k−1) + Σ_{l≤i} Δv_l`` and ``c_{−1} = c(k−1)``. So
  for a mode pattern every command is affine in the moves, and the constraints are: move
  limits, position (input) limits on every ``V_i``, command limits on every command, the
  command rate limit on ``c_i − c_{i−1}`` (on a valve without backlash, on ``Δv``), soft output
  limits with one slack per output on the predictions some move changes.

Each pattern is a convex QP in ``[Δv; ε]``, solved with ``quadprog``; a pattern that
``quadprog`` calls inconsistent is checked with ``scipy.optimize.linprog`` (HiGHS) and retried
with the limits loosened by 1e-9 when the LP finds it feasible (degenerate bounds); if that
fails too, it raises rather than return a wrong optimum. ``relax > 0`` loosens every limit
(a held move stays exactly zero), to bracket what a solver with that primal tolerance may
legitimately return.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
import quadprog
from scipy.optimize import linprog

from backlash_mpc import MPC
from miqp_reference import probe_quadratic


@dataclass
class HybridData:
    M: int
    m: int
    p: int
    d: np.ndarray
    v_prev: np.ndarray
    c_prev: np.ndarray
    R: np.ndarray
    command_penalty: bool
    input_min: np.ndarray
    input_max: np.ndarray
    move_max: np.ndarray
    rate: np.ndarray
    command_min: np.ndarray
    command_max: np.ndarray
    output_min: np.ndarray
    output_max: np.ndarray
    rho1: float
    rho2: float
    Hz: np.ndarray
    gz: np.ndarray
    const: float
    y0: np.ndarray  # (P, p)
    G: np.ndarray  # (P, p, nz)

    @property
    def nz(self) -> int:
        return self.M * self.m

    @property
    def soft(self) -> np.ndarray:
        return np.flatnonzero(np.isfinite(self.output_min) | np.isfinite(self.output_max))

    @property
    def backlash_valves(self) -> np.ndarray:
        return np.flatnonzero(self.d > 0)

    def influenced(self, o: int) -> np.ndarray:
        scale = max(1.0, float(np.max(np.abs(self.G), initial=0.0)))
        return np.flatnonzero(np.any(np.abs(self.G[:, o, :]) > 1e-12 * scale, axis=1))


def hybrid_data(h: Any, y: np.ndarray, r: np.ndarray) -> HybridData:
    """Read one step's problem off a (tracked-state) hybrid controller before its step."""
    M, m, p, P = h.M, h.n_inputs, h.n_outputs, h.P
    const, gz, Hz, y0, G = probe_quadratic(
        lambda z: float(MPC.cost(h, z.reshape(M, m), y, r)), h.predict, (M, m, P, p), y
    )
    R = np.asarray(h.R, dtype=float).copy()
    return HybridData(
        M=M,
        m=m,
        p=p,
        d=np.asarray(h.backlash_estimate, dtype=float).copy(),
        v_prev=np.asarray(h.last_intended, dtype=float).copy(),
        c_prev=np.asarray(h.last_command, dtype=float).copy(),
        R=R,
        command_penalty=h.move_penalty == "command",
        input_min=np.asarray(h.input_min, dtype=float).copy(),
        input_max=np.asarray(h.input_max, dtype=float).copy(),
        move_max=np.asarray(h.settings.move_max if h.settings.move_max is not None else np.inf, dtype=float)
        * np.ones(m),
        rate=np.asarray(h.command_rate_max, dtype=float).copy(),
        command_min=np.asarray(h.command_min, dtype=float).copy(),
        command_max=np.asarray(h.command_max, dtype=float).copy(),
        output_min=np.asarray(h.output_min, dtype=float).copy(),
        output_max=np.asarray(h.output_max, dtype=float).copy(),
        rho1=float(h.rho1),
        rho2=float(h.rho2),
        Hz=Hz,
        gz=gz,
        const=const,
        y0=y0,
        G=G,
    )


@dataclass
class Reference:
    objective: float
    pattern: dict[int, tuple[int, ...]] | None
    moves: np.ndarray | None
    commands: np.ndarray | None
    n_feasible: int
    n_patterns: int


def _commands(
    data: HybridData, pattern: dict[int, tuple[int, ...]]
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per backlash valve: the commands as ``a + B x`` over ``x = [Δv (nz); ε]`` (a (M,), B (M, nx))."""
    M, m, nz = data.M, data.m, data.nz
    nx = nz + len(data.soft)
    out = {}
    for j, pat in pattern.items():
        a = np.zeros(M)
        B = np.zeros((M, nx))
        prev_a, prev_b = data.c_prev[j], np.zeros(nx)
        for i, mode in enumerate(pat):
            if mode == 0:
                a[i], B[i] = prev_a, prev_b
            else:
                a[i] = data.v_prev[j] + mode * data.d[j]
                B[i, [l_ * m + j for l_ in range(i + 1)]] = 1.0
            prev_a, prev_b = a[i], B[i].copy()
        out[j] = (a, B)
    return out


def _pattern_qp(
    data: HybridData, pattern: dict[int, tuple[int, ...]], relax: float
) -> tuple[
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    list[tuple[np.ndarray, float]],
    list[tuple[np.ndarray, float]],
]:
    """Cost ``½xᵀPx + qᵀx + c0`` and constraints (``eq``: a·x = b; ``ge``: a·x ≥ b)."""
    M, m, nz = data.M, data.m, data.nz
    soft = data.soft
    ns = len(soft)
    nx = nz + ns
    Pm = np.zeros((nx, nx))
    q = np.zeros(nx)
    Pm[:nz, :nz] = data.Hz
    q[:nz] = data.gz
    c0 = data.const
    Pm[nz:, nz:] = 2 * data.rho2 * np.eye(ns)
    q[nz:] = data.rho1
    cmds = _commands(data, pattern)
    if data.command_penalty:
        for j in pattern:
            w = data.R[j]
            for i in range(M):
                k = i * m + j
                Pm[k, k] -= 2 * w  # R Δv² was in MPC.cost
            a, B = cmds[j]
            prev_a, prev_b = data.c_prev[j], np.zeros(nx)
            for i in range(M):
                da, db = a[i] - prev_a, B[i] - prev_b  # Δc = da + db·x
                Pm += 2 * w * np.outer(db, db)
                q += 2 * w * da * db
                c0 += w * da * da
                prev_a, prev_b = a[i], B[i]
    eq: list[tuple[np.ndarray, float]] = []
    ge: list[tuple[np.ndarray, float]] = []

    def e(k: int) -> np.ndarray:
        v = np.zeros(nx)
        v[k] = 1.0
        return v

    for j in range(m):
        pat = pattern.get(j)
        mm = data.move_max[j] if pat is not None else min(data.move_max[j], data.rate[j])
        cum = np.zeros(nx)
        for i in range(M):
            k = i * m + j
            cum = cum + e(k)
            mode = None if pat is None else pat[i]
            if mode == 0:
                eq.append((e(k), 0.0))
            else:
                if np.isfinite(mm):
                    ge.append((-e(k), -mm - relax))
                    ge.append((e(k), -mm - relax))
                if mode == 1:
                    ge.append((e(k), -relax))
                elif mode == -1:
                    ge.append((-e(k), -relax))
            if np.isfinite(data.input_max[j]):
                ge.append((-cum, -(data.input_max[j] - data.v_prev[j]) - relax))
            if np.isfinite(data.input_min[j]):
                ge.append((cum.copy(), data.input_min[j] - data.v_prev[j] - relax))
    for j, (a, B) in cmds.items():
        prev_a, prev_b = data.c_prev[j], np.zeros(nx)
        for i in range(M):
            ge.append((-B[i], a[i] - data.command_max[j] - relax))
            ge.append((B[i].copy(), data.command_min[j] - a[i] - relax))
            if np.isfinite(data.rate[j]):
                da, db = a[i] - prev_a, B[i] - prev_b
                ge.append((-db, da - data.rate[j] - relax))
                ge.append((db.copy(), -da - data.rate[j] - relax))
            prev_a, prev_b = a[i], B[i]
    for ks, o in enumerate(soft):
        for t in data.influenced(o):
            g = np.zeros(nx)
            g[:nz] = data.G[t, o]
            if np.isfinite(data.output_max[o]):  # y0 + g x − ε ≤ ymax
                ge.append((-(g - e(nz + ks)), data.y0[t, o] - data.output_max[o]))
            if np.isfinite(data.output_min[o]):  # y0 + g x + ε ≥ ymin
                ge.append((g + e(nz + ks), data.output_min[o] - data.y0[t, o]))
        ge.append((e(nz + ks), 0.0))
    return Pm, q, np.array([c0]), np.zeros(0), eq, ge


def _solve(Pm: np.ndarray, q: np.ndarray, eq: list, ge: list) -> np.ndarray | None:
    nx = len(q)
    rows = [a for a, _ in eq] + [a for a, _ in ge]
    b = np.array([bb for _, bb in eq] + [bb for _, bb in ge])
    C = np.array(rows).T if rows else np.zeros((nx, 0))
    scale = max(1.0, float(np.max(np.abs(np.diag(Pm)))))
    Gm = (Pm + Pm.T) / 2 + 1e-11 * scale * np.eye(nx)
    try:
        x = quadprog.solve_qp(Gm, -q, C, b, len(eq))[0]
    except ValueError:
        return None
    return np.asarray(x)


def _lp_feasible(nx: int, eq: list, ge: list) -> bool:
    A_eq = np.array([a for a, _ in eq]) if eq else None
    b_eq = np.array([b for _, b in eq]) if eq else None
    A_ub = np.array([-a for a, _ in ge]) if ge else None
    b_ub = np.array([-b for _, b in ge]) if ge else None
    res = linprog(
        np.zeros(nx), A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=[(None, None)] * nx, method="highs"
    )
    return bool(res.status == 0)


def enumerate_hybrid(data: HybridData, relax: float = 0.0) -> Reference:
    """The best of all ``3^(backlash valves × M)`` mode patterns."""
    bl = [int(j) for j in data.backlash_valves]
    best = Reference(np.inf, None, None, None, 0, 0)
    nz = data.nz
    for combo in itertools.product(itertools.product((0, 1, -1), repeat=data.M), repeat=len(bl)):
        pattern = dict(zip(bl, combo, strict=True))
        best.n_patterns += 1
        Pm, q, c0, _, eq, ge = _pattern_qp(data, pattern, relax)
        x = _solve(Pm, q, eq, ge)
        if x is None:
            if not _lp_feasible(len(q), eq, ge):
                continue
            Pm, q, c0, _, eq, ge = _pattern_qp(data, pattern, relax + 1e-9)
            x = _solve(Pm, q, eq, ge)
            if x is None:
                raise RuntimeError(f"pattern {pattern}: feasible by linprog but quadprog fails")
        best.n_feasible += 1
        J = float(0.5 * x @ Pm @ x + q @ x + c0[0])
        if J < best.objective:
            moves = x[:nz].reshape(data.M, data.m)
            V = data.v_prev + np.cumsum(moves, axis=0)
            cmd = V.copy()
            for j, (a, B) in _commands(data, pattern).items():
                cmd[:, j] = a + B @ x
            best.objective, best.pattern, best.moves, best.commands = J, pattern, moves, cmd
    return best
