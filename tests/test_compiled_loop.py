"""The closed loop compiled end to end (``simulate(..., compiled_loop=True)``, the default)
against the same loop sample by sample (``compiled_loop=False``, the reference): the same
trajectories, statuses and nodes, the controller, plant and valves left in the same state,
also where steps in the middle are not optimal (a hold, then the compiled loop again), and
the sample-by-sample path wherever the compiled loop does not apply.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from backlash_mpc import (
    MIQPMPC,
    MPC,
    LinearModel,
    SolverOptions,
    StepChange,
    TransferMatrix,
    Valve,
    ValveChange,
)
from backlash_mpc.fast import daqp_c as _daqp_c
from backlash_mpc.fast import loader as _compiled
from backlash_mpc.fast.kernel import _plant_product
from backlash_mpc.sim import simulation as sim_module
from backlash_mpc.sim.simulation import PLANT_WIDTH, PlantRows, PlantSimulator, simulate
from backlash_mpc.workflow.runner import scenario_strategy
from backlash_mpc.workflow.scenario import scenario_from_dict
from backlash_mpc.workflow.studyset import load_study_set

pytestmark = pytest.mark.skipif(
    not (_compiled.available()[0] and _daqp_c.available()[0]),
    reason=f"compiled step off here: {_compiled.available()[1] or _daqp_c.available()[1]}",
)


def assert_same_runs(a: Any, b: Any) -> None:
    """Two results of one closed loop: the same to round-off, the same statuses and nodes."""
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.success, b.success)
    np.testing.assert_array_equal(a.nodes, b.nodes)
    for name in ("y", "y_measured", "u", "c", "v"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(a.objective, b.objective, rtol=1e-11, atol=1e-12)  # (NaN on holds)
    assert np.all(a.solve_time >= 0) and np.all(b.solve_time >= 0)


def counted(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, int]]:
    """Each compiled stretch as (first sample, the sample it stopped at)."""
    seen: list[tuple[int, int]] = []
    original = sim_module._compiled_samples

    def spy(sim: Any, controller: Any, fast: Any, rule: Any, k0: int, *rest: Any) -> Any:
        k, first = original(sim, controller, fast, rule, k0, *rest)
        seen.append((k0, k))
        return k, first

    monkeypatch.setattr(sim_module, "_compiled_samples", spy)
    return seen


def both(make: Any, steps: int, **kwargs: Any) -> tuple[Any, Any, Any, Any]:
    """One loop sample by sample, then compiled: the results and the two controllers."""
    slow_model, slow_valve, slow = make()
    reference = simulate(slow_model, slow_valve, slow, steps, compiled_loop=False, **kwargs)
    model, valve, fast = make()
    result = simulate(model, valve, fast, steps, **kwargs)
    return result, reference, fast, slow


@pytest.mark.parametrize("label", ["shell", "wood-berry"])
@pytest.mark.parametrize("strategy", ["ideal", "standard", "miqp"])
def test_the_cycle_map_s_loops_are_the_same_compiled(
    label: str, strategy: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    study = dict(load_study_set("cycle-map").studies)[label]
    run = study.runs[len(study.runs) // 2 + 1]  # a point in the middle of the grid
    sc = dataclasses.replace(scenario_from_dict(run.data), steps=600)
    seen = counted(monkeypatch)

    def make() -> tuple[Any, Any, Any]:
        st = scenario_strategy(sc, strategy)
        return st.plant.model, st.plant.valve, st.controller

    kwargs = dict(
        disturbances=sc.disturbances,
        setpoint=sc.settings.setpoint,
        setpoint_changes=sc.setpoint_changes,
        noise_std=sc.noise_std,
        seed=sc.seed,
    )  # (as runner.simulate_scenario runs it)
    result, reference, fast, slow = both(make, sc.steps, **kwargs)
    assert seen and seen[0] == (0, sc.steps)  # all of it in one compiled stretch
    assert_same_runs(result, reference)
    np.testing.assert_allclose(fast._theta, slow._theta, rtol=0, atol=1e-10)
    assert fast._k == slow._k == sc.steps
    np.testing.assert_array_equal(fast.last_command, slow.last_command)
    np.testing.assert_array_equal(fast.last_intended, slow.last_intended)


def _plant() -> tuple[Any, Any]:
    model = TransferMatrix([[2.0, 0.5], [0.4, 1.5]], [[10.0, 6.0], [8.0, 12.0]], [[1.0, 2.0], [2.0, 1.0]])
    return model.discretize(1.0), Valve([0.02, 0.0], -1.0, 1.0)


@pytest.mark.parametrize("sticky", [False, True])
def test_steps_that_are_not_optimal_are_finished_as_step_would_and_the_loop_goes_on(
    sticky: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An MIQP whose iteration limit fails some steps (held, NaN objective), with a backlash
    or a stiction valve, measurement noise, disturbances and setpoint changes."""

    def make() -> tuple[Any, Any, Any]:
        model, valve = _plant()
        if sticky:
            valve = Valve([0.0, 0.0], -1.0, 1.0, stiction_static=[0.03, 0.0], stiction_dynamic=[0.01, 0.0])
        ctrl = MIQPMPC(
            model,
            valve=valve,
            prediction_horizon=12,
            control_horizon=2,
            solver_options=SolverOptions(iter_limit=5),
        )
        return model, valve, ctrl

    seen = counted(monkeypatch)
    kwargs = dict(
        setpoint=[0.3, -0.2],
        setpoint_changes=[StepChange("y1", at_sample=60, value=-0.4)],
        disturbances=[StepChange("u2", at_sample=30, value=0.05)],
        noise_std=0.002,
        seed=3,
    )
    result, reference, fast, slow = both(make, 150, **kwargs)
    held = set(np.flatnonzero(~reference.success).tolist())
    assert {"optimal", "failed"} <= set(reference.status)  # holds in the middle to go through
    assert any(k0 - 1 in held and k > k0 for k0, k in seen)  # compiled again after a hold
    assert_same_runs(result, reference)
    np.testing.assert_allclose(fast._theta, slow._theta, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(fast.direction, slow.direction)
    # the controller goes on from where the loop left it as from the reference's state
    y = np.array([0.1, 0.0])
    a, b = fast.step(y, [0.0, 0.0]), slow.step(y, [0.0, 0.0])
    assert a.status == b.status
    np.testing.assert_allclose(a.command, b.command, rtol=0, atol=1e-12)


def _matrices(rng: np.random.Generator) -> list[np.ndarray]:
    """Stacked plant matrices: a delay chain's (shifts, a few full rows), sparse rows of up
    to PLANT_WIDTH nonzeros, and one row wider (BLAS then), with an empty row and column."""
    chain = np.eye(12, 15, k=-1)
    chain[0, :3], chain[5, 12:] = rng.standard_normal(3), rng.standard_normal(3)
    sparse = np.zeros((9, 30))
    for i in (0, 1, 2, 5, 6, 7, 8):  # (row 3 empty)
        cols = rng.choice([c for c in range(30) if c != 7], rng.integers(1, PLANT_WIDTH), replace=False)
        sparse[i, cols] = rng.standard_normal(len(cols))  # (column 7 empty)
    sparse[4, 8 : 8 + PLANT_WIDTH] = rng.standard_normal(PLANT_WIDTH)
    wide = sparse.copy()
    wide[4, 8 : 9 + PLANT_WIDTH] = rng.standard_normal(PLANT_WIDTH + 1)
    return [chain, sparse, wide]


@pytest.mark.parametrize("seed", range(5))
def test_the_plant_s_products_are_the_same_on_both_paths(seed: int) -> None:
    """PlantRows' product (the sample-by-sample path's) is M z to round-off, and the compiled
    loop's product of the same rows is the same bit for bit, on the nonzeros up to
    PLANT_WIDTH a row and by BLAS beyond."""
    rng = np.random.default_rng(seed)
    for M, dense in zip(_matrices(rng), [False, False, True], strict=True):
        rows = PlantRows(M)
        assert rows.dense == dense
        z = rows.buffer()
        for _ in range(20):
            z[:-1] = rng.standard_normal(M.shape[1]) * 10.0 ** rng.integers(-3, 4, M.shape[1])
            ours = rows.product(z)
            np.testing.assert_allclose(ours, M @ z[:-1], rtol=1e-13, atol=1e-13 * np.abs(z).max())
            compiled = np.full(M.shape[0], np.nan)
            _plant_product(rows.M, rows.dense, rows.nonzeros, z, compiled)
            np.testing.assert_array_equal(compiled, ours)
            assert z[-1] == 0.0


def test_a_dense_plant_s_loop_is_the_same_compiled() -> None:
    """A plant whose rows are wider than PLANT_WIDTH (a dense state-space model, with
    disturbance channels): the compiled loop and the sample-by-sample path alike, bit for
    bit in the commands."""
    rng = np.random.default_rng(7)
    n = PLANT_WIDTH + 4
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = q @ np.diag(rng.uniform(0.5, 0.95, n)) @ q.T
    B, C, Bd, Cd = (rng.standard_normal(shape) for shape in ((n, 2), (2, n), (n, 1), (2, 1)))
    model = LinearModel(A, B, C, 1.0, B_d=Bd, C_d=Cd)
    sim = PlantSimulator(model, Valve([0.02, 0.0], -1.0, 1.0), 5)
    assert sim._rows.dense

    def make() -> tuple[Any, Any, Any]:
        valve = Valve([0.02, 0.0], -1.0, 1.0)
        return model, valve, MIQPMPC(model, valve=valve, prediction_horizon=10, control_horizon=2)

    kwargs = dict(
        setpoint=[0.2, -0.1],
        disturbances=[StepChange(model.disturbance_names[0], at_sample=20, value=0.3)],
        noise_std=0.001,
        seed=1,
    )
    result, reference, fast, slow = both(make, 80, **kwargs)
    assert_same_runs(result, reference)
    np.testing.assert_array_equal(result.y, reference.y)
    np.testing.assert_array_equal(fast.last_command, slow.last_command)


def test_the_loop_runs_sample_by_sample_where_it_does_not_apply(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = counted(monkeypatch)
    model, valve = _plant()
    ctrl = MPC(model, valve=valve, prediction_horizon=10)
    simulate(model, valve, ctrl, 20, compiled_loop=False)
    ctrl.compiled = False  # the numpy path
    simulate(model, valve, ctrl, 20)
    worn = Valve([0.02, 0.0], -1.0, 1.0, changes=[ValveChange(10, backlash=[0.04, 0.0])])
    assert worn.per_sample_rule() is None  # (bands that change during the run)
    ctrl.compiled = True
    a = simulate(model, worn, ctrl, 20)
    assert not seen
    simulate(model, valve, ctrl, 20)
    assert seen == [(0, 20)]
    assert a.backlash.tolist() == [0.02, 0.0]  # (the run's bands at its start)
