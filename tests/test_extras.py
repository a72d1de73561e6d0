"""Issue 20, item 7: the core install holds what the controllers, ``simulate`` and ``reproduce``
need; the rest comes with extras, and a missing extra is a one-line error with the command
that installs it."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import textwrap
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

from backlash_mpc._extras import EXTRAS
from backlash_mpc.cli import main
from backlash_mpc.errors import MissingExtraError
from plants import WOOD_BERRY_TOML

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
#: What the optional extras bring; a core run must work with none of it.
OPTIONAL = ("dask", "distributed", "pyarrow", "rich", "asyncua", "control")


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower()


def _extra(name: str, seen: frozenset[str] = frozenset()) -> set[str]:
    """The distributions an extra pulls, its own extras followed."""
    out: set[str] = set()
    for req in PYPROJECT["optional-dependencies"][name]:
        if _name(req) == "backlash-mpc":
            for inner in re.search(r"\[(.*)\]", req).group(1).split(","):  # type: ignore[union-attr]
                if inner not in seen:
                    out |= _extra(inner.strip(), seen | {name})
        else:
            out.add(_name(req))
    return out


CORE = {_name(r) for r in PYPROJECT["dependencies"]}


def test_core_and_extras_are_split_by_feature() -> None:
    assert not CORE & {"dask", "distributed", "pyarrow", "asyncua", "rich", "control"}, CORE
    assert {"dask", "distributed", "pyarrow"} <= _extra("studies")
    assert "asyncua" in _extra("live") and "control" in _extra("control")
    assert _extra("all") >= _extra("studies") | _extra("live") | _extra("control")
    assert _extra("test") >= _extra("all")  # the suite exercises every feature
    for name in PYPROJECT["optional-dependencies"]:  # nothing is both core and an extra
        assert not CORE & _extra(name), name
    for extra, modules in EXTRAS.items():  # the error's advice installs the module it names
        assert {m.lower() for m in modules} <= _extra(extra), extra


def _guarded(tree: ast.AST) -> set[int]:
    """The ids of the import nodes inside a ``try`` that catches ImportError (optional ones)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
            isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError")
            for h in node.handlers
        ):
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return out


def _third_party_imports(folder: Path) -> set[str]:
    mods: set[str] = set()
    for path in folder.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        optional = _guarded(tree)
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                mods |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods.add(node.module.split(".")[0])
    local = {p.stem for p in (ROOT / "tests").glob("*.py")} | {"backlash_mpc", "__future__"}
    return {m for m in mods - local if m not in sys.stdlib_module_names}


def test_every_imported_package_is_declared() -> None:
    """Whatever src/ imports is in the core or an extra, and the test extra pulls whatever the
    whole suite imports (the bench's commercial solvers aside: the bench skips them)."""
    dist = {m: {d.lower() for d in ds} for m, ds in packages_distributions().items()}
    declared = CORE | {d for name in PYPROJECT["optional-dependencies"] for d in _extra(name)}
    for module in sorted(_third_party_imports(ROOT / "src")):
        assert dist.get(module, {module}) & declared, module
    testing = CORE | _extra("test")
    commercial = {"gurobipy", "cplex", "cvxpy"}
    for module in sorted(_third_party_imports(ROOT / "tests") - commercial):
        assert dist.get(module, {module}) & testing, module


# --- the one-line errors ---------------------------------------------------------------------------

STUDY = """\
name = "tiny"
base = "wood-berry-cycle"
strategies = ["standard"]
[set]
"simulation.steps" = 30
[grid]
"valves.backlash[0]" = [0.01, 0.02]
"""


def _one_line_error(capsys: pytest.CaptureFixture[str], extra: str, package: str) -> None:
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("backlash-mpc:")]
    assert len(lines) == 1, lines
    assert lines[0].startswith("backlash-mpc: error: ")
    assert f"needs {package}, which is not installed" in lines[0]
    assert lines[0].endswith(f"pip install 'backlash-mpc[{extra}]'")


@pytest.mark.parametrize(
    ("missing", "workers", "package"), [("pyarrow", "1", "pyarrow"), ("distributed", "2", "distributed")]
)
def test_sweep_without_the_studies_extra(
    missing: str, workers: str, package: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY)
    monkeypatch.setitem(sys.modules, missing, None)  # as if it were not installed
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--workers", workers]) == 2
    _one_line_error(capsys, "studies", package)
    assert not out.exists()


@pytest.mark.parametrize("command", ["serve-plant", "control"])
def test_live_commands_without_the_live_extra(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    monkeypatch.setitem(sys.modules, "asyncua", None)
    argv = [command, "wood-berry-cycle", "--endpoint", "opc.tcp://127.0.0.1:4840"]
    argv += ["--allow-anonymous", "--lockstep"]
    if command == "control":
        argv += ["--strategy", "standard", "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    _one_line_error(capsys, "live", "asyncua")
    assert not (tmp_path / "out").exists()


def test_the_error_is_a_project_error_and_an_import_error() -> None:
    exc = MissingExtraError("backlash-mpc sweep", "pyarrow", "studies")
    assert isinstance(exc, ImportError) and exc.name == "pyarrow"
    assert str(exc) == (
        "backlash-mpc sweep needs pyarrow, which is not installed: pip install 'backlash-mpc[studies]'"
    )


def test_the_core_runs_without_any_extra(tmp_path: Path) -> None:
    """``simulate`` and the CLI's listing in a fresh interpreter where none of the optional
    packages can be imported (rich's bar falls back to lines)."""
    scenario = tmp_path / "small.toml"
    scenario.write_text(
        'name = "small"\n'
        + WOOD_BERRY_TOML
        + "\n[controller]\nprediction_horizon = 10\ncontrol_horizon = 1\n"
        + '[simulation]\nsteps = 20\n[strategies]\nrun = ["standard", "miqp", "hybrid"]\n'
    )
    script = textwrap.dedent(
        f"""
        import sys
        for name in {OPTIONAL!r}:
            sys.modules[name] = None
        from backlash_mpc.cli import main
        assert main(["cases"]) == 0
        code = main(["simulate", {str(scenario)!r}, "--out", {str(tmp_path / "out")!r}])
        assert not [m for m in {OPTIONAL!r} if sys.modules.get(m) is not None]
        sys.exit(code)
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "out" / "metrics.json").is_file()
