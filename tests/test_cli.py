"""The offline command line: simulate, identify, paper — run as real subprocesses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from vcmrig.csvio import write_columns
from vcmrig.scenario import load_scenario
from vcmrig.settings import load_settings
from vcmrig.simulate import run_scenario


def _vcmrig(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "vcmrig", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        check=False,
    )


def test_simulate_json_csv_png(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    p = _vcmrig("simulate", "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["samples"] == 1200
    assert len(summary["moves"]) >= 7
    for m in summary["moves"]:
        assert {"rms_error", "max_error", "settling_time", "overshoot", "final_error"} <= set(m)
    assert summary["estimates"]["default"]["valid"]
    header = (out / "samples.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["k", "t", "y", "u", "r"]
    assert len((out / "samples.csv").read_text().splitlines()) == 1201
    for png in ("tracking.png", "parameters.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_units_si_by_default_mm_on_request(tmp_path: Path) -> None:
    """One units choice: [display] units (si) unless --units says otherwise; --json stays SI."""
    si = _vcmrig("simulate", "--out", str(tmp_path / "a"), "--no-plots")
    assert si.returncode == 0, si.stderr
    mm = _vcmrig("simulate", "--out", str(tmp_path / "b"), "--no-plots", "--units", "mm")
    assert mm.returncode == 0, mm.stderr
    head_si = si.stdout.splitlines()[1].split()
    head_mm = mm.stdout.splitlines()[1].split()
    assert head_si[1:3] == ["target", "m"] and "settle" in head_si and head_si[-1] == "m"
    assert head_mm[1:3] == ["target", "mm"] and head_mm[-1] == "um"
    row_si = si.stdout.splitlines()[2].split()
    row_mm = mm.stdout.splitlines()[2].split()
    assert float(row_mm[1]) == pytest.approx(float(row_si[1]) * 1e3)  # target
    assert float(row_mm[2]) == pytest.approx(float(row_si[2]) * 1e6, rel=1e-3)  # rms error
    env_mm = subprocess.run(
        [sys.executable, "-m", "vcmrig", "simulate", "--out", str(tmp_path / "c"), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, "VCMRIG_DISPLAY__UNITS": "mm"},
    )
    assert env_mm.stdout.splitlines()[1].split()[1:3] == ["target", "mm"], env_mm.stderr
    bad = _vcmrig("simulate", "--out", str(tmp_path / "d"), "--units", "inch")
    assert bad.returncode == 2 and "--units" in bad.stderr


def test_simulate_bad_scenario_and_config(tmp_path: Path) -> None:
    p = _vcmrig("simulate", "--scenario", "no_such_scenario", "--out", str(tmp_path))
    assert p.returncode == 2 and "unknown scenario" in p.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nm = -3\n")
    p = _vcmrig("simulate", "--config", str(bad), "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and "plant.m" in p.stderr
    assert not (tmp_path / "x").exists()
    sc = tmp_path / "sc.toml"
    sc.write_text('[[moves]]\ntarget = 0.01\nprofile = "zigzag"\n')
    p = _vcmrig("simulate", "--scenario", str(sc), "--out", str(tmp_path / "y"))
    assert p.returncode == 2 and "moves.0.profile" in p.stderr


@pytest.fixture(scope="module")
def recorded_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = run_scenario(load_settings(environ={}), load_scenario("default"))
    res = run.result
    path = tmp_path_factory.mktemp("rec") / "rec.csv"
    write_columns(path, {"t": res.t, "u": res.u, "y": res.y, "r": res.r})
    return path


def test_identify_json_recovers_mass(recorded_csv: Path) -> None:
    p = _vcmrig("identify", str(recorded_csv), "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    for key in ("a1", "a2", "b1", "b2", "K", "Tm", "m", "b"):
        assert isinstance(res[key], float), key
    assert res["m"] == pytest.approx(0.5, rel=0.02)
    assert res["b"] == pytest.approx(5.0, rel=0.10)
    assert res["T"] == pytest.approx(1e-3)
    rls = json.loads(_vcmrig("identify", str(recorded_csv), "--json", "--method", "rls").stdout)
    assert rls["method"] == "rls"
    assert abs(rls["b"] - 5.0) > abs(res["b"] - 5.0)


def test_identify_without_reference_column(tmp_path: Path, recorded_csv: Path) -> None:
    lines = recorded_csv.read_text().splitlines()
    path = tmp_path / "noref.csv"
    path.write_text("\n".join(",".join(line.split(",")[:3]) for line in lines) + "\n")
    p = _vcmrig("identify", str(path), "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["m"] == pytest.approx(0.5, rel=0.02)
    # a reference-driven method needs r: it says so and falls back to the auxiliary model
    p = _vcmrig("identify", str(path), "--json", "--method", "rive_reference")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["notes"] and "reference" in res["notes"][0]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("t,u\n0,1\n", "missing column"),
        ("t,u,y\n" + "".join(f"{k * 1e-3},0,0\n" for k in range(5)), "data rows"),
        (
            "t,u,y\n" + "".join(f"{k * 1e-3},0,{'nan' if k == 30 else 0}\n" for k in range(50)),
            "non-finite",
        ),
        (
            "t,u,y\n" + "".join(f"{k * 1e-3},0,{'x' if k == 30 else 0}\n" for k in range(50)),
            "not a number",
        ),
        ("t,u,y\n" + "".join(f"{(k + (k > 25)) * 1e-3},0,0\n" for k in range(50)), "non-uniform"),
        ("", "empty file"),
    ],
)
def test_identify_bad_files_exit_2(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    p = _vcmrig("identify", str(path), "--json")
    assert p.returncode == 2
    assert message in p.stderr
    assert p.stdout == ""


def test_identify_bad_arguments(recorded_csv: Path, tmp_path: Path) -> None:
    assert _vcmrig("identify", str(tmp_path / "missing.csv")).returncode == 2
    p = _vcmrig("identify", str(recorded_csv), "--method", "magic")
    assert p.returncode == 2 and "unknown method" in p.stderr
    p = _vcmrig("identify", str(recorded_csv), "--lambda", "1.5")
    assert p.returncode == 2 and "lam" in p.stderr
    p = _vcmrig("identify", str(recorded_csv), "--ka", "-1")
    assert p.returncode == 2 and "--ka" in p.stderr


@pytest.mark.slow
def test_paper_regenerates_figures_and_table(tmp_path: Path) -> None:
    p = _vcmrig("paper", "--out", str(tmp_path), "--quick")
    assert p.returncode == 0, p.stderr
    for name in ("fig5_convergence.png", "fig6_tracking.png", "payload_step.png", "paper.md"):
        assert (tmp_path / name).exists(), name
    data = json.loads((tmp_path / "paper.json").read_text())
    comp = data["compensation_rms_error_m"]
    assert comp["true-parameter feedforward"] < comp["PID only"] / 20
    white = data["estimators"]["white 1 um"]
    assert abs(white["default"]["b_err_pct_mean"]) < abs(white["rls"]["b_err_pct_mean"])
    assert np.isfinite(white["default"]["m_err_pct_maxabs"])
    # Fig. 5 shows every estimator's m error (RLS's bias beside the consistent default)
    fig5 = data["fig5"]
    assert {"default", "rls", "rive_paper"} <= set(fig5)
    final = {name: e["m_abs_err_pct"][-1] for name, e in fig5.items()}
    assert final["default"] < final["rls"], final
    # Fig. 6 overlays the same moves PID only, which track visibly worse
    rms = data["fig6"]["rms_error_um"]
    assert rms["pid_only"] > 5 * rms["adaptive"], rms


def test_frf_command_writes_json_and_bode_plots(tmp_path: Path) -> None:
    from vcmrig.cli import main

    assert main(["frf", "--out", str(tmp_path), "--periods", "3"]) == 0
    data = json.loads((tmp_path / "frf.json").read_text())
    assert data["measured_metrics"]["phase_margin_deg"] > 30
    for name in ("P", "S", "T"):
        assert (tmp_path / f"bode_{name}.png").stat().st_size > 10_000
    assert main(["frf", "--f-hi", "900", "--out", str(tmp_path)]) == 2


def test_sequence_statistics_table_in_the_chosen_units() -> None:
    """``vcmrig sequence --units mm``: errors in um, times in ms (the API's result is SI)."""
    from vcmrig.api.seqcli import format_statistics

    st = {"n": 2, "n_pass": 2, "passed": True, "mean": 1.5e-6, "p95": 2e-6, "worst": 2e-6}
    result = {
        "statistics": {
            "units": {"rms_error": "m", "settling_time": "s"},
            "overall": {"rms_error": st, "settling_time": {**st, "mean": 0.012, "limit": 0.05}},
        },
        "passed": True,
    }
    si, mm = format_statistics(result), format_statistics(result, "mm")
    assert "1.5e-06 m" in si and "0.012 s" in si
    assert "1.5 um" in mm and "12 ms" in mm and "50 ms" in mm and "PASSED" in mm
