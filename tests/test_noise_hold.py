"""The hybrid's noise hold (``noise_hold``): the noise level estimated from the output bias, the
sequential test, and the closed loop under measurement noise on a plant of this file's own
(issue 23: no more valve reversals than the MIQP, at no higher IAE)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from backlash_mpc import HybridMPC, MPCSettings, Plant, StepChange, TransferMatrix, Valve, build_strategy
from backlash_mpc.control.valve_models.noise_hold import HeldOffset, NoiseHold, NoiseLevel
from backlash_mpc.errors import ValidationError
from backlash_mpc.sim import metrics
from backlash_mpc.workflow.scenario import ScenarioError, scenario_from_dict
from plants import TINY_TOML

# a 2 x 2 plant written for these tests (no shipped case): the first valve has a band
PLANT = TransferMatrix(
    [[2.0, -0.9], [0.7, 1.4]], [[9.0, 14.0], [11.0, 7.0]], [[1.0, 2.0], [2.0, 1.0]]
).discretize(1.0)
D_TRUE = 0.02


@pytest.mark.parametrize("sigma", [0.001, 0.01])
def test_the_noise_level_is_the_noise_s_and_not_the_signal_s(sigma: float) -> None:
    rng = np.random.default_rng(3)
    k = np.arange(400)
    smooth = np.stack([0.5 * (1 - np.exp(-np.maximum(k - 50, 0) / 12.0)), 0.002 * k], axis=1)
    level = NoiseLevel(2)
    for y in smooth + sigma * rng.standard_normal((400, 2)):
        est = level.update(y)
    np.testing.assert_allclose(est, sigma, rtol=0.25)
    quiet = NoiseLevel(2)
    for y in smooth:
        est = quiet.update(y)
    assert np.all(est < 1e-9)  # a smooth signal is no noise


def test_the_noise_level_skips_a_lost_sample_and_waits_for_data() -> None:
    level = NoiseLevel(1)
    assert level.update(np.array([0.1])).tolist() == [0.0]
    assert level.update(np.array([np.nan])).tolist() == [0.0]


def test_a_held_demand_passes_once_it_persists_and_a_large_one_at_once() -> None:
    hold = NoiseHold(3.0, [0.01], 1)
    hold.gains(np.array([[1.0, 0.0]]), np.array([[1.0]]))  # s = 0.01
    held = []
    for _ in range(12):
        hold.decide(np.array([0.01, 1.0]), np.zeros(1))  # a need of one s each sample
        held.append(hold.fixed_moves([0]) == [(0, 0.0)])
    # |S| = 0.01 n > 0.03 √n from n = 10 on: nine samples held, then the mean moves
    assert held == [True] * 9 + [False] * 3
    assert hold.fixed_moves([0]) == [(0, pytest.approx(0.01))]
    hold.moved(0)
    hold.decide(np.array([0.05, 1.0]), np.zeros(1))  # five s at once: the plan's own move
    assert hold.fixed_moves([0]) == []


def test_without_noise_the_hold_never_holds() -> None:
    hold = NoiseHold(3.0, [0.0], 1)
    hold.gains(np.array([[1.0, 0.0]]), np.array([[1.0]]))
    hold.decide(np.array([1e-9, 1.0]), np.zeros(1))
    assert hold.fixed_moves([0]) == []


def test_the_held_offset_is_the_bias_itself_without_noise() -> None:
    """A smooth bias (a delayed first-order step and a ramp): no noise is seen, the offset is
    the bias, sample for sample (the settled tail is then the bias's, as without the filter)."""
    k = np.arange(300)
    smooth = np.stack([0.5 * (1 - np.exp(-np.maximum(k - 50, 0) / 12.0)), 0.002 * k], axis=1)
    held = HeldOffset(2, window=40)
    out = np.array([held.at(i, b) for i, b in enumerate(smooth)])
    assert np.array_equal(out, smooth)


def test_the_held_offset_averages_the_noise_and_follows_a_step() -> None:
    """Noise of 0.002 about an offset of 0.1, then a step of 0.02 (ten σ) at sample 200: the
    offset's spread before the step is a fraction of the noise's (the bias's own is the
    noise's), and two samples after the step it is within 2σ of the new offset."""
    rng = np.random.default_rng(11)
    sigma = 0.002
    level = np.where(np.arange(300) < 200, 0.1, 0.12)
    bias = level + sigma * rng.standard_normal(300)
    held = HeldOffset(1, window=40)
    out = np.array([held.at(i, np.array([b]))[0] for i, b in enumerate(bias)])
    assert np.std(bias[100:200] - 0.1) > 0.8 * sigma
    assert np.sqrt(np.mean((out[100:200] - 0.1) ** 2)) < 0.3 * sigma
    assert abs(out[201] - 0.12) < 2 * sigma
    assert np.sqrt(np.mean((out[260:] - 0.12) ** 2)) < 0.3 * sigma


def test_the_held_offset_is_worked_out_again_at_the_same_step() -> None:
    """A plan's cost asks for step k's offset before the step does (with another measurement,
    perhaps): each call at k starts from the state after step k − 1."""
    rng = np.random.default_rng(2)
    bias = 0.05 + 0.001 * rng.standard_normal((60, 1))
    once, twice = HeldOffset(1, window=20), HeldOffset(1, window=20)
    for i, b in enumerate(bias):
        twice.at(i, b + 0.3)  # (a stray call first)
        assert twice.at(i, b) == once.at(i, b)


def closed_loop(name: str, noise: float, valve: Valve | None = None, **options) -> tuple[float, int, bool]:
    plant = Plant(PLANT, Valve([D_TRUE, 0.0], -1, 1) if valve is None else valve)
    settings = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.3, irv_weight=0.0)
    strategy = build_strategy(name, plant, settings, **options)
    res = strategy.run(
        300,
        setpoint_changes=[StepChange(at_sample=10, channel="y1", value=0.3)],
        disturbances=[StepChange(at_sample=150, channel="u2", value=0.05)],
        noise_std=noise,
        seed=4,
    )
    m = metrics.compute(res, cycle_valves=["u1"]).to_dict()
    return float(m["iae_weighted"]), int(m["valve_reversals"]["u1"]), bool(m["limit_cycle"])


