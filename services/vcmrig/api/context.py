"""The API's service context: settings, token, Zenoh session, live state, hub, experiments."""

from __future__ import annotations

import asyncio
import logging
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vcmrig.api.errors import ApiError
from vcmrig.api.hub import TelemetryHub
from vcmrig.api.live import LiveLink, LiveState
from vcmrig.recorder.store import StoreReader, default_db_path, move_number
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.api")


class RigUnavailableError(ApiError):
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
        self._client: RigClient | None = None
        self.started_at = time.time()
        self.experiments: Any = None  # vcmrig.api.experiments.ExperimentManager
        self._last_move_n = 0

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        session: Any = self._session
        if session is None:
            from vcmrig.runtime.session import open_session, plan_session

            plan = plan_session(self.settings, "api")
            session = self._session = await asyncio.to_thread(open_session, self.settings, plan)
            log.info("api zenoh: %s", plan.describe())
        self.link = LiveLink(session, self.keys, self.live)
        self._token = session.liveliness().declare_token(self.keys.alive("api"))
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
            raise RigUnavailableError("the API has no Zenoh session")
        return self._session

    # ------------------------------------------------------------------ storage
    def open_reader(self) -> StoreReader:
        return StoreReader(self.db_path)

    def next_move_id(self) -> str:
        """A move id ``m<N>`` not used before on this rig: N above every stored and live id.

        The API names its moves itself (the controller's own numbering restarts with the
        process), so ids stay unique across controller, recorder and API restarts."""
        n = max((move_number(mid) or 0 for mid in list(self.live.moves)), default=0)
        n = max(n, self._last_move_n)
        try:
            with self.open_reader() as reader:
                n = max(n, reader.max_move_number())
        except (OSError, sqlite3.Error):
            pass  # no database yet
        self._last_move_n = n + 1
        return f"m{n + 1}"

    # ------------------------------------------------------------------ requests
    @property
    def client(self) -> RigClient:
        if self._client is None:
            self._client = RigClient(
                self.session, self.settings.rig.id, timeout=self.settings.api.query_timeout
            )
        return self._client

    def _unavailable(self, role: str, reply: m.Reply) -> bool:
        """True when a refusal means 'nobody answered' rather than 'the process said no'."""
        reason = reply.reason
        if reason.startswith("no reply from") or reason.endswith("error: Timeout"):
            return True  # nobody answered in time
        if reason.startswith("no ") and "is running" in reason:
            return True  # no liveliness token: the process is not running
        return " error: " in reason and not self.live.alive.get(role, False)

    async def call(
        self,
        role: str,
        fn: Callable[[RigClient], m.Reply],
        *,
        status: int = 409,
        what: str = "",
    ) -> m.Reply:
        """Run a :class:`RigClient` call in a thread: refusal -> ``status``, no answer -> 503."""
        reply = await asyncio.to_thread(fn, self.client)
        if reply.ok:
            return reply
        if self._unavailable(role, reply):
            alive = self.live.alive.get(role, False)
            hint = "running but not answering in time" if alive else "not running"
            raise RigUnavailableError(
                f"the {role} is {hint}: {reply.reason} (is the stack up? `vcmrig up`)"
            )
        raise ApiError(status, f"{what or reply.op or role} refused: {reply.reason}")
