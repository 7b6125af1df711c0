"""The recorder's stream gate (recorder/recovery.py) on synthetic streams: in-order delivery,
holes asked for once, held samples released by the answer or the deadline, counters."""

from __future__ import annotations

from typing import Any

from vcmrig.recorder.recovery import Hole, StreamGate, Unit


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _gate(
    step: int = 1, recovery: bool = True, epoch_in_message: bool = True
) -> tuple[StreamGate, list[int], list[Hole], Clock]:
    got: list[int] = []
    asked: list[Hole] = []
    clock = Clock()

    def deliver(_epoch: int | None, units: list[Unit]) -> None:
        got.extend(k for k, _ in units)

    ask = asked.append if recovery else None
    gate = StreamGate("s", step, deliver, ask, 3.0, clock, epoch_in_message=epoch_in_message)
    return gate, got, asked, clock


def _units(ks: range) -> list[tuple[int, Any]]:
    return [(k, f"s{k}") for k in ks]


def test_in_order_stream_passes_through() -> None:
    gate, got, asked, _ = _gate()
    for b in range(5):
        gate.offer(7, _units(range(b * 20, b * 20 + 20)))
    assert got == list(range(100)) and not asked and gate.stats.holes == 0


def test_hole_is_held_until_the_history_answers_then_delivered_in_order() -> None:
    gate, got, asked, _ = _gate()
    gate.offer(7, _units(range(0, 20)))
    gate.offer(7, _units(range(60, 80)))  # 20..59 lost
    gate.offer(7, _units(range(80, 100)))
    assert got == list(range(20)) and gate.pending
    (hole,) = asked
    assert (hole.epoch, hole.k_from, hole.k_to, hole.expected) == (7, 20, 59, 40)
    # the answer comes as whole blocks: what lies outside the hole is ignored
    gate.recovered(hole.id, _units(range(0, 60)))
    assert got == list(range(100)) and not gate.pending
    assert (gate.stats.recovered, gate.stats.unrecoverable, gate.stats.holes) == (40, 0, 1)


def test_part_older_than_the_cache_is_unrecoverable_and_stays_a_hole() -> None:
    gate, got, asked, _ = _gate()
    gate.offer(7, _units(range(0, 20)))
    gate.offer(7, _units(range(100, 120)))
    gate.recovered(asked[0].id, _units(range(80, 100)))  # the cache starts at 80
    assert got == [*range(20), *range(80, 120)]
    assert (gate.stats.recovered, gate.stats.unrecoverable) == (20, 60)


def test_second_hole_among_the_held_samples_is_asked_after_the_first() -> None:
    gate, got, asked, _ = _gate()
    gate.offer(7, _units(range(0, 20)))
    gate.offer(7, _units(range(40, 60)))
    gate.offer(7, _units(range(80, 100)))
    assert len(asked) == 1
    gate.recovered(asked[0].id, _units(range(20, 40)))
    assert len(asked) == 2 and (asked[1].k_from, asked[1].k_to) == (60, 79)
    gate.recovered(asked[1].id, [])  # nothing held any more
    assert got == [*range(60), *range(80, 100)]
    assert (gate.stats.holes, gate.stats.recovered, gate.stats.unrecoverable) == (2, 20, 20)


def test_deadline_gives_up_and_a_late_answer_is_ignored() -> None:
    gate, got, asked, clock = _gate()
    gate.offer(7, _units(range(0, 20)))
    gate.offer(7, _units(range(40, 60)))
    clock.t = 2.0
    gate.expire()
    assert gate.pending
    clock.t = 3.5
    gate.expire()
    assert not gate.pending and got == [*range(20), *range(40, 60)]
    gate.recovered(asked[0].id, _units(range(20, 40)))
    assert got == [*range(20), *range(40, 60)] and gate.stats.unrecoverable == 20


def test_new_rig_run_gives_up_the_hole_and_restarts() -> None:
    gate, got, _asked, _ = _gate()
    gate.offer(7, _units(range(0, 20)))
    gate.offer(7, _units(range(40, 60)))
    gate.offer(8, _units(range(0, 20)))  # the rig restarted
    assert not gate.pending and got == [*range(20), *range(40, 60), *range(20)]
    assert gate.stats.unrecoverable == 20


def test_stale_trace_block_is_dropped_sparse_stream_going_back_is_a_new_run() -> None:
    gate, got, asked, _ = _gate()
    gate.offer(7, _units(range(0, 40)))
    gate.offer(7, _units(range(20, 40)))  # stale (same run)
    gate.offer(7, _units(range(40, 60)))
    assert got == list(range(60)) and not asked
    sparse, got2, asked2, _ = _gate(step=20, epoch_in_message=False)
    for k in (19, 39, 59, 19, 39):  # the rig restarted before the recorder saw its new epoch
        sparse.offer(7, [(k, b"")])
    assert got2 == [19, 39, 59, 19, 39] and not asked2 and sparse.stats.holes == 0


def test_sparse_stream_step_and_recovery_off() -> None:
    gate, got, asked, _ = _gate(step=20, recovery=False, epoch_in_message=False)
    for k in (19, 39, 99, 119):  # 59 and 79 lost
        gate.offer(7, [(k, b"")])
    assert got == [19, 39, 99, 119] and not asked
    assert (gate.stats.holes, gate.stats.unrecoverable) == (1, 2)
