"""One place that turns user data into checked numpy arrays, with readable errors.

Every public constructor funnels its array arguments through these helpers, so the
error format is the same everywhere: ``field: expected …, got …``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ValidationError, ValidationTypeError

FloatArray = NDArray[np.float64]

#: The longest run (samples) a simulation, a plant server or a scenario file may ask for.
MAX_STEPS = 10_000_000
#: The memory a run's recorded trajectories may take (the controllers' own limit is
#: ``MPCSettings.memory_limit``, of the same default).
MAX_RUN_BYTES = 4 * 2**30

_NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")


def _shape_text(shape: tuple[int, ...]) -> str:
    if len(shape) == 0:
        return "a scalar"
    if len(shape) == 1:
        return f"length {shape[0]}"
    return " x ".join(str(s) for s in shape)


def to_float_array(field: str, value: Any) -> FloatArray:
    """Convert ``value`` to a float array or raise a :class:`ValidationTypeError`."""
    if isinstance(value, (str, bytes)) or value is None or isinstance(value, dict):
        raise ValidationTypeError(field, "a number or an array of numbers", value)
    try:
        arr = np.asarray(value, dtype=float)
    except OverflowError:
        raise ValidationError(field, "a finite number", "<a number too large for a float>") from None
    except (TypeError, ValueError):
        raise ValidationTypeError(field, "a number or an array of numbers", value) from None
    if isinstance(value, (list, tuple)) and arr.size and np.isnan(arr).any():
        where = _find_none(value)  # numpy turns None into NaN
        if where is not None:
            raise ValidationTypeError(field + "".join(f"[{i}]" for i in where), "a number", None)
    return arr


def _find_none(value: Any) -> tuple[int, ...] | None:
    for i, item in enumerate(value):
        if item is None:
            return (i,)
        if isinstance(item, (list, tuple)):
            inner = _find_none(item)
            if inner is not None:
                return (i, *inner)
    return None


def ndim(value: Any) -> int | None:
    """``np.ndim(value)``, or ``None`` for what is no array (ragged lists, strings)."""
    try:
        return int(np.ndim(value))
    except (TypeError, ValueError):
        return None


def check_steps(field: str, steps: Any, floats_per_step: int = 0) -> int:
    """A run length: a whole number in ``[1, MAX_STEPS]`` whose recorded trajectories
    (``floats_per_step`` float64 values a sample) fit in :data:`MAX_RUN_BYTES`; checked
    before anything is allocated."""
    n = as_int(field, steps, minimum=1, maximum=MAX_STEPS)
    need = 8.0 * n * floats_per_step
    if need > MAX_RUN_BYTES:
        raise ValidationError(
            field,
            f"a run whose trajectories fit in {MAX_RUN_BYTES / 2**30:g} GiB "
            f"({floats_per_step} values a sample would need {need / 2**30:.3g} GiB)",
            n,
        )
    return n


def check_values(
    field: str,
    arr: FloatArray,
    *,
    finite: bool = True,
    allow_nan: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    strict_minimum: bool = False,
) -> None:
    """Check finiteness and range of every element, naming the first bad index."""
    flat = arr.reshape(-1)
    if flat.size:
        # the common case in two reductions: the least and the largest element (NaN where
        # any is NaN) settle every check when all pass; otherwise the element-wise search
        # below finds the first bad one (and where NaN is allowed, it decides)
        lo, hi = float(flat.min()), float(flat.max())
        if (
            not math.isnan(lo)
            and (not finite or (lo != -math.inf and hi != math.inf))
            and (minimum is None or (lo > minimum if strict_minimum else lo >= minimum))
            and (maximum is None or hi <= maximum)
        ):
            return
    idx_shape = arr.shape
    bad_nan = np.isnan(flat)
    if bad_nan.any() and not allow_nan:
        i = int(np.flatnonzero(bad_nan)[0])
        raise ValidationError(_at(field, i, idx_shape), "a number, not NaN", float(flat[i]))
    if finite:
        bad = np.isinf(flat)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValidationError(_at(field, i, idx_shape), "a finite number", float(flat[i]))
    with np.errstate(invalid="ignore"):
        if minimum is not None:
            low = flat <= minimum if strict_minimum else flat < minimum
            low &= ~np.isnan(flat)
            if low.any():
                i = int(np.flatnonzero(low)[0])
                op = ">" if strict_minimum else ">="
                raise ValidationError(_at(field, i, idx_shape), f"a value {op} {minimum:g}", float(flat[i]))
        if maximum is not None:
            high = (flat > maximum) & ~np.isnan(flat)
            if high.any():
                i = int(np.flatnonzero(high)[0])
                raise ValidationError(_at(field, i, idx_shape), f"a value <= {maximum:g}", float(flat[i]))


def _at(field: str, flat_index: int, shape: tuple[int, ...]) -> str:
    if len(shape) == 0:
        return field
    idx = np.unravel_index(flat_index, shape)
    return field + "".join(f"[{int(i)}]" for i in idx)


def as_matrix(
    field: str,
    value: Any,
    shape: tuple[int | None, int | None] = (None, None),
    **checks: Any,
) -> FloatArray:
    """A 2-D float array of the given shape (``None`` = any size).

    A scalar is accepted for a 1 x 1 matrix; a 1-D sequence only where one dimension is 1.
    """
    arr = to_float_array(field, value)
    if arr.ndim == 0 and shape in ((1, 1), (None, None), (1, None), (None, 1)):
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1 and shape[0] == 1:
        arr = arr.reshape(1, -1)
    elif arr.ndim == 1 and shape[1] == 1:
        arr = arr.reshape(-1, 1)
    want = " x ".join("N" if s is None else str(s) for s in shape)
    if arr.ndim != 2:
        raise ValidationError(field, f"a {want} matrix", f"<shape {_shape_text(arr.shape)}>")
    for axis, size in enumerate(shape):
        if size is not None and arr.shape[axis] != size:
            raise ValidationError(field, want, f"<{_shape_text(arr.shape)}>")
    check_values(field, arr, **checks)
    return np.ascontiguousarray(arr)


def as_vector(
    field: str,
    value: Any,
    length: int | None = None,
    *,
    broadcast: bool = True,
    **checks: Any,
) -> FloatArray:
    """A 1-D float array of ``length`` elements; a scalar is broadcast when allowed."""
    arr = to_float_array(field, value)
    if arr.ndim == 0 and broadcast and length is not None:
        arr = np.full(length, float(arr))
    if arr.ndim != 1:
        want = f"length {length}" if length is not None else "a vector"
        raise ValidationError(field, want, f"<shape {_shape_text(arr.shape)}>")
    if length is not None and arr.shape[0] != length:
        raise ValidationError(field, f"length {length}", f"<length {arr.shape[0]}>")
    check_values(field, arr, **checks)
    return arr.copy()


def as_scalar(field: str, value: Any, *, integer: bool = False, **checks: Any) -> float:
    """A single float (or integer-valued float when ``integer``)."""
    if isinstance(value, bool):
        raise ValidationTypeError(field, "a number", value)
    arr = to_float_array(field, value)
    if arr.ndim != 0:
        raise ValidationError(field, "a single number", f"<shape {_shape_text(arr.shape)}>")
    check_values(field, arr, **checks)
    x = float(arr)
    if integer and x != int(x):
        raise ValidationError(field, "a whole number", x)
    return x


def as_int(field: str, value: Any, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """A whole number in ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float, np.floating)):
        raise ValidationTypeError(field, "a whole number", value)
    if isinstance(value, (float, np.floating)) and (not np.isfinite(value) or value != int(value)):
        raise ValidationError(field, "a whole number", value)
    n = int(value)
    if minimum is not None and n < minimum:
        raise ValidationError(field, f"a whole number >= {minimum}", n)
    if maximum is not None and n > maximum:
        raise ValidationError(field, f"a whole number <= {maximum}", n)
    return n


