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


def read_columns(
    path: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    min_rows: int = 1,
) -> dict[str, np.ndarray]:
    """Read named numeric columns from a CSV file with a header row.

    Raises
    ------
    CsvFormatError
        Missing file or columns, a non-numeric / non-finite cell (row and column named), or fewer
        than ``min_rows`` data rows.
    """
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
    missing = [c for c in required if c not in names]
    if missing:
        raise CsvFormatError(
            f"{p}: missing column(s) {', '.join(missing)}; header is {','.join(names)!r}"
        )
    wanted = [c for c in (*required, *optional) if c in names]
    idx = {c: names.index(c) for c in wanted}
    data: dict[str, list[float]] = {c: [] for c in wanted}
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        for c, i in idx.items():
            if i >= len(row):
                raise CsvFormatError(f"{p}: line {line_no}: missing value for column {c!r}")
            cell = row[i].strip()
            try:
                v = float(cell)
            except ValueError as exc:
                raise CsvFormatError(
                    f"{p}: line {line_no}: column {c!r}: not a number: {cell!r}"
                ) from exc
            if not math.isfinite(v):
                raise CsvFormatError(
                    f"{p}: line {line_no}: column {c!r}: non-finite value {cell!r}"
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
