"""The TOML scenario loader: shipped cases, a full example, every kind of bad input, and a fuzz test."""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from collections import Counter
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backlash_mpc.errors import BacklashMPCError, ValidationError
from backlash_mpc.workflow.compensator_strategies import COMPENSATOR_STRATEGIES
from backlash_mpc.workflow.scenario import (
    KNOWN_STRATEGIES,
    RETUNE_GRID,
    Scenario,
    ScenarioError,
    case_names,
    load_scenario,
    loads_scenario,
    scenario_from_dict,
)

try:  # optional: the fuzz test serialises through it when available, else through a tiny emitter below
    import tomli_w
except ImportError:  # pragma: no cover - depends on the environment
    tomli_w = None

# Every optional key of the format, with values that differ from the defaults.
FULL = """\
name = "full-example"
description = "Every optional key."

[plant]
sample_time = 2.0
time_unit = "s"
inputs = ["reflux", "steam"]
outputs = ["xD", "xB"]
gain = [[12.8, -18.9], [6.6, -19.4]]
tau = [[16.7, 21.0], [10.9, 14.4]]
delay = [[1.0, 3.0], [7.0, 3.0]]

[plant.disturbances]
names = ["feed", "temp"]
gain = [[3.8, 0.5], [4.9, 0.2]]
tau = [[14.9, 5.0], [13.2, 6.0]]
delay = [[8.0, 0.0], [3.0, 1.0]]

[valves]
backlash = [0.0, 0.025]
command_min = [-0.5, -0.4]
command_max = [0.5, 0.6]
initial = [0.1, -0.1]

[controller]
prediction_horizon = 12
control_horizon = 2
output_weight = [1.0, 2.0]
move_weight = [0.5, 0.25]
irv_weight = [0.0, 5.0]
irv = [0.0, 0.05]
move_max = [0.1, 0.2]
input_min = [-0.45, -0.35]
input_max = [0.45, 0.55]
output_min = [-inf, -1.0]
output_max = [1.0, inf]
setpoint = [0.0, 0.1]
encoding = "paper"
terminal = "state"
terminal_step = 10
terminal_weight = 2.5
soft_linear_penalty = 100.0
soft_quadratic_penalty = 1000.0
time_limit = 5.0
rel_subopt = 0.01

[simulation]
steps = 30
noise_std = [0.001, 0.002]
seed = 42

[[simulation.disturbance]]
channel = "feed"
time = 3
value = 0.1

[[simulation.disturbance]]
channel = "steam"
time = 5
value = 0.025

[[simulation.setpoint_change]]
output = "xB"
time = 10
value = -0.2

[strategies]
run = ["ideal", "standard", "retuned", "inverse", "miqp"]
retuned_move_weight = [0.5, 5.0]
backlash_estimate = [0.0, 0.02]
retune_grid = [10.0, 1.0, 3.0]

[metrics]
oscillation_threshold = 0.002
reversal_deadband = 1e-5
tail_fraction = 0.5
"""

# Only the required keys.
MINIMAL = """\
name = "minimal"
[plant]
sample_time = 1.0
inputs = ["u"]
outputs = ["y"]
gain = [[2.0]]
tau = [[5.0]]
delay = [[1.0]]
[valves]
backlash = [0.1]
command_min = [-1.0]
command_max = [1.0]
[controller]
prediction_horizon = 10
control_horizon = 1
[simulation]
steps = 20
"""


# --- shipped cases and good input ---------------------------------------------------------------


def test_case_names_lists_the_shipped_files() -> None:
    names = case_names()
    assert names == sorted(names)
    for plant in ("wood-berry", "shell"):
        for exp in ("e1", "e2", "e3"):
            assert f"{plant}-{exp}" in names


@pytest.mark.parametrize("name", case_names())
def test_every_shipped_case_loads(name: str) -> None:
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name
    assert sc.description
    assert sc.source.endswith(f"{name}.toml")
    m, p = len(sc.input_names), len(sc.output_names)
    assert sc.plant.gain.shape == (p, m)
    assert sc.backlash.shape == sc.command_min.shape == sc.command_max.shape == sc.initial.shape == (m,)
    assert np.all(sc.backlash < (sc.command_max - sc.command_min) / 2)
    assert set(sc.strategies) <= set(KNOWN_STRATEGIES) | set(COMPENSATOR_STRATEGIES)  # built-in ones only
    # the same file loaded by path and by name gives the same scenario
    again = load_scenario(sc.source)
    assert again.name == sc.name and again.steps == sc.steps
    np.testing.assert_array_equal(again.plant.gain, sc.plant.gain)


def test_shipped_case_by_name_with_toml_suffix() -> None:
    name = case_names()[0]
    assert load_scenario(f"{name}.toml").name == name


