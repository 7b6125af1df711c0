"""``vcmrig identify`` input handling: the API's own CSV export, column mapping, uncertainty."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from vcmrig.csvio import CsvFormatError, write_columns
from vcmrig.identify import identify_file
from vcmrig.recorder.export import MoveData, _columns_from_samples, write_csv

from tests.ident_family import BASE, T, generate


@pytest.fixture(scope="module")
def record() -> Any:
    return generate(BASE, 3)  # PID only, 1 um white noise: the failing case


def _export(path: Path, rec: Any) -> Path:
    """Write ``rec`` exactly as ``GET /api/moves/{id}/data.csv`` does (recorder/export.py)."""
    n = rec.y.size
    state = [
        (k, {"k": k, "y": float(rec.y[k]), "u": float(rec.u[k]), "flags": 0}) for k in range(n)
    ]
    status = [(k, {"k": k, "r": float(rec.r[k]), "error": 0.0}) for k in range(n)]
    params = [(k, {"k": k, "m": 0.5, "valid": True}) for k in range(49, n, 50)]
    streams = {
        "state": _columns_from_samples("state", state),
        "status": _columns_from_samples("status", status),
        "params/default": _columns_from_samples("params/default", params),
    }
    move = SimpleNamespace(period=T, tags={})
    return write_csv(MoveData(move=move, streams=streams, dense=["state", "status"]), path)  # type: ignore[arg-type]


def test_reads_the_api_export_and_meets_the_goal(tmp_path: Path, record: Any) -> None:
    path = _export(tmp_path / "m1.csv", record)
    header = path.read_text().splitlines()[0].split(",")
    assert {"state.u", "state.y", "status.r"} <= set(header) and "u" not in header
    res = identify_file(path)
    assert res["columns"] == {"t": "t", "u": "state.u", "y": "state.y", "r": "status.r"}
    assert any("API's CSV export" in n for n in res["notes"])
    assert res["instruments"] == "closed-loop"
    assert res["m"] == pytest.approx(0.5, rel=0.02)
    assert res["b"] == pytest.approx(5.0, rel=0.10)
    for key in ("K", "Tm", "m", "b"):
        assert res["sigma"][key] > 0.0
    assert abs(res["m"] - 0.5) < 3 * res["sigma"]["m"] + 1e-3


def test_online_methods_report_sigma_too(tmp_path: Path, record: Any) -> None:
    path = _export(tmp_path / "m1.csv", record)
    res = identify_file(path, method="online")
    assert res["method"] == "online" and res["config"]["method"] == "rive"
    assert res["sigma"]["m"] > 0.0


def test_column_mapping(tmp_path: Path, record: Any) -> None:
    n = record.y.size
    path = write_columns(
        tmp_path / "other.csv",
        {"time": np.arange(n) * T, "cmd": record.u, "pos": record.y, "ref": record.r},
    )
    res = identify_file(path, columns="t=time,u=cmd,y=pos,r=ref")
    assert res["columns"]["u"] == "cmd" and res["m"] == pytest.approx(0.5, rel=0.02)
    with pytest.raises(CsvFormatError, match="missing column"):
        identify_file(path)
    with pytest.raises(CsvFormatError, match="NAME=COLUMN"):
        identify_file(path, columns="t=time,u")
    with pytest.raises(CsvFormatError, match="unknown name"):
        identify_file(path, columns="q=time")


def test_without_reference_says_what_it_assumed(tmp_path: Path, record: Any) -> None:
    n = record.y.size
    path = write_columns(
        tmp_path / "noref.csv", {"t": np.arange(n) * T, "u": record.u, "y": record.y}
    )
    res = identify_file(path)
    assert res["instruments"] == "open-loop"
    assert any("assumed open loop" in note for note in res["notes"])


def test_gap_in_export_is_named(tmp_path: Path, record: Any) -> None:
    n = record.y.size
    y, u, r = record.y.tolist(), record.u.tolist(), record.r.tolist()
    path = tmp_path / "gap.csv"
    lines = ["t,u,y,r"] + [
        f"{k * T!r},{'' if k == 300 else repr(u[k])},{y[k]!r},{r[k]!r}" for k in range(n)
    ]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(CsvFormatError, match=r"line 302: column 'u' is empty"):
        identify_file(path)


def test_cli_json_with_columns_and_sigma(tmp_path: Path, record: Any) -> None:
    path = _export(tmp_path / "m1.csv", record)
    p = subprocess.run(
        [sys.executable, "-m", "vcmrig", "identify", str(path), "--json"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["method"] == "default" and out["config"]["method"] == "clriv"
    assert set(out["sigma"]) >= {"K", "Tm", "m", "b"}
    p = subprocess.run(
        [sys.executable, "-m", "vcmrig", "identify", str(path), "--columns", "u"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 2 and "NAME=COLUMN" in p.stderr


def test_feedforward_record_switches_to_the_online_default(tmp_path: Path) -> None:
    from tests.ident_family import CELLS

    cell = next(c for c in CELLS if c.name == "ff_on")
    path = _export(tmp_path / "ff.csv", generate(cell, 0))
    res = identify_file(path)
    assert any("Coulomb feedforward" in n for n in res["notes"])
    assert res["config"]["method"] == "rive" and "offline_estimate" in res
    assert res["m"] == pytest.approx(0.5, rel=0.02)
    assert res["b"] == pytest.approx(5.0, rel=0.10)
    pure = identify_file(path, method="clriv")
    assert pure["config"]["method"] == "clriv" and pure["coulomb_feedforward"] > 0.01
