"""One source of defaults: the shipped ``config/vcmrig.toml``.

The settings models declare types and bounds only (no defaults); the pure core reads no files and
keeps documented defaults of its own, and these tests pin every one of them to the shipped TOML:
change a default in one place only and a test here names it.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from typing import Any

import pytest
from pydantic import BaseModel, ValidationError
from vcmrig import build
from vcmrig.core.control import DEFAULT_GAINS
from vcmrig.core.estimators import EstimatorConfig, preset_config
from vcmrig.core.plant import PlantParams
from vcmrig.core.servo import DEFAULT_FF_PARAMS, ServoConfig
from vcmrig.settings import DEFAULT_CONFIG_FILE, Settings, load_settings


def shipped() -> Settings:
    return load_settings(environ={})


def _leaves(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_leaves(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): data}


def _model_keys(model: type[BaseModel], prefix: str = "") -> list[str]:
    keys = []
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            keys += _model_keys(ann, f"{prefix}{name}.")
        else:
            keys.append(f"{prefix}{name}")
    return keys


def _models(model: type[BaseModel]) -> list[type[BaseModel]]:
    out = [model]
    for field in model.model_fields.values():
        for arg in (field.annotation, *typing.get_args(field.annotation)):
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                out += _models(arg)
    return out


# per-entry defaults of a list item, not values the shipped file could hold once for all
_ENTRY_DEFAULTS = {("EstimatorSettings", "preset")}


def test_settings_declare_no_defaults_of_their_own() -> None:
    """settings.py holds types and bounds; every default lives in config/vcmrig.toml."""
    with_default = [
        f"{m.__name__}.{name}"
        for m in _models(Settings)
        for name, field in m.model_fields.items()
        if not field.is_required() and (m.__name__, name) not in _ENTRY_DEFAULTS
    ]
    assert not with_default, (
        f"defaults in settings.py instead of config/vcmrig.toml: {with_default}"
    )


def test_the_shipped_toml_names_every_setting() -> None:
    with DEFAULT_CONFIG_FILE.open("rb") as fh:
        data = tomllib.load(fh)
    raw = _leaves({k: v for k, v in data.items() if k != "estimators"})
    missing = [k for k in _model_keys(Settings) if k != "estimators" and k not in raw]
    assert not missing, f"settings missing from config/vcmrig.toml: {missing}"
    del data["plant"]["m"]  # and a key missing from it is named, not defaulted
    with pytest.raises(ValidationError, match=r"plant\.m\n  Field required"):
        Settings.model_validate(data)


def test_core_gains_are_the_shipped_controller_section() -> None:
    s = shipped()
    assert build.pid_gains(s) == DEFAULT_GAINS
    ref = EstimatorConfig()
    c = s.controller
    assert (ref.ref_kp, ref.ref_ki, ref.ref_kd, ref.ref_d_tau, ref.ref_kaw) == (
        c.kp, c.ki, c.kd, c.d_filter_tau, c.kaw,
    )  # fmt: skip
    assert ref.ref_u_max == s.plant.u_max
    # the builder's reference-copy overrides are no-ops at the shipped defaults
    for cfg in build.estimator_configs(s):
        es = next(e for e in s.estimators if e.name == cfg.name)
        assert cfg == preset_config(es.preset, name=es.name, **es.overrides())


# ServoConfig fields whose core default deliberately differs from a configured stack
_SERVO_OWN = {
    "adaptive": "a bare core servo has no estimator to adapt from",
}
# PlantParams fields that are not [plant] physics
_PLANT_OWN = {
    "noise_kind": "the core's default plant is noise-free (noise is the [noise] section)",
    "noise_sigma": "as noise_kind",
    "x0": "initial position, not a setting",
}


@pytest.mark.parametrize(
    ("core", "built", "own"),
    [
        (ServoConfig(), build.servo_config, _SERVO_OWN),
        (PlantParams(), build.plant_params, _PLANT_OWN),
    ],
    ids=["ServoConfig", "PlantParams"],
)
def test_core_config_defaults_are_the_shipped_toml(
    core: Any, built: Any, own: dict[str, str]
) -> None:
    from_toml = built(shipped())
    configured = _configured_fields(core, built)
    differ = {
        f: (getattr(core, f), getattr(from_toml, f))
        for f in configured
        if f not in own and getattr(core, f) != getattr(from_toml, f)
    }
    assert not differ, f"{type(core).__name__} default != config/vcmrig.toml: {differ}"
    assert build.nominal_feedforward(shipped()) == DEFAULT_FF_PARAMS


def _configured_fields(core: Any, built: Any) -> list[str]:
    """Fields the builder sets from the settings (the others are core-only knobs)."""
    import inspect

    src = inspect.getsource(built)
    return [f.name for f in dataclasses.fields(core) if f"{f.name}=" in src]
