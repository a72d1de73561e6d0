"""
The paper's experiments
=======================

The three experiments of the MIQP paper, E1 (does backlash make the standard MPC cycle?),
E2 (does the MIQP remove the cycle better than re-tuning?) and E3 (near saturation, does the
inverse fail where the MIQP does not?), run on the shipped Shell heavy-oil fractionator. The
command line does all of it with ``backlash-mpc reproduce --out DIR``; here we do it from
Python, one experiment at a time.
"""

# %%
# Each experiment is a shipped *case*, a scenario file inside the package. ``load_scenario``
# takes a file or the name of a shipped case.
import os

from backlash_mpc.sim.plotting import plot_paper
from backlash_mpc.workflow.experiments import CLAIMS, quick_version
from backlash_mpc.workflow.runner import run_scenario
from backlash_mpc.workflow.scenario import load_scenario

QUICK = os.environ.get("BACKLASH_MPC_DOCS_QUICK") == "1"  # the docs' quick build

scenario = load_scenario("shell-e1")
if QUICK:
    scenario = quick_version(scenario)
print(scenario.description)
print("strategies:", scenario.strategies, "| samples:", scenario.steps)

# %%
# E1: the standard MPC with and without backlash
# ----------------------------------------------
# ``run_scenario`` runs every strategy of the scenario and computes the metrics of each run.
# The verdict on the limit cycle comes from the project's detector, not from looking at a
# plot.
e1 = run_scenario(scenario)
for name, m in e1.metrics.items():
    print(
        f"{name:9s} IAE {m['iae_weighted']:8.3g}   limit cycle: {m['limit_cycle_verdict']}"
    )

# %%
# The paper's kind of figure: one column per strategy, the backlash valve (position full,
# command thin) on top and the weighted outputs below.
fig, axes = plot_paper(
    list(e1.results.values()), valve="u2", outputs=["y1", "y2"], time_unit="min"
)

# %%
# E2: the MIQP against re-tuning
# ------------------------------
# The same plant and disturbance, with the ideal loop, the re-tuned MPC (its move weight
# found by a search) and the MIQP, and, beyond the paper, the exact hybrid MPC.
scenario = load_scenario("shell-e2")
if QUICK:
    scenario = quick_version(scenario)
e2 = run_scenario(scenario)
for name, m in e2.metrics.items():
    print(
        f"{name:9s} IAE {m['iae_weighted']:8.3g}   reversals of u2: {m['valve_reversals']['u2']:4d}"
        f"   limit cycle: {m['limit_cycle_verdict']}"
    )
fig, axes = plot_paper(
    list(e2.results.values()), valve="u2", outputs=["y1", "y2"], time_unit="min"
)

# %%
# The claims are judged from the metrics by fixed rules, the same ones ``reproduce`` applies.
verdict, evidence = CLAIMS["e2"][1](e2.metrics)
print(f"E2, {CLAIMS['e2'][0]!r}: {verdict}\n  {evidence}")
