"""Export a recorded move: column arrays, CSV and Rerun ``.rrd``.

Stored samples are msgpack maps; :func:`load_move_data` turns each stream into columns by
flattening nested maps (``a.b``) and lists (``a.0``, ``a.1``, ...).

CSV layout (``GET /api/moves/{id}/data.csv``)
    one row per sample index ``k`` recorded on any *dense* stream (one sample per ``k``:
    ``state``, ``command``, ``status``), in increasing ``k``:

    ``k``                 sample index (``t_k = k*T``)
    ``t``                 ``k*T`` [s] (rig clock, from the move's sample period)
    ``<stream>.<field>``  every field of every stream, SI units (see docs/API.md for the list).
                          Sparse streams (``params/<estimator>``, published at a lower rate) are
                          written on the row of the ``k`` they refer to and left empty in between
                          (no interpolation: what you read is what was recorded). A missing dense
                          sample (a gap) leaves its cells empty.

    Floats are written with Python's shortest round-trip ``repr`` so the CSV reproduces the stored
    values exactly; booleans as ``1``/``0``; ``None``/NaN as an empty cell.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vcmrig.recorder.store import MoveRow, StoreReader

Scalar = float | int | bool | str | None


def flatten(sample: Mapping[str, Any], prefix: str = "") -> dict[str, Scalar]:
    """Flatten nested maps/lists into dotted scalar columns."""
    out: dict[str, Scalar] = {}
    for key, value in sample.items():
        name = f"{prefix}{key}"
        _flatten_into(out, name, value)
    return out


def _flatten_into(out: dict[str, Scalar], name: str, value: Any) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten_into(out, f"{name}.{k}", v)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _flatten_into(out, f"{name}.{i}", v)
    elif value is None or isinstance(value, bool | int | float | str):
        out[name] = value
    else:
        out[name] = str(value)


@dataclass
class StreamData:
    """Columns of one stream, rows in increasing ``k``."""

    name: str
    k: np.ndarray
    columns: dict[str, list[Scalar]] = field(default_factory=dict)

    def numeric(self, column: str) -> np.ndarray:
        """A column as float64 (``None``/strings -> NaN, bools -> 0/1)."""
        return np.array([_to_float(v) for v in self.columns[column]], dtype=np.float64)

    def numeric_columns(self) -> list[str]:
        out = []
        for name, values in self.columns.items():
            if all(v is None or isinstance(v, bool | int | float) for v in values) and any(
                v is not None for v in values
            ):
                out.append(name)
        return out


def _to_float(v: Scalar) -> float:
    if v is None or isinstance(v, str):
        return math.nan
    return float(v)


@dataclass
class MoveData:
    """Everything recorded for one move."""

    move: MoveRow
    streams: dict[str, StreamData]
    dense: list[str]

    @property
    def period(self) -> float:
        return float(self.move.period or 0.0)

    def stream(self, name: str) -> StreamData | None:
        return self.streams.get(name)


def _columns_from_samples(name: str, samples: Iterable[tuple[int, dict[str, Any]]]) -> StreamData:
    ks: list[int] = []
    rows: list[dict[str, Scalar]] = []
    order: dict[str, None] = {}
    for k, sample in samples:
        flat = flatten(sample)
        flat.pop("k", None)
        flat.pop("v", None)  # wire schema version, not data
        ks.append(k)
        rows.append(flat)
        for col in flat:
            order.setdefault(col, None)
    columns = {col: [row.get(col) for row in rows] for col in order}
    return StreamData(name=name, k=np.asarray(ks, dtype=np.int64), columns=columns)


def load_move_data(reader: StoreReader, move_id: str) -> MoveData | None:
    """Read every stream of a move; ``None`` if the move is unknown."""
    move = reader.get_move(move_id)
    if move is None:
        return None
    streams = {
        name: _columns_from_samples(name, reader.iter_samples(move_id, name))
        for name in reader.streams(move_id)
    }
    dense_tag = move.tags.get("dense_streams")
    if isinstance(dense_tag, list):
        dense = [s for s in dense_tag if isinstance(s, str) and s in streams]
    else:
        dense = [s for s in streams if "/" not in s]
    return MoveData(move=move, streams=streams, dense=dense)


def _stream_order(data: MoveData) -> list[str]:
    dense = list(data.dense)
    sparse = sorted(s for s in data.streams if s not in dense)
    return dense + sparse


def csv_columns(data: MoveData) -> list[str]:
    """Header of the CSV export."""
    cols = ["k", "t"]
    for name in _stream_order(data):
        cols.extend(f"{name}.{c}" for c in data.streams[name].columns)
    return cols


def _fmt(v: Scalar) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def iter_csv_rows(data: MoveData) -> Iterator[list[str]]:
    """Header then data rows (as lists of strings)."""
    yield csv_columns(data)
    order = _stream_order(data)
    index: dict[str, dict[int, int]] = {
        name: {int(k): i for i, k in enumerate(data.streams[name].k)} for name in order
    }
    ks: set[int] = set()
    for name in data.dense or order:
        ks.update(index[name])
    for name in order:
        if name not in data.dense:
            ks.update(index[name])
    T = data.period
    for k in sorted(ks):
        row = [str(k), _fmt(k * T) if T > 0 else ""]
        for name in order:
            stream = data.streams[name]
            i = index[name].get(k)
            if i is None:
                row.extend("" for _ in stream.columns)
            else:
                row.extend(_fmt(values[i]) for values in stream.columns.values())
        yield row


def iter_csv_text(data: MoveData, chunk_rows: int = 500) -> Iterator[str]:
    """CSV text in chunks (for a streaming HTTP response)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    n = 0
    for row in iter_csv_rows(data):
        writer.writerow(row)
        n += 1
        if n >= chunk_rows:
            yield buf.getvalue()
            buf.seek(0)
            buf.truncate()
            n = 0
    if buf.tell():
        yield buf.getvalue()


