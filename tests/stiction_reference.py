"""Exhaustive-enumeration and SCIP references for the stiction hybrid MPC (``docs/design.md``,
"The exact hybrid MPC"; ``backlash_mpc.control.valve_models.stiction``).

Share nothing with DAQP or the controller's encoding: the quadratic over the position moves,
the predictions and the limits are read off the controller as ``hybrid_reference`` does
(:func:`hybrid_reference.hybrid_data`), and the valve is written from its rule (He et al.):

* each sticky valve and move is in one of three modes: ``0`` stuck (``Δv_i = 0`` and
  ``|c_i − V_{i−1}| ≤ f_s``), ``+1`` slip up (``c_i − V_{i−1} ≥ f_s + μ`` and ``c_i = V_i + f_d``),
  ``−1`` slip down (``c_i − V_{i−1} ≤ −f_s − μ`` and ``c_i = V_i − f_d``), with
  ``V_i = v(k−1) + Σ_{l≤i} Δv_l`` and ``μ`` the controller's documented margin (the rule's
  strict inequality written as a closed set);
* commands are variables of their own (a stuck valve's command is free within the band),
  bounded by the command limits and, where given, the command rate limit on
  ``c_i − c_{i−1}`` (``c_{−1} = c(k−1)``); with the ``"command"`` penalty ``R_j Δv²`` is taken
  off the sticky valves and ``R_j (c_i − c_{i−1})²`` added.

Each pattern is a convex QP in ``[Δv; ε; c]`` solved with quadprog (``hybrid_reference``'s
solve and its linprog check for a pattern quadprog calls inconsistent).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from hybrid_reference import HybridData, _lp_feasible, _solve


@dataclass
class StictionData:
    base: HybridData
    f_s: np.ndarray
    f_d: np.ndarray
    margin: np.ndarray
    held: np.ndarray  # (M, m): the moves held at zero (beyond the control horizon asked for)

    @property
    def sticky(self) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.f_s > 0)]


@dataclass
class Reference:
    objective: float
    pattern: dict[int, tuple[int, ...]] | None
    moves: np.ndarray | None
    commands: np.ndarray | None
    n_feasible: int


def stiction_data(h: Any, base: HybridData) -> StictionData:
    """The bands and margin of a stiction hybrid controller ``h`` beside its step's data."""
    f_s, f_d = h.stiction_estimates
    margin = np.asarray(h.valve_model.margin, dtype=float).copy()
    # the documented move limit of a sticky valve: at least twice its smallest slip (so that
    # an out-and-back pair reaches every position)
    base.move_max = np.where(f_s > 0, np.maximum(base.move_max, 2 * (f_s - f_d) + margin), base.move_max)
    return StictionData(base, f_s, f_d, margin, np.asarray(h.blocked_moves, dtype=bool).copy())