@pytest.mark.parametrize("ratio", [0.5, 1.0, 1.5])
def test_under_noise_the_estimating_hybrid_reverses_less_than_the_miqp_at_no_higher_iae(ratio: float) -> None:
    d_hat = [ratio * D_TRUE, 0.0]
    miqp_iae, miqp_rev, _ = closed_loop("miqp", 0.002, backlash_estimate=d_hat)
    iae, rev, _ = closed_loop("hybrid", 0.002, backlash_estimate=d_hat, valve_state="estimated")
    free_iae, free_rev, _ = closed_loop(
        "hybrid", 0.002, backlash_estimate=d_hat, valve_state="estimated", noise_hold=0.0
    )
    assert rev <= miqp_rev and iae <= miqp_iae, (rev, miqp_rev, iae, miqp_iae)
    assert rev < free_rev / 3, (rev, free_rev)  # the hold is what does it
    assert iae <= 1.3 * free_iae


def test_without_noise_the_held_hybrid_is_the_exact_one() -> None:
    """A measured position and the model right: the bias is smooth, the noise estimate 0, and
    the hold (numpy path) gives the plan of the hybrid without it (compiled or not)."""
    options = {"backlash_estimate": [D_TRUE, 0.0], "valve_state": "measured"}
    held = closed_loop("hybrid", 0.0, noise_hold=3.0, **options)
    free = closed_loop("hybrid", 0.0, **options)
    assert held[0] == pytest.approx(free[0], rel=1e-9) and held[1] == free[1]


