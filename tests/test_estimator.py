"""The steady-state Kalman filter option (``estimator = "kalman"``) against the DMC bias."""

from __future__ import annotations

import numpy as np
import pytest

from backlash_mpc import MIQPMPC, MPC, LinearModel, MPCSettings, StepChange, Valve, metrics
from backlash_mpc.errors import ModelError, ValidationError
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import ScenarioError, load_scenario, loads_scenario
from plants import wood_berry
from test_scenario import MINIMAL

SETTINGS = MPCSettings(prediction_horizon=30, control_horizon=2, move_weight=0.5, move_max=0.2)


def run(estimator: str, noise: float = 0.0, **kw: float) -> object:
    plant = wood_berry().discretize(1.0)
    s = SETTINGS.replace(estimator=estimator, **kw)
    valve = Valve([0.0, 0.0], -0.5, 0.5)
    return simulate(
        plant,
        valve,
        MPC(plant, s),
        400,
        disturbances=[StepChange("feed", at_sample=20, value=0.02)],
        setpoint=[0.0, 0.0],
        noise_std=noise,
        seed=3,
    )


def test_a_filter_that_trusts_the_measurement_is_the_dmc_bias() -> None:
    # no process noise on the states, measurement noise far below the disturbances': the
    # gain is [0; I], so d̂ = y − C x̂, the DMC bias, step by step
    a = run("bias")
    b = run("kalman", kalman_state_noise=0.0, kalman_disturbance_noise=1.0, kalman_measurement_noise=1e-10)
    np.testing.assert_allclose(b.c, a.c, atol=1e-6)
    np.testing.assert_allclose(b.y, a.y, atol=1e-6)


def test_the_filter_is_offset_free_after_an_unmeasured_disturbance() -> None:
    res = run("kalman")
    assert np.all(res.success)
    assert np.max(np.abs(res.y[-50:])) < 1e-4  # back at the setpoints
    assert np.max(np.abs(res.y[20:120])) > 1e-2  # (the disturbance did move them)


def test_under_measurement_noise_the_filter_moves_the_valves_less() -> None:
    a = run("bias", noise=0.01)
    b = run("kalman", noise=0.01, kalman_measurement_noise=1.0)
    travel_a, travel_b = metrics.valve_travel(a).sum(), metrics.valve_travel(b).sum()
    print(  # the README's figures: pytest -s tests/test_estimator.py -k noise
        f"\nnoise 0.01: valve travel bias {travel_a:.3g}, kalman {travel_b:.3g}; "
        f"IAE bias {metrics.iae(a).sum():.3g}, kalman {metrics.iae(b).sum():.3g}"
    )
    assert travel_b < 0.5 * travel_a, (travel_a, travel_b)
    assert metrics.iae(b).sum() < 2.0 * metrics.iae(a).sum()  # and still controls


def test_current_problem_leaves_the_filter_state_alone() -> None:
    plant = wood_berry().discretize(1.0)
    mpc = MPC(plant, SETTINGS.replace(estimator="kalman"))
    for y in ([0.1, -0.1], [0.05, 0.0]):
        mpc.step(np.array(y))
    x, d = mpc._x.copy(), mpc.estimator.disturbance.copy()
    mpc.current_problem(np.array([0.3, 0.2]))
    np.testing.assert_array_equal(mpc._x, x)
    np.testing.assert_array_equal(mpc.estimator.disturbance, d)


def test_a_bad_measurement_holds_and_corrects_nothing() -> None:
    plant = wood_berry().discretize(1.0)
    mpc = MIQPMPC(
        plant,
        SETTINGS.replace(estimator="kalman", command_min=-0.5, command_max=0.5),
        backlash_estimate=[0.02, 0],
    )
    mpc.step(np.array([0.1, -0.1]))
    d = mpc.estimator.disturbance.copy()
    res = mpc.step(np.array([np.nan, 0.0]))
    assert res.status == "bad_measurement" and not res.success
    np.testing.assert_array_equal(mpc.estimator.disturbance, d)
    assert mpc._fast is None  # the numpy path: the compiled step has no filter


def test_an_integrating_model_is_refused_with_the_reason() -> None:
    model = LinearModel([[1.0]], [[0.5]], [[1.0]], 1.0)  # an integrator
    with pytest.raises(ModelError, match="integrator"):
        MPC(model, prediction_horizon=5, estimator="kalman")
    MPC(model, prediction_horizon=5)  # the bias estimator takes it


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"estimator": "luenberger"}, "estimator"),
        ({"estimator": "kalman", "kalman_measurement_noise": 0.0}, "kalman_measurement_noise"),
        ({"estimator": "kalman", "kalman_disturbance_noise": -1.0}, "kalman_disturbance_noise"),
        ({"estimator": "kalman", "kalman_state_noise": float("nan")}, "kalman_state_noise"),
    ],
)
def test_bad_estimator_settings_name_the_field(kw: dict[str, object], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        MPC(wood_berry().discretize(1.0), SETTINGS.replace(**kw))


def test_scenario_files_set_the_estimator() -> None:
    sc = load_scenario("wood-berry-e1")
    assert sc.settings.estimator == "bias"
    text = MINIMAL.replace(
        "control_horizon = 1\n", 'control_horizon = 1\nestimator = "kalman"\nkalman_measurement_noise = 0.5\n'
    )
    sc = loads_scenario(text)
    assert sc.settings.estimator == "kalman" and sc.settings.kalman_measurement_noise == 0.5
    with pytest.raises(ScenarioError, match="controller.estimator"):
        loads_scenario(text.replace('"kalman"', '"other"'))
