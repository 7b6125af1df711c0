"""Operator client: requests over the queryables and event waiting (used by the CLI and the API).

    from vcmrig.runtime.ops import RigClient
    with RigClient.connect(settings) as rig:
        reply = rig.move(0.01, profile="quintic", duration=0.05)
        if not reply.ok:
            print(reply.reason)
        done = rig.wait_move(reply.data["move_id"], timeout=5.0)

Every method returns a :class:`~vcmrig.runtime.messages.Reply` (``ok``, ``reason``, ``data``);
transport problems (nobody answering) come back as ``ok=False`` with a reason, never as an
exception. Methods are thread-safe (one Zenoh session, no shared mutable state besides the
event subscription).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any, Literal

import msgspec
import zenoh

from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys, Role
from vcmrig.runtime.messages import CODEC, MalformedPayloadError
from vcmrig.runtime.node import encoding_of
from vcmrig.runtime.session import open_session, plan_session
from vcmrig.settings import Settings

ROLE_NAMES: dict[str, str] = {
    "rig": "rig",
    "controller": "controller",
    "estimator": "estimator",
    "api": "API",
}


class RigClient:
    """Synchronous client of one rig's queryables and events."""

    def __init__(
        self,
        session: zenoh.Session,
        rig_id: str,
        *,
        timeout: float = 2.0,
        owns_session: bool = False,
    ) -> None:
        self.session = session
        self.keys = Keys(rig_id)
        self.timeout = timeout
        self._owns = owns_session
        self._events: deque[m.Event] = deque(maxlen=10000)
        self._events_cv = threading.Condition()
        self._events_sub: zenoh.Subscriber[None] | None = None
        self._seen_alive: set[str] = set()

    # ------------------------------------------------------------------ lifecycle
    @classmethod
    def connect(
        cls,
        settings: Settings,
        *,
        zenoh_mode: Literal["peer", "client"] | None = None,
        connect: Sequence[str] = (),
        timeout: float | None = None,
        identity: str | None = None,
    ) -> RigClient:
        """Open a session (peer: connect to every service; client: to the router). ``identity``:
        the user of a secured session (default ``operator``)."""
        plan = plan_session(settings, "tool", mode=zenoh_mode, connect=connect, identity=identity)
        session = open_session(settings, plan)
        return cls(
            session,
            settings.rig.id,
            timeout=settings.runtime.request_timeout_s if timeout is None else timeout,
            owns_session=True,
        )

    def close(self) -> None:
        if self._events_sub is not None:
            self._events_sub.undeclare()
            self._events_sub = None
        if self._owns:
            self.session.close()

    def __enter__(self) -> RigClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ liveliness
    def alive(self) -> set[str]:
        """Roles whose liveliness token is currently visible."""
        found: set[str] = set()
        for reply in self.session.liveliness().get(self.keys.alive_all, timeout=self.timeout):
            if reply.ok is not None:
                found.add(Keys.role_of_alive(str(reply.ok.key_expr)))
        return found

    def wait_alive(self, roles: Sequence[str], timeout: float | None = None) -> set[str]:
        """Poll liveliness until every role in ``roles`` is visible; return the missing ones."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        missing = set(roles) - self._seen_alive
        while missing:
            self._seen_alive |= self.alive()
            missing = set(roles) - self._seen_alive
            if not missing or time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        return missing

    # ------------------------------------------------------------------ requests
    def request(self, role: Role, op: str, msg: m.Msg | None = None) -> m.Reply:
        """Send one request to ``role``'s ``op`` queryable and decode its :class:`Reply`."""
        key = self.keys.request(role, op)
        who = ROLE_NAMES.get(role, role)
        if self.wait_alive([role]):
            return m.refuse(
                op, f"no {who} is running for rig {self.keys.rig_id!r}", code="unavailable"
            )
        kwargs: dict[str, Any] = {"timeout": self.timeout}
        if msg is not None:
            kwargs["payload"] = CODEC.encode(msg)
            kwargs["encoding"] = encoding_of(type(msg))
        replies = list(self.session.get(key, **kwargs))
        for reply in replies:
            if reply.ok is not None:
                try:
                    return CODEC.decode(reply.ok.payload.to_bytes(), m.Reply)
                except MalformedPayloadError as exc:
                    return m.refuse(
                        op, f"malformed reply from the {who}: {exc}", code="unavailable"
                    )
            if reply.err is not None:
                return m.refuse(
                    op, f"{who} error: {reply.err.payload.to_string()}", code="unavailable"
                )
        return m.refuse(
            op, f"no reply from the {who} within {self.timeout:g} s", code="unavailable"
        )

    def move(
        self,
        target: float,
        *,
        profile: str | None = None,
        duration: float | None = None,
        v_max: float | None = None,
        a_max: float | None = None,
        j_max: float | None = None,
        excitation: m.ExcitationParams | None = None,
    ) -> m.Reply:
        """Start (or queue) a point-to-point move to ``target`` [m]; the reply's ``data`` is the
        controller's :class:`~vcmrig.runtime.messages.MovePlan` (its ``move_id`` names the
        move); ``profile="excitation"`` with ``excitation`` holds ``target`` (where the axis
        is) and injects the signal."""
        return self._send(
            "move",
            m.MoveRequest,
            target=target,
            profile=profile,
            duration=duration,
            v_max=v_max,
            a_max=a_max,
            j_max=j_max,
            excitation=excitation,
        )

    def open_loop(
        self,
        direction: int,
        rate: float,
        u_max: float,
        travel: float,
        *,
        u_start: float = 0.0,
        timeout: float | None = None,
    ) -> m.Reply:
        """Start an open-loop command ramp from rest (breakaway test)."""
        return self._send(
            "openloop",
            m.OpenLoopRequest,
            direction=direction,
            rate=rate,
            u_max=u_max,
            travel=travel,
            u_start=u_start,
            timeout=timeout,
        )

    def _send(self, op: str, cls: type[m.Msg], **fields: Any) -> m.Reply:
        """Build the controller request ``cls(**fields)`` and send it; a field the schema
        refuses comes back as a refusal naming it, and nothing is sent."""
        try:
            req = cls(**fields)
        except ValueError as exc:
            return m.refuse(op, str(exc), code="invalid")
        return self.request("controller", op, req)

    def abort(self, move_id: str | None = None) -> m.Reply:
        """Abort the active move and clear the queue; with ``move_id`` only while that move is
        still active or queued (refused otherwise)."""
        if move_id is None:
            return self.request("controller", "abort")
        return self._send("abort", m.AbortRequest, move_id=move_id)

    def estop(self) -> m.Reply:
        """E-stop both the rig (output forced to zero, latched) and the controller."""
        rig = self.request("rig", "estop")
        ctl = self.request("controller", "estop")
        ok = rig.ok or ctl.ok
        reason = f"rig: {rig.reason}; controller: {ctl.reason}"
        code = "" if ok else (rig.code or ctl.code)
        data = {"rig": rig.ok, "controller": ctl.ok}
        return m.Reply(ok=ok, op="estop", reason=reason, data=data, code=code)

    def reset(self) -> m.Reply:
        """Clear latched faults: the rig first (watchdog/e-stop), then the controller."""
        rig = self.request("rig", "reset")
        if not rig.ok:
            return m.Reply(ok=False, op="reset", reason=f"rig: {rig.reason}", code=rig.code)
        ctl = self.request("controller", "reset")
        return m.Reply(
            ok=ctl.ok,
            op="reset",
            reason=f"rig: {rig.reason}; controller: {ctl.reason}",
            data={"rig": rig.data, "controller": ctl.data},
            code=ctl.code,
        )

    def set_gains(self, **gains: float) -> m.Reply:
        try:
            req = msgspec.convert(gains, m.GainsRequest)
        except msgspec.ValidationError as exc:
            return m.refuse("gains", str(exc), code="invalid")
        return self.request("controller", "gains", req)

    def set_compensation(self, **flags: bool | str) -> m.Reply:
        try:
            req = msgspec.convert(flags, m.CompensationRequest)
        except msgspec.ValidationError as exc:
            return m.refuse("compensation", str(exc), code="invalid")
        return self.request("controller", "compensation", req)

    def set_profile(self, kind: str | None = None, duration: float | None = None) -> m.Reply:
        try:
            req = m.ProfileRequest(kind=kind, duration=duration)
        except ValueError as exc:
            return m.refuse("profile", str(exc), code="invalid")
        return self.request("controller", "profile", req)

    def configure_estimator(
        self,
        name: str = "",
        *,
        reset: bool = False,
        preset: str | None = None,
        remove: bool = False,
        **fields: m.Scalar,
    ) -> m.Reply:
        try:
            req = m.EstimatorConfigRequest(
                name=name, reset=reset, preset=preset, fields=dict(fields), remove=remove
            )
        except ValueError as exc:
            return m.refuse("config", str(exc), code="invalid")
        return self.request("estimator", "config", req)

    def scenario(self, **changes: float | str) -> m.Reply:
        """Emulator scenario controls (m, b, coulomb, noise_sigma, noise_kind, disturbance)."""
        try:
            req = msgspec.convert(changes, m.ScenarioRequest)
        except msgspec.ValidationError as exc:
            return m.refuse("scenario", str(exc), code="invalid")
        return self.request("rig", "scenario", req)

    def status(self, role: Role = "controller") -> m.Reply:
        return self.request(role, "status")

    # ------------------------------------------------------------------ events
    def watch_events(self) -> None:
        """Start buffering ``events`` (call before a request whose outcome you will wait for)."""
        if self._events_sub is not None:
            return
        dec = CODEC.decode_event

        def _cb(sample: zenoh.Sample) -> None:
            try:
                ev = dec(sample.payload.to_bytes())
            except MalformedPayloadError:
                return
            with self._events_cv:
                self._events.append(ev)
                self._events_cv.notify_all()

        self._events_sub = self.session.declare_subscriber(self.keys.events, _cb)

    def wait_event(self, match: Callable[[m.Event], bool], timeout: float) -> m.Event | None:
        """The first buffered or future event for which ``match`` is true (None on timeout)."""
        self.watch_events()
        deadline = time.monotonic() + timeout
        with self._events_cv:
            while True:
                for ev in self._events:
                    if match(ev):
                        self._events.remove(ev)
                        return ev
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._events_cv.wait(left)

    def wait_move(self, move_id: str, timeout: float, after_k: int = -1) -> m.Event | None:
        """Wait for the end of move ``move_id``: move_done, move_aborted, openloop_done (a ramp),
        or a fault at a sample
        ``k >= after_k`` (pass the ``k`` of the move reply to ignore faults from before it)."""

        def match(ev: m.Event) -> bool:
            if isinstance(ev, m.MOVE_END_EVENTS):
                return ev.move_id == move_id
            fault = isinstance(ev, m.Fault | m.Estop | m.Watchdog) and ev.severity == "fault"
            return fault and ev.k >= after_k

        return self.wait_event(match, timeout)
