"""The sticky valve's bands and position estimated from the outputs (``valve_state =
"estimated"`` with the stiction rule, issue 22): the estimator alone against a stick-slip
valve it was given a wrong ``f̂_d`` for, the hybrid MPC that plans with the estimate in closed
loop, the errors, and the backlash path left as it was."""

from __future__ import annotations

import numpy as np
import pytest

from backlash_mpc import MPCSettings, Plant, StepChange, Valve, build_strategy
from backlash_mpc.control.hybrid import HybridMPC
from backlash_mpc.control.valve_models.stiction import stiction_rule
from backlash_mpc.control.valve_state import EstimatedValveState, ValveStateEstimator
from backlash_mpc.errors import ValidationError
from test_valve_state import D_TRUE, PLANT, closed_loop, run_open_loop, square_waves

F_S = 0.05  # the sticky valve's static band; it is a pure stick-slip valve (f_d = 0)
F_D_WRONG = 0.02  # what the estimator and the controller are told f_d is


def sticky_valve() -> Valve:
    return Valve([0.0, 0.0], -1, 1, stiction_static=[F_S, 0.0], stiction_dynamic=[0.0, 0.0])


def misled_estimator() -> ValveStateEstimator:
    """The estimator told f̂_s 10 % low and f̂_d = 0.02 on the first valve (the second is smooth)."""
    return ValveStateEstimator(
        PLANT,
        [0.0, 0.0],
        [-1, -1],
        [1, 1],
        stiction_static_estimate=[0.9 * F_S, 0.0],
        stiction_dynamic_estimate=[F_D_WRONG, 0.0],
    )


def test_a_wrong_dynamic_band_is_found_and_the_position_follows_the_valve() -> None:
    """Told f̂_d = 0.02 (and f̂_s 10 % low) on a pure stick-slip valve: the tracked path (the
    rule with the estimates on the commands) is f̂_d off after every slip to the end; the
    estimate finds f_d = 0 and its position is the valve's (but where a command's gap lands
    between two candidate static bands, for that sample)."""
    commands = square_waves(300, 3)
    est = misled_estimator()
    errors = run_open_loop(sticky_valve(), est, commands)
    valve = sticky_valve()
    valve.reset()
    tracked, truth = 0.0, []
    tracked_errors = []
    for c in commands:
        truth.append(valve.step(c)[0])
        tracked = stiction_rule(tracked, float(c[0]), 0.9 * F_S, F_D_WRONG)
        tracked_errors.append(abs(tracked - truth[-1]))
    late = slice(150, None)
    assert np.max(tracked_errors[late]) == pytest.approx(F_D_WRONG)  # the old path: off by f̂_d
    assert np.mean(tracked_errors[late]) > 0.5 * F_D_WRONG
    assert est.stiction_dynamic is not None and est.stiction_dynamic[0] == 0.0
    # the estimate: the valve's own position, but for a sample where a command's gap fell
    # between two hypotheses' static bands (corrected at the next)
    assert np.mean(errors[late] > 1e-9) < 0.02
    assert np.mean(errors[late]) < 0.1 * np.mean(tracked_errors[late])
    assert est.switches >= 1


