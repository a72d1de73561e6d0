"""The stiction hybrid MPC's compiled step (``fast.kernel.stiction_kernel``) against its numpy
path, as ``test_compiled_hybrid`` does for the play operator: two controllers built alike, one
with ``compiled = False``, through the same measurements (and valve readbacks); every field of
every ``StepResult``, the internal state and the applied plan must agree, and the kernel must
really have run (its calls counted).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backlash_mpc import MPCSettings
from backlash_mpc.control.hybrid import HybridMPC
from backlash_mpc.errors import ValidationError
from backlash_mpc.fast.abi import NOT_FINITE_POINT, UPDATE_FAILED
from backlash_mpc.plant.plant import Plant
from backlash_mpc.plant.valves import Valve
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy
from test_compiled_hybrid import Counting, pair, pytestmark, run_pair  # noqa: F401 (the skip mark)
from test_hybrid_stiction import stiction_case

assert pytestmark is not None


def test_random_stiction_hybrids_step_alike() -> None:
    rng = np.random.default_rng(21)
    done = kernel_steps = measured = preload = 0
    while done < 40:
        case, f_s, f_d = stiction_case(rng)
        opts = dict(case.options)
        opts["measured_position"] = bool(rng.random() < 0.4)
        try:
            fast, slow, counter = pair(
                lambda c=case, o=opts, s=f_s, d=f_d: HybridMPC(
                    c.model, c.settings, stiction_static_estimate=s, stiction_dynamic_estimate=d, **o
                )
            )
        except ValidationError:
            continue
        assert fast.stiction
        for c in (fast, slow):
            c.reset(case.u0)
        p, m = case.model.n_outputs, case.model.n_inputs
        n = int(rng.integers(5, 20))
        ys = [rng.normal(0.0, 0.5, p) for _ in range(n)]
        rs = [rng.normal(0.0, 0.5, p) if rng.random() < 0.6 else None for _ in range(n)]
        pos = None
        if opts["measured_position"]:  # readbacks up to 2 f_s off the start, now and then bad or none
            pos = []
            for _ in range(n):
                v = case.u0 + rng.uniform(-2, 2, m) * f_s
                if rng.random() < 0.1:
                    v[0] = np.nan
                pos.append(v if rng.random() < 0.8 else None)
            measured += 1
        run_pair(fast, slow, ys, rs, pos)
        np.testing.assert_array_equal(fast.valve_model.stuck(fast), slow.valve_model.stuck(slow))
        kernel_steps += counter.calls
        preload += fast.valve_model.preload
        done += 1
    assert kernel_steps > 200 and measured > 8 and preload > 8


@pytest.mark.parametrize("ratio", [0.0, 0.5])
def test_closed_loop_on_the_sticky_column_is_the_numpy_paths(ratio: float) -> None:
    sc = load_scenario("wood-berry-stiction")
    model = sc.model()
    runs = []
    counter = None
    for compiled in (True, False):
        valve = Valve(
            0.0,
            sc.command_min,
            sc.command_max,
            stiction_static=[0.03, 0.0],
            stiction_dynamic=[0.03 * ratio, 0.0],
        )
        # (the noise hold, the strategy's default on a sticky valve, has no kernel: off here)
        ctrl = build_strategy("hybrid", Plant(model, valve), sc.settings, noise_hold=0.0).controller
        assert ctrl.stiction
        ctrl.compiled = compiled
        if compiled:
            counter = Counting(ctrl)
        res = simulate(model, valve, ctrl, 250, disturbances=sc.disturbances, setpoint=sc.settings.setpoint)
        runs.append(res)
    a, b = runs
    assert counter is not None and counter.calls == 250  # every step compiled
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-10)
    assert list(a.status) == list(b.status)


@pytest.mark.parametrize("measured", [False, True])
def test_the_settled_tail_under_noise_is_the_numpy_paths(measured: bool) -> None:
    """The settled tail's held offset is put into θ before the kernel runs (tracked or with a
    measured position): under measurement noise the compiled loop is the numpy path's."""
    sc = load_scenario("wood-berry-stiction")
    model = sc.model()
    runs = []
    counter = None
    for compiled in (True, False):
        valve = Valve(
            0.0, sc.command_min, sc.command_max, stiction_static=[0.03, 0.0], stiction_dynamic=[0.0, 0.0]
        )
        plant = Plant(model, valve)
        ctrl = build_strategy(
            "hybrid", plant, sc.settings, settled_tail=True, measured_position=measured, noise_hold=0.0
        ).controller
        assert ctrl.valve_model.settled_tail > 0
        ctrl.compiled = compiled
        if compiled:
            counter = Counting(ctrl)
        res = simulate(
            model,
            valve,
            ctrl,
            250,
            disturbances=sc.disturbances,
            setpoint=sc.settings.setpoint,
            noise_std=0.002,
            seed=3,
        )
        runs.append(res)
    a, b = runs
    assert counter is not None and counter.calls == 250
    assert np.sum(np.abs(np.diff(a.v[:, 0])) > 1e-9) >= 4  # (the valve moves)
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-10)


def test_the_compiled_step_runs_and_the_settings_are_shared() -> None:
    sc = load_scenario("wood-berry-stiction")
    h = HybridMPC(sc.model(), MPCSettings(prediction_horizon=10, control_horizon=2), valve=sc.valve())
    h.prepare()
    assert h.runs_compiled and h._fast is not None


@pytest.mark.parametrize("flag", [NOT_FINITE_POINT, UPDATE_FAILED, -1])
def test_kernel_failures_hold_the_last_command(flag: int) -> None:
    """A failed compiled step (a non-finite point, a refused update, DAQP infeasible) holds the
    last command and says so; the next step runs again."""
    sc = load_scenario("wood-berry-stiction")
    ctrl = build_strategy("hybrid", Plant(sc.model(), sc.valve()), sc.settings, noise_hold=0.0).controller
    y = np.full(sc.model().n_outputs, 0.05)
    for _ in range(3):
        ctrl.step(y)
    assert ctrl.runs_compiled and ctrl.stiction
    before, plan = ctrl.last_command, ctrl.last_plan()
    kernel = ctrl._fast.entry

    def failing(*a: Any) -> Any:
        return flag, np.nan, 1e-6, 3, 1

    ctrl._fast.entry = failing
    res = ctrl.step(y)
    assert not res.success and "held" in res.message
    np.testing.assert_array_equal(res.command, before)
    np.testing.assert_array_equal(ctrl.last_plan()[1], plan[1])
    ctrl._fast.entry = kernel
    assert ctrl.step(y).success
