"""Studies and sweeps: study-file validation with field paths, a sweep on a 2-worker Dask
LocalCluster on loopback equal to the same runs done serially, interrupted-and-resumed
sweeps equal to uninterrupted ones, outputs, and the command line."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import backlash_mpc.workflow.sweep as sweep_mod
from backlash_mpc.errors import BacklashMPCError
from backlash_mpc.workflow.cluster import group_spec
from backlash_mpc.workflow.runner import run_scenario
from backlash_mpc.workflow.scenario import ScenarioError, scenario_from_dict
from backlash_mpc.workflow.study import load_study, loads_study, study_names
from backlash_mpc.workflow.sweep import TIMING_COLUMNS, SweepError, flatten_metrics, run_sweep
from backlash_mpc.workflow.sweep_command import register

ROOT = Path(__file__).resolve().parents[1]

# 2 backlash sizes x 2 estimate ratios, 2 seeds each: 8 runs of 60 samples, 3 strategies each.
SMALL = """\
name = "small"
description = "A short sweep for the tests."
base = "wood-berry-cycle"
strategies = ["standard", "inverse", "miqp"]
repetitions = 2
seed = 3

[set]
"simulation.steps" = 60
"simulation.noise_std" = [0.002, 0.001]

[grid]
"valves.backlash[0]" = [0.0125, 0.025]
"strategies.backlash_estimate[0] / valves.backlash[0]" = [0.75, 1.25]
"""


def _study(text: str = SMALL, base_dir: Path | None = None):
    return loads_study(text, base_dir=base_dir)


def _deterministic(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=list(TIMING_COLUMNS)).reset_index(drop=True)


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    """The small study run serially, in this process (no Dask)."""
    res = run_sweep(_study(), tmp_path_factory.mktemp("serial") / "out", workers=1, progress=False)
    assert res.complete and res.ran == 8 and res.frame is not None
    return _deterministic(res.frame)


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker LocalCluster on loopback (single-threaded worker processes)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.ERROR,
    ) as cl:
        yield cl


# --- study files ----------------------------------------------------------------------------------


def test_small_study_expands_into_runs():
    st = _study()
    assert st.keys == ("valves.backlash[0]", "strategies.backlash_estimate[0] / valves.backlash[0]")
    assert st.n_points == 4 and len(st.runs) == 8
    assert st.strategies == ("standard", "inverse", "miqp")
    assert [(r.point, r.repetition, r.seed) for r in st.runs[:3]] == [(0, 0, 3), (0, 1, 4), (1, 0, 3)]
    for r in st.runs:
        d, ratio = r.values
        assert r.data["valves"]["backlash"] == [d, 0.0]
        assert r.data["strategies"]["backlash_estimate"][0] == pytest.approx(ratio * d)
        assert r.data["strategies"]["run"] == ["standard", "inverse", "miqp"]
        assert r.data["simulation"]["steps"] == 60
        scenario_from_dict(r.data)  # every run is a valid scenario
    assert len({r.run_id for r in st.runs}) == 8


def test_paths_expand_scalars_fill_defaults_and_reach_arrays_of_tables():
    st = _study(
        'name = "paths"\nbase = "wood-berry-e1"\n'
        '[set]\n"controller.move_weight" = 0.5\n'
        '[grid]\n"controller.move_weight[1]" = [0.1, 1.0]\n'
        '"simulation.disturbance[0].value" = [0.025, -0.025]\n'
        '"strategies.backlash_estimate[1]" = [0.02]\n'
    )
    assert len(st.runs) == 4
    last = st.runs[-1].data
    assert last["controller"]["move_weight"] == [0.5, 1.0]  # the scalar expanded to a list
    assert last["simulation"]["disturbance"][0]["value"] == -0.025
    assert last["strategies"]["backlash_estimate"] == [0.0, 0.02]  # default: the true backlash


def test_shipped_study_loads():
    assert "robustness" in study_names()
    st = load_study("robustness")
    assert st.strategies == ("standard", "inverse", "miqp", "hybrid")
    assert st.n_points == 120 and len(st.runs) <= 600
    assert {
        (r.data["controller"]["move_penalty"], r.data["controller"]["measured_position"]) for r in st.runs
    } == {
        ("position", False),
        ("position", True),
        ("command", False),
        ("command", True),
    }
    for r in st.runs:
        d = r.data["valves"]["backlash"][0]
        ratio = r.values[st.keys.index("strategies.backlash_estimate[0] / valves.backlash[0]")]
        assert r.data["strategies"]["backlash_estimate"][0] == pytest.approx(ratio * d)


def test_docs_examples_load():
    text = (ROOT / "docs" / "studies.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert len(blocks) >= 2
    full = loads_study(blocks[0])
    assert full.n_points == 36 and len(full.runs) == 108 and full.runs[0].seed == 100
    inline = loads_study(blocks[1])
    assert inline.base_source == "inline" and len(inline.runs) == 4


def test_base_relative_to_the_study_file(tmp_path: Path):
    (tmp_path / "cases").mkdir()
    case = (ROOT / "src" / "backlash_mpc" / "cases" / "wood-berry-e1.toml").read_text(encoding="utf-8")
    (tmp_path / "cases" / "mine.toml").write_text(case.replace('name = "wood-berry-e1"', 'name = "mine"'))
    (tmp_path / "study.toml").write_text('name = "s"\nbase = "cases/mine.toml"\n')
    st = load_study(tmp_path / "study.toml")
    assert st.base["name"] == "mine" and len(st.runs) == 1


HEAD = 'name = "bad"\nbase = "wood-berry-cycle"\n'
BAD = [
    (HEAD + '[grid]\n"valves.backlash[5]" = [0.01]', 'grid."valves.backlash[5]": expected an index below 2'),
    (
        HEAD + '[grid]\n"valves.backlash[0]" = [0.01, 0.7]',
        'grid."valves.backlash[0]"[1]: expected a value < half',
    ),
    (
        HEAD + '[grid]\n"simulation.noise_sd" = [0.01]',
        "grid.\"simulation.noise_sd\"[0]: expected a known key (did you mean 'noise_std'?)",
    ),
    (HEAD + '[grid]\n"valves.backlash[0]" = 0.01', 'grid."valves.backlash[0]": expected a non-empty list'),
    (HEAD + '[grid]\n"valves..backlash" = [0.01]', 'grid."valves..backlash": expected a dotted field path'),
    (
        HEAD + '[grid]\n"valves.backlash[0]" = [0.01, 0.01]',
        'grid."valves.backlash[0]"[1]: expected each value once',
    ),
    (HEAD + '[grid]\n"plant.gain[0][1]" = ["x"]', 'grid."plant.gain[0][1]"[0]: expected a number'),
    (
        HEAD + '[grid]\n"strategies.backlash_estimate[0] / valves.backlash[0]" = ["a"]',
        'grid."strategies.backlash_estimate[0] / valves.backlash[0]"[0]: expected a number',
    ),
    (
        HEAD + '[grid]\n"valves.backlash" = [[0.01, 0.0]]\n"valves.backlash[0]" = [0.01]',
        'grid."valves.backlash[0]": expected a field no other grid key sets',
    ),
    (HEAD + '[set]\n"simulation.steps" = 0', 'set."simulation.steps": expected a whole number >= 1, got 0'),
    (HEAD + "repetitons = 2", "repetitons: expected a known key (did you mean 'repetitions'?)"),
    (HEAD + "repetitions = 0", "repetitions: expected a whole number >= 1, got 0"),
    (HEAD + 'strategies = ["standard", "fancy"]', "strategies[1]: expected one of"),
    ('name = "bad"\nbase = "nope.toml"', "base: expected a scenario file relative to the study file"),
    ('name = "bad"\n[base]\nname = "b"\n', "base.controller: expected this required key"),
    ('base = "wood-berry-cycle"', "name: expected this required key"),
]


@pytest.mark.parametrize(("text", "start"), BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_study_fails_with_the_field_path(text: str, start: str):
    with pytest.raises(ScenarioError) as err:
        loads_study(text)
    assert str(err.value).startswith(start), str(err.value)


def test_a_combination_error_names_the_key_and_the_other_values():
    # each value is fine alone; d = 0.08 with d-hat/d = 1.5 gives d-hat = 0.12 > move_max = 0.1 (MIQP)
    text = (
        HEAD + 'strategies = ["miqp"]\n[grid]\n"valves.backlash[0]" = [0.05, 0.08]\n'
        '"strategies.backlash_estimate[0] / valves.backlash[0]" = [1.0, 1.5]\n'
    )
    with pytest.raises(ScenarioError) as err:
        loads_study(text)
    msg = str(err.value)
    assert msg.startswith('grid."strategies.backlash_estimate[0] / valves.backlash[0]"[1]: '), msg
    assert '"valves.backlash[0]" = 0.08' in msg


def test_bad_study_file_through_the_subcommand(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text(HEAD + '[grid]\n"valves.backlash[0]" = [0.01, 0.7]\n')
    parser = argparse.ArgumentParser(prog="backlash-mpc")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sweep", str(bad), "--out", str(tmp_path / "out")])
    with pytest.raises(BacklashMPCError, match=r'^grid\."valves\.backlash\[0\]"\[1\]: '):
        args.func(args)
    assert not (tmp_path / "out").exists()


# --- sweeps ---------------------------------------------------------------------------------------


def test_dask_cluster_sweep_equals_serial_runs(serial: pd.DataFrame, cluster: Any, tmp_path: Path):
    res = run_sweep(
        _study(), tmp_path / "out", scheduler=cluster.scheduler_address, progress=False, chunk_size=3
    )
    assert res.complete and res.ran == 8 and res.workers == 2
    pd.testing.assert_frame_equal(_deterministic(res.frame), serial)
    on_disk = pd.read_parquet(tmp_path / "out" / "results.parquet")
    pd.testing.assert_frame_equal(_deterministic(on_disk), serial)
    assert len(list((tmp_path / "out" / "results").glob("part-*.parquet"))) == 3  # 3 + 3 + 2 runs


def test_serial_sweep_equals_direct_runs(serial: pd.DataFrame):
    st = _study()
    assert len(serial) == 8 * 3
    assert list(serial.columns[:4]) == [*st.keys, "seed", "strategy"]
    for col in (
        "iae_total",
        "iae.xD",
        "valve_reversals.reflux",
        "limit_cycle",
        "point",
        "repetition",
        "run_id",
    ):
        assert col in serial.columns
    for run in (st.runs[0], st.runs[-1]):
        direct = run_scenario(scenario_from_dict(run.data))
        for strategy, me in direct.metrics.items():
            row = serial[(serial["run_id"] == run.run_id) & (serial["strategy"] == strategy)]
            assert len(row) == 1
            assert list(row[list(st.keys)].iloc[0]) == list(run.values)
            for key, value in flatten_metrics(me).items():
                if key in TIMING_COLUMNS:
                    continue
                got = row[key].iloc[0]
                assert (pd.isna(got) and value is None) or got == value, key


def test_interrupted_and_resumed_equals_uninterrupted(serial: pd.DataFrame, tmp_path: Path):
    out = tmp_path / "out"
    first = run_sweep(_study(), out, workers=1, progress=False, chunk_size=2, max_runs=5)
    assert first.ran == 5 and not first.complete and first.frame is None
    assert not (out / "results.parquet").exists() and not (out / "summary.md").exists()
    assert len(list((out / "results").glob("part-*.parquet"))) == 3  # 2 + 2 + the 1 flushed at the stop
    with pytest.raises(SweepError, match="--resume"):
        run_sweep(_study(), out, workers=1, progress=False)
    second = run_sweep(_study(), out, workers=1, progress=False, resume=True)
    assert second.skipped == 5 and second.ran == 3 and second.complete
    pd.testing.assert_frame_equal(_deterministic(second.frame), serial)


def test_deleted_parts_are_rerun_on_resume_over_the_cluster(
    serial: pd.DataFrame, cluster: Any, tmp_path: Path
):
    out = tmp_path / "out"
    run_sweep(_study(), out, workers=1, progress=False, chunk_size=3)
    parts = sorted((out / "results").glob("part-*.parquet"))
    parts[-1].unlink()  # lose the last chunk (2 runs)
    res = run_sweep(_study(), out, scheduler=cluster.scheduler_address, progress=False, resume=True)
    assert res.skipped == 6 and res.ran == 2 and res.complete
    pd.testing.assert_frame_equal(_deterministic(res.frame), serial)
    again = run_sweep(_study(), out, workers=2, progress=False, resume=True, metric="valve_reversals.reflux")
    assert again.ran == 0 and again.complete
    assert "valve_reversals.reflux" in (out / "summary.md").read_text(encoding="utf-8")


def test_ctrl_c_loses_nothing_that_finished(
    serial: pd.DataFrame, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    real = sweep_mod.run_task
    calls = {"n": 0}

    def flaky(spec: dict[str, Any]) -> list[dict[str, Any]]:
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(spec)

    monkeypatch.setattr(sweep_mod, "run_task", flaky)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(_study(), out, workers=1, progress=False, chunk_size=100)
    assert len(sweep_mod.finished_run_ids(out / "results")) == 3
    monkeypatch.setattr(sweep_mod, "run_task", real)
    res = run_sweep(_study(), out, workers=1, progress=False, resume=True)
    assert res.skipped == 3 and res.ran == 5
    pd.testing.assert_frame_equal(_deterministic(res.frame), serial)


def test_extending_the_grid_runs_only_the_new_points(serial: pd.DataFrame, tmp_path: Path):
    out = tmp_path / "out"
    run_sweep(_study(), out, workers=1, progress=False)
    bigger = SMALL.replace("[0.75, 1.25]", "[0.75, 1.25, 1.0]")
    res = run_sweep(_study(bigger), out, workers=1, progress=False, resume=True)
    assert res.skipped == 8 and res.ran == 4 and res.complete
    old = _deterministic(res.frame)
    old = old[old["strategies.backlash_estimate[0] / valves.backlash[0]"] != 1.0]
    pd.testing.assert_frame_equal(
        old.drop(columns="point").reset_index(drop=True), serial.drop(columns="point").reset_index(drop=True)
    )


def test_outputs_summary_and_plots(tmp_path: Path):
    out = tmp_path / "out"
    res = run_sweep(_study(), out, workers=1, progress=False)
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "| standard | 8 |" in summary and "## By `valves.backlash[0]`" in summary
    names = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert names == sorted(
        [
            "iae_total-vs-valves.backlash-0.png",
            "iae_total-vs-strategies.backlash_estimate-0-over-valves.backlash-0.png",
            "iae_total-valves.backlash-0-x-strategies.backlash_estimate-0-over-valves.backlash-0.png",
        ]
    )
    assert all(p.stat().st_size > 1000 for p in res.figures)
    study_json = json.loads((out / "study.json").read_text(encoding="utf-8"))
    assert study_json["runs"] == 8 and study_json["grid"]["valves.backlash[0]"] == [0.0125, 0.025]


def test_bad_metric_and_busy_directory(tmp_path: Path):
    with pytest.raises(SweepError, match=r"^--metric: expected one of .*iae_total"):
        run_sweep(_study(), tmp_path / "out", workers=1, progress=False, metric="iae.nope")
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "file.txt").write_text("x")
    with pytest.raises(BacklashMPCError, match="not empty"):
        run_sweep(_study(), tmp_path / "busy", workers=1, progress=False)
    with pytest.raises(SweepError, match="not a sweep output directory"):
        run_sweep(_study(), tmp_path / "busy", workers=1, progress=False, resume=True)


@pytest.mark.parametrize("case", ["wood-berry-cycle", "wood-berry-stiction", "shell-e1"])
def test_metric_names_are_those_of_a_real_run(case: str):
    """The metric names a sweep checks ``--metric`` against, known without running anything,
    are the numeric columns of a real run of each strategy (a backlash valve, a sticky one,
    three valves), in the same order, and those of the trial run that found them before."""
    from backlash_mpc.workflow.strategies import STRATEGIES

    study = _study(f'name = "names"\nbase = "{case}"\nstrategies = ["standard"]\n')
    derived = sweep_mod.metric_names(study)
    sc = scenario_from_dict(study.runs[0].data)
    last = max(e.at_sample for e in (*sc.disturbances, *sc.setpoint_changes))
    # (with strategies.identify, a strategy's identification adds its identified.… columns)
    sc = dataclasses.replace(sc, steps=last + 20, identify="none")
    assert {"ideal", "retuned", "inverse", "miqp", "hybrid", "knocker", "two_move"} <= set(STRATEGIES)
    for name in sorted(STRATEGIES):
        row = flatten_metrics(run_scenario(sc, [name]).metrics[name])
        real = [k for k, v in row.items() if not (isinstance(v, str) or k.startswith("fallback_statuses."))]
        assert derived == real, name
    assert derived == sweep_mod.trial_metric_names(study)


def test_only_a_metric_not_derived_needs_a_trial_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    asked = []

    def trial(study: Any) -> list[str]:
        asked.append(study.name)
        return [*sweep_mod.metric_names(study), "fallback_statuses.infeasible"]

    monkeypatch.setattr(sweep_mod, "trial_metric_names", trial)
    text = SMALL.replace('"standard", "inverse", "miqp"', '"standard"').replace("[0.75, 1.25]", "[1.0]")
    study = _study(text)
    res = run_sweep(study, tmp_path / "a", workers=1, progress=False, metric="valve_reversals.steam")
    assert res.complete and asked == []
    with pytest.raises(SweepError, match=r"^--metric: expected one of .*fallback_statuses.infeasible"):
        run_sweep(study, tmp_path / "b", workers=1, progress=False, metric="iae.nope")
    assert asked == ["small"] and not (tmp_path / "b").exists()


# --- command line ---------------------------------------------------------------------------------


def test_sweep_help(capsys: pytest.CaptureFixture[str]):
    parser = argparse.ArgumentParser(prog="backlash-mpc")
    register(parser.add_subparsers(dest="command"))
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["sweep", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--out", "--workers", "--scheduler", "--resume", "--force", "--metric"):
        assert flag in text


def test_cli_sweep_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    from backlash_mpc import cli

    if "sweep" not in cli.build_parser().format_help():
        pytest.skip("the sweep subcommand is not wired into backlash_mpc.cli yet")
    study = tmp_path / "small.toml"
    study.write_text(SMALL)
    assert cli.main(["sweep", str(study), "--out", str(tmp_path / "out"), "--workers", "1"]) == 0
    assert "| standard | 8 |" in capsys.readouterr().out
    assert (tmp_path / "out" / "results.parquet").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(HEAD + '[grid]\n"valves.backlash[5]" = [0.01]\n')
    assert cli.main(["sweep", str(bad), "--out", str(tmp_path / "out2")]) == 2
    assert 'grid."valves.backlash[5]"' in capsys.readouterr().err


# --- the ideal loop shared by runs that differ only in their valves' bands -----------------------

# 3 backlash sizes x 2 disturbances on the Shell column, short runs: 2 groups of 3 runs.
SHARED = """\
name = "shared ideal"
base = "shell-e1"
strategies = ["ideal", "standard", "miqp"]
[set]
"simulation.steps" = 200
[grid]
"valves.backlash[1]" = [0.01, 0.025, 0.05]
"simulation.disturbance[0].value" = [-0.025, 0.025]
"""


def _same_result(a: Any, b: Any) -> None:
    """Every signal and statistic of two runs the same (the solve times left out)."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "solve_time":
            continue
        if isinstance(x, np.ndarray):  # (NaN where the other has NaN counts as equal)
            assert x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name, strict=True)
        else:
            assert x == y, f.name


