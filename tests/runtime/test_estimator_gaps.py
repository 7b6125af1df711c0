"""Lost trace blocks reach the estimator as a gap: it restarts its signal histories there, so no
regression row spans the gap (fed as contiguous, one dropped block biased m by ~25 %:
tests/test_estimators.py).

A real ``vcmrig estimator`` process over Zenoh on 127.0.0.1; the test is the rig: it publishes
``rig/trace`` blocks of a simulated closed-loop run (tests/_closed_loop.py), leaving some blocks
out, and compares the estimator's result with the core estimator fed the same samples with a
``restart()`` at each gap.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from vcmrig.core.estimators import DEFAULT_ESTIMATOR, make_estimator
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys

from tests._closed_loop import KA, KBEMF, KF, T, closed_loop, plant_params
from tests.runtime.rtstack import Stack
from tests.support.procs import wait_until

pytestmark = pytest.mark.integration
BLOCK = 20
DROPPED = (15, 27, 40, 52)  # block indices left out (mid-motion)


def _status(c: Any) -> dict[str, Any]:
    reply = c.request("estimator", "status")
    assert reply.ok, reply
    return dict(reply.data)


def test_the_estimator_restarts_at_a_gap_instead_of_spanning_it(
    stack: Stack, client_of: Any
) -> None:
    d = closed_loop(1400, 5, plant_params("white", 1e-6, 1e-6))
    n = len(d.y) // BLOCK * BLOCK
    blocks = [range(i, i + BLOCK) for i in range(0, n, BLOCK)]
    stack.start("estimator")
    c = client_of()
    wait_until(lambda: _status(c)["k"] == -1, 20, "the estimator to answer")
    pub = c.session.declare_publisher(Keys(stack.rig_id).rig_trace)
    sent = 0
    try:
        for i, ks in enumerate(blocks):
            if i in DROPPED:
                continue
            rows = [
                m.RigState(k=k, t=k * T, y=float(d.y[k]), u=float(d.u[k]), flags=0, epoch=7)
                for k in ks
            ]
            pub.put(m.CODEC.encode(m.RigTrace(rows=rows)))
            sent += BLOCK
        st = wait_until(
            lambda: (s := _status(c))["samples"] == sent and s["backlog"] == 0 and s,
            30,
            f"the estimator to take {sent} samples",
        )
    finally:
        pub.undeclare()
    assert st["gaps"] == len(DROPPED), st
    # the core estimator, fed the same samples with a restart at each gap
    ref = make_estimator(DEFAULT_ESTIMATOR, T)
    for i, ks in enumerate(blocks):
        if i in DROPPED:
            continue
        if i and i - 1 in DROPPED:
            ref.restart()
        ref.update_many(d.y[ks.start : ks.stop], d.u[ks.start : ks.stop])
    want = ref.estimate(KA, KF, KBEMF)
    live = next(e for e in st["estimators"] if e["name"] == "default")
    assert live["updates"] == ref.n_updates, (live, ref.n_updates)
    np.testing.assert_allclose([live["m"], live["b"]], [want.m, want.b], rtol=1e-9)
    assert abs(live["m"] - 0.5) < 0.05 * 0.5, live  # and it is right (spanned: ~25 % off)
