"""The one move reducer (vcmrig.core.lifecycle): examples and Hypothesis invariants."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.lifecycle import (
    MOVE_STATES,
    LifecycleError,
    MoveIds,
    MoveLife,
    advance,
    allowed,
)

RANK = {"queued": 0, "running": 1, "done": 2, "aborted": 2, "failed": 2}


def test_a_move_goes_queued_running_done() -> None:
    life = advance(None, "m1", "queued", 10)
    assert life == MoveLife("m1", "queued", k_queued=10)
    life = advance(life, "m1", "running", 12)
    life = advance(life, "m1", "running", 13)  # a status sample after the event: no change
    assert (life.state, life.k_start) == ("running", 12)
    life = advance(life, "m1", "done", 80, "ignored for done")
    assert life == MoveLife("m1", "done", 10, 12, 80, None) and life.final


def test_impossible_transitions_are_refused_and_change_nothing() -> None:
    done = advance(advance(None, "m1", "running", 5), "m1", "done", 9)
    for to in ("queued", "running", "aborted", "failed"):
        with pytest.raises(LifecycleError, match=f"done -> {to} is impossible"):
            advance(done, "m1", to, 10)  # type: ignore[arg-type]
    running = advance(None, "m2", "running", 5)
    with pytest.raises(LifecycleError, match="running -> queued"):
        advance(running, "m2", "queued", 6)
    with pytest.raises(ValueError, match="unknown move state"):
        advance(running, "m2", "paused", 6)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="given for move"):
        advance(running, "m3", "done", 6)


def test_a_fault_refines_the_abort_at_the_same_sample_only() -> None:
    aborted = advance(advance(None, "m1", "running", 5), "m1", "aborted", 40, "following error")
    failed = advance(aborted, "m1", "failed", 40, "following error")
    assert (failed.state, failed.k_end, failed.reason) == ("failed", 40, "following error")
    with pytest.raises(LifecycleError):
        advance(aborted, "m1", "failed", 41, "a later fault")
    assert allowed(None, "failed") and not allowed("failed", "aborted", same_k=True)


def test_a_move_first_seen_late_is_taken_as_it_is() -> None:
    """A late joiner (an API or recorder started mid-move) or a dropped event."""
    assert advance(None, "m1", "done", 50) == MoveLife("m1", "done", k_end=50)
    queued = advance(None, "m2", "queued", 3)
    assert advance(queued, "m2", "done", 50).state == "done"  # move_started lost
    cleared = advance(queued, "m2", "aborted", 7, "cleared from the queue by move_aborted")
    assert cleared.reason == "cleared from the queue by move_aborted" and cleared.k_start is None


steps = st.lists(
    st.tuples(st.sampled_from(MOVE_STATES), st.integers(0, 30), st.sampled_from([None, "why"])),
    max_size=12,
)


@settings(max_examples=400, deadline=None)
@given(steps)
def test_reducer_invariants(seq: list[tuple[str, int, str | None]]) -> None:
    """Whatever the event stream: states never go back, an end is final (but for the one
    refinement), a refused transition changes nothing, the sample stamps are set once and in
    order, and only aborted/failed moves carry a reason."""
    life: MoveLife | None = None
    for to, k, reason in seq:
        before = life
        try:
            life = advance(life, "m1", to, k, reason)  # type: ignore[arg-type]
        except LifecycleError:
            assert before is not None and not allowed(
                before.state,
                to,
                same_k=before.k_end == k,  # type: ignore[arg-type]
            )
            life = before
            continue
        assert life.move_id == "m1"
        if before is not None:
            assert RANK[life.state] >= RANK[before.state]
            if before.final:
                assert life.state == before.state or (before.state, life.state) == (
                    "aborted",
                    "failed",
                )
                assert life.k_end == before.k_end
            for stamp in ("k_queued", "k_start", "k_end"):
                old = getattr(before, stamp)
                assert old is None or getattr(life, stamp) == old  # set once
        assert (life.k_end is not None) == life.final  # every sample index is given here
        if life.state == "running":
            assert life.k_start is not None
        if life.state in ("queued", "running", "done"):
            assert life.reason is None


# ------------------------------------------------------------------ the one move-id allocator
def test_move_ids_count_across_kinds_and_never_repeat() -> None:
    ids = MoveIds("rig1-abc-")
    assert [ids.new("m"), ids.new("ol"), ids.new("m"), ids.new("x")] == [
        "rig1-abc-m1", "rig1-abc-ol2", "rig1-abc-m3", "rig1-abc-x4",
    ]  # fmt: skip
    assert ids.used("rig1-abc-ol2") and not ids.used("rig1-abc-m2")
    assert ids.claim("rig1-abc-m5") and not ids.claim("rig1-abc-m5")  # a caller's id, once
    assert ids.new() == "rig1-abc-m6"  # skips the claimed one
    assert not ids.claim("rig1-abc-m6") and ids.count == 6
    assert MoveIds().new() == "m1"  # the in-process loop's ids


def test_one_allocator_shared_by_the_servos_of_a_controller_process() -> None:
    """A controller builds a new servo for every rig run: with the process's allocator the
    numbering goes on and an id of the earlier run is still refused."""
    from vcmrig.core.servo import MoveRequest, ServoConfig, ServoController

    ids = MoveIds("rig1-0a1b2c3d4e-")
    first = ServoController(ServoConfig(), 1e-3, ids=ids)
    d1 = first.request_move(MoveRequest(0.001, duration=0.05), 0)
    second = ServoController(ServoConfig(), 1e-3, initial_position=0.0, ids=ids)  # a new rig run
    d2 = second.request_move(MoveRequest(0.001, duration=0.05), 0)
    assert (d1.move_id, d2.move_id) == ("rig1-0a1b2c3d4e-m1", "rig1-0a1b2c3d4e-m2")
    again = second.request_move(MoveRequest(0.0, duration=0.05, move_id=d1.move_id), 0)
    assert not again.accepted and again.code == "invalid" and "already used" in again.reason
    # two processes (two boots) never meet: their prefixes differ
    other = ServoController(ServoConfig(), 1e-3, ids=MoveIds("rig1-ffeeddccbb-"))
    assert other.request_move(MoveRequest(0.001, duration=0.05), 0).move_id == "rig1-ffeeddccbb-m1"
    assert ServoController(ServoConfig(), 1e-3).request_move(
        MoveRequest(0.001, duration=0.05), 0
    ).move_id == "m1"  # fmt: skip
