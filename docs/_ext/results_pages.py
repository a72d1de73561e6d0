"""The Results pages' tables, rendered from the shipped result files when the site is built.

Nothing here is retyped: the experiments' tables come from ``docs/results/claims.json`` and
each experiment's ``metrics.json``, the studies' from their ``results.parquet`` through the
package's own summary renderers, the benchmarks' from ``bench.json`` through the renderer
``backlash-mpc bench`` uses, and from the result files of ``benchmarks/hybrid_compare.py``
and ``benchmarks/live_rate.py`` through those scripts' own ``markdown``. Each table is
written into ``docs/_generated/`` and included by a page of ``docs/findings/``. The README's headline table (:func:`readme_block`) comes from
the same files; ``tests/test_docs.py`` checks that the README holds exactly that block.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parents[1]
GENERATED = DOCS / "_generated"
PLANTS = ("wood-berry", "shell")
PLANT_TITLES = {"wood-berry": "Wood–Berry", "shell": "Shell"}
EXPERIMENTS = ("e1", "e2", "e3", "cycle")
STRATEGY_ORDER = (
    "ideal",
    "standard",
    "retuned",
    "inverse",
    "miqp",
    "hybrid",
    "knocker",
    "two_move",
    "constant_reinforcement",
)


def _metrics(plant: str, exp: str) -> dict[str, Any] | None:
    path = DOCS / "results" / plant / exp / "metrics.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None


def _claims() -> dict[str, Any]:
    return json.loads((DOCS / "results" / "claims.json").read_text(encoding="utf-8"))


def claims_table() -> str:
    """The paper's claims, each plant's verdict and the evidence the rules found."""
    claims = _claims()
    lines = ["| plant | exp. | the paper's claim | verdict | evidence |", "|---|---|---|---|---|"]
    for plant in PLANTS:
        for exp, c in claims.get(plant, {}).items():
            lines.append(
                f"| {PLANT_TITLES[plant]} | {exp.upper()} | {c['claim']} | **{c['verdict']}** | {c['evidence']} |"
            )
    return "\n".join(lines) + "\n"


def experiments_table() -> str:
    """Per plant, experiment and strategy: IAE over the weighted outputs, the largest tail
    peak-to-peak of the outputs, the backlash valves' reversals, the limit-cycle verdict."""
    lines = [
        "| plant | exp. | strategy | IAE (weighted outputs) | max tail p-p (outputs) "
        "| backlash-valve reversals | limit cycle |",
        "|---|---|---|---|---|---|---|",
    ]
    for plant in PLANTS:
        for exp in EXPERIMENTS:
            doc = _metrics(plant, exp)
            if doc is None:
                continue
            for name, me in doc["strategies"].items():
                moved = me["valve_reversals"]
                rev = ", ".join(f"{n}: {moved[n]}" for n in _backlash_inputs(doc))
                lines.append(
                    f"| {plant} | {exp.upper()} | {name} | {me['iae_weighted']:.3g} | "
                    f"{max(me['tail_peak_to_peak_output'].values()):.2g} | {rev} | "
                    f"{me['limit_cycle_verdict']} |"
                )
    return "\n".join(lines) + "\n"


def _backlash_inputs(doc: dict[str, Any]) -> list[str]:
    """The inputs whose valves have backlash, from the shipped case the run was made of."""
    from backlash_mpc.workflow.scenario import load_scenario

    scenario = load_scenario(doc["scenario"])
    return [n for n, d in zip(scenario.input_names, scenario.backlash, strict=True) if d > 0]


def headline_table() -> str:
    """IAE of the weighted outputs per strategy on the cases where backlash matters (a star
    marks a limit cycle by the project's detector); every number from the shipped metrics."""
    cases = [("shell", "e1"), ("shell", "e2"), ("shell", "e3"), ("wood-berry", "cycle")]
    docs = {case: _metrics(*case) for case in cases}
    head = [f"{PLANT_TITLES[p]} {e.upper() if e != 'cycle' else 'cycle case'}" for p, e in cases]
    lines = ["| strategy | " + " | ".join(head) + " |", "|---|" + "---|" * len(cases)]
    for s in STRATEGY_ORDER:
        cells = []
        for case in cases:
            me = (docs[case] or {"strategies": {}})["strategies"].get(s)
            if me is None:
                cells.append("–")
            else:
                star = "*" if me["limit_cycle_verdict"] == "cycle" else ""
                cells.append(f"{me['iae_weighted']:.3g}{star}")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def verdict_lines() -> str:
    """One line per claim: its verdict on each plant (from claims.json)."""
    claims = _claims()
    out = []
    for exp in ("e1", "e2", "e3"):
        per = {p: claims[p][exp] for p in PLANTS if exp in claims.get(p, {})}
        if not per:
            continue
        text = next(iter(per.values()))["claim"]
        verdicts = "; ".join(f"{PLANT_TITLES[p]}: {c['verdict']}" for p, c in per.items())
        out.append(f"- {exp.upper()}, *{text}*: {verdicts}.")
    return "\n".join(out) + "\n"