def test_the_state_correction_replays_the_estimates_own_past_positions() -> None:
    """With ``follow_state``, the state of a model run on the positions handed on, plus every
    correction, is at each sample the state run on the current pair's own positions (the
    stiction rule with it over all the commands so far): where the estimate changed its mind
    about past samples, the correction rewrites them. Without the corrections it is not."""
    commands = square_waves(300, 3)
    est = misled_estimator()
    A, B = PLANT.A, PLANT.B
    est.follow_state(A, B)
    replays: dict[tuple[float, float], list[np.ndarray]] = {}

    def replayed(pair: tuple[float, float], k: int) -> np.ndarray:
        """The state after ``k + 1`` commands, the sticky valve run by the rule with ``pair``."""
        if pair not in replays:
            xs, z, v = [], np.zeros(PLANT.n_states), 0.0
            for c in commands:
                v = stiction_rule(v, float(c[0]), *pair)
                z = A @ z + B @ np.array([v, c[1]])
                xs.append(z)
            replays[pair] = xs
        return replays[pair][k]

    valve = sticky_valve()
    x = np.zeros(PLANT.n_states)
    est.reset(valve.reset(), PLANT.C @ x)
    handed, plain = np.zeros(PLANT.n_states), np.zeros(PLANT.n_states)
    v_hat = np.zeros(2)
    worst_handed = worst_plain = 0.0
    for k, c in enumerate(commands):
        x = A @ x + B @ valve.step(c)
        handed, plain = A @ handed + B @ v_hat, A @ plain + B @ v_hat
        v_new = est.update(c, PLANT.C @ x)
        assert est.state_correction is not None
        handed += est.state_correction + B @ (v_new - v_hat)  # (as the controller takes v(k−1))
        plain += B @ (v_new - v_hat)
        v_hat = v_new
        assert est.stiction_static is not None and est.stiction_dynamic is not None
        truth = replayed((float(est.stiction_static[0]), float(est.stiction_dynamic[0])), k)
        worst_handed = max(worst_handed, float(np.max(np.abs(handed - truth))))
        worst_plain = max(worst_plain, float(np.max(np.abs(plain - truth))))
    assert est.switches >= 1 and len(replays) >= 2
    assert worst_handed < 1e-9
    assert worst_plain > 1e-3
    with pytest.raises(ValidationError, match="B"):
        est.follow_state(A, B[:, :1])


def test_the_estimating_hybrid_corrects_its_model_on_sticky_valves_only() -> None:
    """``EstimatedValveState`` has the estimator follow the hybrid's internal model with the
    stiction rule (its DMC model runs open loop on the positions); the backlash path does not
    (its numbers are those its study measured)."""
    sticky = HybridMPC(PLANT, MPCSettings(), valve=sticky_valve(), measured_position=True)
    est = ValveStateEstimator(
        PLANT,
        [0.0, 0.0],
        [-1, -1],
        [1, 1],
        stiction_static_estimate=[F_S, 0.0],
        stiction_dynamic_estimate=[0.0, 0.0],
    )
    EstimatedValveState(sticky, est)
    assert est.state_correction is not None
    response = sticky.position_response
    assert response is not None and response[0].shape == (sticky._n, sticky._n)
    play = HybridMPC(PLANT, MPCSettings(), valve=Valve([D_TRUE, 0.0], -1, 1), measured_position=True)
    backlash = ValveStateEstimator(PLANT, [D_TRUE, 0.0], [-1, -1], [1, 1])
    EstimatedValveState(play, backlash)
    assert backlash.state_correction is None
    with pytest.raises(ValidationError, match="correction"):
        sticky.correct_state(np.zeros(sticky._n + 1))


def sticky_loop(valve_state: str) -> tuple[float, float, dict]:
    """The hybrid on the sticky valve, told f̂_d = 0.02: mean |planned − actual position| of the
    sticky valve over the run, the IAE, and what the estimate did."""
    plant = Plant(PLANT, sticky_valve())
    settings = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.3, irv_weight=0.0)
    strategy = build_strategy(
        "hybrid",
        plant,
        settings,
        stiction_static_estimate=[F_S, 0.0],
        stiction_dynamic_estimate=[F_D_WRONG, 0.0],
        valve_state=valve_state,
    )
    changes = [
        StepChange(at_sample=5, channel="y1", value=0.3),
        StepChange(at_sample=60, channel="y2", value=-0.2),
    ]
    res = strategy.run(120, setpoint_changes=changes)
    drift = float(np.mean(np.abs(res.u[:, 0] - res.v[:, 0])))
    iae = float(np.sum(np.abs(res.y - res.r)))
    return drift, iae, res.info


def test_the_estimating_hybrid_plans_from_where_the_sticky_valve_is() -> None:
    """In closed loop the tracked hybrid's own position parts from the valve's; the estimating
    one's follows it and its f̂_d falls to the valve's. (Not claimed here: a lower IAE. On this
    short loop the wrong f̂_d costs the tracked hybrid little and the estimate's learning costs
    more, 4.1 against 3.3; ``benchmarks/stiction_seeds.py`` measures the study's runs.)"""
    tracked_drift, _, _ = sticky_loop("tracked")
    drift, _, info = sticky_loop("estimated")
    summary = info["valve_state_estimate"]
    assert tracked_drift > 0.005, tracked_drift
    assert drift < 0.5 * tracked_drift, (drift, tracked_drift)
    assert summary["stiction_initial"] == [[F_S, 0.0], [F_D_WRONG, 0.0]]
    assert summary["stiction_final"][1][0] < 0.5 * F_D_WRONG


