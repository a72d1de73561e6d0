"""
From plant data to d̂
====================

Nobody tells you the backlash of a valve. The workflow this tutorial follows is the one a
plant engineer would: record the loop as it runs today (the standard MPC), estimate each
valve's backlash from the record, then control with that estimate. The command line does the
middle step with ``backlash-mpc identify SCENARIO.toml DATA.csv --out DIR``, where the CSV
holds the commands ``c.NAME``, the measured outputs ``ym.NAME`` and, where a positioner
reports it, the positions ``v.NAME`` (:doc:`/identification`).
"""

# %%
# Record the standard loop
# ------------------------
# The shipped ``wood-berry-cycle`` case has 2.5 % backlash on the reflux valve, and the
# standard MPC cycles on it. We add a little measurement noise, as a real record has.
import dataclasses
import os

import numpy as np

from backlash_mpc.workflow.identify import PlantData, identify, plot_identification
from backlash_mpc.workflow.runner import run_scenario, simulate_scenario
from backlash_mpc.workflow.scenario import load_scenario

QUICK = os.environ.get("BACKLASH_MPC_DOCS_QUICK") == "1"  # the docs' quick build

scenario = load_scenario("wood-berry-cycle")
scenario = dataclasses.replace(scenario, noise_std=np.full(2, 0.001))
record = simulate_scenario(scenario, "standard")
print(
    "true backlash:",
    {n: float(d) for n, d in zip(scenario.input_names, scenario.backlash, strict=True)},
)

# %%
# Identify, with and without the positioner's readback
# ----------------------------------------------------
# With the positions, the command–position hysteresis gives the band directly. Without them,
# the scenario's model driven by the valve rule is fitted to the outputs, with the initial
# state, the valves' initial gaps and unmeasured step disturbances estimated along. Each
# estimate comes with a 95 % interval, or with the reason it cannot be given.
for label, position in [
    ("with positions", record.v),
    ("outputs only", np.full(record.v.shape, np.nan)),
]:
    data = PlantData(record.time, record.c, record.y_measured, position, (), label)
    found = identify(scenario, data)
    for est in found.estimates:
        value, interval = est.values.get("backlash"), est.intervals.get("backlash")
        if est.identifiable and value is not None and interval is not None:
            print(
                f"{label:15s} {est.name:7s} d = {value:.4f}  95 % interval [{interval[0]:.4f}, {interval[1]:.4f}]"
            )
        else:
            print(f"{label:15s} {est.name:7s} not identifiable: {est.reason}")
fig = plot_identification(found)

# %%
# Control with the estimate
# -------------------------
# ``strategies.identify = "outputs"`` in a scenario file runs this whole workflow: it
# records the standard loop, identifies d̂ from the outputs and gives it to the compensating
# strategies. Their metrics carry the identification.
workflow = dataclasses.replace(
    scenario, identify="outputs", strategies=("standard", "inverse", "miqp")
)
if QUICK:
    workflow = dataclasses.replace(workflow, steps=300)
run = run_scenario(workflow)
for name, m in run.metrics.items():
    d_hat = m.get("identified", {}).get("reflux.backlash")
    extra = f"  (d̂ = {d_hat:.4f})" if d_hat is not None else ""
    print(
        f"{name:9s} IAE {m['iae_weighted']:6.3f}  limit cycle: {m['limit_cycle_verdict']}{extra}"
    )
