"""The gated streams of one rig: trace blocks, truth and parameter sets, decoded on the recorder
thread and handed to the :class:`~vcmrig.recorder.machine.MoveRecorder` one sample at a time
in ``k`` order, with their holes recovered from the publishers' history where it still holds
them (:mod:`vcmrig.recorder.recovery`).

``rig/trace`` gives the ``state`` stream, ``controller/trace`` the ``command`` and ``status``
streams (each stored sample as published on ``rig/state`` / ``controller/command|status``);
``rig/truth`` and ``estimator/params/<name>`` are stored as received."""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import msgspec

from vcmrig.recorder.recovery import GateStats, Hole, StreamGate, Unit
from vcmrig.runtime import messages as m
from vcmrig.runtime.messages import CODEC, MalformedPayloadError

TRACE_RIG: Final = "trace/rig"  # inbox stream of rig/trace blocks
TRACE_CONTROLLER: Final = "trace/controller"  # inbox stream of controller/trace blocks
STREAM_STATE: Final = "state"
STREAM_COMMAND: Final = "command"
STREAM_STATUS: Final = "status"
STREAM_TRUTH: Final = "truth"
PARAMS_PREFIX: Final = "params/"

Handle = Callable[[str, bytes], None]  # (stored stream, payload) -> the recorder
Ask = Callable[[str, Hole], None]  # (gate stream, hole) -> a history request


class _K(msgspec.Struct):
    k: int


_k_decoder: Final = msgspec.msgpack.Decoder(_K)


def gated(stream: str) -> bool:
    """Whether ``stream`` (an inbox stream name) goes through a gate."""
    return stream in (TRACE_RIG, TRACE_CONTROLLER, STREAM_TRUTH) or stream.startswith(PARAMS_PREFIX)


class RigStreams:
    """One gate per stream of one rig (created when the stream is first seen)."""

    def __init__(
        self,
        handle: Handle,
        ask: Ask | None,
        *,
        truth_step: int,
        params_step: int,
        deadline_s: float,
        clock: Callable[[], float],
        epoch: Callable[[], int | None],
        touch: Callable[[], None],
    ) -> None:
        self.handle = handle
        self.ask = ask
        self.truth_step = truth_step
        self.params_step = params_step
        self.deadline_s = deadline_s
        self.clock = clock
        self.epoch = epoch  # the rig run the recorder follows (for truth and parameters)
        self.touch = touch  # a dense stream is alive (even while its samples are held)
        self.gates: dict[str, StreamGate] = {}

    # ------------------------------------------------------------------ input
    def offer(self, stream: str, payload: bytes) -> None:
        """A live message; raises :class:`MalformedPayloadError` for one that does not decode."""
        epoch, units = self._units(stream, payload)
        if stream in (TRACE_RIG, TRACE_CONTROLLER):
            self.touch()
        self._gate(stream).offer(epoch, units)

    def recovered(self, stream: str, hole_id: int, items: list[bytes]) -> None:
        """The history's answer for a hole of ``stream`` (payloads as published)."""
        gate = self.gates.get(stream)
        if gate is None or gate.hole is None or gate.hole.id != hole_id:
            return
        units: list[Unit] = []
        for payload in items:
            try:
                epoch, got = self._units(stream, payload)
            except MalformedPayloadError:
                continue
            if epoch == gate.hole.epoch or stream not in (TRACE_RIG, TRACE_CONTROLLER):
                units.extend(got)
        gate.recovered(hole_id, units)

    def expire(self) -> None:
        for gate in list(self.gates.values()):
            gate.expire()

    def give_up(self) -> None:
        """Deliver everything held (shutting down): pending holes become gaps."""
        for gate in list(self.gates.values()):
            gate.deadline_s = 0.0
            gate.expire()

    # ------------------------------------------------------------------ state
    @property
    def pending(self) -> bool:
        return any(g.pending for g in self.gates.values())

    def stats(self) -> dict[str, GateStats]:
        return {name: g.stats for name, g in self.gates.items()}

    # ------------------------------------------------------------------ internals
    def _gate(self, stream: str) -> StreamGate:
        gate = self.gates.get(stream)
        if gate is None:
            step = 1
            if stream == STREAM_TRUTH:
                step = self.truth_step
            elif stream.startswith(PARAMS_PREFIX):
                step = self.params_step
            ask = self.ask
            gate = self.gates[stream] = StreamGate(
                name=stream,
                step=max(1, step),
                deliver=lambda epoch, units: self._deliver(stream, epoch, units),
                ask=None if ask is None else (lambda hole: ask(stream, hole)),
                deadline_s=self.deadline_s,
                clock=self.clock,
                epoch_in_message=stream in (TRACE_RIG, TRACE_CONTROLLER),
            )
        return gate

    def _units(self, stream: str, payload: bytes) -> tuple[int | None, list[Unit]]:
        if stream == TRACE_RIG:
            rt = CODEC.decode(payload, m.RigTrace)
            return (rt.rows[0].epoch if rt.rows else None), [(r.k, r) for r in rt.rows]
        if stream == TRACE_CONTROLLER:
            ct = CODEC.decode(payload, m.ControllerTrace)
            return ct.epoch, [(r.k, r) for r in ct.rows]
        try:
            k = _k_decoder.decode(payload).k
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise MalformedPayloadError(f"{stream}: {exc}") from exc
        return self.epoch(), [(k, payload)]

    def _deliver(self, stream: str, epoch: int | None, units: list[Unit]) -> None:
        handle, encode = self.handle, CODEC.encode
        if stream == TRACE_RIG:
            for _k, row in units:
                handle(STREAM_STATE, encode(row))
        elif stream == TRACE_CONTROLLER:
            for k, row in units:
                handle(STREAM_COMMAND, encode(m.Command(k=k, u=row.u, epoch=epoch or 0)))
                handle(STREAM_STATUS, encode(row))
        else:
            for _k, payload in units:
                handle(stream, payload)