def test_the_controller_takes_new_bands_and_keeps_its_state() -> None:
    """``set_stiction_estimates`` rebuilds the problem for the new bands (its move limit from the
    case's again) without touching the internal model, the position or the command."""
    hybrid = HybridMPC(
        PLANT,
        MPCSettings(prediction_horizon=20, control_horizon=2),
        valve=sticky_valve(),
        move_max=[0.2, 0.2],
    )
    hybrid.reset()
    for _ in range(5):
        hybrid.step([0.0, 0.0], [0.3, 0.0])
    x, u, c = hybrid._x.copy(), hybrid.last_intended, hybrid.last_command
    hybrid.set_stiction_estimates([0.04, 0.0], [0.03, 0.0])
    assert np.array_equal(hybrid._x, x) and np.array_equal(hybrid.last_intended, u)
    assert np.array_equal(hybrid.last_command, c)
    assert hybrid.stiction_estimates is not None
    assert hybrid.stiction_estimates[1].tolist() == [0.03, 0.0]
    assert hybrid.move_max[0] == pytest.approx(0.2)  # (2 slips of 0.01 are below the case's limit)
    step = hybrid.step([0.0, 0.0], [0.3, 0.0])
    assert step.status == "optimal" and np.all(np.isfinite(step.command))


class RebuildAt:
    """The hybrid, given its own bands again (a rebuild of its problem) at one sample."""

    uses_position = False

    def __init__(self, controller: HybridMPC, at: int) -> None:
        self.controller, self.at, self.k = controller, at, 0
        self.n_inputs, self.n_outputs = controller.n_inputs, controller.n_outputs

    def reset(self, *args: object) -> None:
        self.k = 0
        self.controller.reset(*args)

    def step(self, measurement: object, setpoint: object = None) -> object:
        self.k += 1
        if self.k == self.at:
            bands = self.controller.stiction_estimates
            assert bands is not None
            self.controller.set_stiction_estimates(*bands)
        return self.controller.step(measurement, setpoint)


@pytest.mark.parametrize("hold", [3.0, 0.0])
def test_a_rebuild_with_the_same_bands_leaves_the_loop_as_it_was(hold: float) -> None:
    """The rebuild keeps every state the loop depends on (the internal model, the valve, the
    disturbance estimate): with the same bands the commands are those of the loop without it
    (to rounding), on the numpy path (the hold) and the compiled one. (The noise hold starts
    again at the rebuild; here, with the valve at rest while it estimates the noise, that
    changes no command.)"""
    from backlash_mpc import simulate

    settings = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.3, irv_weight=0.0)
    changes = [
        StepChange(at_sample=5, channel="y1", value=0.3),
        StepChange(at_sample=60, channel="y2", value=-0.2),
    ]
    runs = []
    for at in (-1, 40):
        hybrid = HybridMPC(PLANT, settings, valve=sticky_valve(), noise_hold=hold)
        res = simulate(
            PLANT, sticky_valve(), RebuildAt(hybrid, at), 120, setpoint_changes=changes, noise_std=0.002
        )
        runs.append(res.c)
    assert np.max(np.abs(runs[0] - runs[1])) < 1e-9
    assert np.ptp(runs[0][40:, 0]) > 0.05  # (the valve moves after the rebuild)


