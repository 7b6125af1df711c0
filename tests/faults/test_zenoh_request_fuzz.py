"""Fuzzed Zenoh request payloads against the real processes: every query is answered with a
Reply, degenerate numbers and unknown fields are refused, no process dies, and the stack is
operational again after a reset (a valid fuzzed request may legitimately change gains)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import load_settings

from tests.faults.faultstack import FaultStack

pytestmark = pytest.mark.integration

NASTY_FLOATS = st.sampled_from(
    [5e-324, -5e-324, 1e-12, 0.0, -0.0, 1e300, -1e300, math.nan, math.inf, -math.inf, 0.8, 1.0]
)
VALUES = st.one_of(
    NASTY_FLOATS,
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**63), 2**63 - 1),
    st.text(max_size=8),
    st.booleans(),
    st.none(),
    st.lists(st.integers(), max_size=3),
)

OPS: dict[tuple[str, str], type[m.Msg]] = {
    ("rig", "scenario"): m.ScenarioRequest,
    ("controller", "gains"): m.GainsRequest,
    ("controller", "profile"): m.ProfileRequest,
    ("controller", "compensation"): m.CompensationRequest,
    ("controller", "move"): m.MoveRequest,
    ("controller", "openloop"): m.OpenLoopRequest,
    ("estimator", "config"): m.EstimatorConfigRequest,
}


@pytest.fixture(scope="module")
def client(stack: FaultStack) -> Iterator[RigClient]:
    c = RigClient.connect(load_settings(environ={"VCMRIG_ZENOH__PORT": str(stack.base)}))
    try:
        yield c
    finally:
        c.close()


def _ask(client: RigClient, role: str, op: str, payload: bytes) -> m.Reply:
    key = Keys("rig1").request(role, op)
    replies = list(client.session.get(key, payload=payload, timeout=10.0))
    assert replies and replies[0].ok is not None, (role, op)
    return m.CODEC.decode(replies[0].ok.payload.to_bytes(), m.Reply)


@pytest.mark.parametrize(("role", "op"), list(OPS), ids=str)
def test_fuzzed_requests_are_answered_and_kill_nothing(
    stack: FaultStack, client: RigClient, role: str, op: str
) -> None:
    cls = OPS[(role, op)]
    names = [f for f in cls.__struct_fields__ if f != "v"] + ["bogus"]
    bodies = st.dictionaries(st.sampled_from(names), VALUES, max_size=4).map(
        lambda d: {"v": cls.VERSION, **d}
    )

    def check(body: dict[str, Any]) -> None:
        reply = _ask(client, role, op, msgspec.msgpack.encode(body))
        why = ""
        try:
            why = m.validate_request(msgspec.convert(body, cls))
        except (msgspec.ValidationError, ValueError) as exc:
            why = str(exc)
        if why:  # refused before any handler: nothing changed
            assert not reply.ok and "malformed request" in reply.reason, (body, reply)

    for name in names:  # the payload that killed the rig: one degenerate number per field
        check({"v": 1, name: 5e-324})

    @settings(
        max_examples=25,
        deadline=None,
        derandomize=True,
        database=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(body=bodies)
    def run(body: dict[str, Any]) -> None:
        check(body)

    run()
    for name, proc in stack.procs.items():
        assert proc.alive(), f"{name} died:\n{proc.output()[-3000:]}"
    stack.wait_operational()