@pytest.mark.parametrize("case", ["shell-e1", "wood-berry-stiction", "wood-berry-wear", "wood-berry-e1"])
def test_the_ideal_loop_on_its_view_is_the_scenario_s(case: str):
    """The ideal loop does not read the valves' backlash or stiction: on the scenario's
    ideal_view (the bands removed) it is the same loop, sample for sample, so runs with equal
    views may share it."""
    from backlash_mpc.workflow.runner import simulate_scenario
    from backlash_mpc.workflow.scenario import load_scenario

    data = copy.deepcopy(load_scenario(case).data)
    data["simulation"]["steps"] = 300
    view = sweep_mod.ideal_view(data)
    assert view is not None and view["valves"] != data["valves"]
    own = simulate_scenario(scenario_from_dict(data), "ideal")
    shared = simulate_scenario(scenario_from_dict(view), "ideal")  # (a valid scenario: shared)
    _same_result(own, shared)


def test_a_group_runs_its_ideal_loop_once_and_equals_its_runs_alone(monkeypatch: pytest.MonkeyPatch):
    """The runs of a group (the same ideal_view) get one ideal loop; every metric of every
    strategy is the one of each run alone on its own scenario (run_scenario: the ideal on
    the scenario as given)."""
    study = _study(SHARED)
    groups = sweep_mod.task_groups(study, study.runs)
    assert sorted(len(g) for g in groups) == [3, 3]
    calls = []
    real = sweep_mod.simulate_scenario
    monkeypatch.setattr(sweep_mod, "simulate_scenario", lambda sc, name: calls.append(name) or real(sc, name))
    group = groups[0]
    rows, error = sweep_mod.run_group(group_spec(group))
    assert error is None and calls == ["ideal"] and len(rows) == 3
    for run, got in zip(group, rows, strict=True):
        alone = run_scenario(scenario_from_dict(run.data))
        assert [row["strategy"] for row in got] == list(alone.metrics)
        for row, me in zip(got, alone.metrics.values(), strict=True):
            want = flatten_metrics(me)
            assert set(row) - {"run_id", "strategy"} == set(want)
            for key, value in want.items():
                if key not in TIMING_COLUMNS:
                    assert row[key] == value or (value != value and row[key] != row[key]), key


