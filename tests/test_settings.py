from __future__ import annotations

from pathlib import Path

import pytest
from vcmrig.settings import ConfigError, load_settings


def test_defaults_load() -> None:
    s = load_settings(environ={})
    assert s.rig.id == "rig1"
    assert s.plant.m == pytest.approx(0.5)
    assert pytest.approx(1e-3) == s.rig.T
    assert s.estimators[0].name == "default"


def test_env_overrides_and_names_key() -> None:
    s = load_settings(environ={"VCMRIG_PLANT__M": "0.8", "VCMRIG_RIG__ID": "rig2"})
    assert s.plant.m == pytest.approx(0.8)
    assert s.rig.id == "rig2"
    with pytest.raises(ConfigError, match=r"plant\.m"):
        load_settings(environ={"VCMRIG_PLANT__M": "-1"})
    with pytest.raises(ConfigError, match=r"plant\.mass"):
        load_settings(environ={"VCMRIG_PLANT__MASS": "1"})


def test_user_file_layers_and_bad_file(tmp_path: Path) -> None:
    good = tmp_path / "a.toml"
    good.write_text('[noise]\nkind = "ar1"\n[controller]\nkp = 100.0\n')
    s = load_settings(good, environ={})
    assert s.noise.kind == "ar1" and s.controller.kp == 100.0 and s.plant.m == 0.5
    bad = tmp_path / "b.toml"
    bad.write_text('[noise]\nkind = "pink"\n')
    with pytest.raises(ConfigError, match=r"noise\.kind"):
        load_settings(bad, environ={})
    broken = tmp_path / "c.toml"
    broken.write_text("[noise\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_settings(broken, environ={})
    with pytest.raises(ConfigError, match="not found"):
        load_settings(tmp_path / "missing.toml", environ={})


def test_cross_field_checks() -> None:
    with pytest.raises(ConfigError, match="breakaway"):
        load_settings(environ={}, plant={"breakaway": 0.1})
    with pytest.raises(ConfigError, match="soft_limit"):
        load_settings(environ={}, controller={"soft_limit": 0.03})
    with pytest.raises(ConfigError, match="unique"):
        load_settings(environ={}, estimators=[{"name": "a"}, {"name": "a"}])


@pytest.mark.parametrize(
    "value",
    ["(rx: (worker_thread: 1))", "(rx: (worker_threads: 0))", "(rx: (worker_threads: 1)", "1"],
)
def test_zenoh_runtime_outside_zenohs_form_is_refused(value: str) -> None:
    # Zenoh panics on a malformed ZENOH_RUNTIME: the loop processes would die at session open
    with pytest.raises(ConfigError, match="zenoh_runtime"):
        load_settings(environ={"VCMRIG_RUNTIME__ZENOH_RUNTIME": value})


def test_zenoh_runtime_accepts_zenohs_form_and_empty() -> None:
    for value in ("", "(rx: (worker_threads: 2), tx: (max_blocking_threads: 4),)"):
        s = load_settings(environ={"VCMRIG_RUNTIME__ZENOH_RUNTIME": value})
        assert s.runtime.zenoh_runtime == value.strip()


def test_a_checkout_uses_its_own_config_directory() -> None:
    """Editable install: the package's ``config`` is the checkout's top-level ``config/``."""
    from vcmrig import settings

    root = Path(__file__).resolve().parents[1]
    assert root == settings.CHECKOUT_ROOT
    assert root / "config" == settings.DEFAULT_CONFIG_DIR
    assert (settings.PACKAGE_DIR / "config").is_symlink()
    assert settings.DEFAULT_CONFIG_FILE.read_bytes() == (root / "config/vcmrig.toml").read_bytes()
