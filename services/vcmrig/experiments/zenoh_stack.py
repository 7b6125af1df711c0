"""The running stack over plain Zenoh: the :class:`~vcmrig.experiments.stack.Stack` the procedures
need, without the API (``vcmrig experiment friction|ab|frf|sequence``).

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
import time
from collections.abc import Callable, Mapping
from types import TracebackType
from typing import Any, TypeVar

import numpy as np

from vcmrig.core.lifecycle import LifecycleError, MoveLife, advance
from vcmrig.experiments.capture import Capture, RigCapture
from vcmrig.experiments.stack import (
    Cancelled,
    ExperimentError,
    MoveRun,
    compensation_flags,
)
from vcmrig.runtime import messages as m
from vcmrig.runtime.messages import CODEC, MalformedPayloadError
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.experiments.zenoh")

R = TypeVar("R")

#: how often a waiting procedure looks at the move's state and the cancel flag [s]
POLL_S = 0.01


class ZenohStack:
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
        self.status_listeners: list[Callable[[m.ControllerStatus], None]] = []
        self.state_listeners: list[Callable[[m.RigState], None]] = []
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

    # ------------------------------------------------------------------ Stack: requests
    async def _request(self, fn: Callable[[RigClient], m.Reply], what: str) -> m.Reply:
        reply = await asyncio.to_thread(fn, self.client)
        if not reply.ok:
            raise ExperimentError(f"{what} refused: {reply.reason}")
        return reply

    async def _wait_end(self, move_id: str, timeout: float, what: str) -> MoveLife:
        """The move's life once it has ended (done, aborted or failed: its events)."""
        deadline = time.monotonic() + timeout
        while True:
            self.check()
            life = self._lives.get(move_id)
            if life is not None and life.final:
                return life
            if time.monotonic() > deadline:
                raise ExperimentError(f"{what} {move_id} did not finish in {timeout:.0f} s")
            await asyncio.sleep(POLL_S)

    async def run_move(
        self,
        target: float,
        *,
        profile: str,
        duration: float | None = None,
        v_max: float | None = None,
        a_max: float | None = None,
        post_s: float = 0.0,
    ) -> MoveRun:
        """Run one move to its end and return (id, captured samples, controller end event)."""
        self.check()
        cap = Capture()
        self.status_listeners.append(cap)
        try:
            reply = await self._request(
                lambda c: c.move(
                    target, profile=profile, duration=duration, v_max=v_max, a_max=a_max
                ),
                "move",
            )
            plan = m.MovePlan.of(reply.data)
            mid = plan.move_id
            life = await self._wait_end(mid, 30.0 + 20.0 * plan.duration, "move")
            if life.state != "done":
                raise ExperimentError(f"move {mid} {life.state}: {life.reason or 'no reason'}")
            T = self.settings.rig.T
            await cap.wait_through((life.k_end or 0) + int(post_s / T), 5.0 + post_s * 20)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(cap)
        data = cap.select(mid)
        age = int(data["command_age"].max()) if data and data["command_age"].size else 0
        return mid, data, {**self._metrics.get(mid, {}), "max_command_age": age}

    async def open_loop(
        self, sign: int, rate: float, u_max: float, travel: float
    ) -> tuple[str, dict[str, Any], Capture]:
        """One open-loop ramp in direction ``sign`` to its ``openloop_done`` event."""
        self.check()
        cap = Capture()
        self.status_listeners.append(cap)
        try:
            reply = await self._request(
                lambda c: c.open_loop(sign, rate, u_max, travel), "breakaway ramp"
            )
            rid = str(reply.data.get("move_id"))
            deadline = time.monotonic() + 30.0 + 5.0 * float(reply.data.get("duration") or 1.0)
            while (done := self._ramps.get(rid)) is None:
                self.check()
                if time.monotonic() > deadline:
                    raise ExperimentError(f"{rid}: no openloop_done event in time")
                await asyncio.sleep(POLL_S)
            # the event overtakes the trace block holding the ramp's last rows: wait for them
            await cap.wait_through(int(done.get("k") or 0), 5.0)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(cap)
        return rid, done, cap

    async def excite(
        self, centre: float, params: m.ExcitationParams, duration: float
    ) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray], int | None]:
        """One ``excitation`` move around ``centre`` to its end, with its samples."""
        self.check()
        T = self.settings.rig.T
        cap = Capture()
        rig = RigCapture()
        self.status_listeners.append(cap)
        self.state_listeners.append(rig)
        try:
            reply = await self._request(
                lambda c: c.move(centre, profile="excitation", excitation=params), "excitation"
            )
            mid = m.MovePlan.of(reply.data).move_id
            deadline = time.monotonic() + 30.0 + 5.0 * duration
            while True:
                self.check()
                life = self._lives.get(mid)
                if life is not None and life.final:
                    break
                if time.monotonic() > deadline:
                    raise ExperimentError(f"excitation {mid} did not finish in time")
                n = len(cap.k)
                self.report(
                    f"exciting ({n * T:.1f} / {duration:.1f} s)", min(0.95, n * T / duration)
                )
                await asyncio.sleep(0.05)
            if life.state != "done":
                raise ExperimentError(f"excitation {mid} {life.state}: {life.reason or '-'}")
            await cap.wait_through(life.k_end or 0, 5.0)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(cap)
            with contextlib.suppress(ValueError):
                self.state_listeners.remove(rig)
        return mid, cap.select(mid), rig.arrays(), life.k_start

    async def compensation(self) -> dict[str, bool | str]:
        """The controller's compensation flags and source (to restore after an experiment)."""
        reply = await self._request(lambda c: c.status("controller"), "status")
        return compensation_flags(reply.data)

    async def set_compensation(self, flags: Mapping[str, bool | str]) -> None:
        await self._request(lambda c: c.set_compensation(**flags), "compensation")

    async def restore_compensation(self, flags: Mapping[str, bool | str]) -> None:
        try:
            await self.set_compensation(flags)
        except ExperimentError as exc:  # a clean-up never raises: say it
            log.warning("compensation not restored: %s", exc)
