"""Fallback intersphinx inventories for a build without network access.

Intersphinx fetches each project's ``objects.inv`` from its site. CI and the developers'
machines build the site offline, where every fetch fails and ``-W`` would turn that into an
error. So each mapping gets a second location: a small inventory written here, at build
time, of the names of other projects that our pages and docstrings refer to, with their
addresses on those projects' sites. Online, the full inventory is used; offline, this one.
"""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

# project key → {name: (role, path relative to the project's base address)}
NAMES: dict[str, dict[str, tuple[str, str]]] = {
    "python": {
        "ValueError": ("py:exception", "library/exceptions.html#ValueError"),
        "TypeError": ("py:exception", "library/exceptions.html#TypeError"),
        "RuntimeError": ("py:exception", "library/exceptions.html#RuntimeError"),
        "Exception": ("py:exception", "library/exceptions.html#Exception"),
        "float": ("py:class", "library/functions.html#float"),
        "int": ("py:class", "library/functions.html#int"),
        "str": ("py:class", "library/stdtypes.html#str"),
        "bool": ("py:class", "library/functions.html#bool"),
        "dict": ("py:class", "library/stdtypes.html#dict"),
        "list": ("py:class", "library/stdtypes.html#list"),
        "tuple": ("py:class", "library/stdtypes.html#tuple"),
        "pathlib.Path": ("py:class", "library/pathlib.html#pathlib.Path"),
        "argparse.ArgumentParser": ("py:class", "library/argparse.html#argparse.ArgumentParser"),
        "dataclasses.replace": ("py:function", "library/dataclasses.html#dataclasses.replace"),
        "sequence": ("std:term", "glossary.html#term-sequence"),
        "bltin-boolean-values": ("std:label", "library/stdtypes.html#boolean-type"),
    },
    "numpy": {
        "array_like": ("std:term", "glossary.html#term-array_like"),
        "arrays.scalars": ("std:label", "reference/arrays.scalars.html#arrays-scalars"),
        "numpy.ndarray": ("py:class", "reference/generated/numpy.ndarray.html#numpy.ndarray"),
        "numpy.random.Generator": (
            "py:class",
            "reference/random/generator.html#numpy.random.Generator",
        ),
        "numpy.random.default_rng": (
            "py:function",
            "reference/random/generator.html#numpy.random.default_rng",
        ),
    },
    "scipy": {
        "scipy.linalg.expm": ("py:function", "reference/generated/scipy.linalg.expm.html"),
        "scipy.signal.cont2discrete": (
            "py:function",
            "reference/generated/scipy.signal.cont2discrete.html",
        ),
    },
    "control": {
        "control.StateSpace": ("py:class", "generated/control.StateSpace.html#control.StateSpace"),
        "control.TransferFunction": (
            "py:class",
            "generated/control.TransferFunction.html#control.TransferFunction",
        ),
        "control.TimeResponseData": (
            "py:class",
            "generated/control.TimeResponseData.html#control.TimeResponseData",
        ),
    },
    "pandas": {
        "pandas.DataFrame": ("py:class", "reference/api/pandas.DataFrame.html#pandas.DataFrame"),
        "pandas.Series": ("py:class", "reference/api/pandas.Series.html#pandas.Series"),
        "pandas.read_parquet": ("py:function", "reference/api/pandas.read_parquet.html"),
    },
    "matplotlib": {
        "matplotlib.figure.Figure": ("py:class", "api/_as_gen/matplotlib.figure.Figure.html"),
        "matplotlib.axes.Axes": ("py:class", "api/_as_gen/matplotlib.axes.Axes.html"),
    },
}


def write_inventory(path: Path, project: str, names: dict[str, tuple[str, str]]) -> None:
    """Write an intersphinx inventory (format version 2) holding ``names``."""
    header = (
        "# Sphinx inventory version 2\n"
        f"# Project: {project}\n"
        "# Version: \n"
        "# The remainder of this file is compressed using zlib.\n"
    ).encode()
    body = "".join(f"{name} {role} 1 {uri} -\n" for name, (role, uri) in sorted(names.items()))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + zlib.compress(body.encode()))


def add_fallbacks(app: Any, config: Any) -> None:
    directory = Path(app.outdir).parent / "inventories"
    mapping = {}
    for key, (url, inventory) in config.intersphinx_mapping.items():
        if inventory is None and key in NAMES:
            path = directory / f"{key}.inv"
            write_inventory(path, key, NAMES[key])
            inventory = (None, str(path))
        mapping[key] = (url, inventory)
    config.intersphinx_mapping = mapping


def setup(app: Any) -> dict[str, Any]:
    # before intersphinx normalises the mapping (priority 800)
    app.connect("config-inited", add_fallbacks, priority=400)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
