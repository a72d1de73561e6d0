"""The benchmark scripts whose tables the site shows write result files, and the site renders
those tables from the shipped files through the scripts' own renderers (issue 24: every
number on the Results pages from a shipped file, not retyped)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
from pathlib import Path
from types import ModuleType

import numpy as np

from backlash_mpc.sim import metrics as mt
from backlash_mpc.workflow.io import read_json, write_json
from backlash_mpc.workflow.runner import simulate_scenario
from backlash_mpc.workflow.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _load(path: Path, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _script(name: str) -> ModuleType:
    return _load(ROOT / "benchmarks" / f"{name}.py", f"_bench_{name}")


def _table_rows(markdown: str) -> list[list[str]]:
    """The body rows of every markdown table (header and rule lines left out)."""
    rows = []
    for line in markdown.splitlines():
        if line.startswith("|") and not line.startswith(("|---", "| strategy", "| samples/s")):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_hybrid_compare_writes_the_numbers_it_prints(tmp_path: Path, monkeypatch) -> None:
    hc = _script("hybrid_compare")
    # two of its strategies on a short run (the full script takes about half a minute)
    monkeypatch.setattr(hc, "STRATEGIES", [s for s in hc.STRATEGIES if s[1] in ("ideal", "inverse")])
    sc = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=40)
    doc = {"cases": [hc.measure("short", sc, 0.002)]}
    write_json(tmp_path / "hc.json", doc)
    assert read_json(tmp_path / "hc.json") == json.loads(json.dumps(doc))
    case = doc["cases"][0]
    assert [r["label"] for r in case["rows"]] == [label for label, _, _ in hc.STRATEGIES]
    assert len(case["variants"]) == 4
    # a cell is the run's own numbers: the inverse with d̂ = d, recomputed here
    res = simulate_scenario(sc, "inverse")
    inverse = next(r for r in case["rows"] if r["strategy"] == "inverse")
    assert np.isclose(inverse["cells"][0]["iae"], float(np.sum(mt.iae(res)[:2])))
    # the ideal and standard loops ignore d̂: no run of their own for d̂ ≠ d
    ideal = next(r for r in case["rows"] if r["strategy"] == "ideal")
    assert ideal["cells"][1] is None and ideal["cells"][2] is None
    rows = _table_rows(hc.markdown(doc))
    assert len(rows) == len(hc.STRATEGIES)
    assert rows[0][2] == "(as d̂ = d)"
    assert rows[1][1].startswith(f"{inverse['cells'][0]['iae']:.3g}")


def test_the_benchmark_pages_render_the_shipped_files() -> None:
    pages = _load(ROOT / "docs" / "_ext" / "results_pages.py", "_results_pages_bench")
    shipped = read_json(ROOT / "docs" / "bench" / "hybrid-compare.json")
    rendered = pages.PAGES["hybrid-compare.md"]()
    cells = [c for row in _table_rows(rendered) for c in row[1:]]
    expected = [
        "(as d̂ = d)" if c is None else f"{c['iae']:.3g}"
        for case in shipped["cases"]
        for r in case["rows"]
        for c in r["cells"]
    ]
    assert [c if c.startswith("(") else re.split(r"[*/ ]", c)[0] for c in cells] == expected

    live = read_json(ROOT / "docs" / "bench" / "live-rate.json")
    rendered = pages.PAGES["live-rate.md"]()
    speeds = [row[0] for row in _table_rows(rendered)]
    assert speeds == [f"{r['speed']:g}" for r in live["speeds"]]
    assert f"load average {live['load_average'][0]:.1f}" in rendered

    stiction = read_json(ROOT / "docs" / "bench" / "stiction" / "stiction.json")
    rendered = pages.PAGES["bench-stiction.md"]()
    gurobi = [row for row in _table_rows(rendered) if "gurobi" in row]
    assert [row[-3] for row in gurobi] == [
        f"{r['solvers']['gurobi']['speedup']:,.3g}×" for r in stiction["rows"]
    ]