def test_a_group_computes_its_ideal_loop_s_metrics_once_where_the_scenarios_agree(
    monkeypatch: pytest.MonkeyPatch,
):
    """The three backlash sizes judge the same valve: the shared ideal loop's metrics are
    computed once for the group (each run gets its own copy), and are those of each run
    alone (the test above)."""
    from backlash_mpc.workflow import runner

    study = _study(SHARED)
    group = sweep_mod.task_groups(study, study.runs)[0]
    summaries = []
    real = runner._summary
    monkeypatch.setattr(runner, "_summary", lambda sc, res: summaries.append(1) or real(sc, res))
    rows, error = sweep_mod.run_group(group_spec(group))
    assert error is None and len(rows) == 3
    assert len(summaries) == 1 + 2 * 3  # the ideal's once, the standard's and the MIQP's per run
    ideal = [got[0] for got in rows]
    assert [row["strategy"] for row in ideal] == ["ideal"] * 3
    assert all(row["iae_total"] == ideal[0]["iae_total"] for row in ideal)


@pytest.mark.parametrize(
    "change",
    [
        "tail_fraction",
        "reversal_deadband",
        "oscillation_threshold",
        "cycle_window",
        "cycle_valves",
        "output_weight",
    ],
)
def test_kept_metrics_of_a_given_run_only_for_an_equal_summary_key(change: str):
    """run_scenario's given_metrics: a scenario that differs from the one whose metrics were
    kept in anything the metrics read (summary_key) gets its own, those computed afresh."""
    from backlash_mpc.workflow.runner import simulate_scenario, summary_key
    from backlash_mpc.workflow.scenario import load_scenario

    sc = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=300)
    given = {"standard": simulate_scenario(sc, "standard")}
    other = {
        "tail_fraction": dataclasses.replace(sc, tail_fraction=0.5),
        "reversal_deadband": dataclasses.replace(sc, reversal_deadband=0.01),
        "oscillation_threshold": dataclasses.replace(sc, oscillation_threshold=1.0),
        "cycle_window": dataclasses.replace(sc, cycle_window=0.3),
        "cycle_valves": dataclasses.replace(sc, cycle_valves_given=("steam",)),
        "output_weight": dataclasses.replace(sc, settings=sc.settings.replace(output_weight=[1.0, 0.0])),
    }[change]
    assert summary_key(other) != summary_key(sc)
    kept: dict[Any, Any] = {}
    first = run_scenario(sc, ["standard"], given=given, given_metrics=kept).metrics["standard"]
    got = run_scenario(other, ["standard"], given=given, given_metrics=kept).metrics["standard"]
    want = run_scenario(other, ["standard"], given=given).metrics["standard"]
    assert json.dumps(got, sort_keys=True, default=str) == json.dumps(want, sort_keys=True, default=str)
    if change != "cycle_valves":  # (the same metrics on this run: the key still tells them apart)
        assert json.dumps(got, sort_keys=True, default=str) != json.dumps(first, sort_keys=True, default=str)
    before = json.dumps(first, sort_keys=True, default=str)
    for _ in range(2):  # a copy each time: the kept metrics are not changed through it
        again = run_scenario(sc, ["standard"], given=given, given_metrics=kept).metrics["standard"]
        assert json.dumps(again, sort_keys=True, default=str) == before
        again["iae"]["xD"] = -1.0


