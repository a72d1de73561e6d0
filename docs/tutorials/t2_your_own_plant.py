"""
Your own plant
==============

A plant of your own, three ways: in code from transfer elements, with a model mismatch
between the plant and the controllers' model, and as a scenario file that the command line
runs (``backlash-mpc simulate FILE --out DIR``).
"""

# %%
# Transfer elements, in code
# --------------------------
# A 2 × 2 plant: a first-order element with dead time, a lead-lag, a second-order
# under-damped element and an integrating one, all with dead times that need not be whole
# samples. ``num``/``den`` are polynomial coefficients, highest power first.
import os

import numpy as np

from backlash_mpc import (
    MPCSettings,
    Plant,
    StepChange,
    TransferMatrix,
    Valve,
    build_strategy,
    metrics,
)

QUICK = os.environ.get("BACKLASH_MPC_DOCS_QUICK") == "1"  # the docs' quick build
STEPS = 150 if QUICK else 300


def furnace(fuel_gain=2.0, level_delay=1.0):
    """The plant's transfer matrix, discretised exactly (zero-order hold, fractional
    dead time included); the arguments let us write a mismatched model below."""
    return TransferMatrix(
        num=[[[fuel_gain], [1.5, 0.5]], [[0.8], [0.05]]],
        den=[[[10.0, 1.0], [8.0, 1.0]], [[25.0, 4.0, 1.0], [1.0, 0.0]]],
        delay=[[1.5, 2.0], [3.0, level_delay]],
        input_names=["fuel", "feed"],
        output_names=["temperature", "level"],
    ).discretize(1.0)


plant = furnace()
print(plant.n_states, "states; inputs", plant.input_names, "outputs", plant.output_names)

# %%
# The valves: 2 % backlash on the fuel valve, none on the feed valve, both limited to ±1.
# The tuning is shared by every strategy.
valve = Valve(backlash=[0.02, 0.0], command_min=-1.0, command_max=1.0)
settings = MPCSettings(
    prediction_horizon=30,
    control_horizon=2,
    move_weight=[0.5, 0.5],
    move_max=0.2,
    setpoint=[0.0, 0.0],
    estimator="kalman_input",
)
setpoint = [StepChange("temperature", at_sample=20, value=0.3)]

runs = {}
for name in ["standard", "inverse", "miqp", "hybrid"]:
    runs[name] = build_strategy(name, Plant(plant, valve), settings).run(STEPS, setpoint_changes=setpoint)
    m = metrics.compute(runs[name])
    print(f"{name:9s} IAE {m.iae_weighted:7.3f}  limit cycle: {m.limit_cycle_verdict}")
fig, axes = runs["miqp"].plot()

# %%
# Model mismatch
# --------------
# The controllers predict with their own model: here the fuel gain is 30 % too high and the
# level's dead time one sample too long, while the simulator runs the true plant.
model = furnace(fuel_gain=2.6, level_delay=2.0)
wrong = build_strategy("miqp", Plant(plant, valve), settings, model=model).run(
    STEPS, setpoint_changes=setpoint
)
print(
    "MIQP with the right model:",
    round(metrics.summary(runs["miqp"])["iae_weighted"], 3),
    "| with the wrong one:",
    round(metrics.summary(wrong)["iae_weighted"], 3),
)

# %%
# The same as a scenario file
# ---------------------------
# A scenario file holds the plant, the valves, the tuning, the run and the strategies to
# compare; every key is described in :doc:`/scenarios`. Bad input is refused with the field's
# path, what was expected and what was given.
from backlash_mpc.errors import ValidationError  # noqa: E402
from backlash_mpc.workflow.runner import run_scenario  # noqa: E402
from backlash_mpc.workflow.scenario import loads_scenario  # noqa: E402

TOML = f"""
name = "my-plant"
description = "a first-order plant with a sticky fuel valve"

[plant]
sample_time = 1.0
inputs  = ["fuel", "feed"]
outputs = ["temperature", "level"]
gain  = [[2.0, 1.0], [0.8, 0.6]]
tau   = [[10.0, 8.0], [25.0, 12.0]]
delay = [[1.5, 2.0], [3.0, 1.0]]

[valves]
backlash = [0.0, 0.0]
stiction_static  = [0.03, 0.0]
stiction_dynamic = [0.01, 0.0]
command_min = [-1.0, -1.0]
command_max = [1.0, 1.0]

[controller]
prediction_horizon = 30
control_horizon = 2
move_weight = [0.5, 0.5]
move_max = [0.2, 0.2]

[simulation]
steps = {STEPS}
[[simulation.setpoint_change]]
output = "temperature"
time = 20
value = 0.3

[strategies]
run = ["standard", "inverse", "miqp"]
"""
scenario = loads_scenario(TOML)
result = run_scenario(scenario)
for name, m in result.metrics.items():
    print(f"{name:9s} IAE {m['iae_weighted']:7.3f}  fuel valve reversals {m['valve_reversals']['fuel']}")

try:
    loads_scenario(TOML.replace("command_max = [1.0, 1.0]", "command_max = [1.0]"))
except ValidationError as error:
    print("refused:", error)
