"""Every shipped estimator gives values on the live stack during moves, and holds them at rest.

Real rig / controller / estimator processes over Zenoh on 127.0.0.1 (issue 12: on the live stack
``rls`` stayed invalid and ``rive_paper`` kept resetting, because at rest the regressor carries no
information; the excitation monitor stops the regression there).
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from rtstack import Collector, Stack, wait_for
from test_runtime_stack import wait_running
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys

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
        wait_for(lambda: all(_last(params, n) for n in NAMES), 10, "params of every estimator")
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

        wait_for(all_held, 10, "every estimator at rest after the moves")
        held = {n: _last(params, n) for n in NAMES}
        for n, p in held.items():
            assert p.valid, (n, p.reason, p.health)
            assert math.isfinite(p.m) and 0.05 < p.m < 5.0, (n, p.m)
            assert math.isfinite(p.sigma_m) and p.sigma_m > 0.0, (n, p.sigma_m)
            assert p.idle_k >= 0
        k0 = max(p.k for p in held.values())
        wait_for(lambda: min(_last(params, n).k for n in NAMES) > k0 + 1000, 10, "1 s at rest")
        for n in NAMES:
            later = _last(params, n)
            assert not later.excited
            assert (later.m, later.b, later.updates) == (held[n].m, held[n].b, held[n].updates)
        # the consistent default is close to the emulator's 0.5 kg
        assert abs(held["default"].m - 0.5) < 0.1
    finally:
        params.close()
