"""Reading single-loop historian records for ``backlash-mpc diagnose`` (``docs/diagnosis.md``):
columns chosen by name, ISO or numeric time, the sample time inferred, rows not in automatic
mode left out and every gap a new segment."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validation import FloatArray
from ..errors import ValidationError

#: Mode values read as automatic (compared as lower-case text; numbers as written).
AUTOMATIC = ("1", "1.0", "auto", "automatic", "aut", "a", "cas", "cascade")
#: A time step larger than this many sample times starts a new segment.
GAP_FACTOR = 1.5
#: Segments shorter than this are left out.
MIN_SEGMENT = 20


@dataclass(frozen=True)
class Columns:
    op: str = "op"
    pv: str = "pv"
    sp: str = "sp"
    mode: str = "mode"
    time: str = "time"


@dataclass(frozen=True)
class LoopData:
    """One record, automatic rows only: ``segments`` are index ranges of contiguous data."""

    file: str
    op: FloatArray
    pv: FloatArray
    sp: FloatArray | None
    time: FloatArray  # seconds (or the file's numeric unit) from the first row
    sample_time: float
    segments: list[tuple[int, int]]
    rows_read: int
    rows_dropped: int


def _numeric(frame: object, name: str, source: str) -> FloatArray:
    import pandas as pd

    col = frame[name]  # type: ignore[index]
    values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(np.isnan(values) & col.notna().to_numpy())
    if bad.size:
        raise ValidationError(
            f"{source}: column {name!r}",
            "numbers",
            f"{col.iloc[int(bad[0])]!r} in data row {int(bad[0]) + 1}",
        )
    return values


def _times(frame: object, name: str, source: str) -> FloatArray:
    import pandas as pd

    col = frame[name]  # type: ignore[index]
    numbers = pd.to_numeric(col, errors="coerce")
    if numbers.notna().all():
        return numbers.to_numpy(dtype=float)
    stamps = pd.to_datetime(col, errors="coerce")
    bad = np.flatnonzero(stamps.isna().to_numpy())
    if bad.size:
        raise ValidationError(
            f"{source}: column {name!r}",
            "ISO timestamps or numbers",
            f"{col.iloc[int(bad[0])]!r} in data row {int(bad[0]) + 1}",
        )
    return np.asarray((stamps - stamps.iloc[0]).dt.total_seconds().to_numpy(), dtype=float)


def read_loop(path: Path, columns: Columns = Columns(), sample_time: float | None = None) -> LoopData:
    """Read one CSV record (see the module's docstring)."""
    import pandas as pd

    source = str(path)
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=True)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValidationError(
            source, "a readable CSV file with a header", f"<{type(exc).__name__}: {exc}>"
        ) from None
    for role in ("op", "pv", "time"):
        name = getattr(columns, role)
        if name not in frame.columns:
            raise ValidationError(
                f"{source}: column --{role}",
                f"one of the file's columns ({', '.join(map(str, frame.columns))})",
                name,
            )
    n = len(frame)
    t = _times(frame, columns.time, source)
    step = np.diff(t)
    if np.any(step <= 0):
        k = int(np.flatnonzero(step <= 0)[0])
        raise ValidationError(
            f"{source}: column {columns.time!r}",
            "increasing times",
            f"data row {k + 2} at or before row {k + 1}",
        )
    dt = float(np.median(step)) if step.size else 1.0
    if sample_time is not None:
        dt = float(sample_time)
    op = _numeric(frame, columns.op, source)
    pv = _numeric(frame, columns.pv, source)
    sp = _numeric(frame, columns.sp, source) if columns.sp in frame.columns else None
    keep = np.isfinite(op) & np.isfinite(pv)
    if sp is not None:
        keep &= np.isfinite(sp)
    if columns.mode in frame.columns:
        mode = frame[columns.mode].astype(str).str.strip().str.lower()
        keep &= mode.isin(AUTOMATIC).to_numpy()
    idx = np.flatnonzero(keep)
    # a new segment where a row was dropped or the time jumps by more than GAP_FACTOR sample times
    breaks = np.flatnonzero((np.diff(idx) > 1) | (np.diff(t[idx]) > GAP_FACTOR * dt)) + 1
    bounds = [0, *breaks.tolist(), idx.shape[0]]
    segments = [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b - a >= MIN_SEGMENT]
    # only the samples of the kept segments
    take = np.concatenate([np.arange(a, b) for a, b in segments]) if segments else np.zeros(0, int)
    rows = idx[take]
    starts = np.cumsum([0] + [b - a for a, b in segments])
    segs = [(int(starts[i]), int(starts[i + 1])) for i in range(len(segments))]
    return LoopData(
        source,
        op[rows],
        pv[rows],
        None if sp is None else sp[rows],
        t[rows] - (t[rows[0]] if rows.size else 0.0),
        dt,
        segs,
        n,
        n - rows.shape[0],
    )


def loop_files(paths: list[str], columns: Columns = Columns()) -> tuple[list[Path], list[str]]:
    """The CSV files named, folders expanded to their ``*.csv`` (sorted); in a folder, files
    without the OP and PV columns are skipped (returned as notes), a named file must have them."""
    import pandas as pd

    files: list[Path] = []
    notes: list[str] = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            for f in sorted(path.glob("*.csv")):
                try:
                    head = pd.read_csv(f, nrows=0).columns
                except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError):
                    head = []
                if columns.op in head and columns.pv in head:
                    files.append(f)
                else:
                    notes.append(f"{f}: skipped (no {columns.op!r} and {columns.pv!r} columns)")
        elif path.is_file():
            files.append(path)
        else:
            raise ValidationError("DATA", "a CSV file or a folder of them", str(path))
    if not files:
        raise ValidationError("DATA", "at least one CSV file with op and pv columns", ", ".join(paths))
    return files, notes