def _pattern_qp(data: StictionData, pattern: dict[int, tuple[int, ...]], relax: float) -> tuple[Any, ...]:
    d = data.base
    M, m, nz = d.M, d.m, d.nz
    soft = d.soft
    ns = len(soft)
    sticky = data.sticky
    nc = M * len(sticky)
    nx = nz + ns + nc
    Pm = np.zeros((nx, nx))
    q = np.zeros(nx)
    Pm[:nz, :nz] = d.Hz
    q[:nz] = d.gz
    c0 = d.const
    Pm[nz : nz + ns, nz : nz + ns] = 2 * d.rho2 * np.eye(ns)
    q[nz : nz + ns] = d.rho1

    def e(k: int) -> np.ndarray:
        v = np.zeros(nx)
        v[k] = 1.0
        return v

    def cvar(i: int, b: int) -> int:
        return nz + ns + i * len(sticky) + b

    eq: list[tuple[np.ndarray, float]] = []
    ge: list[tuple[np.ndarray, float]] = []
    for j in range(m):
        is_sticky = j in pattern
        mm = d.move_max[j] if is_sticky else min(d.move_max[j], d.rate[j])
        cum = np.zeros(nx)
        for i in range(M):
            k = i * m + j
            before = cum.copy()  # V_{i−1} − v(k−1)
            cum = cum + e(k)
            if data.held[i, j] and not (is_sticky and pattern[j][i] == 0):  # (stuck: Δv = 0 below)
                eq.append((e(k), 0.0))
            if np.isfinite(mm):
                ge.append((-e(k), -mm - relax))
                ge.append((e(k), -mm - relax))
            if np.isfinite(d.input_max[j]):
                ge.append((-cum, -(d.input_max[j] - d.v_prev[j]) - relax))
            if np.isfinite(d.input_min[j]):
                ge.append((cum.copy(), d.input_min[j] - d.v_prev[j] - relax))
            if not is_sticky:
                continue
            b = sticky.index(j)
            mode = pattern[j][i]
            fs, fd, mu = float(data.f_s[j]), float(data.f_d[j]), float(data.margin[j])
            c = e(cvar(i, b))
            gap = c - before  # g⁻ + v(k−1): c_i − V_{i−1} = gap·x − v(k−1)
            v0 = d.v_prev[j]
            if mode == 0:
                eq.append((e(k), 0.0))
                ge.append((gap, v0 - fs - relax))  # g⁻ ≥ −f_s
                ge.append((-gap, -(v0 + fs) - relax))  # g⁻ ≤ f_s
            else:
                eq.append((c - cum, v0 + mode * fd))  # c_i − V_i = ±f_d
                if mode == 1:
                    ge.append((gap, v0 + fs + mu - relax))
                else:
                    ge.append((-gap, -(v0 - fs - mu) - relax))
            ge.append((-c, -d.command_max[j] - relax))
            ge.append((c.copy(), d.command_min[j] - relax))
            prev = e(cvar(i - 1, b)) if i else np.zeros(nx)
            prev_a = 0.0 if i else d.c_prev[j]
            dc = c - prev  # Δc = dc·x − prev_a
            if np.isfinite(d.rate[j]):
                ge.append((-dc, -d.rate[j] - prev_a - relax))
                ge.append((dc.copy(), prev_a - d.rate[j] - relax))
            if d.command_penalty:
                w = d.R[j]
                Pm[k, k] -= 2 * w  # (R Δv² was in MPC.cost)
                Pm += 2 * w * np.outer(dc, dc)
                q += -2 * w * prev_a * dc
                c0 += w * prev_a * prev_a
    for ks, o in enumerate(soft):
        for t in d.influenced(o):
            g = np.zeros(nx)
            g[:nz] = d.G[t, o]
            if np.isfinite(d.output_max[o]):
                ge.append((-(g - e(nz + ks)), d.y0[t, o] - d.output_max[o]))
            if np.isfinite(d.output_min[o]):
                ge.append((g + e(nz + ks), d.output_min[o] - d.y0[t, o]))
        ge.append((e(nz + ks), 0.0))
    return Pm, q, c0, eq, ge


def enumerate_stiction(data: StictionData, relax: float = 0.0) -> Reference:
    """The best of all ``3^(sticky valves × M)`` mode patterns."""
    st = data.sticky
    d = data.base
    best = Reference(np.inf, None, None, None, 0)
    for combo in itertools.product(itertools.product((0, 1, -1), repeat=d.M), repeat=len(st)):
        pattern = dict(zip(st, combo, strict=True))
        Pm, q, c0, eq, ge = _pattern_qp(data, pattern, relax)
        x = _solve(Pm, q, eq, ge)
        if x is None:
            if not _lp_feasible(len(q), eq, ge):
                continue
            Pm, q, c0, eq, ge = _pattern_qp(data, pattern, relax + 1e-9)
            x = _solve(Pm, q, eq, ge)
            if x is None:
                raise RuntimeError(f"pattern {pattern}: feasible by linprog but quadprog fails")
        best.n_feasible += 1
        J = float(0.5 * x @ Pm @ x + q @ x + c0)
        if J < best.objective:
            moves = x[: d.nz].reshape(d.M, d.m)
            cmd = d.v_prev + np.cumsum(moves, axis=0)
            ns = len(d.soft)
            for b, j in enumerate(st):
                cmd[:, j] = [x[d.nz + ns + i * len(st) + b] for i in range(d.M)]
            best = Reference(J, pattern, moves, cmd, best.n_feasible)
    return best


