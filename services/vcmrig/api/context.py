"""The API's service context: settings, token, Zenoh session, live state, hub, experiments.

One context serves every rig (:mod:`vcmrig.api.fleet`); it is *bound* to one of them -- the
default rig (``rig.id``) for today's paths, rig ``r`` for ``/api/rigs/{r}/...``
(:meth:`ApiContext.bound`) -- and ``settings``, ``keys``, ``live``, ``client`` and ``call`` are
that rig's."""

from __future__ import annotations

import asyncio
import contextlib
import copy
import logging
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from vcmrig.api.errors import ApiError
from vcmrig.api.fleet import RigHandle, RigRegistry
from vcmrig.api.hub import TelemetryHub
from vcmrig.api.live import LiveState
from vcmrig.recorder.store import StoreReader, default_db_path
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.ops import RigClient
from vcmrig.settings import Settings

if TYPE_CHECKING:
    from vcmrig.api.experiments import ExperimentManager

log = logging.getLogger("vcmrig.api")


#: HTTP status of a refused request by its Reply.code (``unavailable`` is a 503, see call)
HTTP_OF_CODE: Final[Mapping[str, int]] = {"invalid": 422, "state": 409, "unknown": 404}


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
        self.token = token
        self.db_path = db_path or default_db_path(settings.data_dir(), settings.recorder.db_file)
        self.rig = RigRegistry.handle(settings, settings.rig.id)
        self.rigs = RigRegistry(settings, self.rig)
        self.hub = self.rig.hub = self._new_hub(self.rig)
        self._session = session
        self._own_session = session is None
        self.started_at = time.time()
        # attached by the app's lifespan (api/main.py): experiments use the context, not the
        # reverse, so the context never imports them
        self._experiments: ExperimentManager | None = None
        self._fleet_task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------ the bound rig
    @property
    def settings(self) -> Settings:
        return self.rig.settings

    @property
    def keys(self) -> Keys:
        return self.rig.keys

    @property
    def live(self) -> LiveState:
        return self.rig.live

    @property
    def default_rig_id(self) -> str:
        return self.rigs.default.rig_id

    def bound(self, rig_id: str | None) -> ApiContext:
        """This context bound to ``rig_id`` (None or the default: self); unknown -> 404."""
        if rig_id is None or rig_id == self.rig.rig_id:
            return self
        view = copy.copy(self)
        view.rig = self.rigs.get(rig_id)
        return view

    def _new_hub(self, handle: RigHandle) -> TelemetryHub:
        api = handle.settings.api
        return TelemetryHub(
            handle.live, queue_frames=api.ws_queue_frames, max_rate=api.ws_max_rate_hz
        )

    def telemetry_hub(self) -> TelemetryHub:
        """The bound rig's WebSocket hub (another rig's is created and started on first use)."""
        h = self.rig
        if h.hub is None:
            h.hub = self._new_hub(h)
            h.hub.start()
        hub: TelemetryHub = h.hub
        return hub

    def for_handle(self, handle: RigHandle) -> ApiContext:
        view = copy.copy(self)
        view.rig = handle
        return view

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        session: Any = self._session
        if session is None:
            from vcmrig.runtime.session import open_session, plan_session

            plan = plan_session(self.settings, "api")
            session = self._session = await asyncio.to_thread(open_session, self.settings, plan)
            log.info("api zenoh: %s", plan.describe())
        self.rigs.start(session)
        self._token = session.liveliness().declare_token(self.keys.alive("api"))
        self.hub.start()
        self._fleet_task = asyncio.create_task(self._fleet_loop())

    def attach_experiments(self, manager: ExperimentManager) -> None:
        self._experiments = manager

    @property
    def experiments(self) -> ExperimentManager:
        if self._experiments is None:
            raise RigUnavailableError("the API is starting: experiments are not available yet")
        return self._experiments

    async def stop(self) -> None:
        if self._experiments is not None:
            await self._experiments.stop()
        for h in self.rigs.all():
            if h.hub is not None:
                await h.hub.stop()
        if self._fleet_task is not None:
            self._fleet_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._fleet_task
        self.rigs.close()
        token = getattr(self, "_token", None)
        if token is not None:
            token.undeclare()
        if self._own_session and self._session is not None:
            self._session.close()
        self._session = None

    async def _fleet_loop(self) -> None:
        """Subscribe newly discovered rigs; drain the other rigs' live inboxes (the hub drains
        the default rig's)."""
        while True:
            self.rigs.poll()
            self.rigs.drain(skip=self.rigs.default)
            await asyncio.sleep(0.1)

    @property
    def session(self) -> Any:
        if self._session is None:
            raise RigUnavailableError("the API has no Zenoh session")
        return self._session

    # ------------------------------------------------------------------ storage
    def open_reader(self) -> StoreReader:
        return StoreReader(self.db_path)

    # ------------------------------------------------------------------ requests
    @property
    def client(self) -> RigClient:
        return self.rig.request_client(self.session, self.settings.api.query_timeout)

    async def call(
        self,
        role: str,
        fn: Callable[[RigClient], m.Reply],
        *,
        status: int = 409,
        what: str = "",
        codes: Mapping[str, int] | None = None,
    ) -> m.Reply:
        """Run a :class:`RigClient` call in a thread; a refusal becomes the HTTP status of its
        ``code`` (:data:`HTTP_OF_CODE`, ``codes`` overriding; ``status`` for a reply without
        one), ``unavailable`` a 503."""
        reply = await asyncio.to_thread(fn, self.client)
        if reply.ok:
            return reply
        if reply.code == "unavailable":
            alive = self.live.alive.get(role, False)
            hint = "running but not answering in time" if alive else "not running"
            raise RigUnavailableError(
                f"the {role} is {hint}: {reply.reason} (is the stack up? `vcmrig up`)"
            )
        code = {**HTTP_OF_CODE, **(codes or {})}.get(reply.code, status)
        raise ApiError(code, f"{what or reply.op or role} refused: {reply.reason}")