def test_bad_bands_are_refused_naming_the_field() -> None:
    base = {"backlash_estimate": [0.0, 0.0], "command_min": [-1, -1], "command_max": [1, 1]}
    with pytest.raises(ValidationError, match="stiction_dynamic_estimate"):
        ValveStateEstimator(PLANT, **base, stiction_static_estimate=[F_S, 0.0])
    with pytest.raises(ValidationError, match="stiction_static_estimate"):
        ValveStateEstimator(PLANT, **base, stiction_dynamic_estimate=[0.0, 0.0])
    with pytest.raises(ValidationError, match=r"stiction_dynamic_estimate\[0\]"):
        ValveStateEstimator(
            PLANT, **base, stiction_static_estimate=[F_S, 0.0], stiction_dynamic_estimate=[0.06, 0.0]
        )
    with pytest.raises(ValidationError, match="stiction_static_estimate"):
        ValveStateEstimator(PLANT, **base, stiction_static_estimate=[F_S], stiction_dynamic_estimate=[0.0])
    hybrid = HybridMPC(PLANT, MPCSettings(), valve=sticky_valve())
    with pytest.raises(ValidationError, match=r"stiction_static_estimate\[1\]"):  # a new sticky valve
        hybrid.set_stiction_estimates([F_S, 0.01], [0.0, 0.0])
    with pytest.raises(ValidationError, match=r"stiction_dynamic_estimate\[0\]"):
        hybrid.set_stiction_estimates([F_S, 0.0], [0.07, 0.0])
    play = HybridMPC(PLANT, MPCSettings(), valve=Valve([D_TRUE, 0.0], -1, 1), measured_position=True)
    with pytest.raises(ValidationError, match="stiction"):
        play.set_stiction_estimates([F_S, 0.0], [0.0, 0.0])
    sticky_est = ValveStateEstimator(
        PLANT, **base, stiction_static_estimate=[F_S, 0.0], stiction_dynamic_estimate=[0.0, 0.0]
    )
    with pytest.raises(ValidationError, match="stiction rule"):  # a play-operator controller
        EstimatedValveState(play, sticky_est)


def test_the_backlash_estimate_is_unchanged() -> None:
    """Without stiction estimates the bank is the backlash one, to the last digit: the numbers
    below were measured on main before the stiction bank existed (840f308), with these calls."""
    est = ValveStateEstimator(PLANT, [0.5 * D_TRUE, 0.0], [-1, -1], [1, 1])
    errors = run_open_loop(Valve([D_TRUE, 0.0], -1, 1), est, square_waves(300, 1))
    assert float(errors.sum()) == pytest.approx(0.11915141630886725, rel=1e-9)
    assert float(est.backlash[0]) == pytest.approx(0.029650498602990374, rel=1e-12)
    assert est.switches == 1 and est.stiction_static is None
    iae, cycle, info = closed_loop("estimated", 1.5 * D_TRUE, noise=0.002)
    assert iae == pytest.approx(3.871205229559477, rel=1e-6) and not cycle
    summary = info["valve_state_estimate"]
    assert summary["backlash_final"][0] == pytest.approx(0.029305068913531147, rel=1e-9)
    assert summary["switches"] == 3 and "stiction_final" not in summary


def test_the_seeds_benchmark_runs_the_study_on_the_seeds_asked() -> None:
    """``benchmarks/stiction_seeds.py``: the shipped study's 9 points on the seeds given, in
    stretches of consecutive seeds, ideal and hybrid only, the hybrid's options (valve state,
    noise hold) and the bands' source as asked."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "stiction_seeds.py"
    spec = importlib.util.spec_from_file_location("_bench_stiction_seeds", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.stretches([5, 2, 3, 3]) == [(2, 2), (5, 1)]
    study = bench.study_for(2, 2, {"valve_state": "tracked"})
    assert sorted({run.seed for run in study.runs}) == [2, 3] and len(study.runs) == 18
    assert study.strategies == ("ideal", "hybrid")
    assert study.runs[0].data["strategies"]["hybrid"]["valve_state"] == "tracked"
    assert "valve_state" not in bench.study_for(4, 1, {}).runs[0].data["strategies"].get("hybrid", {})
    assert study.runs[0].data["strategies"]["identify"] == "outputs"  # (the study's own)
    held = bench.study_for(2, 1, {"noise_hold": 0.0}).runs[0].data["strategies"]["hybrid"]
    assert held["noise_hold"] == 0.0 and "valve_state" not in held
    assert bench.study_for(2, 1, {}, "none").runs[0].data["strategies"]["identify"] == "none"
