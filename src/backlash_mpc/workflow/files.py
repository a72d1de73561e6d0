"""Reading the user's files the same way everywhere: only regular files (never a device, a
pipe or a directory), a size limit checked before reading, UTF-8 with or without a byte-order
mark, TOML nested at most :data:`MAX_NESTING` deep, CSV headers without repeated columns.
Every refusal is a :class:`~backlash_mpc.errors.ValidationError` (or the subclass the caller
names) on the file's name."""

from __future__ import annotations

import csv
import io
import os
import stat
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ValidationError

if TYPE_CHECKING:
    import pandas as pd

#: Largest text file read (scenario, study, node map, password): 16 MiB.
MAX_TEXT_BYTES = 16 * 2**20
#: Largest CSV file read (recorded plant data, profiles): 1 GiB.
MAX_DATA_BYTES = 2**30
#: Deepest nesting of tables and arrays in a TOML file.
MAX_NESTING = 32


def _size(n: int) -> str:
    return f"{n / 2**20:.3g} MiB" if n >= 2**20 else f"{n} bytes"


def read_bytes(
    path: str | Path, field: str, what: str, *, max_bytes: int = MAX_TEXT_BYTES, error: type = ValidationError
) -> bytes:
    """The content of the regular file ``path`` (at most ``max_bytes``)."""
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY | os.O_NONBLOCK)  # (a FIFO must not block)
    except (OSError, ValueError) as exc:
        raise error(field, f"a readable {what}", f"<{getattr(exc, 'strerror', None) or exc}>") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a device, pipe or socket"
            raise error(field, f"a readable {what} (a regular file)", f"<{kind}>")
        if st.st_size > max_bytes:
            raise error(field, f"a {what} of at most {_size(max_bytes)}", f"<{_size(st.st_size)}>")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(field, f"a readable {what}", f"<{exc.strerror or exc}>") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:  # grew while being read
        raise error(field, f"a {what} of at most {_size(max_bytes)}", "<a larger file>")
    return data


def read_text(
    path: str | Path, field: str, what: str, *, max_bytes: int = MAX_TEXT_BYTES, error: type = ValidationError
) -> str:
    """The UTF-8 text of a regular file (a leading byte-order mark is dropped)."""
    what = what if what.startswith("UTF-8") else f"UTF-8 {what}"
    data = read_bytes(path, field, what, max_bytes=max_bytes, error=error)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(field, f"a readable {what}", f"<{exc}>") from None


def _depth(value: Any) -> int:
    """Nesting depth of parsed TOML (iterative: no recursion on hostile input)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(item, dict):
            stack.extend((v, d + 1) for v in item.values())
        elif isinstance(item, list):
            stack.extend((v, d + 1) for v in item)
    return deepest


def parse_toml(text: str, source: str = "<string>", *, error: type = ValidationError) -> dict[str, Any]:
    """Parse TOML text; a syntax error or nesting deeper than :data:`MAX_NESTING` is an
    ``error`` on ``source``. A leading byte-order mark is dropped."""
    text = text.removeprefix("\ufeff")
    too_deep = error(source, f"TOML nested at most {MAX_NESTING} deep", "<deeper nesting>")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(source, "valid TOML", f"<{exc}>") from None
    except RecursionError:
        raise too_deep from None
    if _depth(data) > MAX_NESTING:
        raise too_deep
    return data


def read_toml(path: str | Path, field: str, what: str, *, error: type = ValidationError) -> dict[str, Any]:
    """Read and parse a TOML file (see :func:`read_text` and :func:`parse_toml`)."""
    return parse_toml(read_text(path, field, what, error=error), str(path), error=error)


def read_csv(
    path: str | Path, field: str, what: str, *, max_bytes: int = MAX_DATA_BYTES, error: type = ValidationError
) -> pd.DataFrame:
    """Read a CSV file with a header row; a column named twice is refused (pandas would
    rename the second silently)."""
    import pandas as pd

    text = read_text(path, field, what, max_bytes=max_bytes, error=error)
    header = next(csv.reader(io.StringIO(text.partition("\n")[0])), [])
    seen: set[str] = set()
    for name in header:
        if name in seen:
            raise error(field, f"a {what} naming each column once", f"<column {name!r} twice>")
        seen.add(name)
    try:
        return pd.read_csv(io.StringIO(text))
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise error(field, f"a readable {what} with a header row", f"<{exc}>") from None


__all__ = [
    "MAX_DATA_BYTES",
    "MAX_NESTING",
    "MAX_TEXT_BYTES",
    "parse_toml",
    "read_bytes",
    "read_csv",
    "read_text",
    "read_toml",
]