README_BEGIN = "<!-- headline results: generated from docs/results by docs/_ext/results_pages.py -->"
README_END = "<!-- end of headline results -->"


def readme_block() -> str:
    """The README's headline-results block, between its two markers."""
    return "\n".join(
        [
            README_BEGIN,
            "IAE over the weighted outputs, `*` a limit cycle by the project's detector:",
            "",
            headline_table().rstrip("\n"),
            "",
            "The paper's claims, judged by fixed rules from the metrics:",
            "",
            verdict_lines().rstrip("\n"),
            README_END,
        ]
    )


def _drop_title(markdown: str) -> str:
    """The renderers' documents start with their own H1; the including page has one."""
    lines = markdown.split("\n")
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    return "\n".join(lines).lstrip("\n")


def _figures_to(markdown: str, prefix: str) -> str:
    return re.sub(r"\]\(plots/", f"]({prefix}/plots/", markdown)


def _summary(directory: str, load: Any, render: Any, name: str) -> str:
    import pandas as pd

    base = DOCS / directory
    shipped = load(name)
    df = pd.read_parquet(base / "results.parquet")
    figures = sorted((base / "plots").glob("*.png"))
    text = render(shipped, df, shipped.metric, figures)
    return _figures_to(_drop_title(text), f"../{directory}")


def study_summary(name: str, directory: str) -> str:
    """A shipped study's summary, rendered by the package from its results.parquet."""
    from backlash_mpc.workflow.study import load_study
    from backlash_mpc.workflow.sweep_report import summary_markdown

    return _summary(directory, load_study, summary_markdown, name)


def study_set_summary(name: str, directory: str) -> str:
    """A shipped study set's summary, rendered by the package from its results.parquet."""
    from backlash_mpc.workflow.studyset import load_study_set, summary_markdown

    return _summary(directory, load_study_set, summary_markdown, name)


def bench_summary(path: str) -> str:
    """A shipped benchmark run, rendered by the renderer of ``backlash-mpc bench``."""
    from backlash_mpc.bench.hybrid import hybrid_markdown
    from backlash_mpc.bench.report import markdown
    from backlash_mpc.bench.stiction import stiction_markdown

    doc = json.loads((DOCS / path).read_text(encoding="utf-8"))
    hybrid = hybrid_markdown(doc["hybrid"]) if "hybrid" in doc else ""
    stiction = stiction_markdown(doc["stiction"]) if "stiction" in doc else ""
    return _drop_title(markdown(doc) + hybrid + stiction)


def hybrid_bench_summary(path: str) -> str:
    from backlash_mpc.bench.hybrid import hybrid_markdown

    doc = json.loads((DOCS / path).read_text(encoding="utf-8"))
    return _drop_title(hybrid_markdown(doc))


def stiction_bench_summary(path: str) -> str:
    from backlash_mpc.bench.stiction import stiction_markdown

    doc = json.loads((DOCS / path).read_text(encoding="utf-8"))
    return _drop_title(stiction_markdown(doc))


def _benchmark_script(name: str) -> Any:
    """A benchmark script of ``benchmarks/`` as a module (its renderer, not its run)."""
    import importlib.util

    path = DOCS.parent / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_benchmark_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def script_summary(script: str, path: str) -> str:
    """A benchmark script's shipped result file, rendered by that script's ``markdown``."""
    doc = json.loads((DOCS / path).read_text(encoding="utf-8"))
    return _benchmark_script(script).markdown(doc)


PAGES = {
    "claims.md": claims_table,
    "experiments.md": experiments_table,
    "headline.md": headline_table,
    "cycle-map.md": lambda: study_set_summary("cycle-map", "cycle-map"),
    "robustness.md": lambda: study_summary("robustness", "study"),
    "stiction.md": lambda: study_summary("stiction", "stiction-study"),
    "stiction-true.md": lambda: study_set_summary("stiction-true", "stiction-true-study"),
    "wear.md": lambda: study_summary("wear", "wear-study"),
    "valve-state.md": lambda: study_set_summary("valve-state", "valve-state-study"),
    "bench.md": lambda: bench_summary("bench/bench.json"),
    "bench-hybrid.md": lambda: hybrid_bench_summary("bench/hybrid/hybrid.json"),
    "bench-stiction.md": lambda: stiction_bench_summary("bench/stiction/stiction.json"),
    "hybrid-compare.md": lambda: script_summary("hybrid_compare", "bench/hybrid-compare.json"),
    "live-rate.md": lambda: script_summary("live_rate", "bench/live-rate.json"),
}


def write_all(directory: Path = GENERATED) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, render in PAGES.items():
        path = directory / name
        text = render()
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def _on_builder_inited(app: Any) -> None:
    write_all()


def setup(app: Any) -> dict[str, Any]:
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
