"""The running stack over plain Zenoh: the :class:`~vcmrig.experiments.stack.Stack` the procedures
need, without the API (``vcmrig experiment friction|ab|frf|sequence``). The move procedures are
the Stack's; this driver gives them its requests, samples and move ends.

Requests go to the controller's queryables through a :class:`~vcmrig.runtime.ops.RigClient`
(a refusal raises :class:`~vcmrig.experiments.stack.ExperimentError` with its reason); samples
come from subscriptions on the client's session -- ``controller/trace`` (every status row, for
the captures and the latest status), ``rig/trace`` (only while an excitation captures it),
``estimator/params/*`` and ``rig/truth`` -- and a move's end from ``events``, through the one
move reducer (:func:`vcmrig.core.lifecycle.advance`) as in the recorder and the API. The
controller names the moves: their ids come with its replies. No job queue: one procedure runs
in the calling process, cancelled by :meth:`ZenohStack.cancel` (the CLI's Ctrl-C).

Zenoh callbacks (their own threads) only decode and append; the procedures' coroutines read.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable, Mapping
from types import TracebackType
from typing import Any, TypeVar

from vcmrig.core.lifecycle import LifecycleError, MoveLife, advance
from vcmrig.experiments.stack import Cancelled, ExperimentError, Stack
from vcmrig.runtime import messages as m
from vcmrig.runtime.messages import CODEC, MalformedPayloadError
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.experiments.zenoh")

R = TypeVar("R")


class ZenohStack(Stack):
    """A running stack as one experiment sees it, over ``client``'s Zenoh session.

    Use as a context manager (subscriptions declared on entry, undeclared on exit).
    ``on_report(step, progress)`` is called with every :meth:`report`."""

    def __init__(
        self,
        client: RigClient,
        settings: Settings,
        *,
        on_report: Callable[[str, float | None], None] | None = None,
    ) -> None:
        self.client = client
        self._settings = settings
        self.on_report = on_report
        self.cancelled = False
        self.step = ""
        self.progress = 0.0
        self.partial_result: dict[str, Any] | None = None
        self._lock = threading.Lock()
        self._status: m.ControllerStatus | None = None
        self._got_status = threading.Event()
        self._params: dict[str, m.EstimatorParams] = {}
        self._truth: m.RigTruth | None = None
        self._lives: dict[str, MoveLife] = {}
        self._metrics: dict[str, dict[str, Any]] = {}  # move_done fields per move
        self._ramps: dict[str, dict[str, Any]] = {}  # openloop_done fields (and k) per ramp
        self._status_listeners: list[Callable[[m.ControllerStatus], None]] = []
        self._state_listeners: list[Callable[[m.RigState], None]] = []
        self.malformed = 0
        self._subs: list[Any] = []

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> ZenohStack:
        keys = self.client.keys
        sub = self.client.session.declare_subscriber
        self._subs = [
            sub(keys.controller_trace, self._on_controller_trace),
            sub(keys.rig_trace, self._on_rig_trace),
            sub(keys.params_all, self._on_params),
            sub(keys.truth, self._on_truth),
            sub(keys.events, self._on_event),
        ]
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):  # a session closed first
                s.undeclare()
        self._subs = []

    def wait_status(self, timeout: float) -> bool:
        """Wait (at most ``timeout`` s) for the first controller status row."""
        return self._got_status.wait(timeout)

    def cancel(self) -> None:
        """Cancel the procedure: its next :meth:`check` raises :class:`Cancelled`."""
        self.cancelled = True

    # ------------------------------------------------------------------ zenoh side
    def _on_controller_trace(self, sample: Any) -> None:
        try:
            rows = CODEC.decode(sample.payload.to_bytes(), m.ControllerTrace).rows
        except MalformedPayloadError:
            self.malformed += 1
            return
        if not rows:
            return
        self._status = rows[-1]
        self._got_status.set()
        for fn in list(self.status_listeners):
            for row in rows:
                fn(row)

    def _on_rig_trace(self, sample: Any) -> None:
        listeners = list(self.state_listeners)
        if not listeners:
            return  # decoded only while an excitation captures it
        try:
            rows = CODEC.decode(sample.payload.to_bytes(), m.RigTrace).rows
        except MalformedPayloadError:
            self.malformed += 1
            return
        for fn in listeners:
            for row in rows:
                fn(row)

    def _on_params(self, sample: Any) -> None:
        try:
            p = CODEC.decode(sample.payload.to_bytes(), m.EstimatorParams)
        except MalformedPayloadError:
            self.malformed += 1
            return
        self._params[p.name] = p

    def _on_truth(self, sample: Any) -> None:
        try:
            self._truth = CODEC.decode(sample.payload.to_bytes(), m.RigTruth)
        except MalformedPayloadError:
            self.malformed += 1

    def _on_event(self, sample: Any) -> None:
        try:
            ev = CODEC.decode_event(sample.payload.to_bytes())
        except MalformedPayloadError:
            self.malformed += 1
            return
        with self._lock:
            for move_id, to, reason in m.move_transitions(ev):
                try:
                    life = advance(self._lives.get(move_id), move_id, to, ev.k, reason)
                except LifecycleError as exc:
                    log.debug("ignored: %s", exc)
                    continue
                self._lives[move_id] = life
            if isinstance(ev, m.MoveDone):
                self._metrics[ev.move_id] = {
                    k: v
                    for k, v in m.event_fields(ev).items()
                    if isinstance(v, int | float | bool) and k != "move_id"
                }
            elif isinstance(ev, m.OpenloopDone):
                self._ramps[ev.move_id] = {**m.event_fields(ev), "k": ev.k}

    # ------------------------------------------------------------------ Stack: state
    @property
    def settings(self) -> Settings:
        return self._settings

    @property
    def latest_status(self) -> m.ControllerStatus | None:
        return self._status

    @property
    def latest_params(self) -> Mapping[str, m.EstimatorParams]:
        return dict(self._params)

    @property
    def latest_truth(self) -> m.RigTruth | None:
        return self._truth

    @property
    def status_listeners(self) -> list[Callable[[m.ControllerStatus], None]]:
        return self._status_listeners

    @property
    def state_listeners(self) -> list[Callable[[m.RigState], None]]:
        return self._state_listeners

    def check(self) -> None:
        if self.cancelled:
            raise Cancelled

    def report(self, step: str, progress: float | None = None) -> None:
        self.step = step
        if progress is not None:
            self.progress = progress
        if self.on_report is not None:
            self.on_report(step, progress)

    def partial(self, result: dict[str, Any]) -> None:
        self.partial_result = result

    async def compute(self, fn: Callable[..., R], *args: Any, **kwargs: Any) -> R:
        """In a thread: this process serves no one else (the API uses a worker process so
        that its other clients are not starved)."""
        return await asyncio.to_thread(fn, *args, **kwargs)

    # ------------------------------------------------------------------ Stack: primitives
    async def _request(self, fn: Callable[[RigClient], m.Reply], what: str) -> m.Reply:
        reply = await asyncio.to_thread(fn, self.client)
        if not reply.ok:
            raise ExperimentError(f"{what} refused: {reply.reason}")
        return reply

    def _accepted(self, plan: m.MovePlan, request: Mapping[str, Any]) -> None:
        """Nothing to keep: the move's life comes from its events."""

    def _move_life(self, move_id: str) -> MoveLife | None:
        return self._lives.get(move_id)

    def _move_metrics(self, move_id: str) -> dict[str, Any]:
        return self._metrics.get(move_id, {})

    def _ramp_end(self, ramp_id: str) -> dict[str, Any] | None:
        return self._ramps.get(ramp_id)
