"""``vcmrig experiment friction|ab|frf|sequence``: the experiment procedures driven by the command
line over plain Zenoh (no API, no recorder), against real rig and controller processes on
127.0.0.1 (the rig in lock-step held to 1 kHz, as the API tests run: moves take their real time,
and a stalled host delays a sample instead of holding a command)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from vcmrig.runtime.ops import RigClient

from tests.runtime.rtstack import Stack
from tests.support.experiments import assert_frf_matches_truth, assert_friction_matches_truth
from tests.support.procs import ROOT, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    st = Stack(tmp_path_factory.mktemp("experiment-cli"))
    st.env["VCMRIG_RUNTIME__LOCKSTEP_MAX_RATE_HZ"] = "1000"
    # the experiments exercise the procedures, not the adaptation: the nominal model, and no
    # estimator (lock-step with adaptation on would wait for each parameter set)
    st.env["VCMRIG_COMPENSATION__ADAPTIVE"] = "false"
    ok = False
    try:
        st.start("rig", "--lockstep")
        st.start("controller")
        ok = True
        yield st
    finally:
        st.close()
        if not ok:
            print("\n===== process logs =====\n" + st.dump())


@pytest.fixture(scope="module")
def client(stack: Stack) -> Iterator[RigClient]:
    c = RigClient.connect(stack.settings())
    try:
        # READY controller comes before it has seen the rig (its status is then "no rig", without
        # the servo's counters): the tests start once it drives the rig
        wait_until(
            lambda: (r := c.status()).ok and "counters" in r.data, 30, "the controller's servo"
        )
        yield c
    finally:
        c.close()


def _cli(stack: Stack, *args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "vcmrig", "experiment", args[0], *stack.args(), *args[1:]]
    return subprocess.run(
        argv, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=stack.env, check=False
    )


def _json(p: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    assert p.stdout.strip(), p.stderr
    out: dict[str, Any] = json.loads(p.stdout.strip().splitlines()[-1])
    return out


def _prefix(client: RigClient) -> str:
    reply = client.status()
    assert reply.ok, reply.reason
    return str(reply.data["move_id_prefix"])


def _compensation(client: RigClient) -> dict[str, Any]:
    reply = client.status()
    assert reply.ok, reply.reason
    return dict(reply.data["compensation"])


def test_bad_request_is_exit_2_naming_the_field_and_nothing_runs(
    stack: Stack, client: RigClient
) -> None:
    before = client.status().data["counters"]["moves_accepted"]
    p = _cli(stack, "friction", "--distance", "5")
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "distance" in p.stderr, p.stderr
    p = _cli(stack, "ab", "--request", '{"moves": []}')
    assert p.returncode == 2 and "moves" in p.stderr, p.stderr
    p = _cli(stack, "sequence", "--scenario", "no_such_scenario")
    assert p.returncode == 2 and "no_such_scenario" in p.stderr, p.stderr
    assert client.status().data["counters"]["moves_accepted"] == before


def test_sequence_runs_every_move_and_judges_the_limits(stack: Stack, client: RigClient) -> None:
    prefix = _prefix(client)
    p = _cli(
        stack, "sequence", "--step", "0.002:0.05:0.02", "--step", "0:0.05", "--repeats", "2",
        "--limit", "max_error=0.001", "--json",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = _json(p)
    res = out["result"]
    ids = [r["move_id"] for r in res["moves"]]
    assert len(ids) == len(set(ids)) == 4
    assert all(i.startswith(prefix) for i in ids), (prefix, ids)  # named by the controller
    assert [(r["step"], r["repeat"]) for r in res["moves"]] == [(0, 0), (1, 0), (0, 1), (1, 1)]
    for r in res["moves"]:
        assert r["controller"]["settled"] is True, r
        assert 0.0 <= r["max_error"] < 0.001, r
    assert out["ok"] is True and res["passed"] is True
    assert res["statistics"]["overall"]["max_error"]["n"] == 4
    # an impossible limit: the same run fails the cycle test (exit 1), every move still done
    p = _cli(stack, "sequence", "--step", "0.001:0.05", "--limit", "max_error=1e-12")
    assert p.returncode == 1, p.stderr
    assert "FAILED" in p.stdout and "sequence: done" in p.stdout, p.stdout


def test_ab_compensation_both_metric_sets_and_flags_restored(
    stack: Stack, client: RigClient
) -> None:
    before = _compensation(client)
    p = _cli(stack, "ab", "--move", "0.002:0.1", "--move", "0:0.1", "--json")
    assert p.returncode == 0, p.stderr
    res = _json(p)["result"]
    a, b = res["variants"]["A"], res["variants"]["B"]
    assert len(a["moves"]) == len(b["moves"]) == 2
    # the pre-check ran (these stacks run without the following-error limit: nothing to check)
    assert res["precheck"] == {
        "limit": 0.0, "margin": 0.8, "predicted_max_error": {}, "checked": False,
    }  # fmt: skip
    # feedforward compensation reduces the tracking error clearly (as through the API)
    assert b["mean"]["rms_error"] < 0.7 * a["mean"]["rms_error"], (a["mean"], b["mean"])
    assert _compensation(client) == before


def test_friction_recovers_coulomb_b_and_breakaway(stack: Stack, client: RigClient) -> None:
    """The API's friction test, from the command line: the same procedure and bounds."""
    before = _compensation(client)
    p = _cli(
        stack, "friction", "--velocities", "0.02", "0.05", "0.1", "0.2", "--distance", "0.04",
        "--json",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    res = _json(p)["result"]
    assert_friction_matches_truth(res)
    assert len(res["points"]) == 8
    assert _compensation(client) == before
    # the progress went to stderr, in order
    p_text = _cli(stack, "friction", "--velocities", "0.05", "0.1", "--distance", "0.02")
    assert p_text.returncode == 0, p_text.stderr
    shares = [float(line.split("%")[0]) for line in p_text.stderr.splitlines() if "%" in line]
    assert shares and shares == sorted(shares), p_text.stderr
    assert "friction: done" in p_text.stdout and "Coulomb" in p_text.stdout


def test_frf_live_matches_the_true_plant(stack: Stack, client: RigClient, tmp_path: Path) -> None:
    """One excitation move on the live controller: the plant FRF from the captured samples
    agrees with the emulator's true G(z) above 10 Hz, as through the API."""
    out_file = tmp_path / "frf.json"
    p = _cli(
        stack, "frf", "--amplitude", "40e-6", "--periods", "4", "--out", str(out_file), "--json"
    )
    assert p.returncode == 0, p.stderr
    res = _json(p)["result"]
    assert json.loads(out_file.read_text())["result"] == res
    assert res["source"] == "live" and res["move_id"].startswith(_prefix(client))
    assert_frf_matches_truth(res)
    assert _compensation(client)["inertia"] is True  # restored


def test_ctrl_c_cancels_aborts_the_move_and_restores(stack: Stack, client: RigClient) -> None:
    before = _compensation(client)
    argv = [sys.executable, "-m", "vcmrig", "experiment", "sequence", *stack.args(),
            "--step", "0.004:3.0", "--repeats", "3"]  # fmt: skip
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=stack.env
    )
    try:
        wait_until(lambda: client.status().data.get("state") == "moving", 60, "the first move")
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "cancelled" in err, err
    # the move was aborted at once (it had seconds to go), nothing queued after it
    wait_until(lambda: client.status().data.get("state") == "idle", 10, "the abort")
    st = client.status().data
    assert st["counters"]["moves_aborted"] >= 1 and not st["queued_ids"], st
    assert _compensation(client) == before
