"""The API's service context: settings, token, Zenoh session, live state, hub, experiments."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from vcmrig.api.errors import ApiError
from vcmrig.api.hub import TelemetryHub
from vcmrig.api.live import LiveLink, LiveState
from vcmrig.recorder.store import StoreReader, default_db_path
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys, Role
from vcmrig.runtime.messages import CODEC, MalformedPayload
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.api")


class RigUnavailable(ApiError):
    """The process answering a request is not reachable (503)."""

    def __init__(self, detail: str) -> None:
        super().__init__(503, detail)


class ApiContext:
    """Everything a request handler needs; created in the app's lifespan."""

    def __init__(
        self,
        settings: Settings,
        token: str,
        *,
        session: Any | None = None,
        db_path: Path | None = None,
    ) -> None:
        self.settings = settings
        self.token = token
        self.keys = Keys(settings.rig.id)
        self.db_path = db_path or default_db_path(settings.data_dir(), settings.recorder.db_file)
        self.live = LiveState(self.keys, settings.rig.rate_hz, settings.api.live_buffer_s)
        self.hub = TelemetryHub(
            self.live,
            queue_frames=settings.api.ws_queue_frames,
            max_rate=settings.api.ws_max_rate_hz,
        )
        self._session = session
        self._own_session = session is None
        self.link: LiveLink | None = None
        self.started_at = time.time()
        self.experiments: Any = None  # vcmrig.api.experiments.ExperimentManager

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        if self._session is None:
            from vcmrig.runtime.session import open_session, plan_session

            plan = plan_session(self.settings, "api")
            self._session = await asyncio.to_thread(open_session, self.settings, plan)
            log.info("api zenoh: %s", plan.describe())
        self.link = LiveLink(self._session, self.keys, self.live)
        self._token = self._session.liveliness().declare_token(self.keys.alive("api"))
        self.hub.start()
        from vcmrig.api.experiments import ExperimentManager

        self.experiments = ExperimentManager(self)

    async def stop(self) -> None:
        if self.experiments is not None:
            await self.experiments.stop()
        await self.hub.stop()
        if self.link is not None:
            self.link.close()
        token = getattr(self, "_token", None)
        if token is not None:
            token.undeclare()
        if self._own_session and self._session is not None:
            self._session.close()
        self._session = None

    @property
    def session(self) -> Any:
        if self._session is None:
            raise RigUnavailable("the API has no Zenoh session")
        return self._session

    # ------------------------------------------------------------------ storage
    def open_reader(self) -> StoreReader:
        return StoreReader(self.db_path)

    # ------------------------------------------------------------------ requests
    def _query(self, key: str, payload: bytes, timeout: float) -> m.Reply | None:
        replies = self.session.get(key, payload=payload, timeout=timeout)
        for reply in replies:
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            try:
                return CODEC.decode(ok.payload.to_bytes(), m.Reply)
            except MalformedPayload as exc:
                log.warning("malformed reply on %s: %s", key, exc)
        return None

    async def request(
        self,
        role: Role,
        op: str,
        msg: m.Msg | None = None,
        *,
        timeout: float | None = None,
    ) -> m.Reply:
        """Ask ``role`` over its ``op`` queryable; 503 if nobody answers in time."""
        key = self.keys.request(role, op)
        payload = CODEC.encode(msg if msg is not None else m.Empty())
        wait = self.settings.api.query_timeout if timeout is None else timeout
        reply = await asyncio.to_thread(self._query, key, payload, wait)
        if reply is None:
            alive = self.live.alive.get(role)
            state = "not running" if alive is False or alive is None else "not answering"
            raise RigUnavailable(
                f"the {role} is {state}: no reply to '{op}' within {wait:g} s "
                "(start the stack with `vcmrig up`)"
            )
        return reply

    async def request_ok(
        self,
        role: Role,
        op: str,
        msg: m.Msg | None = None,
        *,
        status: int = 409,
        timeout: float | None = None,
    ) -> Mapping[str, Any]:
        """Like :meth:`request` but a refusal raises ``status`` with the reason."""
        reply = await self.request(role, op, msg, timeout=timeout)
        if not reply.ok:
            raise ApiError(status, f"{role} refused '{op}': {reply.reason}", op=op)
        return {"reason": reply.reason, **reply.data}
