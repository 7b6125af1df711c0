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


@pytest.fixture(scope="module")
def secure() -> dict[str, Any]:
    yaml = pytest.importorskip("yaml")
    return dict(yaml.safe_load((ROOT / "docker-compose.secure.yml").read_text()))


def test_the_secure_overlay_gives_every_process_its_own_identity_and_password(
    compose: dict[str, Any], secure: dict[str, Any]
) -> None:
    """docker-compose.secure.yml: every service of docker-compose.yml authenticates as its own
    identity with its own password secret (only that one), and its health check is one its
    identity may run (liveliness, not the request queryables)."""
    from vcmrig.runtime import access

    base, over, secrets = compose["services"], secure["services"], secure["secrets"]
    assert set(over) == set(base)
    for name, svc in over.items():
        if name == "router":
            continue
        env = svc["environment"]
        who = access.ROLE_IDENTITY.get(name, "operator")  # cli: the operator's tools
        assert env["VCMRIG_ZENOH__AUTH__USER"] == who, name
        assert svc["secrets"] == [f"{who}_password"], name
        assert env["VCMRIG_ZENOH__AUTH__PASSWORD_FILE"] == f"/run/secrets/{who}_password", name
        assert secrets[f"{who}_password"]["file"] == f"./credentials/{who}{access.PASSWORD_SUFFIX}"
        merged = {k: str(v) for k, v in {**base[name].get("environment", {}), **env}.items()}
        merged.pop("VCMRIG_CONFIG", None)
        settings = load_settings(environ=merged)
        assert settings.zenoh.auth.enabled and settings.zenoh.mode == "client", name
        check = (svc.get("healthcheck") or base[name].get("healthcheck") or {}).get("test")
        if check and check[1] == "vcmrig":  # requests need the operator or API identity
            assert check[2] == "alive" or who in ("operator", "api"), (name, check)


def test_the_secure_router_reads_what_vcmrig_credentials_init_writes(
    secure: dict[str, Any], tmp_path: Path
) -> None:
    import zenoh
    from vcmrig.cli import main

    router, secrets = secure["services"]["router"], secure["secrets"]
    assert router["command"] == ["-c", "/run/secrets/zenohd_config"]
    assert sorted(router["secrets"]) == ["zenoh_dictionary", "zenohd_config"]
    dictionary = "/run/secrets/zenoh_dictionary"  # where compose mounts that secret
    assert main(["credentials", "init", str(tmp_path), "--zenohd-dictionary", dictionary]) == 0
    for name, spec in secrets.items():
        assert spec["file"].startswith("./credentials/"), name
        assert (tmp_path / spec["file"].removeprefix("./credentials/")).is_file(), name
    conf = zenoh.Config.from_file(str(tmp_path / secrets["zenohd_config"]["file"].split("/")[-1]))
    assert conf.get_json("transport/auth/usrpwd/dictionary_file") == f'"{dictionary}"'
    assert '"default_permission":"deny"' in conf.get_json("access_control").replace(" ", "")
    gitignore = (ROOT / ".gitignore").read_text().split()
    assert "credentials/" in gitignore  # never committed
