"""The documentation's examples must stay true."""

import re
from pathlib import Path

from backlash_mpc.workflow.scenario import loads_scenario

ROOT = Path(__file__).resolve().parents[1]


def test_full_example_in_scenario_docs_loads():
    text = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    block = re.search(r"```toml\n(.*?)```", text, re.S)
    assert block is not None
    sc = loads_scenario(block.group(1))
    assert sc.input_names == ("reflux", "steam")
    assert sc.strategies == ("ideal", "standard", "retuned", "inverse", "miqp", "hybrid")
    assert sc.move_penalty == "position" and not sc.measured_position
    assert sc.command_rate_max is not None and list(sc.command_rate_max) == [0.1, 0.1]
    assert sc.settings.solver_options.time_limit == 0.05
    assert [c.channel for c in sc.disturbances] == ["feed"]


def test_readme_quick_start_names_the_make_targets():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "make demo" in readme and "make test" in readme
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "make test" in ci


def test_readme_library_example_runs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```python\n(.*?)```", readme, re.S)
    assert block is not None
    namespace: dict = {}
    exec(compile(block.group(1), "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["run"].strategy == "miqp"


def _summary_rows(text: str) -> list[list[str]]:
    """The experiments' summary table rows without the tail peak-to-peak column (numerical
    noise at 1e-14 may print differently on another machine)."""
    lines = text.split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("| plant | exp. |"))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows.append(cells[:4] + cells[5:])
    return rows


def test_readme_experiment_table_is_what_reproduce_gives(tmp_path):
    """The README's results table is reproduced by `backlash-mpc reproduce` (the full run)."""
    from backlash_mpc.cli import main

    assert main(["reproduce", "--out", str(tmp_path / "rep")]) == 0
    fresh = (tmp_path / "rep" / "report.md").read_text(encoding="utf-8")
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    committed = (ROOT / "docs" / "results" / "report.md").read_text(encoding="utf-8")
    assert _summary_rows(readme) == _summary_rows(fresh)
    assert _summary_rows(committed) == _summary_rows(fresh)
