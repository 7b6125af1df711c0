"""Zenoh configurations built from settings and ``config/zenoh/*.json5`` (never the default config).

Peer mode (the default, one host): multicast scouting off, every service listens on its own explicit
loopback endpoint ``tcp/<zenoh.host>:<zenoh.port + offset>`` and connects to all the others (a full
mesh: zenoh peers do not forward for each other). Tools (``vcmrig move``, ``tap``, API clients)
connect to every service and listen on an ephemeral loopback port only, so that a restarted service
finds them again through gossip (peers neither forward for each other nor re-dial a lost link).

Client mode (multi-host, docker-compose): every process connects to ``zenoh.router`` only.

Secured (``[zenoh.auth] enabled``, :mod:`vcmrig.runtime.access`): client mode only; every session
authenticates as its identity (user/password), the router checks the dictionary and enforces the
generated access-control policy. The password is read when the config is built and never printed.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import zenoh

from vcmrig.runtime import access
from vcmrig.settings import DEFAULT_CONFIG_DIR, ConfigError, Settings

ROLE_PORT_OFFSET: Final = {"rig": 0, "controller": 1, "estimator": 2, "api": 3}
ServiceRole = Literal["rig", "controller", "estimator", "api"]
ToolRole = Literal["tool", "tap"]


def zenoh_config_dir(settings: Settings) -> Path:
    return (
        Path(settings.zenoh.config_dir)
        if settings.zenoh.config_dir
        else DEFAULT_CONFIG_DIR / "zenoh"
    )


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


def endpoint(host: str, port: int) -> str:
    return f"tcp/{host}:{port}"


def role_endpoint(settings: Settings, role: str) -> str:
    """The endpoint a service listens on in peer mode."""
    return endpoint(settings.zenoh.host, settings.zenoh.port + ROLE_PORT_OFFSET[role])


def service_endpoints(settings: Settings) -> list[str]:
    return [role_endpoint(settings, role) for role in ROLE_PORT_OFFSET]


@dataclass(frozen=True)
class SessionPlan:
    """What a process will do on the network (printed at start-up)."""

    mode: Literal["peer", "client", "router"]
    listen: list[str]
    connect: list[str]
    file: Path
    extra: dict[str, Any] = field(default_factory=dict)
    user: str = ""  # secured: the identity this session authenticates as ("" = no auth)
    secured: bool = False  # [zenoh.auth] enabled (a router: dictionary + access control)

    def describe(self) -> str:
        listen = ",".join(self.listen) or "-"
        connect = ",".join(self.connect) or "-"
        auth = f" user={self.user}" if self.user else ""
        auth += " (access control)" if self.mode == "router" and self.secured else ""
        return f"zenoh {self.mode} listen={listen} connect={connect}{auth} ({self.file.name})"


def plan_session(
    settings: Settings,
    role: ServiceRole | ToolRole,
    *,
    mode: Literal["peer", "client"] | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] | None = None,
    identity: str | None = None,
) -> SessionPlan:
    """Endpoints for ``role`` (a service, ``tool`` or ``tap``) under ``settings``.

    ``connect`` adds endpoints (``--connect``); in client mode they replace ``zenoh.router``.
    ``identity``: the user a secured session authenticates as (default: the role's, see
    :data:`access.ROLE_IDENTITY`; ``zenoh.auth.user`` overrides both).
    """
    zs = settings.zenoh
    mode = mode or zs.mode
    folder = zenoh_config_dir(settings)
    extra_connect = [*zs.connect, *connect]
    secured = zs.auth.enabled
    if secured and mode != "client":
        raise ConfigError(
            'zenoh.auth.enabled needs zenoh.mode = "client" (--mode client) through a router: '
            "peer-to-peer links would bypass the router's access control"
        )
    if mode == "client":
        routers = list(connect) or [zs.router]
        user = (zs.auth.user or identity or access.ROLE_IDENTITY[role]) if secured else ""
        return SessionPlan(
            "client",
            [],
            [*routers, *zs.connect],
            folder / "client.json5",
            {"timeout": True},
            user=user,
            secured=secured,
        )
    if role in ROLE_PORT_OFFSET:
        own = role_endpoint(settings, role)
        lst = [own] if listen is None else list(listen)
        peers = [e for e in service_endpoints(settings) if e != own]
    else:
        # an ephemeral loopback listener: a restarted service reaches this tool again via gossip
        # (zenoh peers do not re-dial a lost link, and do not forward for each other)
        lst = [endpoint(zs.host, 0)] if listen is None else list(listen)
        peers = service_endpoints(settings)
    return SessionPlan("peer", lst, _unique([*peers, *extra_connect]), folder / "peer.json5")


def _unique(items: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(items))


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


def build_config(settings: Settings, plan: SessionPlan) -> zenoh.Config:
    """A zenoh.Config from the plan's json5 file with endpoints and safety settings enforced."""
    if not plan.file.exists():
        raise FileNotFoundError(f"zenoh config file not found: {plan.file}")
    conf = zenoh.Config.from_file(str(plan.file))
    _insert(conf, "mode", plan.mode)
    _insert(conf, "scouting/multicast/enabled", False)
    _insert(conf, "listen/endpoints", plan.listen)
    _insert(conf, "connect/endpoints", plan.connect)
    if plan.mode == "client":
        _insert(conf, "connect/timeout_ms", settings.zenoh.connect_timeout_ms)
    if settings.zenoh.lowlatency:
        _insert(conf, "transport/unicast/lowlatency", True)
        _insert(conf, "transport/unicast/qos/enabled", False)
    if plan.user:
        _insert(conf, "transport/auth/usrpwd/user", plan.user)
        _insert(conf, "transport/auth/usrpwd/password", access.read_password(settings, plan.user))
    if plan.mode == "router" and plan.secured:
        _insert(
            conf, "transport/auth/usrpwd/dictionary_file", str(access.dictionary_path(settings))
        )
        _insert(conf, "access_control", access.acl_config())
    return conf


def router_plan(settings: Settings, listen: Sequence[str] = ()) -> SessionPlan:
    lst = list(listen) or [settings.zenoh.router]
    return SessionPlan(
        "router",
        lst,
        list(settings.zenoh.connect),
        zenoh_config_dir(settings) / "router.json5",
        secured=settings.zenoh.auth.enabled,
    )


def _tcp_reachable(ep: str, timeout: float = 2.0) -> bool:
    """True if a TCP connection to ``tcp/host:port`` is accepted."""
    if not ep.startswith("tcp/"):
        return False
    host, _, port = ep[4:].rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def open_session(settings: Settings, plan: SessionPlan) -> zenoh.Session:
    """Open a session; a port in use, an unreachable router or refused credentials raise with a
    clear message."""
    conf = build_config(settings, plan)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        if plan.mode == "client" and any(_tcp_reachable(ep) for ep in plan.connect):
            # zenoh reports a refused handshake as a connect timeout: say what it means
            why = (
                f"the router accepts TCP but refused the Zenoh session of user {plan.user!r}: "
                "a wrong password or an unknown user, or a router without authentication "
                "(zenoh.auth.enabled must be the same on both sides)"
                if plan.user
                else "the router accepts TCP connections but no Zenoh session was established: "
                "it may require authentication ([zenoh.auth])"
            )
            raise ConnectionError(
                f"cannot open Zenoh session ({plan.describe()}): {why} (zenoh: {exc})"
            ) from exc
        raise ConnectionError(f"cannot open Zenoh session ({plan.describe()}): {exc}") from exc
