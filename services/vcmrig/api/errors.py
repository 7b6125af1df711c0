"""JSON errors that say what is wrong, and the request-body size limit."""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send


class ApiError(Exception):
    """An error with an HTTP status and a human-readable reason (``{"detail": reason}``)."""

    def __init__(self, status: int, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.extra = extra


def _loc(loc: Any) -> str:
    return ".".join(str(p) for p in loc) if isinstance(loc, list | tuple) else str(loc)


def summarize_validation(errors: list[Any]) -> str:
    """One line per problem: ``body.target: Input should be a finite number``."""
    parts = []
    for err in errors:
        if isinstance(err, dict):
            msg = str(err.get("msg", "invalid"))
            msg = msg.removeprefix("Value error, ")
            parts.append(f"{_loc(err.get('loc', ()))}: {msg}")
        else:
            parts.append(str(err))
    return "; ".join(parts) or "invalid request"


def _json_safe_input(value: Any, depth: int = 0) -> Any:
    """The offending input as JSON: non-finite floats as strings, big values truncated."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if depth > 4:
        return "..."
    if isinstance(value, dict):
        return {str(k): _json_safe_input(v, depth + 1) for k, v in list(value.items())[:50]}
    if isinstance(value, list | tuple):
        return [_json_safe_input(v, depth + 1) for v in list(value)[:50]]
    if isinstance(value, str) and len(value) > 200:
        return value[:200] + "..."
    if isinstance(value, bytes):
        return value[:200].decode("utf-8", "replace")
    return value


async def _validation_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = []
    for err in exc.errors():
        clean = {k: v for k, v in err.items() if k in {"type", "loc", "msg"}}
        if "input" in err:
            clean["input"] = _json_safe_input(err["input"])
        if "ctx" in err:
            clean["ctx"] = {k: str(v) for k, v in err["ctx"].items()}
        errors.append(clean)
    body = {"detail": jsonable_encoder(errors), "message": summarize_validation(errors)}
    return JSONResponse(status_code=422, content=body)


async def _api_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiError)
    content: dict[str, Any] = {"detail": exc.detail}
    content.update(jsonable_encoder(exc.extra))
    headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
    return JSONResponse(status_code=exc.status, content=content, headers=headers)


async def _http_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    headers = dict(exc.headers or {})
    return JSONResponse(
        status_code=exc.status_code, content={"detail": exc.detail}, headers=headers or None
    )


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation_handler)
    app.add_exception_handler(ApiError, _api_error_handler)
    app.add_exception_handler(StarletteHTTPException, _http_error_handler)


class BodySizeLimit:
    """ASGI middleware: refuse request bodies above ``max_bytes`` with 413 (before parsing)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    length = int(value)
                except ValueError:
                    await self._reject(send, "invalid Content-Length header", 400)
                    return
                if length > self.max_bytes:
                    await self._reject(send, self._message(length), 413)
                    return
        received = 0
        rejected = False

        async def limited_receive() -> Message:
            nonlocal received, rejected
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    rejected = True
                    raise _BodyTooLargeError(received)
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _BodyTooLargeError as exc:
            await self._reject(send, self._message(exc.size, streamed=True), 413)

    def _message(self, size: int, streamed: bool = False) -> str:
        what = "at least " if streamed else ""
        return f"request body too large: {what}{size} bytes, the limit is {self.max_bytes} bytes"

    @staticmethod
    async def _reject(send: Send, detail: str, status: int) -> None:
        import json

        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class _BodyTooLargeError(Exception):
    def __init__(self, size: int) -> None:
        super().__init__(size)
        self.size = size