def test_the_settings_are_checked_and_say_what_is_wrong() -> None:
    with pytest.raises(ValidationError, match="noise_hold"):
        HybridMPC(PLANT, valve=Valve([D_TRUE, 0.0], -1, 1), noise_hold=-1.0)
    with pytest.raises(ValidationError, match="noise_hold_std"):
        HybridMPC(PLANT, valve=Valve([D_TRUE, 0.0], -1, 1), noise_hold=3.0, noise_hold_std=[0.1])
    sticky = Valve([0.0, 0.0], -1, 1, stiction_static=[0.03, 0.0], stiction_dynamic=[0.01, 0.0])
    with pytest.raises(ValidationError, match="noise_hold"):
        HybridMPC(PLANT, valve=sticky, noise_hold=-1.0)
    assert HybridMPC(PLANT, valve=sticky, noise_hold=3.0).noise_hold == 3.0  # (the stiction rule's too)
    hybrid = HybridMPC(PLANT, valve=Valve([D_TRUE, 0.0], -1, 1), noise_hold=2.0)
    assert hybrid.noise_hold == 2.0
    text = TINY_TOML.replace("[controller]\n", "[controller]\nnoise_hold = -1\n")
    with pytest.raises(ScenarioError, match=r"controller\.noise_hold"):
        scenario_from_dict(tomllib.loads(text.replace('run = ["standard"]', 'run = ["hybrid"]')))
    text = TINY_TOML.replace(
        "[controller]\n", "[controller]\nnoise_hold = 2.5\nnoise_hold_std = [0.001, 0.002]\n"
    )
    scenario = scenario_from_dict(tomllib.loads(text))
    assert scenario.noise_hold == 2.5 and list(scenario.noise_hold_std) == [0.001, 0.002]


def sticky_valve(f_d: float) -> Valve:
    """The first valve sticky (``f_s = 0.03``), the second ideal."""
    return Valve([0.0, 0.0], -1, 1, stiction_static=[0.03, 0.0], stiction_dynamic=[f_d, 0.0])


@pytest.mark.parametrize("f_d", [0.0, 0.015])
def test_under_noise_the_sticky_hybrid_does_not_slip_for_noise(f_d: float) -> None:
    """The stiction rule's hold (on by default): under noise the sticky valve slips far less
    often than without the hold (each slip an out-and-back pair that noise asked for) and the
    IAE is no higher; without noise the hold changes nothing (numpy path against the compiled
    step)."""
    valve = sticky_valve(f_d)
    iae, rev, _ = closed_loop("hybrid", 0.002, valve)
    free_iae, free_rev, _ = closed_loop("hybrid", 0.002, valve, noise_hold=0.0)
    assert rev < free_rev / 2, (rev, free_rev)
    assert iae <= 1.05 * free_iae, (iae, free_iae)
    quiet = closed_loop("hybrid", 0.0, valve)
    quiet_free = closed_loop("hybrid", 0.0, valve, noise_hold=0.0)
    assert quiet[0] == pytest.approx(quiet_free[0], rel=1e-6) and quiet[1] == quiet_free[1]


def test_a_valve_whose_smallest_move_is_within_what_noise_asks_is_not_held() -> None:
    """``least_move``: the hold is for valves that cannot follow what noise asks (a slip larger
    than ``κ s``); one that can is left to the plan, and one that cannot is held as before."""
    hold = NoiseHold(3.0, [0.01], 1)
    hold.gains(np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([[1.0], [1.0]]))  # s = 0.01 for both
    hold.least_move = np.array([0.02, 0.05])  # κ s = 0.03: the first can follow noise
    hold.decide(np.array([0.005, 1.0]), np.zeros(1))
    assert hold.fixed_moves([0, 1]) == [(1, 0.0)]
    hold.least_move = None  # (the play operator's: any move)
    hold.reset()
    hold.decide(np.array([0.005, 1.0]), np.zeros(1))
    assert hold.fixed_moves([0, 1]) == [(0, 0.0), (1, 0.0)]


