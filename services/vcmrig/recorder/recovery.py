"""Hole detection and in-order delivery of one recorded stream (no Zenoh, no I/O, no clock).

A :class:`StreamGate` sits between a stream's messages and the recorder: it hands the samples on
in ``k`` order and, when ``k`` jumps (messages dropped while the recorder or its host stalled),
asks the publisher's history for the hole (``ask``: the process shell runs the request on a worker
thread, never on a Zenoh callback) and holds what follows until the answer is in. What the answer
does not hold (older than the cache, no cache, no answer before the deadline) is counted
*unrecoverable* and simply not delivered: the recorder then stores it as a gap, as before.

Samples are ``(k, value)`` units (a trace row, or a payload as received); ``step`` is the k
distance of consecutive samples (1 for the traces, N for parameters published every N samples).
A live sample of another epoch starts a new run (a rig restart): a pending hole is given up. A
smaller ``k`` than expected is a new run too for streams whose messages carry no epoch (truth,
parameters: ``epoch_in_message`` false); for the traces, which do, it is a stale message and
dropped.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

Unit = tuple[int, Any]  # (k, value) of one sample
Deliver = Callable[[int | None, list[Unit]], None]  # (epoch, samples in k order)


@dataclass(frozen=True)
class Hole:
    """Samples ``k_from..k_to`` of rig run ``epoch`` that did not arrive (``expected`` of them)."""

    id: int
    epoch: int
    k_from: int
    k_to: int
    expected: int
    seen: float  # clock() when it was detected


@dataclass
class GateStats:
    """Per-stream counters, in samples (a controller trace row counts once)."""

    holes: int = 0
    recovered: int = 0
    unrecoverable: int = 0
    pending: int = 0  # samples of the hole being asked for now

    def as_dict(self) -> dict[str, int]:
        return {
            "holes": self.holes,
            "recovered": self.recovered,
            "unrecoverable": self.unrecoverable,
            "pending": self.pending,
        }


@dataclass
class StreamGate:
    """In-order delivery of one stream with recovery of its holes (see the module docstring)."""

    name: str
    step: int
    deliver: Deliver
    ask: Callable[[Hole], None] | None  # None: recovery off (holes are only counted)
    deadline_s: float
    clock: Callable[[], float]
    epoch_in_message: bool = True  # the traces carry their epoch; truth and parameters do not
    stats: GateStats = field(default_factory=GateStats)
    epoch: int | None = None
    next_k: int | None = None
    hole: Hole | None = None
    held: list[Unit] = field(default_factory=list)
    _ids: int = 0

    @property
    def pending(self) -> bool:
        return self.hole is not None

    def offer(self, epoch: int | None, units: list[Unit]) -> None:
        """Live samples (in k order, as received)."""
        if not units:
            return
        hole = self.hole
        if hole is not None:
            if epoch == hole.epoch and units[0][0] > hole.k_to:
                self.held.extend(units)
                return
            self._give_up()  # a new run: the hole's samples belong to the old one
        self._take(epoch, units)

    def recovered(self, hole_id: int, units: list[Unit]) -> None:
        """The history's answer for hole ``hole_id`` (every sample it had; [] = none)."""
        hole = self.hole
        if hole is None or hole.id != hole_id:
            return  # given up already (deadline or a new run)
        got = sorted({k: v for k, v in units if hole.k_from <= k <= hole.k_to}.items())
        self.stats.recovered += len(got)
        self.stats.unrecoverable += max(0, hole.expected - len(got))
        if got:
            self.deliver(hole.epoch, got)
        self._release(hole)

    def expire(self) -> None:
        """Give up on a hole past its deadline (a backstop: the asker answers before)."""
        hole = self.hole
        if hole is not None and self.clock() - hole.seen > self.deadline_s:
            self._give_up()

    # ------------------------------------------------------------------ internals
    def _give_up(self) -> None:
        hole = self.hole
        if hole is not None:
            self.stats.unrecoverable += hole.expected
            self._release(hole)

    def _release(self, hole: Hole) -> None:
        self.hole = None
        self.stats.pending = 0
        self.next_k = hole.k_to + 1
        held, self.held = self.held, []
        self._take(hole.epoch, held)

    def _take(self, epoch: int | None, units: list[Unit]) -> None:
        out: list[Unit] = []
        for i, (k, value) in enumerate(units):
            nk = self.next_k
            if nk is not None and epoch == self.epoch and k < nk and self.epoch_in_message:
                continue  # a stale message of this run (its samples were delivered)
            if nk is None or epoch != self.epoch or k < nk:  # first sample, or a new run
                if out:
                    self.deliver(self.epoch, out)
                    out = []
                self.epoch = epoch
            elif k - nk >= self.step:  # a hole: nk .. k - 1
                expected = k - nk if self.step == 1 else max(1, round((k - nk) / self.step))
                self.stats.holes += 1
                if self.ask is None or epoch is None:
                    self.stats.unrecoverable += expected
                else:
                    if out:
                        self.deliver(epoch, out)
                    self._ids += 1
                    self.hole = Hole(self._ids, epoch, nk, k - 1, expected, self.clock())
                    self.stats.pending = expected
                    self.held = list(units[i:])
                    self.ask(self.hole)
                    return
            out.append((k, value))
            self.next_k = k + self.step
        if out:
            self.deliver(epoch, out)


@dataclass(frozen=True)
class FetchJob:
    rig: str
    stream: str  # the gate's stream name
    key: str  # <stream key>/history
    hole_id: int
    epoch: int
    k_from: int
    k_to: int


@dataclass
class FetchResult:
    job: FetchJob
    items: list[bytes] = field(default_factory=list)  # payloads as published, oldest first
    attempts: int = 0
    note: str = ""  # the cache's remark (older than the cache, ...) or why nothing came
