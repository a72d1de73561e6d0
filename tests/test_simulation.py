"""Tests of backlash_mpc.sim.simulation, SimulationResult and the strategies of docs/design.md."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from backlash_mpc import (  # noqa: E402
    MPC,
    STRATEGIES,
    LinearModel,
    MPCSettings,
    SimulationResult,
    StepChange,
    StepResult,
    Valve,
    build_strategy,
    simulate,
)
from backlash_mpc.errors import ModelError, ValidationError, ValidationTypeError  # noqa: E402
from backlash_mpc.plant.plant import Plant
from plants import wood_berry

WB = wood_berry().discretize(1.0)
WB_SETTINGS = MPCSettings(prediction_horizon=20, control_horizon=2, move_weight=0.1)
FEED_STEP = [StepChange("feed", at_sample=10, value=0.1)]


class Scripted:
    """A controller stub: sends a given command sequence (the last one held) and records
    what it was shown."""

    def __init__(self, commands: Any, n_outputs: int) -> None:
        self.commands = np.atleast_2d(np.asarray(commands, dtype=float))
        self.n_inputs = self.commands.shape[1]
        self.n_outputs = n_outputs
        self.seen: list[np.ndarray] = []
        self.setpoints: list[np.ndarray] = []
        self.resets: list[tuple[Any, Any]] = []

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        self.resets.append((np.array(u0), np.array(command0)))
        self.seen, self.setpoints = [], []

    def step(self, measurement: Any, setpoint: Any = None) -> StepResult:
        k = min(len(self.seen), len(self.commands) - 1)
        self.seen.append(np.array(measurement.outputs, dtype=float))
        self.setpoints.append(np.array(setpoint, dtype=float))
        c = self.commands[k].copy()
        return StepResult(c, c.copy(), np.zeros((1, self.n_inputs)), "optimal", True, 0.0, 0.0)


def tail_ptp(x: np.ndarray, fraction: float = 0.25) -> np.ndarray:
    n = int(np.ceil(fraction * x.shape[0]))
    return np.ptp(x[-n:], axis=0)


def array_fields(res: SimulationResult) -> dict[str, np.ndarray]:
    return {f.name: getattr(res, f.name) for f in fields(res) if isinstance(getattr(res, f.name), np.ndarray)}


# --------------------------------------------------------------------------------------
# Determinism, shapes, export
# --------------------------------------------------------------------------------------


def run_standard(seed: int, noise: float = 0.01, steps: int = 120) -> SimulationResult:
    strat = build_strategy("standard", Plant(WB, Valve([0.025, 0.01], -1, 1)), WB_SETTINGS)
    return strat.run(steps, disturbances=FEED_STEP, noise_std=noise, seed=seed)


def test_same_seed_gives_bit_identical_runs() -> None:
    a, b = run_standard(7), run_standard(7)
    arrays_a, arrays_b = array_fields(a), array_fields(b)
    assert arrays_a.keys() == arrays_b.keys()
    for name in arrays_a:
        if name == "solve_time":  # wall-clock time, not part of the trajectory
            continue
        np.testing.assert_array_equal(arrays_a[name], arrays_b[name], err_msg=name)


def test_different_seeds_give_different_noise_and_trajectories() -> None:
    a, b = run_standard(1), run_standard(2)
    assert not np.array_equal(a.y_measured - a.y, b.y_measured - b.y)
    assert not np.array_equal(a.y, b.y)
    assert not np.array_equal(a.c, b.c)


def test_without_noise_the_seed_does_not_matter() -> None:
    a, b = run_standard(1, noise=0.0), run_standard(2, noise=0.0)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.y_measured, a.y)


def test_noise_statistics() -> None:
    ctrl = Scripted(np.zeros((1, 2)), 2)
    res = simulate(WB, Valve(0.0, n_inputs=2), ctrl, 4000, noise_std=[0.1, 0.5], seed=3)
    noise = res.y_measured - res.y
    np.testing.assert_allclose(noise.std(axis=0), [0.1, 0.5], rtol=0.05)
    np.testing.assert_allclose(noise.mean(axis=0), 0.0, atol=0.03)
    np.testing.assert_array_equal(np.array(ctrl.seen), res.y_measured)  # the controller saw y + noise


def test_every_array_has_one_row_per_sample() -> None:
    N = 37
    res = run_standard(0, steps=N)
    assert res.steps == N
    m, p, nd = WB.n_inputs, WB.n_outputs, WB.n_disturbances
    want = {
        "time": (N,),
        "y": (N, p),
        "y_measured": (N, p),
        "r": (N, p),
        "u": (N, m),
        "c": (N, m),
        "v": (N, m),
        "w": (N, nd),
        "input_disturbance": (N, m),
        "status": (N,),
        "success": (N,),
        "objective": (N,),
        "solve_time": (N,),
        "nodes": (N,),
    }
    arrays = array_fields(res)
    for name, shape in want.items():
        assert arrays[name].shape == shape, name
    for name in ("command_min", "command_max", "backlash"):
        assert arrays[name].shape == (m,)
    np.testing.assert_allclose(res.time, np.arange(N) * WB.sample_time)
    assert res.sample_time == WB.sample_time
    assert res.strategy == "standard"
    assert res.input_names == ("reflux", "steam") and res.output_names == ("xd", "xb")
    assert res.disturbance_names == ("feed",)
    assert np.all(np.isfinite(res.y)) and np.all(np.isfinite(res.c))


def test_to_pandas_columns() -> None:
    res = run_standard(0, steps=25)
    df = res.to_pandas()
    assert len(df) == 25
    cols = list(df.columns)
    want = [
        "k",
        "time",
        "y.xd",
        "y.xb",
        "ym.xd",
        "ym.xb",
        "r.xd",
        "r.xb",
        "u.reflux",
        "u.steam",
        "c.reflux",
        "c.steam",
        "v.reflux",
        "v.steam",
    ]
    assert cols[: len(want)] == want
    np.testing.assert_array_equal(df["k"], np.arange(25))
    np.testing.assert_array_equal(df["y.xb"], res.y[:, 1])
    np.testing.assert_array_equal(df["ym.xb"], res.y_measured[:, 1])
    np.testing.assert_array_equal(df["v.reflux"], res.v[:, 0])
    np.testing.assert_array_equal(df["c.steam"], res.c[:, 1])
    assert "status" in cols and "success" in cols


def test_plot_has_one_axis_per_output_and_input() -> None:
    res = run_standard(0, steps=25)
    fig, axes = res.plot()
    try:
        assert isinstance(fig, Figure)
        assert len(axes) == WB.n_outputs + WB.n_inputs
        assert all(ax.figure is fig for ax in axes)
        assert [ax.get_ylabel() for ax in axes] == ["xd", "xb", "reflux", "steam"]
    finally:
        plt.close(fig)
    fig, axes = res.plot(outputs=["xb"], inputs=[])
    try:
        assert len(axes) == 1
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------------------
# Disturbances enter where they should (against open-loop LinearModel.simulate)
# --------------------------------------------------------------------------------------


def expected_levels(changes: list[StepChange], names: list[str], N: int) -> np.ndarray:
    out = np.zeros((N, len(names)))
    for ch in sorted(changes, key=lambda c: c.at_sample):
        out[ch.at_sample :, names.index(ch.channel)] = ch.value
    return out


def test_channel_and_input_disturbances_match_open_loop_simulation() -> None:
    N = 80
    command = np.array([0.2, -0.1])
    changes = [
        StepChange("feed", at_sample=5, value=0.1),
        StepChange("reflux", at_sample=12, value=0.05),
        StepChange("steam", at_sample=30, value=-0.02),
        StepChange("feed", at_sample=50, value=-0.04),
    ]
    ctrl = Scripted(command[None, :], 2)
    res = simulate(WB, Valve(0.0, -1, 1, n_inputs=2), ctrl, N, disturbances=changes)
    W = expected_levels([c for c in changes if c.channel == "feed"], ["feed"], N)
    Din = expected_levels([c for c in changes if c.channel != "feed"], ["reflux", "steam"], N)
    np.testing.assert_array_equal(res.w, W)
    np.testing.assert_array_equal(res.input_disturbance, Din)
    np.testing.assert_array_equal(res.c, np.tile(command, (N, 1)))
    np.testing.assert_array_equal(res.v, np.tile(command, (N, 1)))
    _, y_ref = WB.simulate(np.tile(command, (N, 1)) + Din, W)
    np.testing.assert_allclose(res.y, y_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.array(ctrl.seen), res.y)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_closed_loop_signals_match_open_loop_replay(seed: int) -> None:
    """Any command sequence through backlash valves: the recorded positions are the valve's,
    and the outputs are the open-loop response to positions + input disturbances."""
    rng = np.random.default_rng(seed)
    N = 60
    cmds = rng.uniform(-1.5, 1.5, (N, 2))
    cmds[rng.random((N, 2)) < 0.3] = 0.0
    d = rng.uniform(0.0, 0.3, 2)
    changes = [
        StepChange(
            str(rng.choice(["feed", "reflux", "steam"])),
            at_sample=int(rng.integers(0, N)),
            value=float(rng.normal()),
        )
        for _ in range(4)
    ]
    res = simulate(WB, Valve(d, -1, 1), Scripted(cmds, 2), N, disturbances=changes)
    replay = Valve(d, -1, 1)
    v_ref = np.array([replay.step(c) for c in cmds])
    np.testing.assert_array_equal(res.v, v_ref)
    np.testing.assert_array_equal(res.c, cmds)  # the recorded command is the controller's, unclipped
    _, y_ref = WB.simulate(v_ref + res.input_disturbance, res.w)
    np.testing.assert_allclose(res.y, y_ref, rtol=0, atol=1e-11)


def test_setpoint_changes_reach_the_controller() -> None:
    N = 30
    ctrl = Scripted(np.zeros((1, 2)), 2)
    res = simulate(
        WB,
        Valve(0.0, n_inputs=2),
        ctrl,
        N,
        setpoint=[0.1, -0.2],
        setpoint_changes=[
            StepChange("xb", at_sample=10, value=0.5),
            StepChange("xd", at_sample=20, value=0.0),
        ],
    )
    want = np.tile([0.1, -0.2], (N, 1))
    want[10:, 1] = 0.5
    want[20:, 0] = 0.0
    np.testing.assert_array_equal(res.r, want)
    np.testing.assert_array_equal(np.array(ctrl.setpoints), want)


def test_start_at_steady_state_of_initial_valve_position() -> None:
    valve = Valve(0.1, -1, 1, initial=[0.3, -0.2], initial_position=[0.25, -0.2])
    ctrl = Scripted(np.array([[0.3, -0.2]]), 2)
    res = simulate(WB, valve, ctrl, 40)
    v0 = np.array([0.25, -0.2])
    np.testing.assert_allclose(res.y, np.tile(WB.steady_state_gain() @ v0, (40, 1)), atol=1e-12)
    np.testing.assert_array_equal(res.v, np.tile(v0, (40, 1)))  # same command: the valve stays put
    u0, c0 = ctrl.resets[-1]
    np.testing.assert_array_equal(u0, v0)
    np.testing.assert_array_equal(c0, [0.3, -0.2])


def test_simulate_resets_the_valve() -> None:
    valve = Valve([0.2, 0.0], -1, 1)
    valve.step([0.9, 0.9])
    ctrl = Scripted(np.zeros((1, 2)), 2)
    res = simulate(WB, valve, ctrl, 5)
    np.testing.assert_array_equal(res.v, 0.0)


def test_simulate_prepares_the_controller_after_its_reset_and_before_the_first_step() -> None:
    """The compiled step's set-up (``prepare``) runs outside the loop: the first sample of a
    closed loop took ~0.4 ms (the set-up, in the step) against ~12 µs for the rest. A set-up
    made before the run is kept (``ensure_prepared``)."""

    class Spy(MPC):
        events: list[str]

        def reset(self, u0: Any = None, command0: Any = None) -> None:
            super().reset(u0, command0)
            self.events = [*getattr(self, "events", []), "reset"]

        def prepare(self) -> None:
            super().prepare()
            self.events.append("prepare")

        def step(self, measurement: Any, setpoint: Any = None) -> StepResult:
            self.events.append("step" if self._fast is not None else "step before the set-up")
            return super().step(measurement, setpoint)

    ctrl = Spy(WB, WB_SETTINGS)
    ctrl.events = []
    res = simulate(WB, Valve([0.0, 0.0], -1, 1), ctrl, 3)
    assert ctrl.events == ["reset", "prepare", "step", "step", "step"]
    assert res.success.all()
    ctrl.events = []
    simulate(WB, Valve([0.0, 0.0], -1, 1), ctrl, 2)  # set up already: not again
    assert ctrl.events == ["reset", "step", "step"]
    # a controller without ``prepare`` (the protocol does not require one) runs as before
    assert simulate(WB, Valve([0.0, 0.0], -1, 1), Scripted(np.zeros((1, 2)), 2), 3).success.all()


# --------------------------------------------------------------------------------------
# Simulation input validation
# --------------------------------------------------------------------------------------


def test_simulate_validation() -> None:
    ctrl = Scripted(np.zeros((1, 2)), 2)
    valve = Valve(0.0, n_inputs=2)
    with pytest.raises(ValidationError) as info:
        simulate(WB, Valve(0.0, n_inputs=3), Scripted(np.zeros((1, 3)), 2), 5)
    assert info.value.field == "valve"
    with pytest.raises(ValidationError) as info:
        simulate(WB, valve, Scripted(np.zeros((1, 2)), 3), 5)
    assert info.value.field == "controller"
    with pytest.raises(ValidationError) as info:
        simulate(WB, valve, ctrl, 5, disturbances=[StepChange("rain", at_sample=1, value=1.0)])
    assert info.value.field == "disturbances[0].channel"
    with pytest.raises(ValidationError) as info:
        simulate(WB, valve, ctrl, 5, setpoint_changes=[StepChange("feed", at_sample=1, value=1.0)])
    assert info.value.field == "setpoint_changes[0].channel"
    with pytest.raises(ValidationError) as info:
        simulate(WB, valve, ctrl, 0)
    assert info.value.field == "steps"
    with pytest.raises(ValidationError) as info:
        simulate(WB, valve, ctrl, 5, noise_std=-1.0)
    assert info.value.field.startswith("noise_std")
    with pytest.raises(ValidationTypeError) as info:
        simulate(wood_berry(), valve, ctrl, 5)
    assert info.value.field == "plant"
    feedthrough = LinearModel([[0.5]], [[1.0]], [[1.0]], 1.0, D=[[1.0]])
    with pytest.raises(ModelError):
        simulate(feedthrough, Valve(0.0), Scripted(np.zeros((1, 1)), 1), 5)


# --------------------------------------------------------------------------------------
# Strategies (docs/design.md, "Strategies") on Wood–Berry with backlash on the reflux valve
# --------------------------------------------------------------------------------------

REFLUX_BACKLASH = Valve([0.025, 0.0], -1, 1)
N_CYCLE = 400


def run_strategy(name: str, **options: Any) -> SimulationResult:
    strat = build_strategy(name, Plant(WB, REFLUX_BACKLASH), WB_SETTINGS, **options)
    return strat.run(N_CYCLE, disturbances=FEED_STEP)


@pytest.fixture(scope="module")
def cycle_runs() -> dict[str, SimulationResult]:
    return {name: run_strategy(name) for name in ("ideal", "standard", "inverse")}


def test_ideal_runs_without_plant_backlash(cycle_runs: dict[str, SimulationResult]) -> None:
    res = cycle_runs["ideal"]
    assert res.strategy == "ideal"
    np.testing.assert_array_equal(res.backlash, [0.0, 0.0])
    np.testing.assert_array_equal(res.v, np.clip(res.c, -1, 1))
    np.testing.assert_array_equal(REFLUX_BACKLASH.backlash, [0.025, 0.0])  # the given valve is untouched
    np.testing.assert_allclose(res.y[-1], 0.0, atol=1e-6)
    assert np.all(res.success)


def test_standard_with_backlash_limit_cycles(cycle_runs: dict[str, SimulationResult]) -> None:
    std, ideal = cycle_runs["standard"], cycle_runs["ideal"]
    np.testing.assert_array_equal(std.backlash, [0.025, 0.0])
    pp_std, pp_ideal = tail_ptp(std.y), tail_ptp(ideal.y)
    assert np.all(pp_std > 0.01)  # a sustained oscillation in both outputs ...
    assert np.all(pp_std > 100 * pp_ideal + 1e-6)  # ... that the backlash-free loop does not have
    # the reflux valve keeps reversing in the tail: the command moves both ways
    tail = std.c[-N_CYCLE // 4 :, 0]
    moves = np.diff(tail)
    assert np.any(moves > 1e-4) and np.any(moves < -1e-4)
    assert tail_ptp(std.v)[0] > 0.0
    assert np.all(std.success)


def test_inverse_with_exact_estimate_compensates(cycle_runs: dict[str, SimulationResult]) -> None:
    inv, std = cycle_runs["inverse"], cycle_runs["standard"]
    assert inv.info["backlash_estimate"] == [0.025, 0.0]
    pp_inv, pp_std = tail_ptp(inv.y), tail_ptp(std.y)
    assert np.all(pp_inv < 0.01 * pp_std)
    np.testing.assert_allclose(inv.y[-1], 0.0, atol=1e-4)
    # the command leads the intended position by d̂ on the backlash input (after the first move)
    moved = np.flatnonzero(np.abs(np.diff(inv.u[:, 0])) > 1e-9) + 1
    assert moved.size
    gap = np.abs(inv.c[moved, 0] - inv.u[moved, 0])
    np.testing.assert_allclose(gap, 0.025, atol=1e-12)
    # no offset without backlash (moves below the inverse's 1e-9 tolerance are held, hence atol)
    np.testing.assert_allclose(inv.c[:, 1], inv.u[:, 1], rtol=0, atol=1e-7)


def test_inverse_with_zero_estimate_is_standard(cycle_runs: dict[str, SimulationResult]) -> None:
    res = run_strategy("inverse", backlash_estimate=[0.0, 0.0])
    np.testing.assert_allclose(res.c, cycle_runs["standard"].c, rtol=0, atol=1e-12)


def test_retuned_requires_its_move_weight() -> None:
    with pytest.raises(ValidationError) as info:
        build_strategy("retuned", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS)
    assert info.value.field == "retuned_move_weight"
    with pytest.raises(ValidationError) as info:
        build_strategy("retuned", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS, retuned_move_weight=-1.0)
    assert info.value.field.startswith("retuned_move_weight")


def test_retuned_changes_only_backlash_inputs(cycle_runs: dict[str, SimulationResult]) -> None:
    base = WB_SETTINGS.replace(move_weight=[0.1, 0.3])
    strat = build_strategy("retuned", Plant(WB, REFLUX_BACKLASH), base, retuned_move_weight=5.0)
    assert strat.name == "retuned"
    assert isinstance(strat.controller, MPC)
    np.testing.assert_array_equal(strat.controller.R, [5.0, 0.3])
    assert strat.info["move_weight"] == [5.0, 0.3]
    both = build_strategy(
        "retuned", Plant(WB, Valve([0.025, 0.02], -1, 1)), base, retuned_move_weight=[5.0, 7.0]
    )
    np.testing.assert_array_equal(both.controller.R, [5.0, 7.0])
    none = build_strategy("retuned", Plant(WB, Valve(0.0, -1, 1, n_inputs=2)), base, retuned_move_weight=5.0)
    np.testing.assert_array_equal(none.controller.R, [0.1, 0.3])
    res = strat.run(N_CYCLE, disturbances=FEED_STEP)
    assert res.strategy == "retuned"
    assert not np.allclose(res.c, cycle_runs["standard"].c)


def test_strategies_take_command_limits_from_the_valve() -> None:
    valve = Valve([0.025, 0.0], [-0.2, -0.5], [0.05, 0.5])
    strat = build_strategy("standard", Plant(WB, valve), WB_SETTINGS)
    assert isinstance(strat.controller, MPC)
    np.testing.assert_array_equal(strat.controller.command_min, [-0.2, -0.5])
    np.testing.assert_array_equal(strat.controller.command_max, [0.05, 0.5])
    res = strat.run(100, disturbances=[StepChange("feed", at_sample=5, value=-0.3)])
    assert np.all(res.c >= [-0.2, -0.5]) and np.all(res.c <= [0.05, 0.5])


def test_unknown_strategy_rejected() -> None:
    with pytest.raises(ValidationError) as info:
        build_strategy("bogus", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS)
    assert info.value.field == "strategy"
    assert "bogus" in str(info.value)
    assert {"ideal", "standard", "retuned", "inverse"} <= set(STRATEGIES)


def test_strategy_run_passes_info_through() -> None:
    strat = build_strategy("standard", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS)
    res = strat.run(5, info={"case": "unit"})
    assert res.info["case"] == "unit"
    assert res.info["move_weight"] == [0.1, 0.1]


def test_a_builder_refuses_an_option_it_does_not_declare() -> None:
    with pytest.raises(ValidationError, match="encoding"):
        build_strategy("standard", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS, encoding="compact")
    with pytest.raises(ValidationError, match="retuned_move_weight"):
        build_strategy("miqp", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS, retuned_move_weight=3.0)


def test_the_miqp_strategy_records_the_encoding_it_used() -> None:
    strat = build_strategy("miqp", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS)  # the default, "auto"
    assert strat.info["encoding"] == strat.controller.encoding == "compact"
    strat = build_strategy("miqp", Plant(WB, REFLUX_BACKLASH), WB_SETTINGS, encoding="paper")
    assert strat.info["encoding"] == "paper"


def test_plant_simulator_steps_like_simulate_and_stops_at_the_end() -> None:
    from backlash_mpc.sim.simulation import PlantSimulator

    valve = Valve([0.0, 0.02], -1.0, 1.0, initial=[0.1, -0.1])
    commands = np.random.default_rng(4).uniform(-0.3, 0.3, (30, 2))
    ref = simulate(WB, valve, Scripted(commands, 2), 30, disturbances=FEED_STEP, noise_std=0.01, seed=3)
    sim = PlantSimulator(WB, valve, 30, disturbances=FEED_STEP, noise_std=0.01, seed=3)
    np.testing.assert_array_equal(sim.position, [0.1, -0.1])
    for k in range(30):
        np.testing.assert_array_equal(sim.y, ref.y[k])
        np.testing.assert_array_equal(sim.y_measured, ref.y_measured[k])
        np.testing.assert_array_equal(sim.step(commands[k]), ref.v[k])
    assert sim.finished
    with pytest.raises(ValidationError, match="at most 30 steps"):
        sim.step(commands[0])
    sim.reset()
    assert sim.k == 0 and not sim.finished
    np.testing.assert_array_equal(sim.y, ref.y[0])