def test_full_example_loads_with_every_optional_key() -> None:
    sc = loads_scenario(FULL)
    assert sc.name == "full-example"
    assert sc.description == "Every optional key."
    assert sc.input_names == ("reflux", "steam")
    assert sc.output_names == ("xD", "xB")
    assert sc.sample_time == 2.0
    assert sc.plant.sample_time_unit == "s"
    np.testing.assert_array_equal(sc.plant.gain, [[12.8, -18.9], [6.6, -19.4]])
    np.testing.assert_array_equal(sc.plant.tau, [[16.7, 21.0], [10.9, 14.4]])
    np.testing.assert_array_equal(sc.plant.delay, [[1.0, 3.0], [7.0, 3.0]])
    # disturbances
    assert tuple(sc.plant.disturbance_names) == ("feed", "temp")
    assert sc.plant.disturbance_gain.shape == (2, 2)
    np.testing.assert_array_equal(sc.plant.disturbance_tau, [[14.9, 5.0], [13.2, 6.0]])
    np.testing.assert_array_equal(sc.plant.disturbance_delay, [[8.0, 0.0], [3.0, 1.0]])
    # valves
    np.testing.assert_array_equal(sc.backlash, [0.0, 0.025])
    np.testing.assert_array_equal(sc.command_min, [-0.5, -0.4])
    np.testing.assert_array_equal(sc.command_max, [0.5, 0.6])
    np.testing.assert_array_equal(sc.initial, [0.1, -0.1])
    # controller
    s = sc.settings
    assert (s.prediction_horizon, s.control_horizon) == (12, 2)
    np.testing.assert_array_equal(s.output_weight, [1.0, 2.0])
    np.testing.assert_array_equal(s.move_weight, [0.5, 0.25])
    np.testing.assert_array_equal(s.irv_weight, [0.0, 5.0])
    np.testing.assert_array_equal(s.irv, [0.0, 0.05])
    np.testing.assert_array_equal(s.move_max, [0.1, 0.2])
    np.testing.assert_array_equal(s.input_min, [-0.45, -0.35])
    np.testing.assert_array_equal(s.input_max, [0.45, 0.55])
    np.testing.assert_array_equal(s.output_min, [-np.inf, -1.0])
    np.testing.assert_array_equal(s.output_max, [1.0, np.inf])
    np.testing.assert_array_equal(s.setpoint, [0.0, 0.1])
    np.testing.assert_array_equal(s.command_min, sc.command_min)
    np.testing.assert_array_equal(s.command_max, sc.command_max)
    assert sc.encoding == "paper"
    assert s.terminal == "state" and s.terminal_step == 10 and s.terminal_weight == 2.5
    assert s.soft_linear_penalty == 100.0 and s.soft_quadratic_penalty == 1000.0
    assert s.solver_options.time_limit == 5.0 and s.solver_options.rel_subopt == 0.01
    # simulation
    assert sc.steps == 30 and sc.seed == 42
    np.testing.assert_array_equal(sc.noise_std, [0.001, 0.002])
    assert [(d.channel, d.at_sample, d.value) for d in sc.disturbances] == [
        ("feed", 3, 0.1),
        ("steam", 5, 0.025),
    ]
    assert [(c.channel, c.at_sample, c.value) for c in sc.setpoint_changes] == [("xB", 10, -0.2)]
    # strategies and metrics
    assert sc.strategies == ("ideal", "standard", "retuned", "inverse", "miqp")
    np.testing.assert_array_equal(sc.retuned_move_weight, [0.5, 5.0])
    np.testing.assert_array_equal(sc.backlash_estimate, [0.0, 0.02])
    assert sc.retune_grid == (1.0, 3.0, 10.0)  # sorted
    assert sc.thresholds().tolist() == [0.002, 0.002]  # a scalar applies to every output
    assert (sc.reversal_deadband, sc.tail_fraction, sc.cycle_window) == (1e-5, 0.5, 0.75)
    assert sc.cycle_valves == ("steam",)  # the valves with backlash
    # derived objects build
    assert sc.model().n_inputs == 2
    assert sc.valve() is not None


def test_minimal_scenario_gets_the_defaults() -> None:
    sc = loads_scenario(MINIMAL)
    assert sc.description == ""
    assert sc.plant.sample_time_unit == "min"
    np.testing.assert_array_equal(sc.initial, [0.0])
    np.testing.assert_array_equal(sc.settings.input_min, [-1.0])
    np.testing.assert_array_equal(sc.settings.input_max, [1.0])
    np.testing.assert_array_equal(sc.settings.output_weight, [1.0])
    np.testing.assert_array_equal(sc.settings.move_weight, [0.1])
    assert sc.settings.terminal == "none" and sc.encoding == "auto"
    assert sc.noise_std.tolist() == [0.0] and sc.seed == 0
    assert sc.disturbances == () and sc.setpoint_changes == ()
    assert sc.strategies == KNOWN_STRATEGIES
    assert sc.retuned_move_weight is None and sc.backlash_estimate is None
    assert sc.retune_grid == RETUNE_GRID
    assert sc.thresholds().tolist() == [1e-3] * len(sc.output_names)
    assert (sc.reversal_deadband, sc.tail_fraction, sc.cycle_window) == (1e-6, 0.25, 0.75)


