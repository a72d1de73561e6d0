"""``identify --refine-model``: a rough model refined back to the true one, jointly with the
valve's band (issue 27, item 4)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from backlash_mpc.errors import ValidationError
from backlash_mpc.workflow.identify import PlantData
from backlash_mpc.workflow.identify_refine import refine_model, refined_plant
from backlash_mpc.workflow.runner import simulate_scenario
from backlash_mpc.workflow.scenario import loads_scenario

LOOP = """
name = "flow-loop"
description = "A first-order loop behind one valve with backlash."
[plant]
sample_time = 1.0
time_unit = "s"
inputs = ["valve"]
outputs = ["flow"]
gain = [[2.0]]
tau = [[8.0]]
delay = [[2.0]]
[valves]
backlash = [0.04]
command_min = [-1.0]
command_max = [1.0]
[controller]
prediction_horizon = 20
control_horizon = 2
output_weight = [1.0]
move_weight = [0.2]
[simulation]
steps = 300
noise_std = 0.002
seed = 3
[[simulation.setpoint_change]]
output = "flow"
time = 20
value = 0.2
[[simulation.setpoint_change]]
output = "flow"
time = 150
value = -0.1
"""


def _record(text: str, steps: int | None = None) -> tuple:  # type: ignore[type-arg]
    true = loads_scenario(text)
    if steps is not None:
        true = dataclasses.replace(true, steps=steps)
    run = simulate_scenario(true, "standard")
    return true, PlantData(run.time, run.c, run.y_measured, np.full_like(run.c, np.nan), (), "record")


@pytest.mark.parametrize(("gain", "time", "delay"), [(1.2, 0.7, 3.0), (0.8, 1.3, 1.0)])
def test_a_perturbed_model_is_refined_back_to_the_truth(gain: float, time: float, delay: float) -> None:
    """Gain ±20 %, time constant ∓30 %, dead time ±1 sample: refined back to within 5 % of
    the gain, 10 % of the time constant and the exact dead time, the band inside its interval;
    the rough model's own fit misses the band."""
    from backlash_mpc.workflow.identify import identify

    true, data = _record(LOOP)
    rough = dataclasses.replace(true, plant=refined_plant(true.plant, [[gain]], [[time]], [[delay]]))
    result, ref = refine_model(rough, data)
    assert abs(ref.parameters["gain[0][0]"] - 2.0) < 0.1
    assert abs(ref.parameters["tau[0][0]"] - 8.0) < 0.8
    assert ref.parameters["delay[0][0]"] == 2.0
    est = result.estimates[0]
    lo, hi = est.intervals["backlash"] or (np.nan, np.nan)
    assert est.identifiable and lo <= 0.04 <= hi
    assert ref.accepted >= 1 and ref.sse <= ref.threshold
    plain = identify(rough, data).estimates[0]
    plain_iv = plain.intervals["backlash"]
    assert not plain.identifiable or plain_iv is None or not (plain_iv[0] <= 0.04 <= plain_iv[1])
    assert "model_refinement" in result.document()


def test_an_integrating_model_is_refined() -> None:
    """A level loop (an integrator with a lag) whose model's gain is 20 % high and lag 30 %
    short: the integrating gain comes back within 5 %, the band inside its interval."""
    text = (Path(__file__).parent / "test_identify.py").read_text(encoding="utf-8")
    start = text.index('LEVEL_LOOP = """') + len('LEVEL_LOOP = """')
    level = text[start : text.index('"""', start)]
    true, data = _record(level, steps=400)
    rough = dataclasses.replace(true, plant=refined_plant(true.plant, [[1.2]], [[0.7]], [[2.0]]))
    result, ref = refine_model(rough, data, valve_model="backlash")
    # the element is 0.05/(s (4 s + 1)): its integrating gain is 0.05 · g / a
    g, a = ref.parameters["gain[0][0]"], ref.parameters["time_factor[0][0]"]
    assert abs(1.2 * g / (0.7 * a) - 1.0) < 0.05, (g, a)
    est = result.estimates[0]
    lo, hi = est.intervals["backlash"] or (np.nan, np.nan)
    assert est.identifiable and lo <= 0.04 <= hi, (est.values, est.intervals)


def test_a_plant_with_nothing_to_refine_is_an_error_naming_the_field() -> None:
    true, data = _record(LOOP)
    flat = dataclasses.replace(true, plant=refined_plant(true.plant, [[0.0]], [[1.0]], [[2.0]]))
    with pytest.raises(ValidationError, match="plant.gain"):
        refine_model(flat, data)


def test_commands_outside_the_limits_are_refused_before_the_search() -> None:
    true, data = _record(LOOP)
    narrow = dataclasses.replace(true, command_max=np.array([0.01]))
    with pytest.raises(ValidationError, match="command"):
        refine_model(narrow, data)
