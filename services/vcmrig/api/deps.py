"""FastAPI dependencies: the service context, settings, auth, store readers and the rig client."""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Annotated

from fastapi import Depends, Request, WebSocket

from vcmrig.api.auth import is_loopback_host, token_matches
from vcmrig.api.errors import ApiError
from vcmrig.recorder.store import StoreReader
from vcmrig.settings import Settings

if TYPE_CHECKING:
    from vcmrig.api.context import ApiContext


def get_context(request: Request) -> ApiContext:
    """The service context, bound to the rig of the path (``/api/rigs/{rig}/...``; unknown rig:
    404) or to the default rig (every other path)."""
    ctx: ApiContext = request.app.state.ctx
    rig = request.path_params.get("rig")
    return ctx if rig is None else ctx.bound(str(rig))


ContextDep = Annotated["ApiContext", Depends(get_context)]


def get_settings(request: Request) -> Settings:
    return get_context(request).settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def _client_host(request: Request | WebSocket) -> str | None:
    return request.client.host if request.client is not None else None


def require_token(request: Request) -> None:
    """Writes: ``Authorization: Bearer <token>`` or 401 (nothing is changed)."""
    ctx = get_context(request)
    header = request.headers.get("authorization")
    if not token_matches(ctx.token, header):
        reason = "missing" if not header else "wrong or malformed"
        raise ApiError(
            401,
            f"{reason} bearer token: writes need 'Authorization: Bearer <token>' "
            "(the token is printed at start-up, or set VCMRIG_API_TOKEN)",
        )


def allow_read(request: Request) -> None:
    """Reads are open on loopback; other clients need the token too."""
    if is_loopback_host(_client_host(request)):
        return
    require_token(request)


def websocket_allowed(ws: WebSocket, token: str) -> bool:
    """Loopback clients, or any client presenting the token (header or ``?token=``)."""
    if is_loopback_host(_client_host(ws)):
        return True
    header = ws.headers.get("authorization")
    if token_matches(token, header):
        return True
    query = ws.query_params.get("token")
    return query is not None and token_matches(token, f"Bearer {query}")


WriteAuth = Depends(require_token)
ReadAuth = Depends(allow_read)


def get_reader(request: Request) -> Iterator[StoreReader]:
    """A fresh read-only connection per request (the recorder writes concurrently)."""
    reader = get_context(request).open_reader()
    try:
        yield reader
    finally:
        reader.close()


ReaderDep = Annotated[StoreReader, Depends(get_reader)]
