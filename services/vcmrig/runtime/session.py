"""Zenoh configurations built from settings and ``config/zenoh/*.json5`` (never the default config).

Peer mode (the default, one host): multicast scouting off, every service listens on its own explicit
loopback endpoint ``tcp/<zenoh.host>:<zenoh.port + offset>`` and connects to all the others (a full
mesh: zenoh peers do not forward for each other). Tools (``vcmrig move``, ``tap``, API clients)
connect to every service and listen on an ephemeral loopback port only, so that a restarted service
finds them again through gossip (peers neither forward for each other nor re-dial a lost link).

Client mode (multi-host, docker-compose): every process connects to ``zenoh.router`` only.
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import zenoh

from vcmrig.settings import DEFAULT_CONFIG_DIR, Settings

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

    def describe(self) -> str:
        listen = ",".join(self.listen) or "-"
        connect = ",".join(self.connect) or "-"
        return f"zenoh {self.mode} listen={listen} connect={connect} ({self.file.name})"


def plan_session(
    settings: Settings,
    role: ServiceRole | ToolRole,
    *,
    mode: Literal["peer", "client"] | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] | None = None,
) -> SessionPlan:
    """Endpoints for ``role`` (a service, ``tool`` or ``tap``) under ``settings``.

    ``connect`` adds endpoints (``--connect``); in client mode they replace ``zenoh.router``.
    """
    zs = settings.zenoh
    mode = mode or zs.mode
    folder = zenoh_config_dir(settings)
    extra_connect = [*zs.connect, *connect]
    if mode == "client":
        routers = list(connect) or [zs.router]
        return SessionPlan(
            "client", [], [*routers, *zs.connect], folder / "client.json5", {"timeout": True}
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
    return conf


def router_plan(settings: Settings, listen: Sequence[str] = ()) -> SessionPlan:
    lst = list(listen) or [settings.zenoh.router]
    return SessionPlan(
        "router", lst, list(settings.zenoh.connect), zenoh_config_dir(settings) / "router.json5"
    )


def open_session(settings: Settings, plan: SessionPlan) -> zenoh.Session:
    """Open a session; a port in use or an unreachable router raises with a clear message."""
    conf = build_config(settings, plan)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ConnectionError(f"cannot open Zenoh session ({plan.describe()}): {exc}") from exc
