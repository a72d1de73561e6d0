"""The ``backlash-mpc`` command line: simulate, reproduce, cases; exit codes and atomic output."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

import backlash_mpc.workflow.run_output as run_output
import backlash_mpc.workflow.runner as runner
from backlash_mpc.cli import main
from backlash_mpc.errors import BacklashMPCError
from backlash_mpc.workflow.experiments import EXPERIMENTS, PLANTS, VERDICT_WORDS
from backlash_mpc.workflow.output import MARKER
from backlash_mpc.workflow.scenario import KNOWN_STRATEGIES, case_names
from plants import WOOD_BERRY_TOML

# A small Wood–Berry run with noise and every strategy (the retuned one through a short grid search).
SMALL = (
    """\
name = "small"
description = "A short run for the CLI tests: backlash on the steam valve."

"""
    + WOOD_BERRY_TOML
    + """

[controller]
prediction_horizon = 10
control_horizon = 1
move_weight = [0.5, 0.5]
move_max = [0.1, 0.1]

[simulation]
steps = STEPS
noise_std = [0.002, 0.001]
seed = 7

[[simulation.disturbance]]
channel = "feed"
time = 2
value = 0.05

[[simulation.setpoint_change]]
output = "xD"
time = 5
value = 0.1

[strategies]
run = ["ideal", "standard", "retuned", "inverse", "miqp", "hybrid"]
retune_grid = [1.0, 10.0]
"""
)

STRATEGY_KEYS = {
    "iae",
    "ise",
    "tail_peak_to_peak_output",
    "tail_peak_to_peak_valve",
    "valve_reversals",
    "valve_travel",
    "oscillating",
    "settling_time",
    "max_command_violation",
    "solve_time_median_s",
    "solve_time_p95_s",
    "solve_time_max_s",
    "nodes_median",
    "fallbacks",
    "move_weight",
}
TIMING_KEYS = {"solve_time_median_s", "solve_time_p95_s", "solve_time_max_s"}
PNG = b"\x89PNG\r\n\x1a\n"


def _scenario(tmp_path: Path, steps: int = 25, text: str = SMALL, name: str = "small.toml") -> Path:
    path = tmp_path / name
    path.write_text(text.replace("STEPS", str(steps)), encoding="utf-8")
    return path


def _snapshot(directory: Path) -> dict[str, bytes]:
    files = sorted(p for p in directory.rglob("*") if p.is_file())
    return {str(p.relative_to(directory)): p.read_bytes() for p in files}


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name)


def _check_run_directory(
    out: Path,
    strategies: tuple[str, ...],
    inputs: list[str],
    outputs: list[str],
    steps: int,
    figure: str = "trajectories.png",
) -> dict[str, Any]:
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert {"scenario", "inputs", "outputs", "strategies"} <= set(doc)
    assert doc["inputs"] == inputs and doc["outputs"] == outputs
    assert list(doc["strategies"]) == list(strategies)
    for name, me in doc["strategies"].items():
        assert STRATEGY_KEYS <= set(me), (name, STRATEGY_KEYS - set(me))
        for key in ("iae", "ise", "tail_peak_to_peak_output", "settling_time"):
            assert list(me[key]) == outputs
        for key in ("tail_peak_to_peak_valve", "valve_reversals", "valve_travel", "move_weight"):
            assert list(me[key]) == inputs
        assert isinstance(me["oscillating"], bool)
        assert isinstance(me["fallbacks"], int)
    with (out / "trajectories.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    header = list(rows[0])
    assert header == (
        ["strategy", "k", "time"]
        + [f"y.{o}" for o in outputs]
        + [f"ym.{o}" for o in outputs]
        + [f"r.{o}" for o in outputs]
        + [f"{s}.{i}" for s in ("u", "c", "v") for i in inputs]
    )
    assert len(rows) == len(strategies) * steps
    for n, name in enumerate(strategies):
        block = rows[n * steps : (n + 1) * steps]
        assert {r["strategy"] for r in block} == {name}
        assert [int(r["k"]) for r in block] == list(range(steps))
    assert (out / figure).read_bytes().startswith(PNG)
    report = (out / "report.md").read_text(encoding="utf-8")
    assert report.startswith(f"# {doc['scenario']}")
    assert f"]({figure})" in report
    return doc


# --- simulate -----------------------------------------------------------------------------------


def test_simulate_writes_every_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _scenario(tmp_path)
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        MARKER,
        "metrics.json",
        "report.md",
        "trajectories-paper.png",  # the scenario has a backlash valve
        "trajectories.csv",
        "trajectories.png",
    ]
    doc = _check_run_directory(out, KNOWN_STRATEGIES, ["reflux", "steam"], ["xD", "xB"], 25)
    assert doc["scenario"] == "small"
    assert doc["strategies"]["retuned"]["retune_search"]  # the grid search was recorded
    printed = capsys.readouterr().out
    assert "| strategy |" in printed and "wrote" in printed
    assert _leftovers(tmp_path) == []


def test_simulate_a_shipped_case_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a shipped case, shortened so that the test stays fast
    import dataclasses

    from backlash_mpc.workflow import scenario as scenario_module

    real = scenario_module.load_scenario

    def short(path: Any) -> Any:
        return dataclasses.replace(real(path), steps=30)

    monkeypatch.setattr(scenario_module, "load_scenario", short)
    out = tmp_path / "wb"
    assert main(["simulate", "wood-berry-e1", "--out", str(out)]) == 0
    _check_run_directory(out, ("ideal", "standard"), ["reflux", "steam"], ["xD", "xB"], 30)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (("backlash = [0.0, 0.025]", "backlash = [0.0, 0.5]"), "valves.backlash[1]"),
        (("sample_time = 1.0", 'sample_time = "one"'), "plant.sample_time"),
        (("gain = [[3.8], [4.9]]", "gain = [[3.8, 1.0], [4.9, 1.0]]"), "plant.disturbances.gain"),
        (("[valves]", "[valve]"), "valve"),
        (("steps = STEPS", "steps = = 3"), "small.toml"),
        (('channel = "feed"', 'channel = "snow"'), "simulation.disturbance[0].channel"),
    ],
)
def test_bad_scenario_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: tuple[str, str], field: str
) -> None:
    scenario = _scenario(tmp_path, text=SMALL.replace(*edit))
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert err.startswith(f"backlash-mpc: error: {field}") or f"{field}: expected" in err, err
    assert "Traceback" not in err and "Traceback" not in captured.out
    assert not out.exists()
    assert _leftovers(tmp_path) == []


def test_missing_scenario_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.toml"
    assert main(["simulate", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"backlash-mpc: error: {missing}: expected an existing file")
    assert err.count("\n") == 1


def test_non_empty_out_is_refused_unless_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _scenario(tmp_path, steps=15)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine", encoding="utf-8")
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    # --force does not replace a directory backlash-mpc did not write
    assert main(["simulate", str(scenario), "--out", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    assert f"only a directory backlash-mpc wrote (one holding {MARKER})" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    # one it wrote it replaces whole (the stale file goes), and leaves nothing behind
    (out / MARKER).write_text("", encoding="utf-8")
    assert main(["simulate", str(scenario), "--out", str(out), "--force"]) == 0
    assert not (out / "keep.txt").exists()
    assert (out / "metrics.json").exists()
    assert _leftovers(tmp_path) == []
    # an empty directory is fine without --force
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["simulate", str(scenario), "--out", str(empty)]) == 0
    assert (empty / "report.md").exists()


def test_out_that_is_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _scenario(tmp_path, steps=15)
    target = tmp_path / "file"
    target.write_text("x", encoding="utf-8")
    assert main(["simulate", str(scenario), "--out", str(target), "--force"]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert target.read_text(encoding="utf-8") == "x"


@pytest.mark.parametrize(
    "error",
    [OSError("disk full"), BacklashMPCError("broken midway"), KeyboardInterrupt()],
    ids=["oserror", "library-error", "interrupt"],
)
def test_failed_run_leaves_previous_output_intact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], error: BaseException
) -> None:
    scenario = _scenario(tmp_path, steps=15)
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    before = _snapshot(out)
    assert set(before) == {
        MARKER,
        "metrics.json",
        "trajectories.csv",
        "trajectories.png",
        "trajectories-paper.png",
        "report.md",
    }
    real_write_run = run_output.write_run
    calls: list[Path] = []

    def write_half_then_fail(run: Any, directory: Path, **kwargs: Any) -> Any:
        calls.append(directory)
        runner.write_json(directory / "metrics.json", {"partial": True})
        (directory / "trajectories.csv").write_text("strategy,k\n", encoding="utf-8")
        assert real_write_run is not None
        raise error

    monkeypatch.setattr(run_output, "write_run", write_half_then_fail)
    changed = _scenario(tmp_path, steps=16, name="changed.toml")
    argv = ["simulate", str(changed), "--out", str(out), "--force"]
    if isinstance(error, OSError):  # one line naming --out and the cause
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.endswith(f"--out {out}: writing the results failed (disk full); nothing was written\n")
    elif isinstance(error, KeyboardInterrupt):
        assert main(argv) == 130
        assert "nothing was written" in capsys.readouterr().err
    else:
        assert main(argv) == 2
        err = capsys.readouterr().err  # progress lines (not a terminal), then the one error line
        assert err.endswith("\nbacklash-mpc: error: broken midway\n") and err.count("error") == 1
    assert len(calls) == 1 and calls[0] != out  # written into a temporary directory, not into --out
    assert not calls[0].exists()
    assert _snapshot(out) == before
    assert _leftovers(tmp_path) == []


def test_simulate_is_deterministic(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, steps=30)
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    a, b = (_snapshot(o) for o in outs)
    assert a["trajectories.csv"] == b["trajectories.csv"]
    # metrics.json is identical byte for byte except for the measured solver wall-clock times
    docs = [json.loads(s["metrics.json"]) for s in (a, b)]
    for doc in docs:
        for me in doc["strategies"].values():
            for key in TIMING_KEYS:
                me.pop(key)
    assert json.dumps(docs[0], sort_keys=True) == json.dumps(docs[1], sort_keys=True)
    # the noise is really there: another seed gives other trajectories
    other = _scenario(tmp_path, steps=30, text=SMALL.replace("seed = 7", "seed = 8"), name="other.toml")
    assert main(["simulate", str(other), "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "trajectories.csv").read_bytes() != a["trajectories.csv"]


# --- reproduce ----------------------------------------------------------------------------------


def test_reproduce_quick_writes_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "reproduce"
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    report = (out / "report.md").read_text(encoding="utf-8")
    claims = json.loads((out / "claims.json").read_text(encoding="utf-8"))
    assert set(claims) == set(PLANTS)
    printed = capsys.readouterr().out
    for plant in PLANTS:
        # E1-E3 for every plant, plus any extra experiment shipped as a case for that plant
        expected = [exp for exp in EXPERIMENTS if f"{plant}-{exp}" in case_names()]
        assert {"e1", "e2", "e3"} <= set(expected)
        assert list(claims[plant]) == expected
        assert f"`{plant}`" in report
        for exp in expected:
            c = claims[plant][exp]
            assert isinstance(c["held"], bool) and c["claim"] and c["evidence"]
            assert c["steps"] >= 80
            sub = out / plant / exp
            figure = f"{plant}-{exp}.png"
            doc = json.loads((sub / "metrics.json").read_text(encoding="utf-8"))
            assert doc["scenario"] == f"{plant}-{exp}"
            _check_run_directory(
                sub, tuple(doc["strategies"]), doc["inputs"], doc["outputs"], c["steps"], figure=figure
            )
            assert f"]({plant}/{exp}/{figure})" in report
            paper = f"{plant}-{exp}-paper.png"  # every experiment has a backlash valve
            assert (sub / paper).read_bytes().startswith(PNG)
            assert f"]({plant}/{exp}/{paper})" in report
            assert f"{exp.upper()}" in printed
            assert c["verdict"] in VERDICT_WORDS and c["held"] == (c["verdict"] == "held")
    # the verdict words, not held=no; a summary, then one section per plant
    assert "held=" not in printed
    rows = [line for line in printed.splitlines() if line.split(" ")[0] in PLANTS]
    assert rows and all(any(f"  {w}  " in r for w in VERDICT_WORDS) for r in rows)
    sections = [line for line in report.splitlines() if line.startswith("## ")]
    assert sections == ["## Summary"] + [f"## {name} (`{plant}`)" for plant, name in PLANTS.items()]
    assert _leftovers(tmp_path) == []


def test_reproduce_refuses_non_empty_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import backlash_mpc.workflow.experiments as experiments

    monkeypatch.setattr(experiments, "run_experiments", lambda *a, **k: {})  # no need to run anything
    out = tmp_path / "out"
    out.mkdir()
    (out / "x").write_text("x", encoding="utf-8")
    assert main(["reproduce", "--quick", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert _snapshot(out) == {"x": b"x"}


# --- cases and help -----------------------------------------------------------------------------


def test_cases_lists_every_shipped_case(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cases"]) == 0
    printed = capsys.readouterr().out
    for name in case_names():
        assert name in printed
    for exp in EXPERIMENTS:
        assert exp.upper() in printed
    assert "  cycle-map            a study set of 504 runs (shell: cycle-map-shell" in printed
    assert "  robustness           600 runs;" in printed


@pytest.mark.parametrize(
    "argv", [["--help"], ["simulate", "--help"], ["reproduce", "--help"], ["cases", "--help"]]
)
def test_help_exits_0(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    assert "usage: backlash-mpc" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv", [[], ["simulate"], ["frobnicate"], ["reproduce", "--case", "nope", "--out", "x"]]
)
def test_usage_errors_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert "usage:" in capsys.readouterr().err


def test_absurd_dead_time_is_a_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _scenario(
        tmp_path, text=SMALL.replace("delay = [[1.0, 3.0], [7.0, 3.0]]", "delay = [[1e300, 3.0], [7.0, 3.0]]")
    )
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out")]) == 2
    assert "plant.delay" in capsys.readouterr().err


def test_the_command_runs_main_then_sets_its_objects_aside_from_the_collector(tmp_path: Path) -> None:
    """``backlash-mpc`` is ``cli.run``: ``main``'s exit status, then ``gc.freeze`` (in a
    process of its own: this one's collector is left alone)."""
    import subprocess
    import sys
    from importlib.metadata import entry_points

    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "backlash-mpc"]
    assert script.value == "backlash_mpc.cli:run"
    code = (
        "import gc, sys; from backlash_mpc.cli import run; sys.argv = ['backlash-mpc'] + sys.argv[1:]; "
        "status = run(); print(status, gc.get_freeze_count() > 0)"
    )
    for args, status in ((["cases"], 0), (["simulate", "no-such-case", "--out", str(tmp_path / "o")], 2)):
        out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=True)
        assert out.stdout.strip().splitlines()[-1] == f"{status} True", out.stderr
