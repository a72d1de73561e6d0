"""A valve model is one component of the MPC (issue 20): a new one, written here without
touching the library, plugs into the QP's description, runs closed loop on the numpy path
and agrees with an enumeration of its modes solved independently (quadprog).

The valve model is a pure dead zone of half-width δ (memoryless, unlike backlash): the
valve's position is ``v = dz(c) = 0`` for ``|c| ≤ δ`` and ``c − sign(c) δ`` beyond. Per move
``i`` it adds the command ``c_i`` and two binaries, up (``c_i = u_i + δ``, ``u_i ≥ 0``) and
down (``c_i = u_i − δ``, ``u_i ≤ 0``); neither: closed (``u_i = 0``, ``|c_i| ≤ δ``). Its cost
``w Σ c_i²`` (command effort) makes the modes matter: a small opening costs ``(u + δ)²``.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
import quadprog

from backlash_mpc import MPC, TransferMatrix
from backlash_mpc.control.problem import QPDescription
from backlash_mpc.control.solvers import BINARY
from backlash_mpc.control.valve_models.base import ValveModel
from backlash_mpc.control.valve_models.stiction import StictionOperator
from miqp_reference import probe_quadratic

EPS = 1e-6  # the binaries' ε (x² − x): DAQP needs a positive definite Hessian


def dead_zone(c: np.ndarray, delta: float) -> np.ndarray:
    return np.where(np.abs(c) <= delta, 0.0, c - np.sign(c) * delta)


class DeadZone(ValveModel):
    """A pure dead zone of half-width ``delta`` on input 0 (one input), command effort ``w``."""

    name = "dead_zone"

    def __init__(self, delta: float, w: float) -> None:
        self.delta, self.w = delta, w

    def variables(self, mpc: Any, qp: QPDescription) -> None:
        M = mpc.M  # per move: [c, up, down]
        lo = np.tile([mpc.command_min[0], 0.0, 0.0], M)
        hi = np.tile([mpc.command_max[0], 1.0, 1.0], M)
        kind = np.tile([0, BINARY, BINARY], M)
        H = np.diag(np.tile([2 * self.w, 2 * EPS, 2 * EPS], M))
        self.span = qp.add_variables(self.name, lo, hi, kind, H, np.tile([0.0, -EPS, -EPS], M))

    def index(self, i: int, which: int) -> int:
        return self.span.start + 3 * i + which

    def rows(self, mpc: Any, qp: QPDescription) -> None:
        """Rows in the moves (``u_i = u_prev + Σ_{l≤i} Δu_l``); the bounds carry ``u_prev``."""
        nv, m, d = qp.n_variables, mpc._m, self.delta
        umin, umax = float(mpc.input_min[0]), float(mpc.input_max[0])
        rows, self.const = [], []  # const: (lower, upper) before − u_prev (both sides shift)
        inf = np.inf
        for i in range(mpc.M):
            S = np.zeros(nv)
            S[[l_ * m for l_ in range(i + 1)]] = 1.0  # Σ Δu
            c, up, dn = self.index(i, 0), self.index(i, 1), self.index(i, 2)

            def row(coefs: dict[int, float], lo: float, hi: float, sign: float, S: Any = S) -> None:
                r = S * sign
                for k, v in coefs.items():
                    r[k] += v
                rows.append(r)
                self.const.append((lo, hi, sign))

            # with u = u_prev + ΣΔu; each row is sign·ΣΔu + … within [lo − sign·u_prev, hi − …]
            row({c: 1.0}, -d, d, -1.0)  # |c − u| ≤ δ
            row({c: 1.0, up: -2 * d}, -d, inf, -1.0)  # up ⇒ c − u ≥ δ
            row({c: 1.0, dn: 2 * d}, -inf, d, -1.0)  # down ⇒ c − u ≤ −δ
            row({up: umin}, umin, inf, 1.0)  # up ⇒ u ≥ 0: u ≥ u_min (1 − up)
            row({dn: umax}, -inf, umax, 1.0)  # down ⇒ u ≤ 0
            row({up: -umax}, -inf, 0.0, 1.0)  # closed ⇒ u ≤ 0 …
            row({dn: -umin}, 0.0, inf, 1.0)  # … and u ≥ 0
            rows.append(np.zeros(nv))
            rows[-1][[up, dn]] = 1.0
            self.const.append((-inf, 1.0, 0.0))  # up + down ≤ 1
        A = np.array(rows)
        qp.add_rows(self.name, A, np.full(len(A), -inf), np.full(len(A), inf))

    def bound_maps(self, mpc: Any, qp: QPDescription, Klo: Any, clo: Any, Khi: Any, chi: Any) -> None:
        k0, u = qp.bound_start(self.name), qp.param("u").start
        for r, (lo, hi, sign) in enumerate(self.const):
            clo[k0 + r], chi[k0 + r] = lo, hi
            if sign:
                Klo[k0 + r, u] = Khi[k0 + r, u] = -sign

    def apply(self, mpc: Any, command: Any, u_new: Any, du: Any, z: Any) -> None:
        command[0] = z[self.index(0, 0)]
        u_new[0] = dead_zone(command[:1], self.delta)[0]  # where the valve goes
        du[0] = u_new[0] - mpc._u[0]

    def regularisation(self, mpc: Any, z: Any) -> float:
        b = np.concatenate([z[self.span][1::3], z[self.span][2::3]])
        return EPS * float(b @ (b - 1.0))


def enumerate_modes(mpc: MPC, dz: DeadZone, y: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """The best cost over every mode sequence and its first command, each mode's QP in
    ``[Δu; c]`` solved by quadprog, the cost read off ``mpc.cost`` (plain simulation)."""
    M, d, w = mpc.M, dz.delta, dz.w
    J = lambda z: mpc.cost(z.reshape(M, 1), y, r)  # noqa: E731
    const, g, H, _, _ = probe_quadratic(J, mpc.predict, (M, 1, mpc.P, 1), y)
    G = np.zeros((2 * M, 2 * M))
    G[:M, :M], G[M:, M:] = H, 2 * w * np.eye(M)
    a = np.concatenate([-g, np.zeros(M)])
    u0 = float(mpc._u[0])
    T = np.tril(np.ones((M, M)))  # u = u0 + T z
    best, best_c = np.inf, np.nan
    for modes in itertools.product(("up", "down", "closed"), repeat=M):
        eq, ineq = [], []  # rows (coefficients on [z; c], rhs): row·x = rhs or ≥ rhs
        for i, mode in enumerate(modes):
            u = np.concatenate([T[i], np.zeros(M)])  # u_i − u0
            c = np.zeros(2 * M)
            c[M + i] = 1.0
            if mode == "closed":
                eq.append((u, -u0))
                ineq += [(-c, -d), (c, -d)]
            else:
                s = 1.0 if mode == "up" else -1.0
                eq.append((c - u, u0 + s * d))
                ineq.append((s * u, -s * u0))
            ineq += [(u, mpc.input_min[0] - u0), (-u, u0 - mpc.input_max[0])]
            ineq += [(c, mpc.command_min[0]), (-c, -mpc.command_max[0])]
        rows = eq + ineq
        C = np.array([row for row, _ in rows]).T
        b = np.array([rhs for _, rhs in rows])
        try:
            x, f = quadprog.solve_qp(G, a, C, b, len(eq))[:2]
        except ValueError as exc:  # this mode sequence is infeasible
            if "inconsistent" not in str(exc):
                raise
            continue
        if f + const < best:
            best, best_c = f + const, float(x[M])
    return best, best_c


def make_case(rng: np.random.Generator) -> tuple[MPC, DeadZone]:
    model = TransferMatrix(
        [[rng.uniform(0.5, 3.0)]], [[rng.uniform(2.0, 10.0)]], [[rng.integers(0, 3)]]
    ).discretize(1.0)
    dz = DeadZone(delta=rng.uniform(0.05, 0.3), w=rng.uniform(0.05, 1.0))
    mpc = MPC(
        model,
        prediction_horizon=int(rng.integers(4, 9)),
        control_horizon=int(rng.integers(1, 4)),
        move_weight=rng.uniform(0.01, 0.5),
        input_min=-1.0,
        input_max=1.0,
        command_min=-1.1,
        command_max=1.1,
        valve_model=dz,
    )
    return mpc, dz


@pytest.mark.parametrize("seed", range(8))
def test_a_dead_zone_valve_model_agrees_with_enumeration_closed_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mpc, dz = make_case(rng)
    model = mpc.model
    r = np.array([rng.uniform(-1.5, 1.5)])
    x = np.zeros(model.n_states)
    for k in range(6):
        y = model.C @ x
        best, best_c = enumerate_modes(mpc, dz, y, r)
        res = mpc.step(y, r)
        assert res.success, res.message
        assert res.objective == pytest.approx(best, rel=1e-6, abs=1e-8), k
        c = float(res.command[0])
        assert abs(c - best_c) < 1e-4 or res.objective == pytest.approx(best, rel=1e-9), k
        # where the valve goes (the command clipped to its limits after, by at most rounding)
        assert res.intended[0] == pytest.approx(dead_zone(res.command, dz.delta)[0], abs=1e-12)
        x = model.A @ x + model.B @ dead_zone(res.command, dz.delta)
    assert not mpc.runs_compiled  # no kernel part: the numpy path
    assert mpc.problem.n_binary == 2 * mpc.M


def test_the_dead_zone_cases_use_both_modes() -> None:
    """The cases above are not all of one mode (the enumeration would then be trivial)."""
    seen = set()
    for seed in range(8):
        rng = np.random.default_rng(seed)
        mpc, dz = make_case(rng)
        r = np.array([rng.uniform(-1.5, 1.5)])
        x = np.zeros(mpc.model.n_states)
        for _ in range(6):
            res = mpc.step(mpc.model.C @ x, r)
            seen.add(abs(float(res.command[0])) <= dz.delta)
            x = mpc.model.A @ x + mpc.model.B @ dead_zone(res.command, dz.delta)
    assert seen == {True, False}


def test_the_stiction_operator_is_a_valve_model() -> None:
    """The slot is filled (its proofs are in test_hybrid_stiction, its kernel's in
    test_compiled_stiction): a valve model with a kernel of its own."""
    from backlash_mpc.control.hybrid import HybridMPC

    op = StictionOperator([0.1], [0.05])
    assert isinstance(op, ValveModel) and op.name == "stiction"
    model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    bands = {"stiction_static_estimate": 0.1, "stiction_dynamic_estimate": 0.05}
    h = HybridMPC(model, command_min=-1, command_max=1, **bands)
    assert h.valve_model.kernel_part(h).kind == "stiction"
