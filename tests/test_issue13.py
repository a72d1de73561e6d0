"""Issue 13: bugs (infinite limits in study.json, late events, bad measurements, huge
horizons), the re-tuning rule, and the command line's version, listings, verdict words and
progress lines."""

from __future__ import annotations

import copy
import json
import math
import tracemalloc
from pathlib import Path
from typing import Any

import pytest

import backlash_mpc.workflow.sweep as sweep_mod
from backlash_mpc import __version__
from backlash_mpc.cli import main
from backlash_mpc.control.mpc import MPC
from backlash_mpc.errors import ValidationError, ValidationTypeError
from backlash_mpc.workflow.progress import LineProgress
from backlash_mpc.workflow.runner import read_json, retune_search, write_json
from backlash_mpc.workflow.scenario import ScenarioError, load_scenario, scenario_from_dict
from backlash_mpc.workflow.study import loads_study, study_names
from backlash_mpc.workflow.sweep import SweepError, run_sweep

SHELL_STUDY = """\
name = "shell-inf"
base = "shell-e1"
strategies = ["standard"]
[set]
"simulation.steps" = 40
[grid]
"valves.backlash[1]" = [0.01, 0.025]
"""


# --- infinities in study.json; a failed start leaves nothing ---------------------------------------


def test_study_with_infinite_limits_writes_study_json_that_round_trips(tmp_path: Path) -> None:
    study = loads_study(SHELL_STUDY)
    assert study.base["controller"]["output_min"][0] == -math.inf  # the shipped Shell case's limit
    out = tmp_path / "out"
    res = run_sweep(study, out, workers=1, progress=False)
    assert res.complete
    text = (out / "study.json").read_text(encoding="utf-8")
    json.loads(text)  # strict JSON: no -Infinity
    doc = read_json(out / "study.json")
    assert doc["base_scenario"] == study.base  # -inf read back as -inf
    scenario_from_dict(doc["base_scenario"])  # and it is a valid scenario again


def test_write_json_refuses_nan_unless_asked(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_json(tmp_path / "x.json", {"a": math.nan})
    write_json(tmp_path / "x.json", {"a": [math.inf, -math.inf, 1.5]}, nonfinite="string")
    assert read_json(tmp_path / "x.json") == {"a": [math.inf, -math.inf, 1.5]}


def test_a_sweep_that_fails_at_its_start_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(spec: dict[str, Any]) -> list[dict[str, Any]]:
        raise ScenarioError("simulation.steps", "something", "broken on purpose")

    monkeypatch.setattr(sweep_mod, "run_task", broken)
    out = tmp_path / "out"
    with pytest.raises(SweepError, match="broken on purpose"):
        run_sweep(loads_study(SHELL_STUDY), out, workers=1, progress=False)
    assert not out.exists()
    monkeypatch.undo()
    assert run_sweep(loads_study(SHELL_STUDY), out, workers=1, progress=False).complete  # no refusal


# --- late events -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "field"),
    [
        ("disturbance", "simulation.disturbance[0].time"),
        ("setpoint_change", "simulation.setpoint_change[0].time"),
    ],
)
def test_an_event_after_the_end_of_the_run_is_an_error(key: str, field: str) -> None:
    data = copy.deepcopy(load_scenario("wood-berry-e1").data)
    data["simulation"]["steps"] = 50
    if key == "setpoint_change":
        data["simulation"]["setpoint_change"] = [{"output": "xD", "time": 49, "value": 0.1}]
        scenario_from_dict(data)  # the last sample is still inside the run
        data["simulation"]["setpoint_change"][0]["time"] = 50
    else:
        data["simulation"]["disturbance"][0]["time"] = 60
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert str(err.value).startswith(f"{field}: expected a sample index below simulation.steps (50)")


# --- the controller's input --------------------------------------------------------------------------


def test_step_with_a_string_is_the_projects_error() -> None:
    sc = load_scenario("shell-e1")
    mpc = MPC(sc.model(), sc.settings)
    with pytest.raises(ValidationTypeError, match="^measurement: expected a number or an array"):
        mpc.step("abc")
    with pytest.raises(ValidationTypeError, match="^setpoint: "):
        mpc.step([0.0] * 7, setpoint="abc")


