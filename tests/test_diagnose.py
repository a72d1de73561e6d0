"""``backlash-mpc diagnose`` (workflow/diagnose*.py): reading historian records, the outputs,
and bad input refused with a message naming it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from backlash_mpc.cli import main
from backlash_mpc.sim.pi_loop import simulate_loop
from backlash_mpc.workflow.diagnose_data import Columns, read_loop


def record(path: Path, *, iso: bool = True, manual: slice | None = None, **names: str) -> Path:
    rng = np.random.default_rng(3)
    rec = simulate_loop(rng, "first order", f_static=1.5, f_dynamic=0.5, samples=300, warmup=200, noise=0.05)
    n = rec.op.shape[0]
    time = pd.date_range("2024-10-17T21:55:00", periods=n, freq="10s") if iso else np.arange(n) * 10.0
    mode = np.ones(n, dtype=int)
    if manual is not None:
        mode[manual] = 0
    cols = {"time": time, "op": rec.op, "pv": rec.pv, "sp": rec.sp, "mode": mode}
    frame = pd.DataFrame({names.get(k, k): v for k, v in cols.items()})
    if iso:
        frame[names.get("time", "time")] = frame[names.get("time", "time")].dt.strftime("%Y-%m-%dT%H:%M:%S")
    frame.to_csv(path, index=False)
    return path


def test_read_loop_drops_manual_rows_as_a_gap(tmp_path: Path) -> None:
    f = record(tmp_path / "a.csv", manual=slice(100, 130))
    loop = read_loop(f)
    assert loop.sample_time == pytest.approx(10.0)
    assert loop.rows_dropped == 30
    assert loop.segments == [(0, 100), (100, 270)]  # two segments, not glued
    numeric = read_loop(record(tmp_path / "b.csv", iso=False))
    assert numeric.sample_time == pytest.approx(10.0) and numeric.segments == [(0, 300)]
    assert read_loop(f, sample_time=5.0).sample_time == 5.0


def test_diagnose_writes_json_summary_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "data"
    folder.mkdir()
    record(folder / "loop1.csv", manual=slice(50, 60), op="OUT", pv="PV", time="ts")
    (folder / "labels.csv").write_text("file,label\nloop1.csv,stiction\n")
    out = tmp_path / "out"
    rc = main(["diagnose", str(folder), "--out", str(out), "--op", "OUT", "--pv", "PV", "--time", "ts"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "labels.csv: skipped" in text
    doc = json.loads((out / "diagnosis.json").read_text())
    (loop,) = doc["loops"]
    assert set(loop) >= {"file", "samples", "verdict", "reason", "valve", "model", "oscillation", "detectors"}
    assert loop["verdict"] in ("stiction", "no stiction", "cannot tell")
    assert loop["segments"] == 2 and loop["samples"] == 290
    for q in ("stiction_static", "stiction_dynamic", "backlash"):
        assert q in loop["valve"] and f"{q}_interval" in loop["valve"]
    assert set(loop["detectors"]) == {"hammerstein", "cross_correlation", "curve_fit", "shape"}
    assert loop["model"]["kind"] in ("first order", "second order", "integrating")
    summary = (out / "summary.md").read_text()
    assert "| loop1.csv |" in summary
    figures = list(out.glob("loop-*.png"))
    assert len(figures) == 1 and f"]({figures[0].name})" in summary


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ("time,op,pv\n0,1,2\n", ["--op", "OUT"]),  # a column that is not there
        ("time,op,pv\n0,1,2\n10,x,2\n", []),  # a non-numeric cell
        ("time,op,pv\n0,1,2\n0,1,2\n", []),  # times not increasing
        ("time,op,pv\nyesterday,1,2\n", []),  # neither a timestamp nor a number
    ],
)
def test_bad_records_are_refused_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, words: list[str]
) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(content)
    out = tmp_path / "out"
    rc = main(["diagnose", str(f), "--out", str(out), *words])
    assert rc == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "column" in err
    assert not out.exists()  # nothing written


def test_refuses_a_non_empty_output_and_a_bad_sample_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = record(tmp_path / "a.csv")
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["diagnose", str(f), "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "x"
    assert main(["diagnose", str(f), "--out", str(tmp_path / "o2"), "--sample-time", "0"]) == 2
    assert "--sample-time" in capsys.readouterr().err
    assert main(["diagnose", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o3")]) == 2


def test_columns_default_names() -> None:
    assert Columns() == Columns("op", "pv", "sp", "mode", "time")


def test_combined_verdict_weighs_each_detector_by_its_confusion_table() -> None:
    from backlash_mpc.workflow.diagnose import Evidence, combine, log_odds

    S, N, C = "stiction", "no stiction", "cannot tell"

    def v(h: str, x: str, c: str, s: str, evidence: Evidence | None = None) -> str:
        said = {"hammerstein": h, "cross_correlation": x, "curve_fit": c, "shape": s}
        return combine(said, evidence)[0]

    # the shipped tables: the joint fit is right far more often than the shape index
    assert v(S, C, C, N) == S and v(N, C, C, S) == N
    assert v(C, C, C, N) == N  # the joint fit cannot tell: the others decide
    assert v(C, C, C, C) == C  # nobody decides
    # the same verdicts weigh by the tables they are given: a detector that is always right
    # outweighs one that is right two times in three, whichever it is
    sure, fair = {S: (9, 0, 0), N: (0, 9, 0)}, {S: (6, 3, 0), N: (3, 6, 0)}
    flat = {S: (0, 0, 9), N: (0, 0, 9)}
    ev = {"hammerstein": fair, "cross_correlation": flat, "curve_fit": flat, "shape": sure}
    assert v(S, C, C, N, ev) == N and v(N, C, C, S, ev) == S
    ev = {"hammerstein": sure, "cross_correlation": flat, "curve_fit": flat, "shape": fair}
    assert v(S, C, C, N, ev) == S
    # a verdict as likely in both classes adds nothing; opposite equal evidence balances out
    assert log_odds({"cross_correlation": C}, ev) == 0.0
    ev = {"hammerstein": fair, "cross_correlation": flat, "curve_fit": flat, "shape": fair}
    assert v(S, C, C, N, ev) == C
