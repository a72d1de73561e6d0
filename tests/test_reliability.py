"""Reliability: faults in the loop never reach the valves as bad commands, and every
fallback is reported.

The fault campaign runs more than 10,000 closed-loop steps over random plants, limits,
backlash, noise, tunings and every strategy. It injects the faults below, each at a known
step:

- a NaN or inf measurement;
- a solver exception inside the DAQP call;
- a solver exit status of "iteration limit", "time limit" or "infeasible";
- a terminal constraint that the plant cannot meet (genuinely infeasible problems);
- model mismatch (the controller's model is wrong).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from backlash_mpc import MPCSettings, StepChange, TransferMatrix, Valve, build_strategy, metrics
from backlash_mpc.control.base import Measurement
from backlash_mpc.control.compensators import CompensatedController
from backlash_mpc.control.mpc import MPC
from backlash_mpc.control.solvers import DaqpSolver, SolverOptions
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim.simulation import simulate

STRATEGIES = ["ideal", "standard", "retuned", "inverse", "miqp"]


class FlakySolve:
    """Wraps a DaqpSolver's raw solve and fails on the calls it is told to."""

    def __init__(self, solver: DaqpSolver, faults: dict[int, str]) -> None:
        self.raw_solve = solver.raw_solve
        self.faults = faults
        self.calls = 0
        solver.raw_solve = self  # type: ignore[method-assign]

    def __call__(self) -> Any:
        k = self.calls
        self.calls += 1
        kind = self.faults.get(k)
        if kind == "raise":
            raise RuntimeError("injected solver crash")
        x, fval, flag, nodes, iterations, solve_time = self.raw_solve()
        if kind == "iterlimit":
            return x * np.nan, fval, -4, nodes, iterations, solve_time
        if kind == "timelimit":
            return x, 1e30, -7, nodes, iterations, solve_time
        if kind == "infeasible":
            return x, fval, -1, nodes, iterations, solve_time
        if kind == "nan_optimal":  # a solver that claims success with a broken point
            return x * np.nan, fval, 1, nodes, iterations, solve_time
        if kind == "inexact":  # DAQP's exit flag 4
            return x, fval, 4, nodes, iterations, solve_time
        return x, fval, flag, nodes, iterations, solve_time


@dataclass
class FaultyMeasurement:
    """A controller wrapper that corrupts the measurement on chosen steps."""

    inner: Any
    faults: dict[int, float]
    k: int = 0
    n_inputs: int = field(init=False)
    n_outputs: int = field(init=False)

    def __post_init__(self) -> None:
        self.n_inputs = self.inner.n_inputs
        self.n_outputs = self.inner.n_outputs

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        self.k = 0
        self.inner.reset(u0, command0)

    def step(self, measurement: Measurement, r: Any = None) -> Any:
        bad = self.faults.get(self.k)
        self.k += 1
        if bad is not None:
            y = np.array(measurement.outputs)
            y[0] = bad
            measurement = Measurement(y, measurement.positions, measurement.measured_disturbances)
        return self.inner.step(measurement, r)


def _mpc_of(controller: Any) -> MPC:
    return controller.controller if isinstance(controller, CompensatedController) else controller


def random_case(rng: np.random.Generator) -> dict[str, Any]:
    m = int(rng.integers(1, 4))
    p = int(rng.integers(1, 4))
    gain = rng.uniform(0.5, 3.0, (p, m)) * rng.choice([-1.0, 1.0], (p, m))
    tau = rng.uniform(2.0, 15.0, (p, m))
    delay = rng.uniform(0.0, 4.0, (p, m))
    plant = TransferMatrix(gain, tau, delay).discretize(1.0)
    cmin = -rng.uniform(0.2, 1.0, m)
    cmax = rng.uniform(0.2, 1.0, m)
    half = (cmax - cmin) / 2
    backlash = np.where(rng.random(m) < 0.7, rng.uniform(0.0, 0.2, m) * half, 0.0)
    M = int(rng.integers(1, 4))
    move_max = np.maximum(rng.uniform(0.05, 0.5, m), 1.5 * backlash)  # the MIQP needs moves ≥ d
    settings = MPCSettings(
        prediction_horizon=int(rng.integers(max(M, 5), 16)),
        control_horizon=M,
        output_weight=rng.uniform(0.2, 2.0, p),
        move_weight=rng.uniform(0.01, 1.0, m),
        irv_weight=rng.uniform(0.0, 0.5, m),
        move_max=move_max,
        terminal="output" if rng.random() < 0.1 else "none",
        solver_options=SolverOptions(time_limit=1e-6 if rng.random() < 0.1 else None),
    )
    # model mismatch half of the time: the controller's gains are off by up to ±40 %
    model = plant
    if rng.random() < 0.5:
        model = TransferMatrix(gain * rng.uniform(0.6, 1.4, (p, m)), tau, delay).discretize(1.0)
    return {
        "plant": plant,
        "model": model,
        "valve": Valve(backlash, cmin, cmax),
        "settings": settings,
        "noise": rng.uniform(0.0, 0.02),
        "m": m,
        "p": p,
    }


