"""Tests of backlash_mpc.control.mpc: the condensed QP against plain simulation, constraint handling,
offset-free control, terminal conditions, holds and validation."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import quadprog
from hypothesis import given, settings
from hypothesis import strategies as st

from backlash_mpc import (
    MPC,
    MPCSettings,
    StepChange,
    StepResult,
    TransferMatrix,
    Valve,
    build_strategy,
    simulate,
)
from backlash_mpc.control.base import Measurement
from backlash_mpc.control.solvers import EQUALITY, QPProblem
from backlash_mpc.errors import ValidationError, ValidationTypeError
from backlash_mpc.plant.plant import Plant
from plants import wood_berry

SETTINGS = settings(max_examples=30, deadline=None)
seeds = st.integers(0, 2**32 - 1)


# --------------------------------------------------------------------------------------
# Plants and random tunings
# --------------------------------------------------------------------------------------


def random_transfer_matrix(rng: np.random.Generator, m: int, p: int, nd: int = 0) -> TransferMatrix:
    """A stable FOPDT matrix with fractional dead times (no feedthrough: every tau > 0)."""
    gain = rng.uniform(0.3, 3.0, (p, m)) * rng.choice([-1.0, 1.0], (p, m))
    tau = rng.uniform(1.0, 10.0, (p, m))
    delay = rng.uniform(0.0, 3.0, (p, m))
    kw: dict[str, Any] = {}
    if nd:
        kw = {
            "disturbance_gain": rng.uniform(-2.0, 2.0, (p, nd)),
            "disturbance_tau": rng.uniform(1.0, 10.0, (p, nd)),
            "disturbance_delay": rng.uniform(0.0, 4.0, (p, nd)),
        }
    return TransferMatrix(gain, tau, delay, **kw)


def random_settings(rng: np.random.Generator, n_states: int, m: int, p: int, **fixed: Any) -> MPCSettings:
    P = int(rng.integers(1, 13))
    M = int(rng.integers(1, min(P, 4) + 1))
    tw_kind = rng.integers(3)
    if tw_kind == 0:
        terminal_weight: Any = 0.0
    elif tw_kind == 1:
        terminal_weight = float(rng.uniform(0.0, 2.0))
    else:
        L = rng.normal(size=(n_states, n_states)) * 0.3
        terminal_weight = L @ L.T
    kw: dict[str, Any] = {
        "prediction_horizon": P,
        "control_horizon": M,
        "output_weight": rng.uniform(0.1, 5.0, p),
        "move_weight": rng.uniform(0.05, 2.0, m),
        "irv_weight": rng.uniform(0.0, 1.0, m) * (rng.random(m) < 0.5),
        "irv": rng.normal(size=m),
        "terminal_weight": terminal_weight,
    }
    kw.update(fixed)
    return MPCSettings(**kw)


def random_soft_limits(rng: np.random.Generator, p: int) -> dict[str, np.ndarray]:
    ymin = np.where(rng.random(p) < 0.5, rng.uniform(-1.0, -0.1, p), -np.inf)
    ymax = np.where(rng.random(p) < 0.5, rng.uniform(0.1, 1.0, p), np.inf)
    return {"output_min": ymin, "output_max": ymax}


def warm_up(ctrls: list[MPC], rng: np.random.Generator, steps: int) -> None:
    """Drive controllers (identically) through a few random steps."""
    p = ctrls[0].n_outputs
    for _ in range(steps):
        y, r = rng.normal(size=p), rng.normal(size=p)
        for c in ctrls:
            c.step(y, r)


def n_soft(mpc: MPC) -> int:
    return int(np.count_nonzero(np.isfinite(mpc.output_min) | np.isfinite(mpc.output_max)))


def optimal_slack(mpc: MPC, moves: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The smallest slack per soft-limited output that covers the predicted violation."""
    ys, _ = mpc.predict(moves, y)
    # only predictions that some move can change are constrained: find them by perturbing
    # each move in the plain simulation
    base, _ = mpc.predict(np.zeros_like(moves), y)
    influenced = np.zeros(ys.shape, dtype=bool)
    for idx in np.ndindex(*moves.shape):
        unit = np.zeros_like(moves)
        unit[idx] = 1.0
        influenced |= np.abs(mpc.predict(unit, y)[0] - base) > 1e-9
    soft = np.flatnonzero(np.isfinite(mpc.output_min) | np.isfinite(mpc.output_max))
    with np.errstate(invalid="ignore"):
        over = np.where(influenced[:, soft], ys[:, soft] - mpc.output_max[soft], -np.inf).max(axis=0)
        under = np.where(influenced[:, soft], mpc.output_min[soft] - ys[:, soft], -np.inf).max(axis=0)
    return np.maximum(0.0, np.maximum(over, under))


def quadratic(prob: QPProblem, z: np.ndarray) -> float:
    return float(0.5 * z @ prob.H @ z + prob.f @ z)


def siso(gain: float = 2.0, tau: float = 5.0, delay: float = 1.0) -> TransferMatrix:
    return TransferMatrix([[gain]], [[tau]], [[delay]])