def test_a_failed_run_in_a_group_is_named_after_the_runs_before_it(monkeypatch: pytest.MonkeyPatch):
    study = _study(SHARED)
    group = sweep_mod.task_groups(study, study.runs)[0]
    real = sweep_mod.run_task

    def second_fails(spec: dict[str, Any]) -> list[dict[str, Any]]:
        if spec["run_id"] == group[1].run_id:
            raise ScenarioError("valves.backlash[1]", "a value >= 0", -1.0)
        return real(spec)

    monkeypatch.setattr(sweep_mod, "run_task", second_fails)
    rows, error = sweep_mod.run_group(group_spec(group))
    assert len(rows) == 1 and error == "valves.backlash[1]: expected a value >= 0, got -1.0"


def test_a_shared_sweep_on_the_cluster_equals_the_serial_one(cluster: Any, tmp_path: Path):
    study = _study(SHARED)
    serial = run_sweep(study, tmp_path / "serial", workers=1, progress=False)
    res = run_sweep(study, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert serial.complete and res.complete and res.ran == 6
    pd.testing.assert_frame_equal(_deterministic(res.frame), _deterministic(serial.frame))


def test_groups_in_threads_of_one_worker_keep_their_own_ideal_loops():
    """A worker with several threads runs several groups at once: a group that ends in one
    thread leaves the other thread's shared ideal loops in place (failed with a module
    global, which the ending group reset to None)."""
    import threading

    inside, ended, kept = threading.Event(), threading.Event(), []

    def long_group() -> None:
        with sweep_mod.sharing_ideal():
            mine = sweep_mod._shared_ideal.get()
            inside.set()
            ended.wait(10)
            kept.append(mine is not None and sweep_mod._shared_ideal.get() is mine)

    def short_group() -> None:
        inside.wait(10)
        with sweep_mod.sharing_ideal():
            pass
        ended.set()

    threads = [threading.Thread(target=f) for f in (long_group, short_group)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)
    assert kept == [True] and sweep_mod._shared_ideal.get() is None


def test_a_failed_run_on_dask_stops_the_sweep_named_after_the_runs_before_it_are_saved():
    """run_on_dask hands over the rows of a group's runs before its failed one, then raises
    a SweepError naming the failed run (not the group's first)."""
    distributed = pytest.importorskip("distributed")
    from backlash_mpc.workflow.cluster import run_on_dask
    from backlash_mpc.workflow.study import Run

    runs = [Run(0, i, i, (), {"x": i}, f"p0-r{i}") for i in range(3)]

    def second_fails(payload: dict[str, Any]) -> tuple[list[list[dict[str, Any]]], str | None]:
        first = payload["runs"][0]
        return [[{"y": first["data"]["x"]}]], "valves.backlash[1]: expected a value >= 0, got -1.0"

    done = []
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None
    ) as client:
        with pytest.raises(SweepError, match=r"^p0-r1: valves\.backlash\[1\]: expected"):
            run_on_dask(
                client,
                second_fails,
                [runs],
                2,
                lambda run, rows: done.append(run.run_id),
                lambda run: run.run_id,
            )
    assert done == ["p0-r0"]
