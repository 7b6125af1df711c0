"""Bearer-token authentication and the loopback rule.

* Every write (POST/PUT/PATCH/DELETE) needs ``Authorization: Bearer <token>``.
* Reads are open to loopback clients; a non-loopback client (only possible when the API was bound
  to a non-loopback address with ``api.allow_remote = true``) needs the token for reads as well.
* The token is ``$VCMRIG_API_TOKEN`` if set, else ``api.token`` from the config, else a random one
  generated at start-up and printed with the dashboard URL.
* ``Host`` must name a loopback address (``localhost``, 127.0.0.0/8, ``::1``), the configured
  ``api.host`` or an entry of ``api.allowed_hosts`` (DNS rebinding: a page on ``evil.example``
  resolving to 127.0.0.1 sends ``Host: evil.example``).
* A browser ``Origin`` must be loopback, the API's own origin (same ``Host``) or an entry of
  ``api.allowed_origins``; a request or WebSocket from any other origin needs the token.
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping, Sequence
from urllib.parse import urlsplit

from vcmrig.runtime.session import is_loopback_host

TOKEN_ENV = "VCMRIG_API_TOKEN"
MIN_TOKEN_LENGTH = 8


class AuthConfigError(ValueError):
    """The configured token or bind address is unacceptable."""


def resolve_token(configured: str, environ: Mapping[str, str]) -> tuple[str, str]:
    """Return ``(token, source)`` with source ``"env"``, ``"config"`` or ``"generated"``."""
    env = environ.get(TOKEN_ENV, "")
    if env:
        if len(env) < MIN_TOKEN_LENGTH:
            raise AuthConfigError(f"{TOKEN_ENV} must be at least {MIN_TOKEN_LENGTH} characters")
        return env, "env"
    if configured:
        if len(configured) < MIN_TOKEN_LENGTH:
            raise AuthConfigError(f"api.token must be at least {MIN_TOKEN_LENGTH} characters")
        return configured, "config"
    return secrets.token_urlsafe(24), "generated"


def token_matches(expected: str, header_value: str | None) -> bool:
    """Constant-time check of an ``Authorization`` header value against the token."""
    if not header_value:
        return False
    scheme, _, credentials = header_value.partition(" ")
    if scheme.lower() != "bearer" or not credentials:
        return False
    return secrets.compare_digest(credentials.strip().encode(), expected.encode())


def host_of(host_header: str | None) -> str | None:
    """The host name of a ``Host`` header (port and IPv6 brackets removed, lower case)."""
    if not host_header:
        return None
    h = host_header.strip().lower()
    if h.startswith("["):
        end = h.find("]")
        return h[1:end] if end > 0 else None
    if h.count(":") == 1:
        h = h.split(":", 1)[0]
    return h or None


def host_allowed(host_header: str | None, allowed: Sequence[str], bind_host: str = "") -> bool:
    """``Host`` names a loopback address, the bind address, or an ``allowed`` name (``*``: any)."""
    if "*" in allowed:
        return True
    name = host_of(host_header)
    if name is None:
        return False
    if is_loopback_host(name):
        return True
    extra = {a.strip().lower() for a in allowed}
    if bind_host and bind_host not in {"0.0.0.0", "::", ""}:
        extra.add(bind_host.strip("[]").lower())
    return name in extra


def origin_allowed(origin: str | None, host_header: str | None, allowed: Sequence[str]) -> bool:
    """No ``Origin`` (not a browser), a loopback origin, the API's own origin, or an ``allowed``
    origin (``scheme://host[:port]``; ``*``: any). ``Origin: null`` is foreign."""
    if origin is None:
        return True
    if "*" in allowed:
        return True
    o = origin.strip().rstrip("/").lower()
    if o in {a.strip().rstrip("/").lower() for a in allowed}:
        return True
    try:
        parts = urlsplit(o)
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False
    if is_loopback_host(parts.hostname):
        return True
    return host_header is not None and parts.netloc == host_header.strip().lower()


def check_bind(host: str, allow_remote: bool) -> None:
    """Refuse a non-loopback bind address unless explicitly allowed."""
    if not is_loopback_host(host) and not allow_remote:
        raise AuthConfigError(
            f"api.host = {host!r} is not a loopback address; set api.allow_remote = true "
            "(VCMRIG_API__ALLOW_REMOTE=true) to expose the operator API on the network"
        )


def dashboard_url(host: str, port: int, token: str) -> str:
    shown = "127.0.0.1" if host in {"0.0.0.0", "::", ""} else host
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return f"http://{shown}:{port}/?token={token}"
