"""Bearer-token authentication and the loopback rule.

* Every write (POST/PUT/PATCH/DELETE) needs ``Authorization: Bearer <token>``.
* Reads are open to loopback clients; a non-loopback client (only possible when the API was bound
  to a non-loopback address with ``api.allow_remote = true``) needs the token for reads as well.
* The token is ``$VCMRIG_API_TOKEN`` if set, else ``api.token`` from the config, else a random one
  generated at start-up and printed with the dashboard URL.
"""

from __future__ import annotations

import ipaddress
import secrets
from collections.abc import Mapping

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


def is_loopback_host(host: str | None) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost`` (``None``/unknown is not loopback)."""
    if not host:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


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
