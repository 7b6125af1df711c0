"""Strict CSV reading and writing of sample records (SI units).

The identification input format is a header row naming at least ``t,u,y`` (optionally ``r``), one
row per sample: ``t`` [s] the sample time, ``u`` [V] the command applied from ``t_k`` to
``t_{k+1}``,
``y`` [m] the position measured at ``t_k``, ``r`` [m] the reference. Extra columns are ignored.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


class CsvFormatError(ValueError):
    """The CSV file does not have the documented format; the message says where and why."""


#: Column names of the API's own export (``GET /api/moves/{id}/data.csv``, recorder/export.py)
#: for the identification inputs, used when the file has no plain ``u``/``y``/``r`` columns.
API_EXPORT_COLUMNS: dict[str, str] = {"t": "t", "u": "state.u", "y": "state.y", "r": "status.r"}


def parse_mapping(text: str) -> dict[str, str]:
    """Parse ``"u=state.u,y=state.y"`` into ``{"u": "state.u", "y": "state.y"}``.

    Raises
    ------
    CsvFormatError
        An entry without ``=``, an empty name or a duplicate key.
    """
    out: dict[str, str] = {}
    for raw in text.split(","):
        part = raw.strip()
        if not part:
            continue
        key, sep, col = part.partition("=")
        key, col = key.strip(), col.strip()
        if not sep or not key or not col:
            raise CsvFormatError(f"column mapping entry {part!r}: expected NAME=COLUMN")
        if key in out:
            raise CsvFormatError(f"column mapping: {key!r} given twice")
        out[key] = col
    return out


def read_header(path: str | Path) -> list[str]:
    """Header row of a CSV file (stripped names).

    Raises
    ------
    CsvFormatError
        Missing, unreadable or empty file.
    """
    p = Path(path)
    try:
        with p.open(encoding="utf-8-sig", newline="") as fh:
            header = next(csv.reader(fh), None)
    except FileNotFoundError as exc:
        raise CsvFormatError(f"{p}: no such file") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise CsvFormatError(f"{p}: cannot read: {exc}") from exc
    if header is None:
        raise CsvFormatError(f"{p}: empty file (expected a header row)")
    return [h.strip() for h in header]


def read_columns(
    path: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    min_rows: int = 1,
    mapping: Mapping[str, str] | None = None,
) -> dict[str, np.ndarray]:
    """Read named numeric columns from a CSV file with a header row.

    ``mapping`` renames: the returned key ``name`` is read from the file's column
    ``mapping[name]`` (names not in it are read as themselves).

    Raises
    ------
    CsvFormatError
        Missing file or columns, a non-numeric / non-finite cell (row and column named), or fewer
        than ``min_rows`` data rows.
    """
    src = dict(mapping or {})
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError as exc:
        raise CsvFormatError(f"{p}: no such file") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise CsvFormatError(f"{p}: cannot read: {exc}") from exc
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration as exc:
        raise CsvFormatError(
            f"{p}: empty file (expected a header row with {','.join(required)})"
        ) from exc
    names = [h.strip() for h in header]
    missing = [src.get(c, c) for c in required if src.get(c, c) not in names]
    if missing:
        raise CsvFormatError(
            f"{p}: missing column(s) {', '.join(missing)}; header is {','.join(names)!r}"
        )
    wanted = [c for c in (*required, *optional) if src.get(c, c) in names]
    idx = {c: names.index(src.get(c, c)) for c in wanted}
    data_idx = [i for c, i in idx.items() if c not in ("t", "k")]
    data: dict[str, list[float]] = {c: [] for c in wanted}
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if data_idx and all(i >= len(row) or not row[i].strip() for i in data_idx):
            continue  # a row of another stream only (e.g. a sparse one in the API's export)
        for c, i in idx.items():
            if i >= len(row):
                raise CsvFormatError(f"{p}: line {line_no}: missing value for column {c!r}")
            cell = row[i].strip()
            if not cell:
                raise CsvFormatError(
                    f"{p}: line {line_no}: column {src.get(c, c)!r} is empty "
                    "(a gap in the recording?)"
                )
            try:
                v = float(cell)
            except ValueError as exc:
                raise CsvFormatError(
                    f"{p}: line {line_no}: column {src.get(c, c)!r}: not a number: {cell!r}"
                ) from exc
            if not math.isfinite(v):
                raise CsvFormatError(
                    f"{p}: line {line_no}: column {src.get(c, c)!r}: non-finite value {cell!r}"
                )
            data[c].append(v)
    n = len(data[wanted[0]]) if wanted else 0
    if n < min_rows:
        raise CsvFormatError(f"{p}: {n} data rows; at least {min_rows} needed")
    return {c: np.asarray(v, dtype=float) for c, v in data.items()}


def uniform_period(t: np.ndarray, rel_tol: float = 1e-3) -> float:
    """Sample period of a uniformly sampled time column.

    Raises
    ------
    CsvFormatError
        Fewer than two samples, non-increasing time, or steps deviating from the median by more than
        ``rel_tol`` (relative).
    """
    if t.shape[0] < 2:
        raise CsvFormatError("column 't': need at least two samples to know the sample period")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise CsvFormatError(f"column 't': time does not increase at data row {i + 2}")
    T = float(np.median(dt))
    bad = np.abs(dt - T) > rel_tol * T
    if np.any(bad):
        i = int(np.argmax(bad))
        raise CsvFormatError(
            f"column 't': non-uniform sampling at data row {i + 2} "
            f"(step {dt[i]:.9g} s vs median {T:.9g} s)"
        )
    return T


def write_columns(path: str | Path, columns: Mapping[str, np.ndarray]) -> Path:
    """Write equal-length columns as CSV with a header (``repr``-exact floats)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    arrays = [np.asarray(columns[c]) for c in names]
    n = {a.shape[0] for a in arrays}
    if len(n) > 1:
        raise ValueError(f"columns have different lengths: {sorted(n)}")
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*(a.tolist() for a in arrays), strict=True):
            w.writerow(row)
    return p
