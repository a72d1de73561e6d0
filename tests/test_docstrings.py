"""The public API's docstrings follow numpydoc: checked over the modules whose docstrings are
complete (``COMPLETE``; a module joins the list when its docstrings are done).

For every public function, class and method defined in such a module (names without a
leading underscore; methods of public classes, properties and inherited members aside):

- a docstring;
- a ``Parameters`` section naming every parameter of the signature (``self``/``cls`` aside),
  and no parameter the signature does not have;
- a ``Returns`` (or ``Yields``) section unless the function returns ``None``;
- a ``Raises`` section when its body raises;
- an ``Examples`` section with at least one ``>>>`` line for every function and class at
  module level (the examples run as doctests in ``tests/test_doctests.py``).

A class documents its constructor's parameters in its own docstring; dataclasses document
their fields as parameters.
"""

from __future__ import annotations

import ast
import enum
import importlib
import inspect
import re
import textwrap
from collections.abc import Callable
from typing import Any

import pytest

COMPLETE = [
    "backlash_mpc.cli",
    "backlash_mpc.control.base",
    "backlash_mpc.control.compensators",
    "backlash_mpc.control.compiled",
    "backlash_mpc.control.condense",
    "backlash_mpc.control.estimators",
    "backlash_mpc.control.hybrid",
    "backlash_mpc.control.hybrid_plan",
    "backlash_mpc.control.miqp",
    "backlash_mpc.control.mpc",
    "backlash_mpc.control.problem",
    "backlash_mpc.control.reference",
    "backlash_mpc.control.settings",
    "backlash_mpc.control.solvers",
    "backlash_mpc.control.stiction_compensators",
    "backlash_mpc.control.tuning",
    "backlash_mpc.bench.backends",
    "backlash_mpc.bench.command",
    "backlash_mpc.bench.hybrid",
    "backlash_mpc.bench.instances",
    "backlash_mpc.bench.measure",
    "backlash_mpc.bench.report",
    "backlash_mpc.bench.sections",
    "backlash_mpc.bench.valve_state",
    "backlash_mpc.control.valve_models.base",
    "backlash_mpc.control.valve_models.deadband",
    "backlash_mpc.control.valve_models.noise_hold",
    "backlash_mpc.control.valve_models.play",
    "backlash_mpc.control.valve_models.stiction",
    "backlash_mpc.control.valve_state",
    "backlash_mpc.errors",
    "backlash_mpc.fast.daqp_c",
    "backlash_mpc.fast.layout",
    "backlash_mpc.fast.loader",
    "backlash_mpc.plant.elements",
    "backlash_mpc.plant.interop",
    "backlash_mpc.plant.models",
    "backlash_mpc.plant.plant",
    "backlash_mpc.plant.signals",
    "backlash_mpc.plant.transfer",
    "backlash_mpc.plant.valves",
    "backlash_mpc.sim.cycles",
    "backlash_mpc.sim.hammerstein",
    "backlash_mpc.sim.identification",
    "backlash_mpc.sim.loop_metrics",
    "backlash_mpc.sim.metrics",
    "backlash_mpc.sim.pi_loop",
    "backlash_mpc.sim.plotting",
    "backlash_mpc.sim.results",
    "backlash_mpc.sim.simulation",
    "backlash_mpc.sim.stiction_detectors",
    "backlash_mpc.sim.valve_metrics",
    "backlash_mpc.sim.valve_profile",
    "backlash_mpc.workflow.cluster",
    "backlash_mpc.workflow.compensator_strategies",
    "backlash_mpc.workflow.diagnose",
    "backlash_mpc.workflow.diagnose_command",
    "backlash_mpc.workflow.diagnose_data",
    "backlash_mpc.workflow.experiments",
    "backlash_mpc.workflow.fieldpath",
    "backlash_mpc.workflow.files",
    "backlash_mpc.workflow.identify",
    "backlash_mpc.workflow.identify_command",
    "backlash_mpc.workflow.identify_refine",
    "backlash_mpc.workflow.identify_accuracy",
    "backlash_mpc.workflow.io",
    "backlash_mpc.workflow.live.client",
    "backlash_mpc.workflow.live.command",
    "backlash_mpc.workflow.live.gate",
    "backlash_mpc.workflow.live.link",
    "backlash_mpc.workflow.live.nodes",
    "backlash_mpc.workflow.live.recorder",
    "backlash_mpc.workflow.live.security",
    "backlash_mpc.workflow.live.server",
    "backlash_mpc.workflow.output",
    "backlash_mpc.workflow.progress",
    "backlash_mpc.workflow.run_output",
    "backlash_mpc.workflow.runner",
    "backlash_mpc.workflow.scenario",
    "backlash_mpc.workflow.scenario_checks",
    "backlash_mpc.workflow.scenario_plant",
    "backlash_mpc.workflow.scenario_schema",
    "backlash_mpc.workflow.strategies",
    "backlash_mpc.workflow.study",
    "backlash_mpc.workflow.studyset",
    "backlash_mpc.workflow.sweep",
    "backlash_mpc.workflow.sweep_command",
    "backlash_mpc.workflow.sweep_report",
]

SECTION = re.compile(r"^(\w[\w ]*)\n-{3,}\s*$", re.M)


