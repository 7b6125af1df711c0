"""The one move reducer (vcmrig.core.lifecycle): examples and Hypothesis invariants."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.lifecycle import (
    MOVE_STATES,
    LifecycleError,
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
