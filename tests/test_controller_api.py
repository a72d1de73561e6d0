"""The controllers' API as a control engineer meets it: controllers take the valve, one word
per meaning (``backlash`` the truth, ``backlash_estimate`` d̂), one plant object that no
strategy changes. Each test here is a misuse that main before issue 20 accepted silently."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

import numpy as np
import pytest

from backlash_mpc import (
    MIQPMPC,
    MPC,
    BacklashInverse,
    CompensatedController,
    EstimatorSettings,
    HybridMPC,
    LimitSettings,
    Measurement,
    MPCSettings,
    Plant,
    PlantSimulator,
    SolverSettings,
    StepChange,
    StepResult,
    TransferMatrix,
    TuningSettings,
    Valve,
    build_strategy,
    simulate,
)
from backlash_mpc.errors import ValidationError, ValidationTypeError
from backlash_mpc.workflow.scenario import load_scenario

MODEL = load_scenario("wood-berry-cycle").model()
TIGHT = Valve([0.025, 0.0], -0.05, 0.05)  # a reflux valve with a small command range
SETTINGS = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.5, move_max=0.1)
FEED = [StepChange("feed", at_sample=10, value=0.1)]


def test_miqp_takes_the_command_limits_and_d_hat_from_the_valve() -> None:
    ctrl = MIQPMPC(MODEL, SETTINGS, valve=TIGHT)
    np.testing.assert_array_equal(ctrl.backlash_estimate, TIGHT.backlash)
    np.testing.assert_array_equal(ctrl.command_min, TIGHT.command_min)
    np.testing.assert_array_equal(ctrl.command_max, TIGHT.command_max)
    assert ctrl.encoding == "compact"  # the limits are known: "auto" does not fall back
    res = simulate(MODEL, TIGHT, ctrl, 200, disturbances=FEED)
    # what it plans is what the valve gets: no command beyond the limits it knows
    assert np.all(res.c <= 0.05 + 1e-12) and np.all(res.c >= -0.05 - 1e-12)
    assert np.all(res.success)


def test_the_settings_limits_win_over_the_valve() -> None:
    ctrl = MIQPMPC(MODEL, SETTINGS.replace(command_min=-0.04, command_max=0.04), valve=TIGHT)
    np.testing.assert_array_equal(ctrl.command_max, [0.04, 0.04])
    est = MIQPMPC(MODEL, SETTINGS, valve=TIGHT, backlash_estimate=[0.02, 0.0])
    np.testing.assert_array_equal(est.backlash_estimate, [0.02, 0.0])


def test_backlash_keyword_is_refused_and_names_backlash_estimate() -> None:
    # ``backlash`` is the valve's true half-width; main took it as d̂ here
    for cls in (MIQPMPC, HybridMPC, MPC):
        with pytest.raises(ValidationError, match="backlash_estimate"):
            cls(MODEL, SETTINGS, backlash=TIGHT.backlash)


def test_backlash_input_without_command_limits_says_why() -> None:
    with pytest.raises(ValidationError, match=r"command_min\[0\].*compensated command"):
        MIQPMPC(MODEL, SETTINGS, backlash_estimate=[0.025, 0.0])
    with pytest.raises(ValidationError, match=r"command_min\[0\].*compensated command"):
        HybridMPC(MODEL, SETTINGS, backlash_estimate=[0.025, 0.0])
    with pytest.raises(ValidationError, match="backlash_estimate.*valve="):
        MIQPMPC(MODEL, SETTINGS)  # neither d̂ nor a valve to take it from
    # no backlash input: nothing to keep within limits
    MIQPMPC(MODEL, SETTINGS, backlash_estimate=[0.0, 0.0])


def test_hybrid_and_inverse_take_the_valve() -> None:
    h = HybridMPC(MODEL, SETTINGS, valve=TIGHT)
    np.testing.assert_array_equal(h.backlash_estimate, TIGHT.backlash)
    np.testing.assert_array_equal(h.command_max, TIGHT.command_max)
    inv = BacklashInverse(valve=TIGHT)
    np.testing.assert_array_equal(inv.d, TIGHT.backlash)
    np.testing.assert_array_equal(inv.command_max, TIGHT.command_max)
    assert MPC(MODEL, SETTINGS, valve=TIGHT).command_max.tolist() == [0.05, 0.05]
    with pytest.raises(ValidationError, match="valve"):
        MPC(MODEL, SETTINGS, valve=Valve(0.0, -1, 1, n_inputs=3))


def test_a_strategy_runs_on_its_plant_given_once() -> None:
    plant = Plant(MODEL, TIGHT)
    # main: build_strategy(name, model, valve, settings).run(model, ...) took the plant twice
    with pytest.raises(ValidationTypeError, match="Plant"):
        build_strategy("standard", MODEL, TIGHT, SETTINGS)  # type: ignore[arg-type]
    strategy = build_strategy("standard", plant, SETTINGS)
    with pytest.raises(ValidationTypeError, match="own plant"):
        strategy.run(MODEL, 10)  # type: ignore[arg-type]
    assert strategy.run(10).y.shape == (10, 2)


def test_no_strategy_changes_the_plant() -> None:
    plant = Plant(MODEL, TIGHT)
    ideal = build_strategy("ideal", plant, SETTINGS)
    assert ideal.plant is not plant and ideal.plant.model is MODEL
    np.testing.assert_array_equal(ideal.plant.valve.backlash, [0.0, 0.0])
    np.testing.assert_array_equal(plant.valve.backlash, [0.025, 0.0])
    for name in ("standard", "inverse", "miqp", "hybrid"):
        assert build_strategy(name, plant, SETTINGS).plant is plant


# --- one step protocol -----------------------------------------------------------------------


class Spy:
    """A controller that records what it is given and holds its command."""

    n_inputs, n_outputs = 2, 2

    def __init__(self, uses_position: bool) -> None:
        self.uses_position = uses_position
        self.seen: list[Measurement] = []

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        self.seen = []

    def step(self, measurement: Measurement, setpoint: Any = None) -> StepResult:
        self.seen.append(measurement)
        c = np.zeros(2)
        return StepResult(c, c.copy(), np.zeros((1, 2)), "optimal", True, 0.0, 0.0)


def test_the_compensated_controller_hands_on_the_positions() -> None:
    # main: CompensatedController.step(y, r, position) dropped the position without a word
    inner = Spy(uses_position=True)
    ctrl = CompensatedController(inner, BacklashInverse(valve=TIGHT))
    assert ctrl.uses_position
    res = simulate(MODEL, TIGHT, ctrl, 4)
    assert [m.positions.tolist() for m in inner.seen[1:]] == res.v[:-1].tolist()


def test_every_controller_takes_measured_disturbances_in_the_measurement() -> None:
    # main: simulate called step(y, r, measured_disturbance=w) on a model with measured
    # disturbances, a form the Controller protocol did not declare
    model = TransferMatrix(
        [[12.8, -18.9], [6.6, -19.4]],
        [[16.7, 21.0], [10.9, 14.4]],
        [[1, 3], [7, 3]],
        disturbance_gain=[[3.8], [4.9]],
        disturbance_tau=[[14.9], [13.2]],
        disturbance_delay=[[8], [3]],
        disturbance_names=["feed"],
        measured_disturbances=["feed"],
    ).discretize(1.0)
    spy = Spy(uses_position=False)
    simulate(
        model,
        Valve(0.0, -1, 1, n_inputs=2),
        spy,
        20,
        disturbances=[StepChange("feed", at_sample=5, value=0.1)],
    )
    assert [float(m.measured_disturbances[0]) for m in spy.seen[4:7]] == [0.0, 0.1, 0.1]


def test_simulate_is_the_plant_simulator_loop() -> None:
    plant = Plant(MODEL, TIGHT)
    run = build_strategy("miqp", plant, SETTINGS).run(60, disturbances=FEED)
    ctrl = MIQPMPC(MODEL, SETTINGS, valve=TIGHT)
    sim = PlantSimulator(MODEL, TIGHT, 60, disturbances=FEED)
    ctrl.reset(sim.position, sim.command0)
    commands = []
    while not sim.finished:
        res = ctrl.step(sim.measurement(), sim.setpoint)
        commands.append(res.command)
        sim.step(res.command)
    np.testing.assert_array_equal(np.array(commands), run.c)  # bit for bit


# --- typed settings, split by concern ------------------------------------------------------


def test_settings_are_typed_and_split_by_concern() -> None:
    # main: MPCSettings had 30 fields typed Any, one flat bag
    hints = typing.get_type_hints(MPCSettings)
    assert not [name for name, hint in hints.items() if hint is Any]
    parts = (TuningSettings, LimitSettings, EstimatorSettings, SolverSettings)
    names = [f.name for part in parts for f in dataclasses.fields(part)]
    assert sorted(names) == sorted(f.name for f in dataclasses.fields(MPCSettings))  # one field each
    flat = MPCSettings()
    for part in parts:  # the flat form's defaults are the parts'
        assert (
            getattr(
                flat,
                {
                    TuningSettings: "tuning",
                    LimitSettings: "limits",
                    EstimatorSettings: "estimation",
                    SolverSettings: "solving",
                }[part],
            )
            == part()
        )


def test_settings_from_parts_equal_the_flat_keywords() -> None:
    flat = MPCSettings(
        prediction_horizon=20, control_horizon=2, move_weight=0.5, move_max=0.1, estimator="kalman"
    )
    parts = MPCSettings.from_parts(
        tuning=TuningSettings(prediction_horizon=20, control_horizon=2, move_weight=0.5),
        limits=LimitSettings(move_max=0.1),
        estimation=EstimatorSettings(estimator="kalman"),
    )
    assert parts == flat
    assert flat.limits.move_max == 0.1 and flat.tuning.control_horizon == 2
    assert flat.solving == SolverSettings()
    with pytest.raises(ValidationError, match="limits"):
        MPCSettings.from_parts(limits=TuningSettings())  # type: ignore[arg-type]
