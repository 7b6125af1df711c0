"""Every shipped estimator gives values on the live stack during moves, and holds them at rest.

Real rig / controller / estimator processes over Zenoh on 127.0.0.1 (issue 12: on the live stack
``rls`` stayed invalid and ``rive_paper`` kept resetting, because at rest the regressor carries no
information; the excitation monitor stops the regression there).
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys

from tests.runtime.rtstack import Collector, Stack
from tests.runtime.test_runtime_stack import wait_running
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration
NAMES = ("default", "rls", "rive_paper")


def _last(params: Collector, name: str) -> Any:
    for p in reversed(list(params.items)):
        if p.name == name:
            return p
    return None


def test_all_estimators_valid_after_moves_and_held_at_rest(stack: Stack, client_of: Any) -> None:
    stack.services()
    c = client_of()
    wait_running(c)
    params = Collector(c.session, Keys(stack.rig_id).params_all, m.EstimatorParams)
    try:
        # idle first, as a new user's stack is: nothing learnt, nothing drifts
        wait_until(lambda: all(_last(params, n) for n in NAMES), 10, "params of every estimator")
        for n in NAMES:
            p = _last(params, n)
            assert not p.excited and p.excitation.startswith("at rest"), p
        c.watch_events()
        for target in (0.005, -0.005, 0.01, 0.0, 0.005, 0.0):
            reply = c.move(target, profile="cubic", duration=0.08)
            assert reply.ok, reply.reason
            ev = c.wait_move(reply.data["move_id"], 10)
            assert ev is not None and ev.kind == "move_done", ev
        excited_seen = {p.name for p in list(params.items) if p.excited}
        assert excited_seen == set(NAMES)

        def all_held() -> bool:
            last = [_last(params, n) for n in NAMES]
            return all(p is not None and not p.excited for p in last)

        wait_until(all_held, 10, "every estimator at rest after the moves")
        held = {n: _last(params, n) for n in NAMES}
        for n, p in held.items():
            assert p.valid, (n, p.reason, p.health)
            assert math.isfinite(p.m) and 0.05 < p.m < 5.0, (n, p.m)
            assert math.isfinite(p.sigma_m) and p.sigma_m > 0.0, (n, p.sigma_m)
            assert p.idle_k >= 0
        k0 = max(p.k for p in held.values())
        wait_until(lambda: min(_last(params, n).k for n in NAMES) > k0 + 1000, 10, "1 s at rest")
        for n in NAMES:
            later = _last(params, n)
            assert not later.excited
            assert (later.m, later.b, later.updates) == (held[n].m, held[n].b, held[n].updates)
        # the consistent default is close to the emulator's 0.5 kg
        assert abs(held["default"].m - 0.5) < 0.1
    finally:
        params.close()


IDLE_SCENARIO = """
[scenario]
description = "moves, then a minute at rest"
duration = 62.0
start_delay = 0.02

[[moves]]
target = 0.010
profile = "cubic"
duration = 0.05
dwell = 0.1

[[moves]]
target = -0.010
profile = "cubic"
duration = 0.05
dwell = 0.1

[[moves]]
target = 0.0
profile = "cubic"
duration = 0.05
dwell = 0.1
"""


def test_lockstep_estimates_stay_put_through_a_minute_at_rest(
    stack: Stack, client_of: Any, tmp_path: Any
) -> None:
    """Issue 12's idle check on the live processes, in lock-step so that a minute of rig time
    takes seconds: after the moves every estimator is marked at rest and its m, b stay exactly at
    their last excited values for 60 s, within physical ranges (0.1 drifted to m = 41.5 kg)."""
    scen = tmp_path / "idle.toml"
    scen.write_text(IDLE_SCENARIO)
    stack.start("controller", "--scenario", str(scen))
    stack.start("estimator")
    c = client_of()
    params = Collector(c.session, Keys(stack.rig_id).params_all, m.EstimatorParams)
    try:
        rig = stack.start("rig", "--lockstep", "--scenario", str(scen))
        wait_until(lambda: not rig.alive(), 240, "62 s of lock-step samples")
        assert rig.popen.returncode == 0
        n = 62_000
        wait_until(
            lambda: all((p := _last(params, nm)) is not None and p.k > n - 200 for nm in NAMES),
            30,
            "the estimators' last parameters",
        )
        for name in NAMES:
            mine = [p for p in params.items if p.name == name]
            excited = [p for p in mine if p.excited]
            assert excited, f"{name} never saw an exciting sample"
            k_ex = excited[-1].k
            assert k_ex < 2_000, (name, k_ex)  # the moves end within the first 0.5 s
            rest = [p for p in mine if p.k > k_ex]
            assert rest[-1].k - k_ex >= 60_000, (name, rest[-1].k, k_ex)
            first = rest[0]
            assert first.valid and 0.05 < first.m < 5.0 and 0.0 < first.b < 100.0, (name, first)
            assert all(not p.excited and p.excitation.startswith("at rest") for p in rest), name
            drift = {(p.m, p.b, p.updates) for p in rest}
            assert drift == {(first.m, first.b, first.updates)}, (name, sorted(drift)[:3])
        assert abs(_last(params, "default").m - 0.5) < 0.1
    finally:
        params.close()
