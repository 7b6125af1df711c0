"""The fleet plan of ``vcmrig up --rigs N`` and the per-rig API paths (no processes)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from vcmrig.api.routes.rigs import per_rig_path
from vcmrig.runtime.supervisor import fleet_ids, fleet_plan
from vcmrig.settings import load_settings


def test_fleet_ids_from_the_rig_id() -> None:
    assert fleet_ids("rig1", 3) == ["rig1", "rig2", "rig3"]
    assert fleet_ids("axis", 2) == ["axis1", "axis2"]
    assert fleet_ids("7", 1) == ["rig1"]
    with pytest.raises(ValueError, match="at least 1"):
        fleet_ids("rig1", 0)


def test_fleet_plan_router_first_client_mode_distinct_ids() -> None:
    s = load_settings(environ={}, zenoh={"router": "tcp/127.0.0.1:17446"})
    plan = fleet_plan(s, 2, estimator=False, extras=("recorder", "api"))
    assert [(c.role, c.label) for c in plan] == [
        ("router", ""),
        ("rig", "rig1/rig"),
        ("controller", "rig1/controller"),
        ("rig", "rig2/rig"),
        ("controller", "rig2/controller"),
        ("recorder", ""),
        ("api", ""),
    ]
    for c in plan[1:]:
        assert c.env["VCMRIG_ZENOH__MODE"] == "client"
        assert c.env["VCMRIG_ZENOH__ROUTER"] == "tcp/127.0.0.1:17446"
    assert plan[3].env["VCMRIG_RIG__ID"] == "rig2"
    assert plan[-1].env["VCMRIG_RIG__ID"] == "rig1"  # the API's default rig is the first
    assert plan[0].env == {}


def test_per_rig_paths() -> None:
    assert per_rig_path("/api/rig") == "/api/rigs/{rig}"
    assert per_rig_path("/api/rig/estop") == "/api/rigs/{rig}/estop"
    assert per_rig_path("/api/moves/{move_id}") == "/api/rigs/{rig}/moves/{move_id}"
    assert per_rig_path("/api/rigsx") == "/api/rigs/{rig}/rigsx"
    with pytest.raises(ValueError):
        per_rig_path("/ws/telemetry")


def test_up_refuses_zero_rigs() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "vcmrig", "up", "--rigs", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--rigs must be at least 1" in r.stderr


def test_shutdown_stops_the_axis_side_first_then_recorders_then_the_router() -> None:
    from vcmrig.runtime.supervisor import Child, shutdown_phases

    roles = ["router", "rig", "controller", "estimator", "rig", "controller", "recorder", "api"]
    children = [Child(role, [], {}, label=f"{role}{i}") for i, role in enumerate(roles)]
    phases = [[ch.name for ch in phase] for phase in shutdown_phases(children)]
    assert phases == [
        ["api7", "controller5", "rig4", "estimator3", "controller2", "rig1"],
        ["recorder6"],
        ["router0"],
    ]
    assert shutdown_phases(children[1:4]) == [list(reversed(children[1:4]))]
