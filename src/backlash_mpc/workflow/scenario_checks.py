"""The checked accessors of the scenario and study files: each reads one key of a parsed
TOML table and raises :class:`ScenarioError` naming the key's path, the expected value and
what was given."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._validation import FloatArray, as_int, as_matrix, as_names, as_scalar, as_vector
from ..errors import ValidationError, ValidationTypeError


class ScenarioError(ValidationError):
    """A scenario (or study) file is malformed; the message starts with the key's path.

    Parameters
    ----------
    field : str
        The key's path in the file (``valves.backlash[1]``).
    expected : str
        What the key must hold.
    got : object
        What it holds.

    Examples
    --------
    >>> error = ScenarioError("valves.backlash[0]", "a value >= 0", -1.0)
    >>> str(error), error.field
    ('valves.backlash[0]: expected a value >= 0, got -1.0', 'valves.backlash[0]')
    """


_SCALARS = (str, int, float, bool, type(None))


def copy_data(value: Any) -> Any:
    """A deep copy of parsed file data: dicts and lists copied, strings and numbers as they
    are (immutable), anything else through :func:`copy.deepcopy`. What ``copy.deepcopy``
    gives for such data, several times faster (a study's runs copy their scenario dicts
    several times each).

    Parameters
    ----------
    value : object
        The data (as TOML gives it, or a scenario dict built from it).

    Returns
    -------
    object
        An equal value that shares no dict or list with ``value``.

    Examples
    --------
    >>> data = {"valves": {"backlash": [0.0, 0.01]}, "name": "x"}
    >>> copied = copy_data(data)
    >>> copied == data, copied["valves"]["backlash"] is data["valves"]["backlash"]
    (True, False)
    """
    kind = type(value)
    if kind is dict:
        return {k: copy_data(v) for k, v in value.items()}
    if kind is list:
        return [copy_data(v) for v in value]
    if kind in _SCALARS:
        return value
    return copy.deepcopy(value)


def _table(data: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise ScenarioError(path or "scenario", "a table", type(data).__name__)
    return data


def _keys(data: Mapping[str, Any], path: str, allowed: set[str], required: set[str]) -> None:
    prefix = f"{path}." if path else ""
    for key in data:
        if key not in allowed:
            close = _closest(key, allowed)
            hint = f" (did you mean '{close}'?)" if close else ""
            raise ScenarioError(
                f"{prefix}{key}",
                f"a known key{hint}; known: {', '.join(sorted(allowed))}",
                "<an unknown key>",
            )
    for key in sorted(required):
        if key not in data:
            raise ScenarioError(f"{prefix}{key}", "this required key", "<nothing>")


def _closest(key: str, allowed: set[str]) -> str | None:
    import difflib

    hits = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.75)
    return hits[0] if hits else None


def _wrap(path: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Run a validator whose error names a bare field, and re-raise it with the file path."""
    try:
        return fn(path, *args, **kwargs)
    except (ValidationError, ValidationTypeError) as exc:
        raise ScenarioError(exc.field, exc.expected, exc.got) from None


def _str(data: Mapping[str, Any], key: str, path: str, default: str | None = None) -> str:
    if key not in data:
        if default is None:
            raise ScenarioError(f"{path}{key}", "a string", "<nothing>")
        return default
    value = data[key]
    if not isinstance(value, str):
        raise ScenarioError(f"{path}{key}", "a string", value)
    return value


def _text(data: Mapping[str, Any], key: str, path: str, default: str | None = None) -> str:
    """A name or description: a string without control or formatting characters (no NUL,
    no terminal escapes, no right-to-left override); a description may hold line breaks
    and tabs."""
    import unicodedata

    value = _str(data, key, path, default)
    allowed = "\n\t" if key == "description" else ""
    for i, ch in enumerate(value):
        if ch not in allowed and unicodedata.category(ch) in ("Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn"):
            raise ScenarioError(
                f"{path}{key}", "text without control or formatting characters", f"<{ch!r} at character {i}>"
            )
    return value


def _names(value: Any, path: str, count: int | None = None) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise ScenarioError(path, "a list of names", value)
    n = len(value) if count is None else count
    return tuple(_wrap(path, as_names, value, n, "x"))


def _matrix(value: Any, path: str, shape: tuple[int, int], **checks: Any) -> FloatArray:
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise ScenarioError(path, f"a {shape[0]} x {shape[1]} array (a list of rows)", value)
    lengths = {len(r) for r in value}
    if len(value) != shape[0] or lengths != {shape[1]}:
        got = f"<{len(value)} x {'/'.join(str(n) for n in sorted(lengths)) or 0}>"
        raise ScenarioError(path, f"{shape[0]} x {shape[1]}", got)
    for i, row in enumerate(value):
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ScenarioError(f"{path}[{i}][{j}]", "a number", x)
    return np.asarray(_wrap(path, as_matrix, value, shape, **checks))


def _vector(value: Any, path: str, length: int, scalar_ok: bool = True, **checks: Any) -> FloatArray:
    if isinstance(value, list):
        if len(value) != length:
            raise ScenarioError(path, f"{length} values", f"<{len(value)} values>")
        for i, x in enumerate(value):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ScenarioError(f"{path}[{i}]", "a number", x)
    elif isinstance(value, bool) or not isinstance(value, (int, float)) or not scalar_ok:
        raise ScenarioError(path, f"a list of {length} numbers", value)
    return np.asarray(_wrap(path, as_vector, value, length, **checks))


def _number(value: Any, path: str, **checks: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(path, "a number", value)
    return float(_wrap(path, as_scalar, value, **checks))


def _integer(value: Any, path: str, minimum: int | None = None, maximum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, "a whole number", value)
    return int(_wrap(path, as_int, value, minimum=minimum, maximum=maximum))
