"""The documentation's examples must stay true."""

import importlib.util
import re
from pathlib import Path

import pytest

from backlash_mpc.workflow.scenario import loads_scenario

ROOT = Path(__file__).resolve().parents[1]


def _results_pages():
    """docs/_ext/results_pages.py: the renderer of the Results pages and the README block."""
    path = ROOT / "docs" / "_ext" / "results_pages.py"
    spec = importlib.util.spec_from_file_location("results_pages", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def test_shipped_experiment_results_are_what_reproduce_gives(tmp_path):
    """The shipped run (docs/results), from which the Results pages and the README's headline
    table are rendered, is reproduced by `backlash-mpc reproduce` (the full run)."""
    from backlash_mpc.cli import main

    assert main(["reproduce", "--out", str(tmp_path / "rep")]) == 0
    fresh = (tmp_path / "rep" / "report.md").read_text(encoding="utf-8")
    committed = (ROOT / "docs" / "results" / "report.md").read_text(encoding="utf-8")
    rendered = _results_pages().experiments_table()
    _rows_agree(_summary_rows(committed), _summary_rows(fresh))
    _rows_agree(_summary_rows(rendered), _summary_rows(fresh))


def _reversals(cell: str) -> dict[str, int] | None:
    """A cell of valve reversal counts, ``"u2: 26"`` or ``"reflux: 3, steam: 0"``, as a dict
    (None for any other cell)."""
    parts = [p.split(": ") for p in cell.split(", ")]
    if not all(len(p) == 2 and p[1].isdigit() for p in parts):
        return None
    return {name: int(count) for name, count in parts}


def _rows_agree(shipped: list[list[str]], fresh: list[list[str]]) -> None:
    """The same rows, cell for cell, but a valve's reversal count may differ by one: a
    reversal decided by a move at the detector's dead band flips with the last bits of the
    arithmetic, which OpenBLAS's kernels (chosen by the CPU) change from one machine to
    another (Shell E2's two-move compensator: 26 on one machine, 27 on another)."""
    assert len(shipped) == len(fresh)
    for a, b in zip(shipped, fresh, strict=True):
        assert len(a) == len(b), (a, b)
        for x, y in zip(a, b, strict=True):
            ra, rb = _reversals(x), _reversals(y)
            if ra is not None and rb is not None and ra.keys() == rb.keys():
                assert all(abs(ra[k] - rb[k]) <= 1 for k in ra), (a, b)
            else:
                assert x == y, (a, b)


def test_rows_agree_allows_one_reversal_and_nothing_else():
    """The shipped summary's check: a valve's reversal count may differ by one between
    machines; two, another valve's name or any other cell is a difference."""
    _rows_agree([["shell", "u2: 26", "16.6"]], [["shell", "u2: 27", "16.6"]])
    _rows_agree([["wb", "reflux: 3, steam: 0"]], [["wb", "reflux: 2, steam: 1"]])
    for fresh in (
        [["shell", "u2: 29", "16.6"]],
        [["shell", "u3: 27", "16.6"]],
        [["shell", "u2: 27", "16.7"]],
        [["wood-berry", "u2: 27", "16.6"]],
        [],
    ):
        with pytest.raises(AssertionError):
            _rows_agree([["shell", "u2: 27", "16.6"]], fresh)


def test_readme_is_a_short_front_door():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 150
    for page in re.findall(r"\]\((docs/[^)#]+)", readme):
        assert (ROOT / page).exists(), f"README links to {page}, which does not exist"


def test_readme_headline_results_are_rendered_from_the_shipped_files():
    """Every number of the README's results block comes from docs/results: the block is
    exactly what the renderer gives from claims.json and the metrics.json files."""
    pages = _results_pages()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    start, end = readme.index(pages.README_BEGIN), readme.index(pages.README_END) + len(pages.README_END)
    assert readme[start:end] == pages.readme_block()
    # and nothing else in the README's prose is a measured number
    prose = re.sub(r"```.*?```", "", readme[:start] + readme[end:], flags=re.S)
    numbers = set(re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?:e[+-]?\d+)?(?![\w])", prose))
    assert numbers <= {"3.11", "150"} | {str(i) for i in range(1, 4)}, numbers


def test_no_reference_to_documents_outside_the_repository():
    """The package, the docs and the README cite only the project's own pages."""
    paths = [ROOT / "README.md", *(ROOT / "src").rglob("*.py"), *(ROOT / "src").rglob("*.toml")]
    paths += [p for p in (ROOT / "docs").rglob("*") if p.suffix in {".md", ".py", ".txt", ".rst"}]
    paths = [p for p in paths if "_build" not in p.parts and "auto_tutorials" not in p.parts]
    for path in paths:
        text = path.read_text(encoding="utf-8")
        for needle in ("DESIGN.md", "DESIGN §", "../shared", "shared/DESIGN", "/work/shared"):
            assert needle not in text, f"{path.relative_to(ROOT)} cites {needle!r}"


def test_api_reference_lists_every_public_name():
    """Every name of ``backlash_mpc.__all__`` has its entry in the site's API reference (the
    errors on their own page, which documents all of ``backlash_mpc.errors``)."""
    import backlash_mpc
    from backlash_mpc import errors

    api = (ROOT / "docs" / "reference" / "api.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^   ([\w.]+)$", api, re.M)) | set(re.findall(r"backlash_mpc\.(\w+)", api))
    pages = (ROOT / "docs" / "reference" / "errors.md").read_text(encoding="utf-8")
    if ".. automodule:: backlash_mpc.errors" in pages:
        listed |= {name for name in vars(errors) if not name.startswith("_")}
    missing = [name for name in backlash_mpc.__all__ if name not in listed and f"sim.{name}" not in listed]
    assert not missing, f"not in docs/reference/api.md: {missing}"