def sections(doc: str) -> dict[str, str]:
    """The numpydoc sections of a docstring, by title (the summary under ``""``)."""
    doc = inspect.cleandoc(doc)
    found: dict[str, str] = {}
    matches = list(SECTION.finditer(doc))
    found[""] = doc[: matches[0].start()] if matches else doc
    for i, m in enumerate(matches):
        end = matches[i + 1].start() if i + 1 < len(matches) else len(doc)
        found[m.group(1).strip()] = doc[m.end() : end]
    return found


def documented_parameters(text: str) -> set[str]:
    """The names a Parameters section documents (``a, b : type`` documents both)."""
    names: set[str] = set()
    for line in text.splitlines():
        if line and not line[0].isspace():
            head = line.split(" : ")[0].strip()
            for name in head.split(","):
                names.add(name.strip().lstrip("*"))
    return names


def signature_parameters(obj: Callable[..., Any]) -> list[str]:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return []
    return [p for p in sig.parameters if p not in ("self", "cls")]


def _body_nodes(obj: Any) -> list[ast.AST]:
    """The nodes of a function's own body (nested functions and classes left out)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(obj)))
    except (OSError, TypeError, SyntaxError):
        return []
    func = tree.body[0]
    nodes: list[ast.AST] = []
    stack = list(getattr(func, "body", []))
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
            continue
        nodes.append(node)
        stack.extend(ast.iter_child_nodes(node))
    return nodes


def _raises(obj: Any) -> bool:
    return any(isinstance(n, ast.Raise) and n.exc is not None for n in _body_nodes(obj))


def _returns_none(obj: Callable[..., Any]) -> bool:
    try:
        annotation = inspect.signature(obj).return_annotation
    except (TypeError, ValueError):
        return False
    if annotation not in (None, "None", inspect.Signature.empty):
        return False
    returns = [n for n in _body_nodes(obj) if isinstance(n, ast.Return)]
    return all(
        n.value is None or (isinstance(n.value, ast.Constant) and n.value.value is None) for n in returns
    )


def problems_of(name: str, obj: Any, *, needs_example: bool, owner: type | None = None) -> list[str]:
    doc = inspect.getdoc(obj)
    if not doc:
        return [f"{name}: no docstring"]
    found = sections(doc)
    out = []
    if inspect.isclass(obj):
        params = signature_parameters(obj)
        if issubclass(obj, BaseException):
            params = [p for p in params if p not in ("args", "kwargs")]
        if issubclass(obj, enum.Enum):  # its members are its values: no constructor to document
            params = []
    else:
        params = signature_parameters(obj)
    documented = documented_parameters(found.get("Parameters", ""))
    missing = [p for p in params if p not in documented]
    if missing:
        out.append(f"{name}: parameters not documented: {', '.join(missing)}")
    extra = sorted(documented - set(params)) if params or documented else []
    if extra and not inspect.isclass(obj):
        out.append(f"{name}: documents parameters it does not have: {', '.join(extra)}")
    if not inspect.isclass(obj) and not _returns_none(obj):
        if "Returns" not in found and "Yields" not in found:
            out.append(f"{name}: no Returns section")
    if not inspect.isclass(obj) and _raises(obj) and "Raises" not in found:
        out.append(f"{name}: raises, but has no Raises section")
    if needs_example and ">>>" not in found.get("Examples", ""):
        out.append(f"{name}: no Examples section with a >>> line")
    return out


def public_objects(module_name: str) -> list[tuple[str, Any, bool]]:
    """(qualified name, object, needs an example) for the module's public API."""
    module = importlib.import_module(module_name)
    out: list[tuple[str, Any, bool]] = []
    for attr, obj in vars(module).items():
        if attr.startswith("_") or getattr(obj, "__module__", None) != module_name:
            continue
        if inspect.isfunction(obj):
            out.append((f"{module_name}.{attr}", obj, True))
        elif inspect.isclass(obj):
            out.append((f"{module_name}.{attr}", obj, True))
            for meth_name, meth in vars(obj).items():
                if meth_name.startswith("_") or isinstance(meth, property):
                    continue
                func = meth.__func__ if isinstance(meth, (classmethod, staticmethod)) else meth
                if inspect.isfunction(func):
                    out.append((f"{module_name}.{attr}.{meth_name}", func, False))
    return out


def test_the_checked_modules_have_public_objects():
    assert all(public_objects(m) for m in COMPLETE)


@pytest.mark.parametrize("module_name", COMPLETE)
def test_numpydoc_docstrings(module_name):
    problems = []
    for name, obj, needs_example in public_objects(module_name):
        problems += problems_of(name, obj, needs_example=needs_example)
    assert not problems, "\n".join(problems)


def test_the_checker_finds_what_is_missing():
    def bare(x, y):
        if x:
            raise ValueError("x")
        return y

    def good(x):
        """Do it.

        Parameters
        ----------
        x : int
            What.

        Returns
        -------
        int
            The same.

        Raises
        ------
        ValueError
            Never.

        Examples
        --------
        >>> good(1)
        1
        """
        if x is None:
            raise ValueError("x")
        return x

    assert problems_of("bare", bare, needs_example=True) == ["bare: no docstring"]
    bare.__doc__ = "Only a summary."
    found = problems_of("bare", bare, needs_example=True)
    assert any("parameters not documented: x, y" in p for p in found), found
    assert any("no Returns" in p for p in found)
    assert any("no Raises" in p for p in found)
    assert any("no Examples" in p for p in found)
    assert problems_of("good", good, needs_example=True) == []
