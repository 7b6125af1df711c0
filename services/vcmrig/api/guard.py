"""ASGI middleware checking ``Host`` and ``Origin`` on every HTTP request and WebSocket handshake
(the rules are in :mod:`vcmrig.api.auth`).

* A ``Host`` that is neither loopback, the bind address nor in ``api.allowed_hosts``: HTTP 400 /
  WebSocket refused (DNS rebinding).
* A foreign ``Origin`` (a page of another site in the operator's browser): HTTP 403 / WebSocket
  refused unless the request carries the token (``Authorization: Bearer`` or, for a WebSocket,
  ``?token=``). Nothing behind the guard runs for a refused request.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from urllib.parse import parse_qs

from starlette.datastructures import Headers
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from vcmrig.api.auth import host_allowed, origin_allowed, token_matches


@dataclass
class GuardStats:
    """Requests refused by the guard (shown in ``GET /api/rig`` -> ``telemetry``)."""

    refused_host: int = 0
    refused_origin: int = 0


class HostOriginGuard:
    def __init__(
        self,
        app: ASGIApp,
        *,
        token: str,
        allowed_hosts: Sequence[str] = (),
        allowed_origins: Sequence[str] = (),
        bind_host: str = "",
        stats: GuardStats | None = None,
    ) -> None:
        self.app = app
        self.token = token
        self.allowed_hosts = tuple(allowed_hosts)
        self.allowed_origins = tuple(allowed_origins)
        self.bind_host = bind_host
        self.stats = stats if stats is not None else GuardStats()

    def _has_token(self, scope: Scope, headers: Headers) -> bool:
        if token_matches(self.token, headers.get("authorization")):
            return True
        if scope["type"] != "websocket":
            return False
        query = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token") or []
        return bool(query) and token_matches(self.token, f"Bearer {query[0]}")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        host = headers.get("host")
        if not host_allowed(host, self.allowed_hosts, self.bind_host):
            self.stats.refused_host += 1
            await self._refuse(
                scope,
                receive,
                send,
                400,
                f"Host {host!r} is not allowed (loopback names by default): add the name the "
                "API is reached by to api.allowed_hosts",
            )
            return
        origin = headers.get("origin")
        if not origin_allowed(origin, host, self.allowed_origins) and not self._has_token(
            scope, headers
        ):
            self.stats.refused_origin += 1
            await self._refuse(
                scope,
                receive,
                send,
                403,
                f"Origin {origin!r} is foreign: it needs the token (or add it to "
                "api.allowed_origins)",
            )
            return
        await self.app(scope, receive, send)

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, why: str) -> None:
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": why[:120]})
            return
        await JSONResponse({"detail": why}, status_code=status)(scope, receive, send)