def scip_stiction(data: StictionData) -> tuple[str, float]:
    """The stiction MIQP written in SCIP from the rule: one-hot mode binaries (stuck, up,
    down) per sticky valve and move with big-M rows, the quadratic cost through an epigraph
    variable over an eigen-factorisation of the move Hessian."""
    import pyscipopt

    d = data.base
    M, m, nz = d.M, d.m, d.nz
    mdl = pyscipopt.Model()
    mdl.hideOutput()
    mdl.setParam("limits/gap", 1e-10)
    mdl.setParam("limits/absgap", 1e-12)
    mdl.setParam("numerics/feastol", 1e-7)
    mdl.setParam("limits/time", 60.0)
    z = [[mdl.addVar(f"z{i}_{j}", lb=None) for j in range(m)] for i in range(M)]
    eps = [mdl.addVar(f"e{k}", lb=0.0) for k in range(len(d.soft))]
    V: list[list[Any]] = [[None] * m for _ in range(M)]
    for j in range(m):
        mm = d.move_max[j] if j in data.sticky else min(d.move_max[j], d.rate[j])
        for i in range(M):
            V[i][j] = d.v_prev[j] + pyscipopt.quicksum(z[l_][j] for l_ in range(i + 1))
            if np.isfinite(d.input_min[j]):
                mdl.addCons(V[i][j] >= d.input_min[j])
            if np.isfinite(d.input_max[j]):
                mdl.addCons(V[i][j] <= d.input_max[j])
            if np.isfinite(mm):
                mdl.addCons(z[i][j] <= mm)
                mdl.addCons(z[i][j] >= -mm)
            if data.held[i, j]:
                mdl.addCons(z[i][j] == 0.0)
    extra = []
    for j in data.sticky:
        fs, fd, mu = float(data.f_s[j]), float(data.f_d[j]), float(data.margin[j])
        big = 4.0 * float(d.command_max[j] - d.command_min[j]) + 4 * fs + 1.0
        prev: Any = d.c_prev[j]
        for i in range(M):
            c = mdl.addVar(f"c{i}_{j}", lb=float(d.command_min[j]), ub=float(d.command_max[j]))
            stuck, up, dn = (mdl.addVar(f"{s}{i}_{j}", vtype="B") for s in ("s", "u", "d"))
            mdl.addCons(stuck + up + dn == 1)
            before = d.v_prev[j] if i == 0 else V[i - 1][j]
            mdl.addCons(z[i][j] <= big * (1 - stuck))
            mdl.addCons(z[i][j] >= -big * (1 - stuck))
            mdl.addCons(c - before <= fs + big * (1 - stuck))
            mdl.addCons(c - before >= -fs - big * (1 - stuck))
            mdl.addCons(c - before >= fs + mu - big * (1 - up))
            mdl.addCons(c - before <= -fs - mu + big * (1 - dn))
            for ind, sgn in ((up, 1.0), (dn, -1.0)):
                mdl.addCons(c - V[i][j] - sgn * fd <= big * (1 - ind))
                mdl.addCons(c - V[i][j] - sgn * fd >= -big * (1 - ind))
            if np.isfinite(d.rate[j]):
                mdl.addCons(c - prev <= d.rate[j])
                mdl.addCons(c - prev >= -d.rate[j])
            if d.command_penalty:
                extra.append((d.R[j], c - prev))
            prev = c
    zf = [z[i][j] for i in range(M) for j in range(m)]
    for k, o in enumerate(d.soft):
        for t in d.influenced(o):
            yhat = d.y0[t, o] + pyscipopt.quicksum(d.G[t, o, q] * zf[q] for q in range(nz) if d.G[t, o, q])
            if np.isfinite(d.output_max[o]):
                mdl.addCons(yhat - eps[k] <= d.output_max[o])
            if np.isfinite(d.output_min[o]):
                mdl.addCons(yhat + eps[k] >= d.output_min[o])
    Hz = d.Hz.copy()
    if d.command_penalty:
        for j in data.sticky:
            for i in range(M):
                Hz[i * m + j, i * m + j] -= 2 * d.R[j]
    lam, U = np.linalg.eigh((Hz + Hz.T) / 2)
    lam = np.maximum(lam, 0.0)
    w = [mdl.addVar(f"w{k}", lb=None) for k in range(nz)]
    for k in range(nz):
        mdl.addCons(w[k] == pyscipopt.quicksum(float(np.sqrt(lam[k]) * U[q, k]) * zf[q] for q in range(nz)))
    epi = mdl.addVar("epi", lb=0.0)
    quad = 0.5 * pyscipopt.quicksum(wk * wk for wk in w) + d.rho2 * pyscipopt.quicksum(e * e for e in eps)
    quad += pyscipopt.quicksum(wt * dc * dc for wt, dc in extra)
    mdl.addCons(epi >= quad)
    lin = [float(g) for g in d.gz]
    mdl.setObjective(
        epi
        + pyscipopt.quicksum(lin[q] * zf[q] for q in range(nz))
        + d.rho1 * pyscipopt.quicksum(eps)
        + d.const,
        "minimize",
    )
    mdl.optimize()
    status = mdl.getStatus()
    return status, float(mdl.getObjVal()) if status == "optimal" else float("inf")