def test_a_huge_horizon_is_refused_before_allocating() -> None:
    sc = load_scenario("shell-e1")
    model = sc.model()
    tracemalloc.start()
    try:
        with pytest.raises(ValidationError) as err:
            MPC(model, sc.settings.replace(prediction_horizon=100_000))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20  # nothing P-sized was allocated (a memory bound, not a timing)
    msg = str(err.value)
    assert msg.startswith("prediction_horizon: expected a problem that fits in the memory limit of 4 GiB")
    assert "TiB" in msg and "100000" in msg
    # the limit is a setting
    with pytest.raises(ValidationError, match="memory limit of 1 MiB"):
        MPC(sc.model(), sc.settings.replace(memory_limit=2**20))
    MPC(sc.model(), sc.settings.replace(prediction_horizon=60))


# --- re-tuning ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("grid", [[1.0, 3.0, 10.0, 30.0], [1.0, 1.2]])
def test_retune_keeps_the_smallest_that_removes_the_cycle_else_the_lowest_iae(grid: list[float]) -> None:
    data = copy.deepcopy(load_scenario("wood-berry-cycle").data)
    data["strategies"]["retune_grid"] = grid
    data["strategies"]["run"] = ["retuned"]
    weights, tried = retune_search(scenario_from_dict(data))
    assert [t["multiplier"] for t in tried] == grid[: len(tried)]
    chosen = [t for t in tried if t["chosen"]]
    assert len(chosen) == 1
    removed = [t for t in tried if t["limit_cycle_verdict"] == "no cycle"]
    if removed:
        assert chosen[0] is removed[0] is tried[-1]  # the search stops at the first that removes it
    else:
        assert len(tried) == len(grid)
        assert chosen[0]["iae_weighted"] == min(t["iae_weighted"] for t in tried)
    assert weights[0] == pytest.approx(0.5 * chosen[0]["multiplier"])  # the reflux valve's weight
    if grid[-1] == 30.0:
        assert removed  # on this case a larger move weight does end the cycle
    else:
        assert not removed  # ... and a 20 % larger one does not


# --- command line ------------------------------------------------------------------------------------


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"backlash-mpc {__version__}"


def test_cases_lists_the_studies(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cases"]) == 0
    printed = capsys.readouterr().out
    assert "Shipped studies" in printed
    for name in study_names():
        assert f"  {name} " in printed


def test_progress_lines_when_not_a_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import dataclasses

    from backlash_mpc.workflow import scenario as scenario_module

    real = scenario_module.load_scenario
    monkeypatch.setattr(scenario_module, "load_scenario", lambda p: dataclasses.replace(real(p), steps=30))
    assert main(["simulate", "wood-berry-e1", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err  # captured: not a terminal
    lines = [line for line in err.splitlines() if line.startswith("wood-berry-e1: ")]
    assert lines[0] == "wood-berry-e1: 0/2 ideal" and lines[-1] == "wood-berry-e1: 2/2 done"


def test_line_progress_rate_limits_plain_updates() -> None:
    import io

    buf = io.StringIO()
    bar = LineProgress(buf, interval=3600.0)
    task = bar.add_task("sweep", total=4, completed=0, rate="")
    for _ in range(3):
        bar.update(task, advance=1, rate="1 runs/s")
    assert buf.getvalue() == "sweep: 1/4 1 runs/s\n"  # the first, then nothing within the interval
    bar.update(task, advance=1)
    assert buf.getvalue().splitlines()[-1] == "sweep: 4/4 1 runs/s"  # the end is always printed


def test_sweep_summary_counts_the_runs_too_short_to_tell() -> None:
    import pandas as pd

    from backlash_mpc.workflow.sweep_report import summary_markdown

    study = loads_study(SHELL_STUDY)
    df = pd.DataFrame(
        {
            "valves.backlash[1]": [0.01, 0.025],
            "strategy": ["standard", "standard"],
            "iae_total": [1.0, 2.0],
            "limit_cycle": [False, False],
            "limit_cycle_verdict": ["no cycle", "too short to tell"],
        }
    )
    assert "| 0 of 2 (1 too short to tell) |" in summary_markdown(study, df, "iae_total")