def write_csv(data: MoveData, path: str | Path) -> Path:
    out = Path(path)
    with out.open("w", newline="") as fh:
        for chunk in iter_csv_text(data):
            fh.write(chunk)
    return out


def read_csv(text: str) -> tuple[list[str], list[list[float]]]:
    """Parse an exported CSV back into header + float rows (empty cell -> NaN).

    Non-numeric cells (e.g. a servo state name) also read as NaN; use :mod:`csv` for those.
    """
    rows = list(csv.reader(io.StringIO(text)))
    header = rows[0]
    values: list[list[float]] = []
    for row in rows[1:]:
        parsed = []
        for cell in row:
            try:
                parsed.append(float(cell) if cell != "" else math.nan)
            except ValueError:
                parsed.append(math.nan)
        values.append(parsed)
    return header, values


def entity_path(*parts: str) -> str:
    """A Rerun entity path from key-like parts (``vcmrig/rig1/state`` + ``y``)."""
    cleaned = [p.strip("/") for p in parts if p and p.strip("/")]
    return "/" + "/".join(cleaned)


def numeric_series(data: MoveData) -> Iterator[tuple[str, str, np.ndarray, np.ndarray]]:
    """``(stream, column, k, values)`` for every numeric column of every stream."""
    for name in _stream_order(data):
        stream = data.streams[name]
        for col in stream.numeric_columns():
            values = stream.numeric(col)
            mask = np.isfinite(values)
            if not mask.any():
                continue
            yield name, col, stream.k[mask], values[mask]


def move_rrd(data: MoveData, path: str | Path, entity_root: str) -> Path:
    """Write a recorded move to a Rerun ``.rrd`` file (blueprint included).

    Entity paths mirror the Zenoh keys: ``/<entity_root>/<stream>/<field>``, e.g.
    ``/vcmrig/rig1/state/y``; timelines ``k`` (sample index) and ``t`` (``k*T`` [s]).
    """
    from vcmrig.rerun_support import write_rrd

    series = [
        (entity_path(entity_root, stream, col.replace(".", "/")), k, values)
        for stream, col, k, values in numeric_series(data)
    ]
    props = {
        "id": data.move.id,
        "state": data.move.state,
        "request": data.move.request,
        "metrics": data.move.metrics,
        "recording": data.move.recording,
        "gaps": data.move.gaps,
    }
    return write_rrd(path, f"move-{data.move.id}", series, data.period, properties=props)
