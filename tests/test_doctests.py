"""The docstring examples of the package are doctests: each module's examples run here, and
their printed output must match what the docstring shows."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import backlash_mpc

MODULES = sorted(m.name for m in pkgutil.walk_packages(backlash_mpc.__path__, "backlash_mpc."))
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _with_examples() -> list[str]:
    names = []
    for name in MODULES:
        finder = doctest.DocTestFinder(exclude_empty=True)
        if any(t.examples for t in finder.find(importlib.import_module(name))):
            names.append(name)
    return names


WITH_EXAMPLES = _with_examples()


def test_the_package_has_docstring_examples():
    # the examples below are collected from the source: an empty list would test nothing
    assert len(WITH_EXAMPLES) >= 2


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=FLAGS, verbose=False, report=True)
    assert result.attempted > 0
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed"
