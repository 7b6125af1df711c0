"""The rigs one API serves: discovered from liveliness (``vcmrig/*/alive/*``), each with its own
live state (:class:`LiveState` fed by a :class:`LiveLink`) and request client (:class:`RigClient`).

The default rig (``rig.id``) exists from the start (today's ``/api/...`` paths); another rig gets
its handle when the first liveliness token under ``vcmrig/<rig>/`` appears, and keeps it (a rig
that went away shows its processes as not alive). ``/api/rigs/{rig}/...`` requests are served by
the same handlers as the default rig's paths, with the context bound to that rig
(:meth:`vcmrig.api.context.ApiContext.bound`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from vcmrig.api.errors import ApiError
from vcmrig.api.live import LiveLink, LiveState
from vcmrig.runtime.keys import ANY_RIG, Keys, check_id, rig_of
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.api.fleet")


@dataclass
class RigHandle:
    """One rig as the API sees it: keys, live state, subscriptions and request client."""

    rig_id: str
    settings: Settings  # the API's settings with rig.id = rig_id
    keys: Keys
    live: LiveState
    link: LiveLink | None = None
    client: RigClient | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    hub: Any = None  # its TelemetryHub (/ws/telemetry?rig=...), created on first use

    def request_client(self, session: Any, timeout: float) -> RigClient:
        with self.lock:
            if self.client is None:
                self.client = RigClient(session, self.rig_id, timeout=timeout)
            return self.client

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None


class UnknownRigError(ApiError):
    """No rig with that id has been seen (404)."""

    def __init__(self, rig_id: str, known: list[str]) -> None:
        super().__init__(
            404,
            f"no rig {rig_id!r}: known rigs are {', '.join(known) or 'none'} (a rig is known once "
            "one of its processes declares its liveliness token vcmrig/<rig>/alive/<role>)",
        )


class RigRegistry:
    """Every rig the API serves, by id (thread-safe: liveliness callbacks add rigs)."""

    def __init__(self, settings: Settings, default: RigHandle) -> None:
        self.settings = settings
        self.default = default
        self._rigs: dict[str, RigHandle] = {default.rig_id: default}
        self._lock = threading.Lock()
        self._session: Any = None
        self._sub: Any = None
        self._pending: set[str] = set()

    @staticmethod
    def handle(settings: Settings, rig_id: str) -> RigHandle:
        """A handle (not subscribed yet) for ``rig_id`` under ``settings``."""
        s = settings
        if rig_id != s.rig.id:
            s = settings.model_copy(update={"rig": settings.rig.model_copy(update={"id": rig_id})})
        keys = Keys(rig_id)
        return RigHandle(rig_id, s, keys, LiveState(keys, s.rig.rate_hz, s.api.live_buffer_s))

    # ------------------------------------------------------------------ lifecycle
    def start(self, session: Any) -> None:
        """Subscribe the default rig and discover the others from liveliness."""
        import zenoh

        self._session = session
        self.default.link = LiveLink(session, self.default.keys, self.default.live)

        def _alive(sample: zenoh.Sample) -> None:
            rig = rig_of(str(sample.key_expr))
            if rig is not None and sample.kind == zenoh.SampleKind.PUT:
                with self._lock:
                    if rig not in self._rigs:
                        self._pending.add(rig)

        self._sub = session.liveliness().declare_subscriber(
            Keys(ANY_RIG).alive_all, _alive, history=True
        )

    def poll(self) -> list[str]:
        """Subscribe the rigs discovered since the last call (call from the asyncio side: no
        declarations inside a Zenoh callback). Returns their ids."""
        with self._lock:
            new, self._pending = sorted(self._pending), set()
        added = []
        for rig in new:
            if rig in self._rigs or self._session is None:
                continue
            h = self.handle(self.settings, rig)
            h.link = LiveLink(self._session, h.keys, h.live)
            with self._lock:
                self._rigs[rig] = h
            added.append(rig)
            log.info("rig %s discovered", rig)
        return added

    def drain(self, skip: RigHandle | None = None) -> None:
        """Move every rig's live inbox into its rings (the hub drains the default rig)."""
        for h in self.all():
            if h is not skip:
                h.live.drain()

    def close(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError on a closed session
                log.debug("undeclare failed: %s", exc)
            self._sub = None
        for h in self.all():
            h.close()

    # ------------------------------------------------------------------ lookup
    def all(self) -> list[RigHandle]:
        with self._lock:
            return [self._rigs[k] for k in sorted(self._rigs)]

    def ids(self) -> list[str]:
        with self._lock:
            return sorted(self._rigs)

    def get(self, rig_id: str) -> RigHandle:
        """The rig's handle, or 404 naming the known rigs."""
        try:
            check_id(rig_id)
        except ValueError:
            raise UnknownRigError(rig_id, self.ids()) from None
        self.poll()  # a rig whose token just appeared
        with self._lock:
            h = self._rigs.get(rig_id)
        if h is None:
            raise UnknownRigError(rig_id, self.ids())
        return h

    def each(self, fn: Callable[[RigHandle], Any]) -> dict[str, Any]:
        return {h.rig_id: fn(h) for h in self.all()}