# --------------------------------------------------------------------------------------
# Condensed QP == plain simulation
# --------------------------------------------------------------------------------------


@SETTINGS
@given(seeds, st.integers(1, 3), st.integers(1, 3), st.booleans())
def test_condensed_objective_equals_simulated_cost(seed: int, m: int, p: int, soft: bool) -> None:
    rng = np.random.default_rng(seed)
    model = random_transfer_matrix(rng, m, p).discretize(float(rng.uniform(0.5, 2.0)))
    extra = random_soft_limits(rng, p) if soft else {}
    mpc = MPC(model, random_settings(rng, model.n_states, m, p, **extra))
    warm_up([mpc], rng, int(rng.integers(0, 5)))
    nz, ns = mpc.M * m, n_soft(mpc)
    for _ in range(3):
        y, r = rng.normal(size=p), rng.normal(size=p)
        prob, const = mpc.current_problem(y, r)
        assert prob.n == nz + ns
        z = rng.normal(size=prob.n)
        z[nz:] = np.abs(z[nz:])
        condensed = quadratic(prob, z) + const
        simulated = mpc.cost(z[:nz].reshape(mpc.M, m), y, r, z[nz : nz + ns] if ns else None)
        # the condensed cost is a sum of terms that can cancel (seed 155: 146 - 243 + 106 = 9.8),
        # so its rounding error scales with the terms, not with the sum
        terms = abs(0.5 * z @ prob.H @ z) + abs(prob.f @ z) + abs(const)
        assert abs(condensed - simulated) <= 1e-8 * terms + 1e-10, (condensed, simulated, terms)
        # the constant is the cost of doing nothing
        zero = mpc.cost(np.zeros((mpc.M, m)), y, r, np.zeros(ns) if ns else None)
        assert const == pytest.approx(zero, rel=1e-10, abs=1e-12)


@SETTINGS
@given(seeds, st.integers(1, 3), st.integers(1, 3), st.booleans())
def test_step_objective_equals_cost_of_applied_plan(seed: int, m: int, p: int, soft: bool) -> None:
    rng = np.random.default_rng(seed)
    model = random_transfer_matrix(rng, m, p).discretize(1.0)
    extra = random_soft_limits(rng, p) if soft else {}
    if rng.random() < 0.5:
        extra.update(input_min=-1.0, input_max=1.0, move_max=0.3)
    s = random_settings(rng, model.n_states, m, p, **extra)
    ctrl, twin = MPC(model, s), MPC(model, s)  # identical histories; `twin` stays one step behind
    warm_up([ctrl, twin], rng, int(rng.integers(0, 5)))
    for _ in range(3):
        y, r = rng.normal(size=p), rng.normal(size=p)
        res = ctrl.step(y, r)
        assert res.success, res.message
        slack = optimal_slack(twin, res.moves, y) if n_soft(twin) else None
        want = twin.cost(res.moves, y, r, slack)
        # DAQP meets the soft rows to its primal tolerance (~1e-6), and each unit of slack costs
        # ρ₁ + 2ρ₂ε: allow for that much slack, no more
        tol = 1e-7 * (1 + abs(want))  # (the QP carries 1e-10 · max diag(H) extra curvature)
        if slack is not None:
            tol += 1e-6 * float(np.sum(twin.rho1 + 2 * twin.rho2 * slack + 1.0))
        assert abs(res.objective - want) <= tol, (res.objective, want)
        twin.step(y, r)
        np.testing.assert_array_equal(twin.last_command, ctrl.last_command)


# --------------------------------------------------------------------------------------
# Unconstrained optimum
# --------------------------------------------------------------------------------------


