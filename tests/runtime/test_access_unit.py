"""A secured deployment's pieces without processes: settings, identities, credentials files, the
generated access-control policy and the Zenoh configs built from them (the behaviour through a
real router is tests/faults/test_access_control.py)."""

from __future__ import annotations

import json
import stat
from pathlib import Path
from typing import Any

import pytest
import zenoh
from vcmrig.runtime import access
from vcmrig.runtime.keys import ANY_RIG, Keys
from vcmrig.runtime.session import build_config, plan_session, router_plan
from vcmrig.settings import ConfigError, Settings, load_settings


def secured(tmp: Path, **auth: Any) -> Settings:
    return load_settings(
        environ={},
        zenoh={"mode": "client", "auth": {"enabled": True, "credentials_dir": str(tmp), **auth}},
    )


def test_the_shipped_default_is_unsecured_peer_mode() -> None:
    s = load_settings(environ={})
    assert s.zenoh.auth.enabled is False and s.zenoh.mode == "peer"
    plan = plan_session(s, "rig")
    assert plan.user == "" and not plan.secured
    conf = build_config(s, plan)
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) is None
    assert json.loads(conf.get_json("access_control/enabled")) is False


def test_auth_settings_are_validated_and_overridable_from_the_environment(tmp_path: Path) -> None:
    env = {"VCMRIG_ZENOH__AUTH__ENABLED": "true", "VCMRIG_ZENOH__AUTH__USER": "logger"}
    s = load_settings(environ=env)
    assert s.zenoh.auth.enabled and s.zenoh.auth.user == "logger"
    with pytest.raises(ConfigError, match=r"zenoh\.auth\.user"):
        load_settings(environ={"VCMRIG_ZENOH__AUTH__USER": "root"})
    with pytest.raises(ConfigError, match=r"zenoh\.auth\.colour"):
        load_settings(environ={"VCMRIG_ZENOH__AUTH__COLOUR": "x"})


def test_secured_sessions_are_client_mode_with_the_role_identity(tmp_path: Path) -> None:
    access.init_credentials(tmp_path)
    s = secured(tmp_path)
    users = {
        role: plan_session(s, role).user  # type: ignore[arg-type]
        for role in ("rig", "controller", "estimator", "api", "tool", "tap")
    }
    assert users == {
        "rig": "rig",
        "controller": "controller",
        "estimator": "estimator",
        "api": "api",
        "tool": "operator",
        "tap": "logger",
    }
    assert plan_session(s, "tap", identity="recorder").user == "recorder"
    own = secured(tmp_path, user="logger")  # the setting wins over the role
    assert plan_session(own, "rig").user == "logger"
    with pytest.raises(ConfigError, match=r"needs zenoh\.mode"):
        plan_session(s, "rig", mode="peer")
    plan = plan_session(s, "controller")
    conf = build_config(s, plan)
    password = (tmp_path / "controller.password").read_text().strip()
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "controller"
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == password
    assert password not in plan.describe() and "user=controller" in plan.describe()


def test_the_password_comes_from_the_environment_then_the_file(tmp_path: Path) -> None:
    s = secured(tmp_path)
    with pytest.raises(ConfigError, match=r"no password for user 'rig': .*rig\.password"):
        access.read_password(s, "rig", environ={})
    (tmp_path / "rig.password").write_text("from-file\n")
    assert access.read_password(s, "rig", environ={}) == "from-file"
    env = {access.PASSWORD_ENV: "from-env"}
    assert access.read_password(s, "rig", environ=env) == "from-env"
    own = tmp_path / "elsewhere"
    own.write_text("  spaced  \nignored second line\n")
    assert access.read_password(secured(tmp_path, password_file=str(own)), "rig", {}) == "spaced"
    (tmp_path / "rig.password").write_text("\n")
    with pytest.raises(ConfigError, match="one non-empty line") as err:
        access.read_password(s, "rig", environ={})
    assert "from-file" not in str(err.value)


def test_credentials_are_private_kept_and_rotated(tmp_path: Path) -> None:
    folder = tmp_path / "creds"
    assert access.init_credentials(folder) == list(access.IDENTITIES)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = {p.name: p for p in folder.iterdir()}
    for name in (access.DICTIONARY, *(f"{w}{access.PASSWORD_SUFFIX}" for w in access.IDENTITIES)):
        assert stat.S_IMODE(files[name].stat().st_mode) == 0o600, name
    pw = {w: (folder / f"{w}.password").read_text().strip() for w in access.IDENTITIES}
    assert len(set(pw.values())) == len(pw) and all(len(p) >= 32 for p in pw.values())
    lines = (folder / access.DICTIONARY).read_text().split()
    assert lines == [f"{w}:{pw[w]}" for w in access.IDENTITIES]
    (folder / "logger.password").unlink()
    assert access.init_credentials(folder) == ["logger"]  # the others are kept
    assert (folder / "rig.password").read_text().strip() == pw["rig"]
    assert access.init_credentials(folder, rotate=True) == list(access.IDENTITIES)
    assert (folder / "rig.password").read_text().strip() != pw["rig"]