def test_scalars_broadcast_over_inputs_and_outputs() -> None:
    text = FULL.replace("backlash = [0.0, 0.025]", "backlash = 0.01").replace(
        "output_weight = [1.0, 2.0]", "output_weight = 3.0"
    )
    sc = loads_scenario(text)
    np.testing.assert_array_equal(sc.backlash, [0.01, 0.01])
    np.testing.assert_array_equal(sc.settings.output_weight, [3.0, 3.0])


# --- bad input: one ScenarioError naming the exact path -----------------------------------------


def _sub(old: str, new: str, text: str = FULL) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def _error(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text)
    assert isinstance(info.value, ValidationError)
    assert isinstance(info.value, BacklashMPCError)
    return str(info.value)


GAIN = "gain = [[12.8, -18.9], [6.6, -19.4]]"
TAU = "tau = [[16.7, 21.0], [10.9, 14.4]]"
DELAY = "delay = [[1.0, 3.0], [7.0, 3.0]]"
RUN = 'run = ["ideal", "standard", "retuned", "inverse", "miqp"]'
INPUTS = 'inputs = ["reflux", "steam"]'
DIST_TABLES = (
    '[[simulation.disturbance]]\nchannel = "feed"\ntime = 3\nvalue = 0.1\n\n'
    '[[simulation.disturbance]]\nchannel = "steam"\ntime = 5\nvalue = 0.025\n'
)
DIST_TABLE = '[simulation.disturbance]\nchannel = "feed"\ntime = 3\nvalue = 0.1\n'

