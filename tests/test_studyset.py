"""Study sets and the shipped cycle map: loading, the quick version, errors naming the key,
running (in process), the combined summary and heat maps, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from backlash_mpc.cli import main
from backlash_mpc.workflow.scenario import ScenarioError
from backlash_mpc.workflow.study import study_names
from backlash_mpc.workflow.studyset import (
    STUDY_COLUMN,
    is_study_set,
    load_study_set,
    run_study_set,
    study_set_from_dict,
)

KEYS = (
    "controller.irv_weight[1]",
    "controller.move_weight[1]",
    "valves.backlash[1]",
    "simulation.disturbance[0].value",
)


def test_shipped_cycle_map_loads():
    assert {"cycle-map", "cycle-map-shell", "cycle-map-wood-berry"} <= set(study_names())
    assert is_study_set("cycle-map") and not is_study_set("robustness")
    sset = load_study_set("cycle-map")
    assert sset.labels == ("shell", "wood-berry") and sset.metric == "limit_cycle"
    assert sset.shared_keys == KEYS
    for _, st in sset.studies:
        assert len(st.runs) == 7 * 3 * 3 * 4
        assert st.base["simulation"]["steps"] == 3000
        assert st.strategies == ("ideal", "standard", "miqp")
    shell = dict(sset.studies)["shell"]
    run = shell.runs[0]  # u3 is pulled as hard as u2 at every point
    assert run.data["controller"]["irv_weight"][2] == run.data["controller"]["irv_weight"][1]
    assert run.data["controller"]["irv_weight"][0] == 0.0  # u1 free


def test_quick_version_is_small():
    sset = load_study_set("cycle-map", quick=True)
    assert sset.quick
    for _, st in sset.studies:
        assert len(st.runs) == 2 and st.base["simulation"]["steps"] == 1200
    assert sset.shared_keys == ("controller.irv_weight[1]",)


def _set(tmp_path: Path, text: str) -> Path:
    (tmp_path / "a.toml").write_text(
        'name = "a"\nbase = "wood-berry-e1"\nstrategies = ["standard"]\n'
        '[set]\n"simulation.steps" = 60\n[grid]\n"valves.backlash[1]" = [0.01, 0.02]\n',
        encoding="utf-8",
    )
    path = tmp_path / "set.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("text", "start"),
    [
        ('name = "s"\nstudies = {}', "studies: expected at least one study"),
        ('name = "s"\nstudies = { x = "nope" }', "studies.x: expected a study file relative to the set file"),
        ('name = "s"\nstudies = { x = 3 }', "studies.x: expected a study file or a shipped study name"),
        ('name = "s"\nstudes = { x = "a.toml" }', "studes: expected a known key (did you mean 'studies'?)"),
        (
            'name = "s"\nstudies = { x = "set.toml" }',
            "studies.x: expected a study (a set may not contain a set)",
        ),
        (
            'name = "s"\nstudies = { x = "a.toml" }\n[quick]\ngrid = { "valves.backlash[0]" = [0.01] }',
            'quick.grid."valves.backlash[0]": expected a grid key of one of the studies',
        ),
        (
            'name = "s"\nstudies = { x = "a.toml" }\n[quick]\nset = { "simulation.steps" = 0 }',
            'studies.x (a.toml): set."simulation.steps": expected a whole number >= 1',
        ),
    ],
)
def test_bad_study_set_names_the_key(tmp_path: Path, text: str, start: str):
    path = _set(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        load_study_set(path, quick="[quick]" in text)
    assert str(err.value).startswith(start), str(err.value)


def test_quick_without_a_quick_table_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    path = _set(tmp_path, 'name = "s"\nstudies = { x = "a.toml" }')
    with pytest.raises(ScenarioError, match=r"^quick: expected a \[quick\] table"):
        load_study_set(path, quick=True)
    args = ["sweep", str(tmp_path / "a.toml"), "--quick", "--out", str(tmp_path / "o"), "--workers", "1"]
    assert main(args) == 2
    assert "error: --quick: only a study set with a [quick] table" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_study_column_may_not_be_a_label(tmp_path: Path):
    with pytest.raises(ScenarioError, match="^studies.study"):
        study_set_from_dict({"name": "s", "studies": {"study": "a.toml"}}, base_dir=_set(tmp_path, "").parent)


@pytest.fixture(scope="module")
def quick_map(tmp_path_factory):
    out = tmp_path_factory.mktemp("map") / "out"
    return out, run_study_set("cycle-map", out, workers=1, progress=False, quick=True)


def test_quick_cycle_map_runs_and_writes_the_combined_files(quick_map):
    out, res = quick_map
    assert res.complete and res.ran == 4
    df = res.frame
    assert list(df.columns[:2]) == [STUDY_COLUMN, "controller.irv_weight[1]"]
    assert sorted(set(df[STUDY_COLUMN])) == ["shell", "wood-berry"]
    assert len(df) == 2 * 2 * 3  # studies x points x strategies
    for label in ("shell", "wood-berry"):
        assert (out / label / "results.parquet").is_file()
    assert json.loads((out / "study-set.json").read_text(encoding="utf-8"))["quick"] is True
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "## By `controller.irv_weight[1]`" in summary and "(quick version)" in summary
    png = out / "plots" / "limit_cycle-by-study-x-controller.irv_weight-1.png"
    assert png.read_bytes().startswith(b"\x89PNG") and res.figures == [png]


def test_quick_cycle_map_finds_the_band(quick_map):
    """The map's finding at its quick points: on Shell the standard MPC cycles with a weak IRV
    pull (0.3) and not with a strong one (10); Wood-Berry's standard MPC and every ideal loop
    never cycle."""
    _, res = quick_map
    df = res.frame
    cyc = {
        (r[STUDY_COLUMN], r["strategy"], r["controller.irv_weight[1]"]): bool(r["limit_cycle"])
        for _, r in df.iterrows()
    }
    assert cyc[("shell", "standard", 0.3)] and not cyc[("shell", "standard", 10.0)]
    assert not any(
        v for (study, s, _), v in cyc.items() if s == "ideal" or (study, s) == ("wood-berry", "standard")
    )
    summary = res.summary
    row = next(line for line in summary.splitlines() if line.startswith("| 0.3 |"))
    assert (
        row.split("|")[2].strip() == "0 %" and row.split("|")[3].strip() == "100 %"
    )  # shell ideal, standard


def test_resume_runs_nothing_more(quick_map):
    out, _ = quick_map
    again = run_study_set("cycle-map", out, workers=1, progress=False, quick=True, resume=True)
    assert again.complete and again.ran == 0
    with pytest.raises(Exception, match="not empty|holds a sweep"):
        run_study_set("cycle-map", out, workers=1, progress=False, quick=True)


def test_cli_runs_the_quick_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    out = tmp_path / "map"
    assert main(["sweep", "cycle-map", "--quick", "--out", str(out), "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    assert "# Study set: cycle-map (quick version)" in printed and "| shell |" in printed


def test_a_set_s_studies_share_one_local_cluster(quick_map, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """With workers > 1 the set starts one local cluster for all its studies (each study's
    sweep would start and warm up its own), and gives the results of the serial run."""
    distributed = pytest.importorskip("distributed")
    started = []
    real = distributed.LocalCluster

    def counting(*args, **kwargs):
        started.append(kwargs.get("n_workers"))
        return real(*args, **kwargs)

    monkeypatch.setattr(distributed, "LocalCluster", counting)
    res = run_study_set("cycle-map", tmp_path / "out", workers=2, progress=False, quick=True)
    assert started == [2]
    assert res.complete and res.ran == 4
    for label, part in res.parts.items():  # (drawn in a process of their own, beside the cluster)
        assert (tmp_path / "out" / label / "summary.md").read_text(encoding="utf-8") == part.summary
        assert part.figures and all(p.read_bytes().startswith(b"\x89PNG") for p in part.figures)
    _, serial = quick_map
    keys = [STUDY_COLUMN, "run_id", "strategy"]
    a = res.frame.sort_values(keys).reset_index(drop=True)
    b = serial.frame.sort_values(keys).reset_index(drop=True)
    assert a["limit_cycle"].tolist() == b["limit_cycle"].tolist()
    assert a["iae_total"].tolist() == b["iae_total"].tolist()


def _two_studies(tmp_path: Path) -> Path:
    for label, base in (("cycle", "wood-berry-cycle"), ("e1", "wood-berry-e1")):
        (tmp_path / f"{label}.toml").write_text(
            f'name = "{label}"\nbase = "{base}"\nstrategies = ["standard"]\n[set]\n"simulation.steps" = 30\n'
            '[grid]\n"valves.backlash[0]" = [0.0125, 0.025]\n',
            encoding="utf-8",
        )
    path = tmp_path / "two.toml"
    path.write_text('name = "two"\n[studies]\ncycle = "cycle.toml"\ne1 = "e1.toml"\n', encoding="utf-8")
    return path


def test_a_study_s_results_are_written_while_the_next_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Each study's results and plots are drawn in a thread while the next study runs: both
    studies' files are complete when the set returns, an error writing one is raised, and a
    set whose later study fails keeps the earlier study's files whole (no combined files)."""
    import threading

    import backlash_mpc.workflow.sweep as sweep_mod

    path = _two_studies(tmp_path)
    real_plot, real_task = sweep_mod.plot_metric, sweep_mod.run_task
    where = []

    def plot(*args, **kwargs):
        where.append(threading.current_thread() is threading.main_thread())
        return real_plot(*args, **kwargs)

    monkeypatch.setattr(sweep_mod, "plot_metric", plot)
    res = run_study_set(path, tmp_path / "ok", workers=1, progress=False)
    assert res.complete and where == [False, False]
    for label in ("cycle", "e1"):
        part = res.parts[label]
        assert part.summary.startswith("# Sweep: ") and [p.name for p in part.figures] == [
            "iae_total-vs-valves.backlash-0.png"
        ]
        assert (tmp_path / "ok" / label / "summary.md").read_text(encoding="utf-8") == part.summary

    def broken(*args, **kwargs):
        raise OSError("no space left on device")

    monkeypatch.setattr(sweep_mod, "plot_metric", broken)
    with pytest.raises(OSError, match="no space left"):
        run_study_set(path, tmp_path / "full", workers=1, progress=False)
    assert not (tmp_path / "full" / "results.parquet").exists()

    def failing(spec):
        if "e1" in json.dumps(spec["data"]):
            raise ScenarioError("valves.backlash[0]", "a value >= 0", -1.0)
        return real_task(spec)

    monkeypatch.setattr(sweep_mod, "plot_metric", real_plot)
    monkeypatch.setattr(sweep_mod, "run_task", failing)
    with pytest.raises(Exception, match="valves.backlash"):
        run_study_set(path, tmp_path / "half", workers=1, progress=False)
    first = tmp_path / "half" / "cycle"
    assert (first / "results.parquet").is_file() and (first / "summary.md").is_file()
    assert (first / "plots" / "iae_total-vs-valves.backlash-0.png").read_bytes().startswith(b"\x89PNG")
    assert not (tmp_path / "half" / "results.parquet").exists()
