"""docker-compose.yml and the Dockerfile, read statically (Docker cannot run here; the compose
commands themselves run in tests/runtime/test_runtime_stack.py without Docker)."""

from __future__ import annotations

import re
import typing
from pathlib import Path
from typing import Any

import pytest
from vcmrig.runtime.cli import up_roles
from vcmrig.runtime.keys import Role
from vcmrig.settings import ConfigError, load_settings

ROOT = Path(__file__).resolve().parents[1]
LOOP = {"rig", "controller"}


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    yaml = pytest.importorskip("yaml")
    return dict(yaml.safe_load((ROOT / "docker-compose.yml").read_text()))


def _runs(service: dict[str, Any]) -> str | None:
    cmd = service.get("command") or []
    return cmd[1] if cmd[:1] == ["vcmrig"] and len(cmd) > 1 else None


def test_every_process_of_vcmrig_up_is_a_compose_service(compose: dict[str, Any]) -> None:
    services = compose["services"]
    roles = up_roles(estimator=True, api=True, rerun=True)
    assert len(roles) == 6
    for role in roles:
        assert role in services, f"`vcmrig up` starts {role}; docker-compose.yml has no service"
        assert _runs(services[role]) == role, services[role].get("command")
    assert "eclipse/zenoh" in services["router"]["image"]


def test_every_service_the_readme_names_is_in_compose(compose: dict[str, Any]) -> None:
    readme = (ROOT / "README.md").read_text()
    processes = {*typing.get_args(Role), "router"}
    named = {cmd for cmd in re.findall(r"`vcmrig ([a-z][a-z-]*)", readme) if cmd in processes}
    assert named >= {"api", "recorder", "rerun-logger", "router"}, named  # the README's table
    named |= {w for w in ("rig", "controller", "estimator") if re.search(rf"\b{w}\b", readme)}
    services = compose["services"]
    missing = sorted(n for n in named if n not in services)
    assert not missing, f"README names {missing}; docker-compose.yml does not run them"


def test_cpusets_wait_mode_health_checks_and_the_recordings_volume(
    compose: dict[str, Any],
) -> None:
    services = compose["services"]
    for name, svc in services.items():
        assert svc.get("cpuset") == ("1" if name in LOOP else "0"), name
        env = svc.get("environment") or {}
        if name in LOOP:  # auto would resolve to sleep inside a 1-CPU cpuset
            assert env.get("VCMRIG_RUNTIME__WAIT") == "spin", name
        if _runs(svc) in up_roles():
            assert svc["healthcheck"]["test"][0] == "CMD", name
    volumes = compose["volumes"]
    for name in ("recorder", "api"):
        env = services[name]["environment"]
        mounts = dict(v.split(":")[:2] for v in services[name]["volumes"])
        data_dir = env["VCMRIG_RECORDER__DATA_DIR"]
        (vol,) = [src for src, dst in mounts.items() if dst == data_dir]
        assert vol in volumes, f"{name}: {data_dir} is not on a named volume"
    assert "rerun" in services["rerun-logger"]["profiles"]


def test_compose_environments_are_valid_settings(compose: dict[str, Any]) -> None:
    for name, svc in compose["services"].items():
        env = {k: str(v) for k, v in (svc.get("environment") or {}).items()}
        env.pop("VCMRIG_CONFIG", None)  # a path inside the container (the mounted config/)
        try:  # a misspelt key or a bad value names itself here
            load_settings(environ=env)
        except ConfigError as exc:
            raise AssertionError(f"service {name}: {exc}") from exc


def test_the_image_builds_the_dashboard_and_installs_a_wheel(compose: dict[str, Any]) -> None:
    docker = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM node:\S+ AS web$", docker, re.M)
    assert "npm ci" in docker and "npm run build" in docker
    (dest,) = re.findall(r"^COPY --from=web /web/dist (\S+)$", docker, re.M)
    assert compose["services"]["api"]["environment"]["VCMRIG_API__STATIC_DIR"] == dest
    assert re.search(r"^RUN pip install /tmp/dist/\*\.whl", docker, re.M)  # not editable
    assert "issue 4" not in (ROOT / "docker-compose.yml").read_text()