def test_the_policy_denies_by_default_and_gives_each_key_one_writer() -> None:
    acl = access.acl_config()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in rules.values())  # an allow-list only
    assert {s["id"]: s["usernames"] for s in acl["subjects"]} == {w: [w] for w in access.IDENTITIES}

    def allowed(who: str, message: str, flow: str = "ingress") -> set[str]:
        (policy,) = [p for p in acl["policies"] if p["subjects"] == [who]]
        return {
            key
            for rid in policy["rules"]
            for key in rules[rid]["key_exprs"]
            if message in rules[rid]["messages"] and flow in rules[rid]["flows"]
        }

    k = Keys(ANY_RIG)
    writers = {w: allowed(w, "put") for w in access.IDENTITIES}
    assert [w for w, keys in writers.items() if k.command in keys] == ["controller", "conformance"]
    assert [w for w, keys in writers.items() if k.state in keys] == ["rig"]
    assert [w for w, keys in writers.items() if k.params_all in keys] == ["estimator"]
    assert writers["logger"] == writers["operator"] == writers["api"] == set()
    assert allowed("logger", "query") == set() and allowed("logger", "liveliness_token") == set()
    assert allowed("logger", "declare_subscriber") == {"vcmrig/**"}
    assert (
        allowed("operator", "query")
        == allowed("api", "query")
        == {
            k.requests("controller"),
            k.requests("rig"),
            k.requests("estimator"),
            k.requests("recorder"),
        }
    )
    assert allowed("recorder", "query") == {
        "vcmrig/*/controller/request/status",
        "vcmrig/*/rig/trace/history",
        "vcmrig/*/rig/truth/history",
        "vcmrig/*/controller/trace/history",
        "vcmrig/*/estimator/params/*/history",
    }
    assert allowed("controller", "declare_queryable") == {
        "vcmrig/*/controller/request/*",
        "vcmrig/*/controller/trace/history",
    }
    assert allowed("recorder", "declare_queryable") == {"vcmrig/*/recorder/request/*"}
    assert allowed("api", "declare_queryable") == allowed("logger", "declare_queryable") == set()
    assert allowed("rig", "liveliness_token") == {"vcmrig/*/alive/rig"}
    for who in access.IDENTITIES:  # every identity receives what it subscribed to
        assert allowed(who, "put", "egress") == {"vcmrig/**"}
    # nobody may put on a wildcard that includes the command key (the bypass a deny-list has)
    for keys in writers.values():
        assert not keys & {"vcmrig/**", "**", "vcmrig/*/controller/*", "vcmrig/*/controller/**"}


def test_the_router_config_carries_the_dictionary_and_the_policy(tmp_path: Path) -> None:
    s = secured(tmp_path)
    with pytest.raises(ConfigError, match=r"dictionary .*dictionary\.txt does not exist"):
        build_config(s, router_plan(s))
    access.init_credentials(tmp_path)
    plan = router_plan(s)
    assert plan.secured and plan.user == "" and "(access control)" in plan.describe()
    conf = build_config(s, plan)
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == str(
        tmp_path / access.DICTIONARY
    )
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) is None
    got = json.loads(conf.get_json("access_control"))
    assert got["default_permission"] == "deny" and len(got["rules"]) == len(
        access.acl_config()["rules"]
    )


def test_the_zenohd_config_is_valid_zenoh_json5(tmp_path: Path) -> None:
    base = Path(access.__file__).resolve().parents[1] / "config" / "zenoh" / "router-docker.json5"
    text = access.zenohd_config(base, "/run/secrets/zenoh_dictionary")
    conf = zenoh.Config.from_json5(text)
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")) == (
        "/run/secrets/zenoh_dictionary"
    )
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"


def test_vcmrig_up_secure_needs_a_router(capsys: pytest.CaptureFixture[str]) -> None:
    from vcmrig.cli import main

    assert main(["up", "--secure", "--no-api"]) == 2  # nothing started
    assert "add --rigs N" in capsys.readouterr().err