# (case, old text, its replacement, how the message starts); old = None: the replacement is the whole file
BAD: list[tuple[str, str | None, str, str]] = [
    (
        "unknown top-level key",
        'name = "full-example"\n',
        'name = "full-example"\ncolour = "red"\n',
        "colour: expected a known key",
    ),
    ("unknown section", None, FULL + "\n[tuning]\nx = 1\n", "tuning: expected a known key"),
    ("missing required key", "sample_time = 2.0\n", "", "plant.sample_time: expected this required key"),
    (
        "missing section",
        None,
        FULL[: FULL.index("[simulation]")] + FULL[FULL.index("[strategies]") :],
        "simulation: expected this required key",
    ),
    ("missing name", 'name = "full-example"\n', "", "name: expected this required key"),
    ("empty name", 'name = "full-example"', 'name = "  "', "name: expected a non-empty string"),
    ("wrong shape gain", GAIN, "gain = [[12.8, -18.9]]", "plant.gain: expected 2 x 2, got 1 x 2"),
    ("wrong shape row", TAU, "tau = [[16.7, 21.0], [10.9]]", "plant.tau: expected 2 x 2"),
    ("matrix not nested", DELAY, "delay = [1.0, 3.0, 7.0, 3.0]", "plant.delay: expected a 2 x 2 array"),
    (
        "wrong shape disturbance",
        "gain = [[3.8, 0.5], [4.9, 0.2]]",
        "gain = [[3.8], [4.9]]",
        "plant.disturbances.gain: expected 2 x 2, got 2 x 1",
    ),
    (
        "wrong length vector",
        "command_min = [-0.5, -0.4]",
        "command_min = [-0.5, -0.4, 0.0]",
        "valves.command_min: expected 2 values",
    ),
    (
        "string for number",
        "sample_time = 2.0",
        'sample_time = "fast"',
        "plant.sample_time: expected a number, got 'fast'",
    ),
    (
        "string in vector",
        "move_weight = [0.5, 0.25]",
        'move_weight = [0.5, "x"]',
        "controller.move_weight[1]: expected a number, got 'x'",
    ),
    ("string in matrix", GAIN, 'gain = [[12.8, -18.9], [6.6, "a"]]', "plant.gain[1][1]: expected a number"),
    ("bool for number", "steps = 30", "steps = true", "simulation.steps: expected a whole number"),
    (
        "float for integer",
        "prediction_horizon = 12",
        "prediction_horizon = 12.5",
        "controller.prediction_horizon: expected a whole number",
    ),
    ("string for names", INPUTS, 'inputs = "reflux"', "plant.inputs: expected a list of names"),
    ("bad name", INPUTS, 'inputs = ["reflux", "st eam"]', "plant.inputs[1]: expected"),
    ("duplicate name", INPUTS, 'inputs = ["reflux", "reflux"]', "plant.inputs[1]: expected unique names"),
    ("name clash", 'names = ["feed", "temp"]', 'names = ["feed", "xD"]', "plant: expected distinct names"),
    ("table for number", "seed = 42", "seed = {a = 1}", "simulation.seed: expected a whole number"),
    (
        "section not a table",
        None,
        "metrics = 3\n" + FULL[: FULL.index("[metrics]")],
        "metrics: expected a table",
    ),
    (
        "nan in matrix",
        TAU,
        "tau = [[16.7, 21.0], [nan, 14.4]]",
        "plant.tau[1][0]: expected a number, not NaN",
    ),
    (
        "inf in matrix",
        GAIN,
        "gain = [[12.8, inf], [6.6, -19.4]]",
        "plant.gain[0][1]: expected a finite number",
    ),
    ("-inf scalar", "sample_time = 2.0", "sample_time = -inf", "plant.sample_time: expected"),
    (
        "nan scalar",
        "tail_fraction = 0.5",
        "tail_fraction = nan",
        "metrics.tail_fraction: expected a number, not NaN",
    ),
    (
        "inf in vector",
        "noise_std = [0.001, 0.002]",
        "noise_std = [0.001, inf]",
        "simulation.noise_std[1]: expected a finite number",
    ),
    (
        "nan in output limit",
        "output_min = [-inf, -1.0]",
        "output_min = [nan, -1.0]",
        "controller.output_min[0]: expected a number, not NaN",
    ),
    (
        "nan step value",
        "value = -0.2",
        "value = nan",
        "simulation.setpoint_change[0].value: expected a number, not NaN",
    ),
    (
        "inf disturbance value",
        "value = 0.1",
        "value = inf",
        "simulation.disturbance[0].value: expected a finite number",
    ),
    (
        "huge integer",
        "sample_time = 2.0",
        "sample_time = 1" + "0" * 400,
        "plant.sample_time: expected a finite number",
    ),
    (
        "negative tau",
        TAU,
        "tau = [[16.7, -21.0], [10.9, 14.4]]",
        "plant.tau[0][1]: expected a value >= 0, got -21.0",
    ),
    (
        "negative delay",
        DELAY,
        "delay = [[1.0, 3.0], [7.0, -3.0]]",
        "plant.delay[1][1]: expected a value >= 0, got -3.0",
    ),
    (
        "negative disturbance tau",
        "tau = [[14.9, 5.0], [13.2, 6.0]]",
        "tau = [[14.9, 5.0], [13.2, -6.0]]",
        "plant.disturbances.tau[1][1]: expected a value >= 0",
    ),
    (
        "zero sample time",
        "sample_time = 2.0",
        "sample_time = 0.0",
        "plant.sample_time: expected a value > 0, got 0.0",
    ),
    (
        "negative sample time",
        "sample_time = 2.0",
        "sample_time = -1",
        "plant.sample_time: expected a value > 0, got -1.0",
    ),
    (
        "backlash half range",
        "backlash = [0.0, 0.025]",
        "backlash = [0.0, 0.5]",
        "valves.backlash[1]: expected a value < half the command range (0.5), got 0.5",
    ),
    (
        "backlash negative",
        "backlash = [0.0, 0.025]",
        "backlash = [-0.1, 0.0]",
        "valves.backlash[0]: expected a value >= 0",
    ),
    (
        "command_min == command_max",
        "command_min = [-0.5, -0.4]",
        "command_min = [-0.5, 0.6]",
        "valves.command_max[1]: expected a value > command_min[1] = 0.6",
    ),
    (
        "command_min > command_max",
        "command_min = [-0.5, -0.4]",
        "command_min = [0.7, -0.4]",
        "valves.command_max[0]: expected a value > command_min[0] = 0.7",
    ),
    ("initial outside range", "initial = [0.1, -0.1]", "initial = [0.1, 0.9]", "valves.initial[1]: expected"),
    (
        "input_min >= input_max",
        "input_min = [-0.45, -0.35]",
        "input_min = [-0.45, 0.55]",
        "controller.input_max[1]: expected a value > input_min[1]",
    ),
    (
        "output_min > output_max",
        "output_max = [1.0, inf]",
        "output_max = [1.0, -2.0]",
        "controller.output_max[1]: expected a value >= output_min[1]",
    ),
    (
        "control horizon > prediction",
        "control_horizon = 2",
        "control_horizon = 13",
        "controller.control_horizon: expected a whole number <= 12, got 13",
    ),
    (
        "prediction horizon zero",
        "prediction_horizon = 12",
        "prediction_horizon = 0",
        "controller.prediction_horizon: expected a whole number >= 1",
    ),
    (
        "terminal step > prediction",
        "terminal_step = 10",
        "terminal_step = 13",
        "controller.terminal_step: expected a whole number <= 12",
    ),
    ("bad terminal", 'terminal = "state"', 'terminal = "final"', "controller.terminal: expected one of"),
    ("bad encoding", 'encoding = "paper"', 'encoding = "big-m"', "controller.encoding: expected"),
    (
        "zero quadratic penalty",
        "soft_quadratic_penalty = 1000.0",
        "soft_quadratic_penalty = 0.0",
        "controller.soft_quadratic_penalty: expected a value > 0",
    ),
    ("zero steps", "steps = 30", "steps = 0", "simulation.steps: expected a whole number >= 1"),
    ("negative seed", "seed = 42", "seed = -1", "simulation.seed: expected a whole number >= 0"),
    (
        "negative noise",
        "noise_std = [0.001, 0.002]",
        "noise_std = -0.1",
        "simulation.noise_std[0]: expected a value >= 0",
    ),
    (
        "unknown strategy",
        RUN,
        'run = ["ideal", "pid"]',
        "strategies.run[1]: expected one of ideal, standard, retuned, inverse, miqp, hybrid, knocker, "
        "two_move, constant_reinforcement, got 'pid'",
    ),
    ("empty run", RUN, "run = []", "strategies.run: expected a non-empty list"),
    ("repeated strategy", RUN, 'run = ["ideal", "ideal"]', "strategies.run: expected each strategy once"),
    (
        "estimate half range",
        "backlash_estimate = [0.0, 0.02]",
        "backlash_estimate = [0.0, 0.5]",
        "strategies.backlash_estimate[1]: expected a value < half the command range",
    ),
    (
        "zero retune multiplier",
        "retune_grid = [10.0, 1.0, 3.0]",
        "retune_grid = [10.0, 0.0]",
        "strategies.retune_grid[1]: expected a value > 0",
    ),
    ("tail fraction > 1", "tail_fraction = 0.5", "tail_fraction = 1.5", "metrics.tail_fraction: expected"),
    (
        "disturbance channel unknown",
        'channel = "feed"',
        'channel = "nope"',
        "simulation.disturbance[0].channel: expected a disturbance or input name",
    ),
    (
        "disturbance channel a number",
        'channel = "feed"',
        "channel = 3",
        "simulation.disturbance[0].channel: expected a string, got 3",
    ),
    (
        "disturbance channel a list",
        'channel = "steam"',
        'channel = ["steam"]',
        "simulation.disturbance[1].channel: expected a string",
    ),
    (
        "disturbance channel an output",
        'channel = "feed"',
        'channel = "xD"',
        "simulation.disturbance[0].channel: expected a disturbance or input name",
    ),
    ("disturbance missing time", "time = 3\n", "", "simulation.disturbance[0].time: expected this required"),
    ("disturbance negative time", "time = 3\n", "time = -3\n", "simulation.disturbance[0].time: expected"),
    (
        "disturbance not an array",
        DIST_TABLES,
        DIST_TABLE,
        "simulation.disturbance: expected an array of tables",
    ),
    (
        "setpoint output unknown",
        'output = "xB"',
        'output = "xC"',
        "simulation.setpoint_change[0].output: expected an output name (xD, xB), got 'xC'",
    ),
    (
        "setpoint output an input",
        'output = "xB"',
        'output = "steam"',
        "simulation.setpoint_change[0].output: expected an output name",
    ),
    (
        "setpoint unknown key",
        "value = -0.2",
        "value = -0.2\nvalu = 1",
        "simulation.setpoint_change[0].valu: expected a known key (did you mean 'value'?)",
    ),
    ("broken toml", "steps = 30", "steps = = 30", "<string>: expected valid TOML"),
    ("unterminated toml", None, FULL[: FULL.index("[valves]") + 4], "<string>: expected valid TOML"),
    ("duplicate toml key", "steps = 30", "steps = 30\nsteps = 31", "<string>: expected valid TOML"),
]


