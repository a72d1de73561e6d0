"""
Studies on Dask
===============

A *study* is a base scenario, a full-factorial grid over any of its fields, and seeds per
grid point. ``backlash-mpc sweep STUDY.toml --out DIR`` runs it on a local Dask cluster (one
worker per core; ``--scheduler tcp://HOST:PORT`` sends it to a cluster you already have) and
writes one row per run and strategy into ``results.parquet``, a ``summary.md`` and plots.
The file format is in :doc:`/studies`. Here a small study runs from Python.
"""

# %%
# A small study: how wrong may the backlash estimate be?
# ------------------------------------------------------
# The base is the shipped ``wood-berry-cycle`` case. A field is named by its dotted path,
# and a grid key may be a ratio of two fields: here the estimate d̂ as a fraction of the
# true backlash d of each point.
import os
import tempfile
from pathlib import Path

from backlash_mpc.workflow.study import loads_study
from backlash_mpc.workflow.sweep import run_sweep

QUICK = os.environ.get("BACKLASH_MPC_DOCS_QUICK") == "1"  # the docs' quick build

STUDY = f"""
name = "estimate-error"
description = "the compensators against an estimate d-hat = ratio x d"
base = "wood-berry-cycle"
strategies = ["inverse", "miqp", "hybrid"]
repetitions = 1

[set]
"simulation.steps" = {200 if QUICK else 400}

[grid]
"strategies.backlash_estimate[0] / valves.backlash[0]" = {[0.5, 1.0, 1.5] if QUICK else [0.5, 0.75, 1.0, 1.25, 1.5]}
"controller.measured_position" = [false, true]

"""
study = loads_study(STUDY)
print(len(study.runs), "runs of", study.strategies)

# %%
# Run it
# ------
# ``workers=2`` starts a local Dask cluster with two worker processes; ``workers=1`` runs in
# this process. Finished runs are saved in chunks under ``DIR/results/``, so an interrupted
# sweep continues with ``resume=True`` and loses nothing it had finished.
out = Path(tempfile.mkdtemp()) / "estimate-error"
result = run_sweep(study, out, workers=1 if QUICK else 2, progress=False)
print(f"{result.ran} runs in {result.compute_s:.1f} s on {result.workers} worker(s)")

# %%
# The results are a pandas DataFrame: one row per run and strategy, the grid values, the
# seed and every metric (per-signal ones as ``iae.NAME``, ``valve_reversals.NAME``, ...).
df = result.frame
ratio = "strategies.backlash_estimate[0] / valves.backlash[0]"
table = df.pivot_table(
    index=["strategy", "controller.measured_position"],
    columns=ratio,
    values="iae_total",
)
print(table.round(3).to_string())

# %%
# The sweep wrote a summary and one figure per swept key; here is the first.
print(sorted(p.name for p in out.iterdir()))
import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

fig, ax = plt.subplots(figsize=(8, 5))
ax.imshow(mpimg.imread(result.figures[0]))
ax.set_axis_off()
