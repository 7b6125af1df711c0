"""Scenarios: a move sequence, parameter schedule and settings overrides, from ``config/scenarios``.

A scenario file is TOML::

    [scenario]
    description = "back-and-forth cubic moves, payload pick-up at 0.6 s"
    duration = 1.2                      # total simulated time [s]

    [overrides]                         # any section of vcmrig.toml
    noise = { kind = "ar1", sigma = 1e-6 }

    [[moves]]                           # issued one after another
    target = 0.01                       # [m]
    profile = "cubic"                   # cubic | quintic | trapezoid | scurve
    duration = 0.05                     # [s]   (or v_max / a_max / j_max)
    dwell = 0.1                         # rest after the move's profile ends [s]

    [[schedule]]                        # emulator parameter changes
    type = "mass_step"                  # mass_step | friction_ramp | disturbance
    t = 0.6
    m = 0.8

Moves are issued at planned sample indices (start of the previous move + its profile duration +
dwell), so a run is exactly reproducible.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from vcmrig.settings import DEFAULT_CONFIG_DIR, ConfigError
from vcmrig.validation import bounded

SCENARIO_DIR = DEFAULT_CONFIG_DIR / "scenarios"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class MoveSpec(_Model):
    target: float = bounded("position")
    profile: Literal["cubic", "quintic", "trapezoid", "scurve"] = "cubic"
    duration: float | None = bounded("duration", None)
    v_max: float | None = bounded("v_max", None)
    a_max: float | None = bounded("a_max", None)
    j_max: float | None = bounded("j_max", None)
    dwell: float = Field(0.1, ge=0, le=3600)


class MassStepSpec(_Model):
    type: Literal["mass_step"]
    t: float = Field(ge=0, le=1e6)
    m: float = bounded("mass")


class FrictionRampSpec(_Model):
    type: Literal["friction_ramp"]
    t_start: float = Field(ge=0, le=1e6)
    t_end: float = Field(ge=0, le=1e6)
    b_end: float | None = bounded("viscous", None)
    coulomb_end: float | None = bounded("coulomb", None)


class DisturbanceSpec(_Model):
    type: Literal["disturbance"]
    t_start: float = Field(ge=0, le=1e6)
    t_end: float = Field(ge=0, le=1e6)
    force: float = bounded("disturbance")


ScheduleSpec = Annotated[
    MassStepSpec | FrictionRampSpec | DisturbanceSpec, Field(discriminator="type")
]


class ScenarioHeader(_Model):
    description: str = ""
    duration: float | None = Field(None, gt=0, le=3600)
    start_delay: float = Field(0.02, ge=0, le=60)


class Scenario(_Model):
    name: str = "scenario"
    scenario: ScenarioHeader = ScenarioHeader()
    overrides: dict[str, Any] = Field(default_factory=dict)
    moves: list[MoveSpec] = Field(default_factory=list)
    schedule: list[ScheduleSpec] = Field(default_factory=list)
    repeat: int = Field(1, ge=1, le=10000)


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``config/scenarios``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by name (from ``config/scenarios``) or by path.

    Raises
    ------
    ConfigError
        Unknown name, unreadable file, invalid TOML, or an invalid field (the message names it).
    """
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ConfigError(
                f"unknown scenario {name_or_path!r}; shipped: {', '.join(list_scenarios())}"
            )
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"scenario file not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc
    data.setdefault("name", path.stem)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        lines = [
            f"{'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}"
            for err in exc.errors()
        ]
        raise ConfigError(f"invalid scenario ({path}):\n  " + "\n  ".join(lines)) from exc