@pytest.mark.parametrize("f_s, f_d", [(0.03, 0.03), (0.005, 0.004)])
def test_under_noise_a_sticky_valve_whose_slip_is_below_the_noise_is_not_held(f_s: float, f_d: float) -> None:
    """A sticky valve whose slip ``f_s − f_d`` is within what noise asks of it (backlash under the
    stiction rule; a small band) can follow the plan as a free valve does, so the hold leaves
    it alone: about the reversals of the loop without the hold, at no higher IAE than 1.05 of
    it."""
    valve = Valve([0.0, 0.0], -1, 1, stiction_static=[f_s, 0.0], stiction_dynamic=[f_d, 0.0])
    iae, rev, _ = closed_loop("hybrid", 0.002, valve)
    free_iae, free_rev, _ = closed_loop("hybrid", 0.002, valve, noise_hold=0.0)
    assert rev > free_rev / 2, (rev, free_rev)
    assert iae <= 1.05 * free_iae, (iae, free_iae)


def test_the_hold_defaults_by_valve_state() -> None:
    plant = Plant(PLANT, Valve([D_TRUE, 0.0], -1, 1))
    assert build_strategy("hybrid", Plant(PLANT, sticky_valve(0.01))).info["noise_hold"] == 3.0
    assert build_strategy("hybrid", plant, valve_state="estimated").info["noise_hold"] == 3.0
    assert build_strategy("hybrid", plant, valve_state="measured").info["noise_hold"] == 0.0
    assert build_strategy("hybrid", plant, noise_hold=1.5).info["noise_hold"] == 1.5


def test_the_demand_is_the_plans_net_move_so_a_valve_moved_by_it_is_not_asked_straight_back() -> None:
    """With a control horizon of two the plan kicks: its first move is larger than its net move
    and the second takes part of it back. The hold's demand is the net move; a valve moved by
    it and then held is asked back little, where one moved by the first move alone would be
    asked back at once (a reversal for a backlash valve)."""
    model = TransferMatrix([[2.0]], [[9.0]], [[1.0]]).discretize(1.0)
    settings = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.3, irv_weight=0.0)
    hybrid = HybridMPC(model, settings, valve=Valve([0.02], -1, 1), measured_position=True, noise_hold=3.0)
    lay, nz = hybrid._lay, hybrid._nz
    plan = -np.linalg.solve(hybrid._H[:nz, :nz], hybrid._F[:nz])  # the unconstrained moves
    demand = hybrid.play.hold.demand[0]
    theta = np.zeros(lay["one"].stop)
    theta[lay["one"]], theta[lay["b"]] = 1.0, 0.01  # at rest, an output error of 0.01
    first, net = float(plan[0] @ theta), float(plan.sum(axis=0) @ theta)
    assert first / net > 1.5  # the kick
    assert float(demand @ theta) == pytest.approx(net, rel=1e-12)

    def asked_back(move: float) -> float:
        """The largest share of ``move`` the demand asks back over five samples held after it."""
        x, u, back = np.zeros(hybrid._n), np.array([move]), 0.0
        for _ in range(5):
            x = hybrid._A @ x + hybrid._B @ u
            th = theta.copy()
            th[lay["x"]], th[lay["u"]], th[lay["b"]] = x, u, 0.01 + hybrid._C @ x
            back = max(back, -float(demand @ th) / move)
        return back

    assert asked_back(net) < 0.2 < 0.35 < asked_back(first)


def test_under_noise_the_band_valve_waits_for_the_noise_level_at_the_start() -> None:
    """Until the noise level has its first estimate (six samples) the hold cannot tell noise
    from need: the band valve stays where it is, even for a setpoint change at sample 2; with
    the noise given it answers that change at once."""
    plant = Plant(PLANT, Valve([D_TRUE, 0.0], -1, 1))
    settings = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.3, irv_weight=0.0)

    def first_move(**options) -> int:
        strategy = build_strategy("hybrid", plant, settings, valve_state="estimated", **options)
        change = [StepChange(at_sample=2, channel="y1", value=0.3)]
        res = strategy.run(40, setpoint_changes=change, noise_std=0.002, seed=1)
        moved = np.flatnonzero(np.abs(np.diff(res.c[:, 0])) > 1e-9)
        return int(moved[0]) + 1 if moved.size else 40

    assert first_move() == 5  # the sixth sample (0-based 5): the first with a noise level
    assert first_move(noise_hold_std=[0.002, 0.002]) == 2