def test_fault_campaign_never_hands_the_valve_a_bad_command() -> None:
    rng = np.random.default_rng(20261214)
    steps = 250
    total_steps = 0
    faults_by_kind: collections.Counter[str] = collections.Counter()
    fallbacks_by_status: collections.Counter[str] = collections.Counter()
    trials = 0
    while total_steps < 10_000:
        case = random_case(rng)
        name = STRATEGIES[trials % len(STRATEGIES)]
        trials += 1
        extra = {"retuned_move_weight": 10.0} if name == "retuned" else {}
        strategy = build_strategy(
            name, Plant(case["plant"], case["valve"]), case["settings"], model=case["model"], **extra
        )
        mpc = _mpc_of(strategy.controller)
        solver = mpc._solver
        assert isinstance(solver, DaqpSolver)
        solver_faults = {
            int(k): str(rng.choice(["raise", "iterlimit", "timelimit", "infeasible", "nan_optimal"]))
            for k in rng.choice(steps, size=int(rng.integers(0, 8)), replace=False)
        }
        FlakySolve(solver, solver_faults)
        meas_faults = {
            int(k): float(rng.choice([np.nan, np.inf, -np.inf]))
            for k in rng.choice(steps, size=int(rng.integers(0, 6)), replace=False)
        }
        # the measurement faults come first: on those steps the solver is not called at all
        controller = FaultyMeasurement(strategy.controller, meas_faults)
        dist = [
            StepChange(
                case["plant"].input_names[0],
                at_sample=int(rng.integers(1, 50)),
                value=float(rng.uniform(-0.1, 0.1)),
            )
        ]
        res = simulate(
            case["plant"],
            strategy.valve,
            controller,
            steps,
            disturbances=dist,
            noise_std=case["noise"],
            seed=int(rng.integers(0, 1000)),
            strategy=name,
        )
        total_steps += steps
        # never a NaN, never outside the command limits
        assert np.all(np.isfinite(res.c))
        assert np.all(res.c >= res.command_min - 1e-12) and np.all(res.c <= res.command_max + 1e-12)
        assert metrics.max_command_violation(res) == 0.0
        assert np.all(np.isfinite(res.v))
        # every injected measurement fault is reported as such, and held
        for k in meas_faults:
            assert res.status[k] == "bad_measurement" and not res.success[k]
            assert np.array_equal(res.c[k], res.c[k - 1] if k else res.c[k])
            faults_by_kind["measurement"] += 1
        # every injected solver fault is reported (hold) with the matching status
        call = 0
        expected = {
            "raise": "failed",
            "iterlimit": "failed",
            "nan_optimal": "failed",
            "timelimit": "time_limit",
            "infeasible": "infeasible",
        }
        for k in range(steps):
            if k in meas_faults:
                continue
            kind = solver_faults.get(call)
            call += 1
            if kind is None:
                continue
            faults_by_kind[kind] += 1
            assert not res.success[k], (name, k, kind, res.status[k])
            assert res.status[k] == expected[kind], (name, k, kind, res.status[k])
            if k > 0:
                np.testing.assert_array_equal(res.c[k], res.c[k - 1])
        # held steps are counted in the metrics, by status
        summary = metrics.summary(res)
        assert summary["fallbacks"] == int(np.count_nonzero(~res.success))
        assert sum(summary["fallback_statuses"].values()) == summary["fallbacks"]
        fallbacks_by_status.update(summary["fallback_statuses"])
        # a held step keeps the last command exactly
        for k in np.flatnonzero(~res.success):
            if k > 0:
                np.testing.assert_array_equal(res.c[k], res.c[k - 1])
    print(
        f"\nfault campaign: {trials} runs, {total_steps} steps; injected {dict(faults_by_kind)}; "
        f"fallbacks by status {dict(fallbacks_by_status)}"
    )
    assert total_steps >= 10_000
    assert faults_by_kind["measurement"] > 0 and faults_by_kind["raise"] > 0
    # genuine infeasibility (terminal constraints, mismatch) and time limits happened too
    assert fallbacks_by_status["infeasible"] > faults_by_kind["infeasible"]


