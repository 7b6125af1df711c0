"""The operator service: ``create_app`` (FastAPI app factory with a lifespan) and ``serve``.

Layout: ``/api/...`` REST (OpenAPI at ``/docs`` and ``/openapi.json``), ``/ws/telemetry``
WebSocket, and the dashboard's static files at ``/`` when ``web/dist`` (or ``web/``) exists.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
from collections.abc import AsyncIterator, Mapping
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from vcmrig import __version__
from vcmrig.api.auth import check_bind, dashboard_url, resolve_token
from vcmrig.api.context import ApiContext
from vcmrig.api.errors import BodySizeLimit, install_error_handlers
from vcmrig.api.experiments import ExperimentManager
from vcmrig.api.guard import GuardStats, HostOriginGuard
from vcmrig.api.routes import (
    configurations,
    controller,
    display,
    estimator,
    experiments,
    moves,
    params,
    profiles,
    rig,
    rigs,
    sequences,
    telemetry,
)
from vcmrig.settings import CHECKOUT_ROOT, Settings, load_settings

log = logging.getLogger("vcmrig.api")

DESCRIPTION = """Operator API of the vcmrig voice-coil test rig.

* Units are SI everywhere (m, s, V, N, kg) and named in every field description.
* Writes (POST/PUT) need `Authorization: Bearer <token>`; reads are open to loopback clients.
* `Host` must be a loopback name (or in `api.allowed_hosts`); a foreign browser `Origin` needs the
  token (or an entry in `api.allowed_origins`), for the WebSocket too.
* Errors are JSON: `{"detail": "..."}` (422 validation errors also carry `message`).
* The API is never in the control loop: requests go to the controller's Zenoh queryables.
"""


def static_dir(settings: Settings) -> Path | None:
    """The dashboard folder to serve at ``/`` (``None`` if there is none)."""
    if settings.api.static_dir:
        p = Path(settings.api.static_dir).expanduser()
        return p if p.is_dir() else None
    if CHECKOUT_ROOT is None:  # installed from a wheel: the image sets api.static_dir
        return None
    for candidate in (CHECKOUT_ROOT / "web" / "dist", CHECKOUT_ROOT / "web"):
        if (candidate / "index.html").is_file():
            return candidate
    return None


def create_app(
    settings: Settings | None = None,
    *,
    token: str | None = None,
    session: Any | None = None,
    db_path: Path | None = None,
    environ: Mapping[str, str] | None = None,
    bind_host: str | None = None,
) -> FastAPI:
    """Build the app. ``session``: reuse a Zenoh session (tests); else one is opened at start-up."""
    s = settings or load_settings()
    if token is None:
        token, _ = resolve_token(s.api.token, os.environ if environ is None else environ)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        ctx = ApiContext(s, token, session=session, db_path=db_path)
        await ctx.start()
        experiments = ExperimentManager(ctx)
        ctx.attach_experiments(experiments)
        if session is None:  # a served API (not an app built on a test's session): spawn now
            experiments.warm()
        app.state.ctx = ctx
        try:
            yield
        finally:
            await ctx.stop()

    app = FastAPI(
        title="vcmrig operator API",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url="/docs",
        redoc_url=None,
        openapi_url="/openapi.json",
    )
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=s.api.max_body_bytes)
    app.state.guard_stats = guard_stats = GuardStats()
    app.add_middleware(
        HostOriginGuard,
        stats=guard_stats,
        token=token,
        allowed_hosts=s.api.allowed_hosts,
        allowed_origins=s.api.allowed_origins,
        bind_host=s.api.host if bind_host is None else bind_host,
    )
    for r in (
        moves,
        profiles,
        controller,
        estimator,
        params,
        rig,
        experiments,
        sequences,
        configurations,
        telemetry,
        rigs,
        display,
    ):
        app.include_router(r.router)
    # every per-rig resource again under /api/rigs/{rig} (the fleet; same handlers)
    app.include_router(rigs.per_rig_router(rig.router, moves.router, controller.router,
                                           estimator.router, params.router,
                                           configurations.router))  # fmt: skip

    @app.get("/api/health", tags=["rig"], summary="Liveness of the API itself")
    async def health() -> dict[str, Any]:
        return {"ok": True, "version": __version__, "rig_id": s.rig.id}

    folder = static_dir(s)
    if folder is not None:
        app.mount("/", StaticFiles(directory=folder, html=True), name="dashboard")
    return app


def serve(settings: Settings, *, host: str | None = None, port: int | None = None) -> int:
    """Run the API with uvicorn until SIGINT/SIGTERM (prints READY api and the dashboard URL)."""
    host = host or settings.api.host
    port = settings.api.port if port is None else port
    check_bind(host, settings.api.allow_remote)
    from vcmrig.runtime.timing import setup_process

    report = setup_process("api", settings.runtime, realtime=False)  # never on the loop CPU
    log.info("timing: %s", report.describe())
    token, source = resolve_token(settings.api.token, os.environ)
    from vcmrig.runtime.session import open_session, plan_session

    # opened before uvicorn starts: a refused login or an unreachable router is one clear error
    # (ConnectionError, exit 1) instead of a failed lifespan with a traceback
    plan = plan_session(settings, "api")
    session = open_session(settings, plan)
    log.info("api zenoh: %s", plan.describe())
    try:
        app = create_app(settings, token=token, bind_host=host, session=session)
        return _run(app, host=host, port=port, token=token, source=source)
    finally:
        session.close()


def _run(app: Any, *, host: str, port: int, token: str, source: str) -> int:
    import uvicorn

    config = uvicorn.Config(
        app, host=host, port=port, log_level="warning", lifespan="on", ws_ping_interval=20
    )
    server = uvicorn.Server(config)

    original_startup = server.startup

    async def startup(sockets: Any = None) -> None:
        await original_startup(sockets)
        bound = port
        for srv in getattr(server, "servers", []):
            for sock in srv.sockets:
                bound = sock.getsockname()[1]
        shown = (
            token
            if source == "generated"
            else "<VCMRIG_API_TOKEN>"
            if source == "env"
            else "<api.token>"
        )
        print(f"vcmrig api: dashboard {dashboard_url(host, bound, shown)}", flush=True)
        if source == "generated":
            print(f"vcmrig api: token {token} (set VCMRIG_API_TOKEN to choose one)", flush=True)
        print(f"vcmrig api: OpenAPI docs http://{host}:{bound}/docs", flush=True)
        print(f"READY api port={bound} pid={os.getpid()}", flush=True)

    server.startup = startup  # type: ignore[method-assign]

    # uvicorn re-raises SIGTERM/SIGINT after a graceful shutdown (exit status -15); a supervised
    # service should exit 0 after shutting down cleanly, so we handle the signals ourselves.
    def _exit(signum: int, _frame: Any) -> None:
        server.should_exit = True

    server.capture_signals = contextlib.nullcontext  # type: ignore[method-assign,assignment]
    signal.signal(signal.SIGTERM, _exit)
    signal.signal(signal.SIGINT, _exit)
    server.run()
    return 0