def residual(mpc: MPC, moves: np.ndarray, y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Weighted residuals of the cost (without terminal weight), by plain simulation."""
    ys, us = mpc.predict(moves, y)
    return np.concatenate(
        [
            (np.sqrt(mpc.Q) * (ys - r)).ravel(),
            (np.sqrt(mpc.R) * moves).ravel(),
            (np.sqrt(mpc.S) * (us[: mpc.M] - mpc.irv)).ravel(),
        ]
    )


@SETTINGS
@given(seeds, st.integers(1, 3), st.integers(1, 3))
def test_unconstrained_solution_closed_form_and_least_squares(seed: int, m: int, p: int) -> None:
    rng = np.random.default_rng(seed)
    model = random_transfer_matrix(rng, m, p).discretize(1.0)
    mpc = MPC(model, random_settings(rng, model.n_states, m, p, terminal_weight=0.0))
    warm_up([mpc], rng, int(rng.integers(0, 5)))
    M, nz = mpc.M, mpc.M * m
    y, r = rng.normal(size=p), rng.normal(size=p)

    prob, _ = mpc.current_problem(y, r)
    closed = -np.linalg.solve(prob.H, prob.f)

    # least squares on the simulated prediction: residual(z) = r0 + J z, J by unit moves
    r0 = residual(mpc, np.zeros((M, m)), y, r)
    jac = np.column_stack([residual(mpc, np.eye(nz)[i].reshape(M, m), y, r) - r0 for i in range(nz)])
    lsq = np.linalg.lstsq(jac, -r0, rcond=None)[0]

    res = mpc.step(y, r)
    assert res.success and res.status == "optimal"
    scale = 1.0 + float(np.max(np.abs(lsq)))
    np.testing.assert_allclose(res.moves.ravel(), closed, rtol=0, atol=1e-7 * scale)
    # (the controller adds 1e-10 · max diag(H) of curvature, a relative perturbation of the same order)
    np.testing.assert_allclose(res.moves.ravel(), lsq, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(res.intended, mpc.last_intended)
    np.testing.assert_allclose(res.command, res.intended)  # standard MPC: c = u


@SETTINGS
@given(seeds, st.integers(1, 3), st.integers(1, 2))
def test_unconstrained_solution_minimises_simulated_cost_with_terminal_weight(
    seed: int, m: int, p: int
) -> None:
    """Hessian and gradient by exact finite differences of `cost` (a quadratic)."""
    rng = np.random.default_rng(seed)
    model = random_transfer_matrix(rng, m, p).discretize(1.0)
    mpc = MPC(model, random_settings(rng, model.n_states, m, p, terminal_weight=float(rng.uniform(0.1, 3))))
    warm_up([mpc], rng, 2)
    M, nz = mpc.M, mpc.M * m
    y, r = rng.normal(size=p), rng.normal(size=p)

    def J(z: np.ndarray) -> float:
        return mpc.cost(z.reshape(M, m), y, r)

    E = np.eye(nz)
    J0 = J(np.zeros(nz))
    Ji = np.array([J(E[i]) for i in range(nz)])
    H = np.array([[J(E[i] + E[j]) - Ji[i] - Ji[j] + J0 for j in range(nz)] for i in range(nz)])
    g = Ji - J0 - np.diag(H) / 2
    z_fd = np.linalg.solve(H, -g)
    res = mpc.step(y, r)
    np.testing.assert_allclose(res.moves.ravel(), z_fd, rtol=0, atol=1e-6)


# --------------------------------------------------------------------------------------
# Hard limits: DAQP against quadprog
# --------------------------------------------------------------------------------------


def solve_with_quadprog(prob: QPProblem) -> np.ndarray:
    n = prob.n
    rows = np.vstack([np.eye(n), prob.A]) if prob.A.size else np.eye(n)
    eq_c, eq_b, in_c, in_b = [], [], [], []
    for i in range(rows.shape[0]):
        lo, hi = prob.lower[i], prob.upper[i]
        if prob.kind[i] == EQUALITY:
            eq_c.append(rows[i])
            eq_b.append(lo)
            continue
        if np.isfinite(lo):
            in_c.append(rows[i])
            in_b.append(lo)
        if np.isfinite(hi):
            in_c.append(-rows[i])
            in_b.append(-hi)
    C = np.array(eq_c + in_c).reshape(-1, n)
    b = np.array(eq_b + in_b)
    if C.shape[0] == 0:
        return -np.linalg.solve(prob.H, prob.f)
    return quadprog.solve_qp(prob.H, -prob.f, C.T, b, len(eq_c))[0]


def check_against_quadprog(seed: int, m: int, p: int, soft: bool) -> int:
    """Compare three steps with quadprog; return how many had an active input or move limit."""
    rng = np.random.default_rng(seed)
    model = random_transfer_matrix(rng, m, p).discretize(1.0)
    extra: dict[str, Any] = {
        "input_min": -rng.uniform(0.2, 1.5, m),
        "input_max": rng.uniform(0.2, 1.5, m),
        "move_max": rng.uniform(0.05, 0.5, m),
    }
    if soft:
        extra.update(random_soft_limits(rng, p))
    mpc = MPC(model, random_settings(rng, model.n_states, m, p, **extra))
    warm_up([mpc], rng, int(rng.integers(0, 6)))
    nz, ns = mpc.M * m, n_soft(mpc)
    active = 0
    for _ in range(3):
        y, r = 2 * rng.normal(size=p), 3 * rng.normal(size=p)
        prob, const = mpc.current_problem(y, r)
        assert ns == prob.n - nz
        z_ref = solve_with_quadprog(prob)
        u_prev = mpc.last_intended
        res = mpc.step(y, r)
        assert res.success, res.message
        ref_obj = quadratic(prob, z_ref) + const
        assert res.objective == pytest.approx(ref_obj, rel=1e-7, abs=1e-9)
        # with a soft row active the exact penalty (ρ₁ = 1e3) turns DAQP's 1e-6 primal
        # tolerance into move differences of up to ~1e-3; without soft rows they agree closely
        np.testing.assert_allclose(res.moves.ravel(), z_ref[:nz], rtol=0, atol=2e-3 if ns else 1e-5)
        assert np.all(np.abs(res.moves) <= mpc.move_max + 1e-9)
        u_plan = u_prev + np.cumsum(res.moves, axis=0)
        assert np.all(u_plan >= mpc.input_min - 1e-9) and np.all(u_plan <= mpc.input_max + 1e-9)
        at_move = np.isclose(np.abs(res.moves), mpc.move_max, atol=1e-9)
        at_input = np.isclose(u_plan, mpc.input_min, atol=1e-9) | np.isclose(u_plan, mpc.input_max, atol=1e-9)
        active += int(np.any(at_move) or np.any(at_input))
    return active


@SETTINGS
@given(seeds, st.integers(1, 3), st.integers(1, 3), st.booleans())
def test_constrained_solution_matches_quadprog(seed: int, m: int, p: int, soft: bool) -> None:
    check_against_quadprog(seed, m, p, soft)


def test_quadprog_comparison_exercises_the_limits() -> None:
    """The cases above are not all interior: most steps sit on an input or move limit."""
    cases = [(seed, 1 + seed % 3, 1 + (seed // 3) % 3, seed % 2 == 0) for seed in range(20)]
    active = sum(check_against_quadprog(*case) for case in cases)
    assert active >= 30  # of 60 steps


# --------------------------------------------------------------------------------------
# Closed loop: hard limits always hold
# --------------------------------------------------------------------------------------


@settings(max_examples=6, deadline=None)
@given(seeds)
def test_hard_limits_hold_in_long_random_closed_loops(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m, p, nd = int(rng.integers(1, 4)), int(rng.integers(1, 4)), int(rng.integers(1, 3))
    tm = random_transfer_matrix(rng, m, p, nd)
    plant = tm.discretize(1.0)
    cmin, cmax = -rng.uniform(0.5, 2.0, m), rng.uniform(0.5, 2.0, m)
    umin = cmin + rng.uniform(0.0, 0.3, m)
    umax = cmax - rng.uniform(0.0, 0.3, m)
    move_max = rng.uniform(0.02, 0.4, m)
    valve = Valve(rng.uniform(0.0, 0.1, m), cmin, cmax)
    s = MPCSettings(
        prediction_horizon=int(rng.integers(5, 25)),
        control_horizon=int(rng.integers(1, 4)),
        output_weight=rng.uniform(0.5, 3.0, p),
        move_weight=rng.uniform(0.01, 1.0, m),
        input_min=umin,
        input_max=umax,
        move_max=move_max,
        output_max=np.where(rng.random(p) < 0.3, 0.5, np.inf),
    )
    names = list(plant.disturbance_names) + list(plant.input_names)
    changes = [
        StepChange(
            str(rng.choice(names)), at_sample=int(rng.integers(0, 300)), value=float(rng.normal(scale=1.5))
        )
        for _ in range(8)
    ]
    setpoints = [
        StepChange(
            str(rng.choice(plant.output_names)),
            at_sample=int(rng.integers(0, 300)),
            value=float(rng.normal()),
        )
        for _ in range(4)
    ]
    strat = build_strategy("standard", Plant(plant, valve), s)
    res = strat.run(
        320, disturbances=changes, setpoint_changes=setpoints, noise_std=0.05, seed=int(seed % 1000)
    )
    assert np.all(np.isfinite(res.c)) and np.all(np.isfinite(res.u))
    du = np.diff(np.vstack([np.zeros(m), res.u]), axis=0)
    assert np.all(np.abs(du) <= move_max + 1e-9)
    assert np.all(res.u >= umin) and np.all(res.u <= umax)
    assert np.all(res.c >= cmin) and np.all(res.c <= cmax)
    assert np.all(res.v >= cmin) and np.all(res.v <= cmax)
    assert np.all(res.success)
    # the limits were actually exercised
    at_limit = np.isclose(res.u, umin) | np.isclose(res.u, umax)
    assert np.any(np.isclose(np.abs(du), move_max)) or np.any(at_limit)


# --------------------------------------------------------------------------------------
# Offset-free control on Wood–Berry
# --------------------------------------------------------------------------------------


WB_SETTINGS = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.1)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"disturbances": [StepChange("feed", at_sample=10, value=0.1)]},
        {"disturbances": [StepChange("reflux", at_sample=10, value=0.05)]},
        {
            "disturbances": [
                StepChange("steam", at_sample=5, value=-0.03),
                StepChange("feed", at_sample=40, value=0.1),
            ]
        },
        {
            "setpoint_changes": [
                StepChange("xd", at_sample=10, value=0.5),
                StepChange("xb", at_sample=60, value=-0.2),
            ]
        },
    ],
    ids=["feed", "input", "both", "setpoint"],
)
def test_offset_free_on_wood_berry(kwargs: dict[str, Any]) -> None:
    plant = wood_berry().discretize(1.0)
    res = simulate(plant, Valve(0.0, n_inputs=2), MPC(plant, WB_SETTINGS), 300, **kwargs)
    err = res.y - res.r
    assert np.max(np.abs(err[:5])) < 1e-12  # nothing happens before the first change
    assert np.max(np.abs(err)) > 1e-3  # the change did push the outputs away
    np.testing.assert_allclose(res.y[-1], res.r[-1], rtol=0, atol=1e-6)
    assert np.all(res.success)


def test_offset_free_with_model_mismatch() -> None:
    plant = wood_berry()
    true = TransferMatrix(
        plant.gain * 1.2,
        plant.tau * 0.9,
        plant.delay,
        input_names=plant.input_names,
        output_names=plant.output_names,
        disturbance_gain=plant.disturbance_gain,
        disturbance_tau=plant.disturbance_tau,
        disturbance_delay=plant.disturbance_delay,
        disturbance_names=plant.disturbance_names,
    ).discretize(1.0)
    mpc = MPC(plant.discretize(1.0), WB_SETTINGS.replace(move_weight=1.0))
    res = simulate(
        true, Valve(0.0, n_inputs=2), mpc, 400, disturbances=[StepChange("feed", at_sample=10, value=0.1)]
    )
    np.testing.assert_allclose(res.y[-1], 0.0, atol=1e-5)


# --------------------------------------------------------------------------------------
# Soft output limits
# --------------------------------------------------------------------------------------


def test_soft_output_limit_respected_when_feasible() -> None:
    plant = siso().discretize(1.0)
    free = simulate(plant, Valve(0.0), MPC(plant, prediction_horizon=15, move_weight=0.1), 80, setpoint=1.0)
    assert free.y.max() > 0.9  # without the limit the output goes past 0.8
    mpc = MPC(plant, prediction_horizon=15, move_weight=0.1, output_max=0.8)
    res = simulate(plant, Valve(0.0), mpc, 80, setpoint=1.0)
    assert np.all(res.success)
    assert res.y.max() <= 0.8 + 1e-6
    assert res.y[-1, 0] == pytest.approx(0.8, abs=1e-6)  # as close to the setpoint as allowed


def test_soft_output_min_respected_when_feasible() -> None:
    plant = siso(gain=-1.5, delay=2.3).discretize(1.0)
    mpc = MPC(plant, prediction_horizon=15, move_weight=0.1, output_min=-0.4, output_max=5.0)
    res = simulate(plant, Valve(0.0), mpc, 80, setpoint=-1.0)
    assert res.y.min() >= -0.4 - 1e-6
    assert res.y[-1, 0] == pytest.approx(-0.4, abs=1e-6)


def test_inactive_soft_limit_does_not_change_the_solution() -> None:
    """A limit far away must not constrain moves in either direction."""
    plant = siso().discretize(1.0)
    for r in (1.0, -1.0):
        a = simulate(plant, Valve(0.0), MPC(plant, prediction_horizon=10), 30, setpoint=r)
        b = simulate(
            plant,
            Valve(0.0),
            MPC(plant, prediction_horizon=10, output_max=50.0, output_min=-50.0),
            30,
            setpoint=r,
        )
        np.testing.assert_allclose(b.u, a.u, atol=1e-9)


def soft_limit_mismatch_run() -> Any:
    model = siso().discretize(1.0)
    plant = siso(gain=2.6, tau=4.0, delay=1.5).discretize(1.0)  # stronger, faster, later than the model
    mpc = MPC(
        model,
        prediction_horizon=15,
        control_horizon=2,
        move_weight=0.5,
        output_max=0.8,
        input_min=-2.0,
        input_max=2.0,
    )
    return simulate(plant, Valve(0.0), mpc, 150, setpoint=1.0, noise_std=0.01, seed=3)


def test_soft_limit_with_mismatch_never_infeasible() -> None:
    res = soft_limit_mismatch_run()
    assert res.y.max() > 0.8 + 0.01  # the mismatch does push the output past the limit ...
    assert np.all(res.success)  # ... and the soft limit never makes a step infeasible
    assert set(res.status) == {"optimal"}
    assert np.all(np.isfinite(res.c)) and np.all(np.isfinite(res.objective))


def test_soft_limit_with_mismatch_settles_at_the_limit() -> None:
    # The soft rows leave out the predictions inside the dead time (no move can change them);
    # with them in, the slack was fixed by the unavoidable violation and the loop settled
    # above the limit (≈0.84 here).
    res = soft_limit_mismatch_run()
    assert np.mean(res.y[-50:, 0]) <= 0.8 + 0.01


# --------------------------------------------------------------------------------------
# Terminal conditions and holds
# --------------------------------------------------------------------------------------


def test_terminal_output_reaches_setpoint() -> None:
    plant = wood_berry().discretize(1.0)
    mpc = MPC(plant, WB_SETTINGS.replace(terminal="output"))
    res = simulate(plant, Valve(0.0, n_inputs=2), mpc, 400, setpoint=[0.5, -0.3])
    assert np.all(res.success)
    np.testing.assert_allclose(res.y[-1], [0.5, -0.3], atol=1e-6)
    # from rest (b = 0) the plan's final input u(k+M−1) has its steady state at the setpoint
    fresh = MPC(plant, WB_SETTINGS.replace(terminal="output"))
    first = fresh.step(np.zeros(2), [0.5, -0.3])
    u_final = first.moves.sum(axis=0)
    np.testing.assert_allclose(plant.steady_state_gain() @ u_final, [0.5, -0.3], atol=1e-8)
    unconstrained = MPC(plant, WB_SETTINGS).step(np.zeros(2), [0.5, -0.3])
    u_free = unconstrained.moves.sum(axis=0)
    assert not np.allclose(plant.steady_state_gain() @ u_free, [0.5, -0.3], atol=1e-3)


def assert_holds(results: list[StepResult], previous: list[np.ndarray]) -> None:
    for res, prev in zip(results, previous, strict=True):
        if res.success:
            continue
        np.testing.assert_array_equal(res.command, prev)
        assert res.message
        assert np.isnan(res.objective)
        np.testing.assert_array_equal(res.moves, 0.0)


def run_steps(mpc: MPC, ys: list[np.ndarray], r: Any) -> tuple[list[StepResult], list[np.ndarray]]:
    results, previous = [], []
    for y in ys:
        previous.append(mpc.last_command)
        results.append(mpc.step(y, r))
    return results, previous


def test_terminal_output_infeasible_holds_and_says_so() -> None:
    """The setpoint needs u = 0.5 but the input stops at 0.2: the terminal equality is
    infeasible every step, so the controller holds its command and reports it."""
    plant = siso(gain=2.0).discretize(1.0)
    mpc = MPC(plant, prediction_horizon=10, terminal="output", input_min=-0.2, input_max=0.2)
    mpc.reset(u0=[0.1])
    results, previous = run_steps(mpc, [np.zeros(1)] * 10, [1.0])
    assert all(not res.success for res in results)
    assert all(res.status == "infeasible" for res in results)
    assert all("held" in res.message for res in results)
    assert_holds(results, previous)
    np.testing.assert_array_equal(mpc.last_command, [0.1])


def test_terminal_output_non_square_infeasible() -> None:
    """One input cannot put two outputs at independent setpoints in steady state."""
    plant = TransferMatrix([[1.0], [2.0]], [[3.0], [4.0]], [[1.0], [0.5]]).discretize(1.0)
    mpc = MPC(plant, prediction_horizon=10, control_horizon=2, terminal="output")
    results, previous = run_steps(mpc, [np.zeros(2)] * 5, [1.0, -1.0])
    assert sum(not res.success for res in results) >= 4
    assert_holds(results, previous)
    assert all(res.status == "infeasible" for res in results if not res.success)


@pytest.mark.parametrize(("M", "N"), [(1, None), (2, None), (3, 6), (3, 12), (5, 8)])
def test_terminal_state_plans_end_at_steady_state(M: int, N: int | None) -> None:
    """With ``terminal="state"`` every applied plan reaches the steady state of its final
    input at step N: the simulated prediction is constant from then on. Steps that cannot
    meet it hold (here a measurement drop-out knocks the state off its planned path)."""
    plant = TransferMatrix([[2.0, 1.0], [0.5, -1.0]], [[5.0, 3.0], [4.0, 6.0]], [[1.0, 2.0], [0.0, 3.0]])
    model = plant.discretize(1.0)
    P = 12
    Nt = P if N is None else N
    s = MPCSettings(prediction_horizon=P, control_horizon=M, terminal="state", terminal_step=N)
    ctrl, twin = MPC(model, s), MPC(model, s)
    rng = np.random.default_rng(M)
    results, previous, moved = [], [], 0
    for k in range(25):
        y = np.array([np.nan, 0.0]) if k == 4 else rng.normal(scale=0.1, size=2)
        previous.append(ctrl.last_command)
        res = ctrl.step(y, [1.0, 0.5])
        results.append(res)
        if res.success:
            ys, _ = twin.predict(res.moves, y)
            np.testing.assert_allclose(ys[Nt - 1 :], np.tile(ys[-1], (P - Nt + 1, 1)), rtol=0, atol=1e-7)
            moved += int(np.any(np.abs(res.moves) > 1e-6))
        twin.step(y, [1.0, 0.5])
    assert_holds(results, previous)
    assert results[4].status == "bad_measurement"
    for res in results:
        if not res.success and res.status != "bad_measurement":
            assert res.status == "infeasible"
    if M >= 3:
        assert moved > 0  # enough moves to reach a new steady state: the constraint is not vacuous


def test_terminal_state_with_one_move_can_only_hold() -> None:
    """From rest with M = 1, x̂(k+P) = x_ss(u) forces Δu = 0 on a lag with dead time: the
    controller may never move, and must never break the equality to do so."""
    model = siso(delay=2.5).discretize(1.0)
    mpc = MPC(model, prediction_horizon=10, terminal="state")
    results, previous = run_steps(mpc, [np.zeros(1)] * 5, [1.0])
    assert_holds(results, previous)
    for res in results:
        if res.success:
            np.testing.assert_allclose(res.moves, 0.0, atol=1e-9)
            np.testing.assert_allclose(res.command, 0.0, atol=1e-9)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_bad_measurement_holds_last_command(bad: float) -> None:
    plant = wood_berry().discretize(1.0)
    mpc = MPC(plant, WB_SETTINGS)
    first = mpc.step(np.zeros(2), [1.0, 0.0])
    assert first.success and np.any(first.command != 0)
    res = mpc.step(np.array([0.1, bad]), [1.0, 0.0])
    assert res.status == "bad_measurement"
    assert not res.success
    assert res.message
    np.testing.assert_array_equal(res.command, first.command)
    np.testing.assert_array_equal(res.intended, first.intended)
    np.testing.assert_array_equal(res.moves, 0.0)
    assert np.isnan(res.objective)
    np.testing.assert_array_equal(mpc.last_command, first.command)
    # and it recovers on the next good measurement
    assert mpc.step(np.zeros(2), [1.0, 0.0]).success


def test_bad_measurement_in_closed_loop_is_recorded() -> None:
    class Dropout:
        """An MPC whose measurements go missing for samples 20..22."""

        def __init__(self, inner: MPC) -> None:
            self.inner, self.k = inner, 0
            self.n_inputs, self.n_outputs = inner.n_inputs, inner.n_outputs

        def reset(self, u0: Any = None, command0: Any = None) -> None:
            self.inner.reset(u0, command0)
            self.k = 0

        def step(self, y: Measurement, r: Any = None) -> StepResult:
            self.k += 1
            return self.inner.step(np.full_like(y.outputs, np.nan) if 21 <= self.k <= 23 else y, r)

    plant = wood_berry().discretize(1.0)
    res = simulate(plant, Valve(0.0, n_inputs=2), Dropout(MPC(plant, WB_SETTINGS)), 60, setpoint=[0.3, 0.0])
    assert list(res.status[20:23]) == ["bad_measurement"] * 3
    assert not res.success[20:23].any() and res.success[:20].all() and res.success[23:].all()
    np.testing.assert_array_equal(res.c[20:23], np.tile(res.c[19], (3, 1)))


def test_commands_within_command_limits_when_input_limits_wider() -> None:
    plant = siso().discretize(1.0)
    mpc = MPC(plant, prediction_horizon=10, input_min=-5, input_max=5, command_min=-0.3, command_max=0.3)
    for _ in range(10):
        res = mpc.step(np.zeros(1), [3.0])
        assert -0.3 <= res.command[0] <= 0.3


def test_input_limits_default_to_command_limits() -> None:
    plant = siso().discretize(1.0)
    mpc = MPC(plant, command_min=-0.5, command_max=0.25)
    np.testing.assert_array_equal(mpc.input_min, [-0.5])
    np.testing.assert_array_equal(mpc.input_max, [0.25])
    for _ in range(20):
        res = mpc.step(np.zeros(1), [10.0])
        assert res.intended[0] <= 0.25
    assert res.intended[0] == pytest.approx(0.25)


def test_docstring_example_and_types() -> None:
    plant = siso(10.0 / 5.0, 10.0, 1.0).discretize(1.0)
    mpc = MPC(plant, prediction_horizon=10, move_weight=0.1, input_min=-1, input_max=1)
    res = mpc.step(np.array([0.0]), setpoint=np.array([0.5]))
    assert isinstance(res, StepResult)
    assert res.command.shape == (1,) and res.moves.shape == (1, 1)
    assert res.status == "optimal" and res.success


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"prediction_horizon": 5, "control_horizon": 6}, "control_horizon"),
        ({"prediction_horizon": 0}, "prediction_horizon"),
        ({"control_horizon": 0}, "control_horizon"),
        ({"output_weight": -1.0}, "output_weight[0]"),
        ({"output_weight": [1.0, -0.1]}, "output_weight[1]"),
        ({"move_weight": [0.1, -0.2]}, "move_weight[1]"),
        ({"irv_weight": -0.5}, "irv_weight[0]"),
        ({"terminal_weight": -1.0}, "terminal_weight"),
        ({"input_min": 1.0, "input_max": 1.0}, "input_max[0]"),
        ({"input_min": [0.0, 2.0], "input_max": [1.0, 1.0]}, "input_max[1]"),
        ({"input_min": -1.0, "input_max": 1.0, "command_min": 1.0, "command_max": 0.0}, "command_max[0]"),
        ({"output_min": 1.0, "output_max": 0.0}, "output_max[0]"),
        ({"move_max": 0.0}, "move_max[0]"),
        ({"move_weight": [0.1, 0.1, 0.1]}, "move_weight"),
        ({"output_weight": [1.0]}, "output_weight"),
        ({"irv": [0.0, 0.0, 0.0]}, "irv"),
        ({"input_max": [1.0]}, "input_max"),
        ({"setpoint": [1.0, 2.0, 3.0]}, "setpoint"),
        ({"terminal": "final"}, "terminal"),
        ({"terminal_weight": np.eye(3)}, "terminal_weight"),
        ({"soft_quadratic_penalty": 0.0}, "soft_quadratic_penalty"),
        ({"prediction_horizon": 4, "terminal": "state", "terminal_step": 5}, "terminal_step"),
    ],
)
def test_validation_errors_name_the_field(kwargs: dict[str, Any], field: str) -> None:
    plant = wood_berry().discretize(1.0)
    with pytest.raises(ValidationError) as info:
        MPC(plant, **kwargs)
    assert info.value.field == field
    assert str(info.value).startswith(field)
    with pytest.raises(ValidationError):  # same through a settings object
        MPC(plant, MPCSettings(**kwargs))


def test_unknown_override_keyword_rejected() -> None:
    plant = siso().discretize(1.0)
    with pytest.raises(ValidationError) as info:
        MPC(plant, horizon=10)
    assert info.value.field == "horizon"


def test_model_must_be_linear_model() -> None:
    with pytest.raises(ValidationTypeError) as info:
        MPC(siso())  # a TransferMatrix, not discretised
    assert info.value.field == "model"


def test_fractional_horizon_rejected() -> None:
    plant = siso().discretize(1.0)
    with pytest.raises(ValidationError) as info:
        MPC(plant, prediction_horizon=10.5)
    assert info.value.field == "prediction_horizon"


def test_step_validates_shapes() -> None:
    mpc = MPC(wood_berry().discretize(1.0), WB_SETTINGS)
    with pytest.raises(ValidationError) as info:
        mpc.step(np.zeros(3))
    assert info.value.field == "measurement"
    with pytest.raises(ValidationError) as info:
        mpc.step(np.zeros(2), setpoint=[0.0, np.nan])
    assert info.value.field.startswith("setpoint")
    with pytest.raises(ValidationError) as info:
        mpc.cost(np.zeros((2, 3)), np.zeros(2))
    assert info.value.field == "moves"


# --- the kept predictions (condense.prediction) ---------------------------------------------------


def _prediction_arrays(pr: Any) -> list[np.ndarray]:
    import dataclasses

    return [getattr(pr, f.name) for f in dataclasses.fields(pr)]


def test_kept_prediction_is_the_computed_one_and_read_only() -> None:
    from backlash_mpc.control import condense

    rng = np.random.default_rng(3)
    A, B, C = 0.3 * rng.standard_normal((4, 4)), rng.standard_normal((4, 2)), rng.standard_normal((3, 4))
    first = condense.prediction(A, B, C, 6, 2, 6, True)
    again = condense.prediction(A.copy(), B.copy(), C.copy(), 6, 2, 6, True)
    assert again is first  # (kept: equal bytes, equal scalars)
    fresh = condense._compute_prediction(A, B, C, 6, 2, 6, True)
    for kept, new in zip(_prediction_arrays(first), _prediction_arrays(fresh), strict=True):
        assert np.array_equal(kept, new)
        assert not kept.flags.writeable
        with pytest.raises(ValueError):
            kept[...] = 0.0


@pytest.mark.parametrize(
    "change",
    ["A", "B", "C", "P", "M", "terminal_step", "steady_state", "A shape"],
)
def test_kept_prediction_not_reused_for_another_problem(change: str) -> None:
    """Each thing the prediction depends on is in the key: after the first problem is kept,
    a problem that differs from it in one of them (by one entry of a matrix by 1e-9) gets its
    own prediction, the one computed afresh."""
    from backlash_mpc.control import condense

    rng = np.random.default_rng(11)
    A, B, C = 0.3 * rng.standard_normal((4, 4)), rng.standard_normal((4, 2)), rng.standard_normal((3, 4))
    args: dict[str, Any] = dict(A=A, B=B, C=C, P=6, M=2, terminal_step=5, steady_state=False)
    condense.prediction(**args)  # kept
    other = dict(args)
    if change in ("A", "B", "C"):
        X = args[change].copy()
        X[1, 1] += 1e-9
        other[change] = X
    elif change == "A shape":  # the same bytes in another shape (and B, C to fit it)
        other.update(A=A.reshape(2, 8)[:, :2].copy(), B=B[:2].copy(), C=C[:, :2].copy())
    elif change == "steady_state":
        other["steady_state"] = True
    else:
        other[change] = args[change] - 1
    got = condense.prediction(**other)
    want = condense._compute_prediction(**other)
    for g, w in zip(_prediction_arrays(got), _prediction_arrays(want), strict=True):
        assert g.shape == w.shape and np.array_equal(g, w)
    base = condense._compute_prediction(**args)
    assert any(
        g.shape != b.shape or not np.array_equal(g, b)
        for g, b in zip(_prediction_arrays(got), _prediction_arrays(base), strict=True)
    )


def test_kept_predictions_bounded() -> None:
    from backlash_mpc.control import condense

    rng = np.random.default_rng(5)
    B, C = rng.standard_normal((3, 1)), rng.standard_normal((1, 3))
    for k in range(condense.PREDICTION_CACHE_SIZE + 3):
        condense.prediction(0.1 * (k + 1) * np.eye(3), B, C, 4, 1, 4, False)
    assert len(condense._predictions) <= condense.PREDICTION_CACHE_SIZE


def test_controllers_on_one_model_step_as_if_each_alone() -> None:
    """Two controllers on plants that differ in one gain, built one after the other, step as
    each built in a fresh process would (its prediction computed afresh)."""
    from backlash_mpc.control import condense

    def make(gain: float) -> MPC:
        plant = TransferMatrix([[gain, 1.0]], [[10.0, 5.0]], [[1.0, 2.0]]).discretize(1.0)
        return MPC(plant, prediction_horizon=12, move_weight=0.1, input_min=-1, input_max=1)

    def steps(mpc: MPC) -> list[np.ndarray]:
        return [mpc.step(np.array([0.1 * k]), setpoint=np.array([0.5])).command for k in range(5)]

    first, second = steps(make(2.0)), steps(make(2.5))
    condense._predictions.clear()
    alone = steps(make(2.5))
    assert all(np.array_equal(a, b) for a, b in zip(second, alone, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