def test_an_inexact_optimum_is_applied_and_reported_as_feasible() -> None:
    """DAQP's exit flag 4 (optimal, but found after cycling) is applied as "feasible": the
    same command as the plain optimum here, within the limits, and said so."""
    model = TransferMatrix([[1.5]], [[5.0]], [[1.0]]).discretize(1.0)
    settings = MPCSettings(prediction_horizon=10, input_min=-1.0, input_max=1.0, setpoint=[0.5])
    plain, flagged = MPC(model, settings), MPC(model, settings)

    assert isinstance(flagged._solver, DaqpSolver)
    FlakySolve(flagged._solver, {k: "inexact" for k in range(3)})
    for y in ([0.0], [0.1], [0.3]):
        a, b = plain.step(y), flagged.step(y)
        assert a.status == "optimal" and b.status == "feasible" and b.success
        assert "inexact" in b.message
        np.testing.assert_array_equal(a.command, b.command)


def test_nan_setpoint_is_rejected_with_a_clear_error() -> None:
    plant = TransferMatrix([[1.0]], [[5.0]], [[1.0]]).discretize(1.0)
    mpc = MPC(plant, MPCSettings(prediction_horizon=5))
    with pytest.raises(ValueError, match="setpoint"):
        mpc.step(np.zeros(1), setpoint=[np.nan])


def test_same_seed_gives_bit_identical_trajectories() -> None:
    rng = np.random.default_rng(3)
    case = random_case(rng)
    runs = []
    for _ in range(2):
        strategy = build_strategy(
            "miqp",
            Plant(case["plant"], case["valve"]),
            case["settings"].replace(terminal="none", solver_options=SolverOptions()),
            model=case["model"],
        )
        runs.append(
            strategy.run(
                200,
                noise_std=0.01,
                seed=7,
                disturbances=[StepChange(case["plant"].input_names[0], at_sample=5, value=0.05)],
            )
        )
    a, b = runs
    for name in ("y", "y_measured", "u", "c", "v", "objective", "nodes"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert list(a.status) == list(b.status)
    sa, sb = metrics.summary(a), metrics.summary(b)
    timing = {"solve_time_median_s", "solve_time_p95_s", "solve_time_max_s"}
    assert {k: v for k, v in sa.items() if k not in timing} == {
        k: v for k, v in sb.items() if k not in timing
    }


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"time_limit": -1.0}, "time_limit"),
        ({"time_limit": 0.0}, "time_limit"),
        ({"rel_subopt": float("nan")}, "rel_subopt"),
        ({"iter_limit": 0}, "iter_limit"),
    ],
)
def test_solver_options_are_validated(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        SolverOptions(**kwargs)


@pytest.mark.parametrize(
    ("args", "field"),
    [((3, 1, 0.1), "channel"), (("u1", -1, 0.1), "at_sample"), (("u1", 1, float("inf")), "value")],
)
def test_step_changes_are_validated(args: tuple[Any, ...], field: str) -> None:
    channel, at_sample, value = args
    with pytest.raises((ValueError, TypeError), match=field):
        StepChange(channel, at_sample=at_sample, value=value)


def test_a_step_change_names_its_sample_index() -> None:
    # main: StepChange("feed", 10, 0.1) left open whether 10 was a sample or a time in minutes
    with pytest.raises(TypeError):
        StepChange("feed", 10, 0.1)  # type: ignore[misc]
    assert StepChange("feed", at_sample=10, value=0.1).at_sample == 10