@pytest.mark.parametrize(("old", "new", "prefix"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_names_the_path(old: str | None, new: str, prefix: str) -> None:
    message = _error(new if old is None else _sub(old, new))
    assert message.startswith(prefix), message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("old", "new", "path", "close"),
    [
        ("backlash = [0.0, 0.025]", "backlsh = [0.0, 0.025]", "valves.backlsh", "backlash"),
        (
            "prediction_horizon = 12",
            "predicton_horizon = 12",
            "controller.predicton_horizon",
            "prediction_horizon",
        ),
        ("sample_time = 2.0", "sampletime = 2.0", "plant.sampletime", "sample_time"),
        ("seed = 42", "sed = 42", "simulation.sed", "seed"),
        ("tail_fraction = 0.5", "tail_fractoin = 0.5", "metrics.tail_fractoin", "tail_fraction"),
        (
            "retune_grid = [10.0, 1.0, 3.0]",
            "retune_grd = [10.0, 1.0, 3.0]",
            "strategies.retune_grd",
            "retune_grid",
        ),
        ('names = ["feed", "temp"]', 'name = ["feed", "temp"]', "plant.disturbances.name", "names"),
        ('description = "Every optional key."', 'descripton = "x"', "descripton", "description"),
    ],
)
def test_misspelt_key_suggests_the_close_match(old: str, new: str, path: str, close: str) -> None:
    message = _error(_sub(old, new))
    assert message.startswith(f"{path}: expected a known key (did you mean '{close}'?)"), message


def test_unrelated_unknown_key_lists_the_known_keys() -> None:
    message = _error(_sub("[valves]\n", "[valves]\nzzz = 1\n"))
    known = "backlash, changes, command_max, command_min, initial"
    assert message.startswith(f"valves.zzz: expected a known key; known: {known}")
    assert "did you mean" not in message


def test_non_table_top_level() -> None:
    with pytest.raises(ScenarioError, match=r"^scenario: expected a table"):
        scenario_from_dict([1, 2])  # type: ignore[arg-type]


def test_missing_file_and_unknown_case(tmp_path: Any) -> None:
    with pytest.raises(ScenarioError, match="an existing file or a shipped case"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match=r"^no-such-case: expected an existing file"):
        load_scenario("no-such-case")


def test_file_errors_name_the_file(tmp_path: Any) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text("name = \n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=re.escape(f"{bad}: expected valid TOML")):
        load_scenario(bad)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00name")
    with pytest.raises(ScenarioError, match="readable UTF-8"):
        load_scenario(binary)


# --- fuzz ---------------------------------------------------------------------------------------

BASE: dict[str, Any] = tomllib.loads(FULL)

Path_ = tuple[Any, ...]


def _paths(node: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every key and list element below ``node``."""
    out: list[Path_] = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        out.append(prefix + (key,))
        out.extend(_paths(child, prefix + (key,)))
    return out


def _tables(node: Any, prefix: Path_ = ()) -> list[Path_]:
    out = [prefix] if isinstance(node, dict) else []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        out.extend(_tables(child, prefix + (key,)))
    return out


PATHS = _paths(BASE)
TABLES = _tables(BASE)
FLOATS = st.floats(allow_nan=False, allow_infinity=False, min_value=-10.0, max_value=10.0)
TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=8)
KEY = st.from_regex(r"[a-z_]{1,12}", fullmatch=True)

MUTATIONS: dict[str, st.SearchStrategy[Any]] = {
    "wrong_shape_list": st.one_of(
        st.lists(FLOATS, min_size=0, max_size=4),
        st.lists(st.lists(FLOATS, min_size=1, max_size=3), min_size=1, max_size=3),
        st.just([[[1.0]]]),
    ),
    "string": st.one_of(TEXT, st.sampled_from(["1.0", "nan", "feed", "steam", "xB", "ideal", "state", ""])),
    "nan": st.just(math.nan),
    "inf": st.just(math.inf),
    "-inf": st.just(-math.inf),
    "negative": st.one_of(st.floats(min_value=-1e6, max_value=-1e-9), st.integers(-(10**6), -1)),
    "huge": st.sampled_from([1e300, -1e300, 1.7976931348623157e308, 10**400, 2**63, 2**64, 5e-324]),
    "zero": st.sampled_from([0, 0.0, -0.0]),
    "remove": st.none(),
    "extra_key": st.none(),
    "nested_dict": st.one_of(
        st.just({"a": 1}), st.dictionaries(KEY, FLOATS, max_size=2), st.just({"x": {"y": [1.0]}})
    ),
    "bool": st.booleans(),
    "empty_list": st.just([]),
}
KINDS = sorted(MUTATIONS)


def _get(doc: Any, path: Path_) -> Any:
    for key in path:
        doc = doc[key]
    return doc


def _mutate(doc: dict[str, Any], kind: str, path: Path_, value: Any, key: str) -> None:
    if kind == "extra_key":
        table = _get(doc, path)
        table[key if key not in table else key + "_x"] = value if value is not None else 1
        return
    parent = _get(doc, path[:-1])
    if kind == "remove":
        del parent[path[-1]]
    else:
        parent[path[-1]] = value


def _toml_string(text: str) -> str:
    # a JSON string is a TOML basic string, except that TOML wants DEL escaped and no surrogate escapes
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_string(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v).__name__)


def dumps_toml(doc: dict[str, Any]) -> str:
    """TOML text for ``doc``: tomli_w when installed, else one ``key = inline value`` line per key."""
    if tomli_w is not None:
        return tomli_w.dumps(doc)
    return "".join(f"{_toml_string(k)} = {_toml_value(v)}\n" for k, v in doc.items())


def test_toml_emitter_round_trips() -> None:
    assert tomllib.loads(dumps_toml(BASE)) == BASE
    odd = {
        "a": [math.inf, -math.inf, 10**400, -0.0, True, "\x7f\x00é\U00010000\u2028"],
        "b": {"c": {"d": []}},
        "e": [{"f": 1}],
    }
    back = tomllib.loads(dumps_toml(odd))
    assert back == odd


def _check_loaded(sc: Scenario) -> None:
    """Invariants of a scenario that loaded."""
    m, p = len(sc.input_names), len(sc.output_names)
    assert m >= 1 and p >= 1
    assert math.isfinite(sc.sample_time) and sc.sample_time > 0
    for arr in (sc.plant.gain, sc.plant.tau, sc.plant.delay):
        assert arr.shape == (p, m) and np.all(np.isfinite(arr))
    assert np.all(sc.plant.tau >= 0) and np.all(sc.plant.delay >= 0)
    for arr in (sc.backlash, sc.command_min, sc.command_max, sc.initial, sc.noise_std):
        assert np.all(np.isfinite(arr))
    assert np.all(sc.command_min < sc.command_max)
    assert np.all(sc.backlash >= 0) and np.all(sc.backlash < (sc.command_max - sc.command_min) / 2)
    assert np.all(sc.command_min <= sc.initial) and np.all(sc.initial <= sc.command_max)
    s = sc.settings
    assert 1 <= s.control_horizon <= s.prediction_horizon
    for arr in (s.output_weight, s.move_weight, s.irv_weight, s.irv, s.setpoint, s.input_min, s.input_max):
        assert np.all(np.isfinite(arr))
    assert np.all(s.input_min < s.input_max)
    for lim in (s.output_min, s.output_max):
        assert lim is None or not np.any(np.isnan(lim))
    assert sc.steps >= 1 and sc.seed >= 0
    for ch in sc.disturbances + sc.setpoint_changes:
        assert ch.at_sample >= 0 and math.isfinite(ch.value)
    assert sc.strategies and set(sc.strategies) <= set(KNOWN_STRATEGIES)
    assert all(math.isfinite(g) and g > 0 for g in sc.retune_grid)
    assert 0 < sc.tail_fraction <= 1


def _outcome(fn: Any, arg: Any) -> tuple[str, str]:
    try:
        sc = fn(arg)
    except BacklashMPCError as exc:
        message = str(exc)
        assert message and ": expected " in message, message
        return "rejected", message
    _check_loaded(sc)
    return "loaded", ""


def test_fuzz_mutated_scenarios_load_or_raise_a_library_error() -> None:
    counts: Counter[str] = Counter()
    outcomes: Counter[str] = Counter()
    loaded_after: Counter[str] = Counter()

    @settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
    @given(data=st.data(), rnd=st.randoms(use_true_random=True))
    def mutate_and_load(data: st.DataObject, rnd: Any) -> None:
        # kind and path come from a seeded Random so that they are spread evenly (sampled_from
        # leans on its first elements); the values come from the strategies above
        doc = copy.deepcopy(BASE)
        kinds = []
        for _ in range(rnd.choice([1, 1, 1, 2, 3])):
            kind = rnd.choice(KINDS)
            candidates = _tables(doc) if kind == "extra_key" else _paths(doc)
            if not candidates:
                break
            path = rnd.choice(candidates)
            value = data.draw(MUTATIONS[kind], label="value")
            key = data.draw(KEY, label="key")
            _mutate(doc, kind, path, value, key)
            counts[kind] += 1
            kinds.append(kind)
        direct = _outcome(scenario_from_dict, doc)
        via_toml = _outcome(loads_scenario, dumps_toml(doc))
        assert direct == via_toml  # the TOML round trip changes nothing
        outcomes[direct[0]] += 1
        if direct[0] == "loaded":
            loaded_after.update(kinds)

    mutate_and_load()
    print(
        f"\nfuzz mutations by kind ({'tomli_w' if tomli_w else 'inline emitter'}): "
        + ", ".join(f"{k}={counts[k]}" for k in KINDS)
        + f"; total={sum(counts.values())}"
    )
    print(f"fuzz outcomes: {dict(outcomes)}; kinds in scenarios that still loaded: {dict(loaded_after)}")
    assert outcomes["rejected"] > 0
    assert all(counts[k] > 0 for k in KINDS)


TOML_CHARS = st.sampled_from(
    list("[]{}=\"',.#\n \t-+_:") + list("abcxyz0189") + ["nan", "inf", "true", '"""']
)


def test_fuzz_broken_toml_text() -> None:
    counts: Counter[str] = Counter()

    @settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
    @given(data=st.data())
    def corrupt_and_load(data: st.DataObject) -> None:
        kind = data.draw(st.sampled_from(["delete", "insert", "replace", "truncate", "swap_lines", "random"]))
        text = FULL
        if kind == "random":
            text = data.draw(st.one_of(TEXT, st.lists(TOML_CHARS, max_size=40).map("".join)))
        else:
            i = data.draw(st.integers(0, len(text)))
            j = data.draw(st.integers(i, min(len(text), i + 20)))
            junk = "".join(data.draw(st.lists(TOML_CHARS, min_size=1, max_size=5)))
            if kind == "delete":
                text = text[:i] + text[j:]
            elif kind == "insert":
                text = text[:i] + junk + text[i:]
            elif kind == "replace":
                text = text[:i] + junk + text[j:]
            elif kind == "truncate":
                text = text[:i]
            else:
                lines = text.splitlines(keepends=True)
                a = data.draw(st.integers(0, len(lines) - 1))
                b = data.draw(st.integers(0, len(lines) - 1))
                lines[a], lines[b] = lines[b], lines[a]
                text = "".join(lines)
        counts[kind] += 1
        counts[_outcome(loads_scenario, text)[0]] += 1

    corrupt_and_load()
    print("\nbroken-TOML fuzz by kind: " + ", ".join(f"{k}={v}" for k, v in sorted(counts.items())))
    assert counts["rejected"] > 0


# --- stiction keys and strategies.identify ------------------------------------------------------


def _stiction_text(**changes: str) -> str:
    from importlib import resources

    text = (resources.files("backlash_mpc") / "cases" / "wood-berry-stiction.toml").read_text(
        encoding="utf-8"
    )
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_stiction_keys_load_and_build_the_valve() -> None:
    sc = loads_scenario(_stiction_text())
    np.testing.assert_array_equal(sc.stiction_static, [0.025, 0.0])
    np.testing.assert_array_equal(sc.stiction_dynamic, [0.0125, 0.0])
    valve = sc.valve()
    np.testing.assert_array_equal(valve.has_stiction, [True, False])
    np.testing.assert_allclose(sc.equivalent_backlash, [0.01875, 0.0])
    assert sc.identify == "outputs"
    assert sc.cycle_valves == ("reflux",)
    plain = loads_scenario(MINIMAL)  # the keys default to 0
    np.testing.assert_array_equal(plain.valve().stiction_static, 0.0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"backlash         = [0.0, 0.0]": "backlash         = [0.01, 0.0]"},
            r"^valves\.stiction_static\[0\]: .*backlash or stiction, not both",
        ),
        (
            {"stiction_dynamic = [0.0125, 0.0]": "stiction_dynamic = [0.03, 0.0]"},
            r"^valves\.stiction_dynamic\[0\]: expected a value <= stiction_static\[0\] = 0.025, got 0.03",
        ),
        (
            {"stiction_static  = [0.025, 0.0]": "stiction_static  = [0.025, 0.6]"},
            r"^valves\.stiction_static\[1\]: expected a value < half the command range \(0.5\), got 0.6",
        ),
        (
            {"stiction_static  = [0.025, 0.0]": "stiction_static  = [0.025]"},
            r"^valves\.stiction_static: expected 2 values",
        ),
        ({'identify = "outputs"': 'identify = "both"'}, r"^strategies\.identify: expected one of 'none'"),
        (
            {'identify = "outputs"': 'identify = "outputs"\nbacklash_estimate = [0.01, 0.0]'},
            r"^strategies\.identify: expected 'none' when strategies\.backlash_estimate is given",
        ),
    ],
)
def test_stiction_and_identify_errors_name_the_path(changes: dict[str, str], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        loads_scenario(_stiction_text(**changes))


def test_the_same_plant_table_gives_the_same_plant_and_another_table_another() -> None:
    """plant_from_table keeps the plants it made by their table: a study's runs (the same
    [plant] every run) share one, and a table that differs in any value is read afresh."""
    from backlash_mpc.workflow.scenario_plant import plant_from_table

    table = {
        "sample_time": 1.0,
        "inputs": ["u"],
        "outputs": ["y"],
        "gain": [[2.0]],
        "tau": [[5.0]],
        "delay": [[1.0]],
    }
    p1, ts1 = plant_from_table(table)
    p2, ts2 = plant_from_table(copy.deepcopy(table))
    assert p1 is p2 and ts1 == ts2 == 1.0
    p3, _ = plant_from_table({**table, "gain": [[3.0]]})
    assert p3 is not p1 and p3.gain.tolist() == [[3.0]] and p1.gain.tolist() == [[2.0]]
    with pytest.raises(ScenarioError, match="plant.tau"):
        plant_from_table({**table, "tau": [[-1.0]]})  # (refused every time, never kept)
    with pytest.raises(ScenarioError, match="plant.tau"):
        plant_from_table({**table, "tau": [[-1.0]]})


def test_copy_data_is_a_deep_copy_of_file_data() -> None:
    """The scenario and study loaders' copy of parsed data: equal to copy.deepcopy's, and no
    dict or list shared with the original (a change to the copy leaves the file's data)."""
    import copy

    from backlash_mpc.workflow.scenario import load_scenario
    from backlash_mpc.workflow.scenario_checks import copy_data

    data = {**load_scenario("shell-e1").data, "extra": ({"a": [1]}, 2)}
    got = copy_data(data)
    assert got == copy.deepcopy(data)

    def containers(x: object) -> list[object]:
        if isinstance(x, dict):
            return [x, *(c for v in x.values() for c in containers(v))]
        if isinstance(x, (list, tuple)):
            return [x, *(c for v in x for c in containers(v))]
        return []

    mine = {id(c) for c in containers(data) if not isinstance(c, tuple)}
    assert not mine & {id(c) for c in containers(got)}
    got["valves"]["backlash"][1] = 99.0
    assert data["valves"]["backlash"][1] != 99.0