def as_names(field: str, names: Sequence[str] | None, count: int, default_prefix: str) -> tuple[str, ...]:
    """Signal names: letters, digits, ``_`` and ``-``, unique; generated when ``None``."""
    if names is None:
        return tuple(f"{default_prefix}{i + 1}" for i in range(count))
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise ValidationTypeError(field, f"a list of {count} names", names)
    out = tuple(names)
    if len(out) != count:
        raise ValidationError(field, f"{count} names", f"<{len(out)} names>")
    for i, name in enumerate(out):
        if not isinstance(name, str):
            raise ValidationTypeError(f"{field}[{i}]", "a string", name)
        if not _NAME_RE.match(name):
            raise ValidationError(f"{field}[{i}]", "a name of letters, digits, '_' and '-'", name)
    seen: set[str] = set()
    for i, name in enumerate(out):
        if name in seen:
            raise ValidationError(f"{field}[{i}]", "unique names", name)
        seen.add(name)
    return out


def check_ordered(
    low_field: str, low: FloatArray, high_field: str, high: FloatArray, strict: bool = True
) -> None:
    """Each ``low[j] < high[j]`` (``<=`` when not ``strict``); the error names ``high_field[j]``."""
    for j in range(len(low)):
        if not (low[j] < high[j] if strict else low[j] <= high[j]):
            raise ValidationError(
                f"{high_field}[{j}]",
                f"a value {'>' if strict else '>='} {low_field}[{j}] = {low[j]:g}",
                float(high[j]),
            )
