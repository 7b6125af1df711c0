"""Validation by physics, not by sign: one bounds table (vcmrig.core.bounds) refuses degenerate
values in the core, the settings, the scenario files and the Zenoh request structs alike."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.bounds import BOUNDS, check
from vcmrig.core.control import PIDGains
from vcmrig.core.estimators import EstimatorConfig
from vcmrig.core.openloop import OpenLoopRamp, validate_ramp
from vcmrig.core.plant import MassStep, PlantParams, VoiceCoilPlant
from vcmrig.core.profiles import make_profile
from vcmrig.runtime import messages as m
from vcmrig.scenario import load_scenario
from vcmrig.settings import ConfigError, load_settings

DEGENERATE_MASSES = [5e-324, 1e-12, 0.0, -0.5, 1e9, math.nan, math.inf]


@pytest.mark.parametrize("mass", DEGENERATE_MASSES)
def test_plant_refuses_degenerate_mass_and_changes_nothing(mass: float) -> None:
    plant = VoiceCoilPlant(PlantParams(), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"m \(moving mass\) must lie within|m must be finite"):
        plant.set_mass(mass)
    assert plant.mass == 0.5
    plant.advance(1.0)  # the exact step still works (5e-324 used to divide by zero here)
    assert math.isfinite(plant.measure())
    with pytest.raises(ValueError, match=r"moving mass|finite"):
        PlantParams(m=mass)
    with pytest.raises(ValueError, match=r"moving mass|finite"):
        MassStep(t=0.1, m=mass)


def test_plant_refuses_a_degenerate_time_constant() -> None:
    """Each value inside its own bound, but m/c below 1 us: T/tau would be ~1e9."""
    with pytest.raises(ValueError, match=r"m/\(b \+ Ka\*Kf\*Kbemf\)"):
        PlantParams(m=1e-3, b=1e4)
    plant = VoiceCoilPlant(PlantParams(m=1e-3), np.random.default_rng(0))
    with pytest.raises(ValueError, match="time constant"):
        plant.set_viscous(1e4)
    assert plant.viscous == 5.0


@settings(deadline=None, max_examples=40)
@given(
    m=st.floats(BOUNDS["mass"].lo, BOUNDS["mass"].hi),
    u=st.floats(-1e3, 1e3),
    dist=st.floats(BOUNDS["disturbance"].lo, BOUNDS["disturbance"].hi),
)
def test_any_mass_within_bounds_integrates_finitely(m: float, u: float, dist: float) -> None:
    plant = VoiceCoilPlant(PlantParams(x_min=-math.inf, x_max=math.inf), np.random.default_rng(1))
    plant.set_mass(m)
    plant.set_disturbance(dist)
    for _ in range(20):
        plant.measure()
        plant.advance(u)
    assert math.isfinite(plant.position) and math.isfinite(plant.velocity)


@pytest.mark.parametrize("duration", [5e-324, 1e-9, 0.0, -1.0, 61.0])
def test_profiles_refuse_degenerate_durations(duration: float) -> None:
    with pytest.raises(ValueError, match=r"duration \(move time\) must lie within"):
        make_profile("cubic", 0.0, 0.0, duration)
    with pytest.raises(ValueError, match="must lie within"):
        m.ProfileRequest(duration=duration)
    with pytest.raises(ValueError, match="must lie within"):
        m.MoveRequest(target=0.01, duration=duration)


def test_profiles_refuse_degenerate_limits_and_positions() -> None:
    with pytest.raises(ValueError, match=r"v_max \(velocity limit\)"):
        make_profile("trapezoid", 0.0, 0.01, v_max=5e-324, a_max=1.0)
    with pytest.raises(ValueError, match=r"target \(position\)"):
        make_profile("cubic", 0.0, 1e300, 0.05)


@pytest.mark.parametrize(
    ("field", "value"), [("kp", 1e300), ("ki", -1.0), ("kd", 1e7), ("d_filter_tau", 100.0)]
)
def test_pid_gains_refuse_unphysical_values(field: str, value: float) -> None:
    kw = {"kp": 1.0, "ki": 0.0, "kd": 0.0, field: value}
    with pytest.raises(ValueError, match=f"{field} .* must lie within"):
        PIDGains(**kw)
    with pytest.raises(ValueError, match="must lie within"):
        m.GainsRequest(**{field: value})


@pytest.mark.parametrize(("field", "value"), [("lam", 1e-300), ("lam", 0.5), ("p0", 5e-324)])
def test_estimator_config_refuses_unstable_values(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"{field} .* must lie within"):
        EstimatorConfig(name="x", **{field: value})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=f"fields.{field}"):
        m.EstimatorConfigRequest(name="x", fields={field: value})


def test_open_loop_ramp_bounds() -> None:
    assert "ramp rate" in validate_ramp(OpenLoopRamp(1, 5e-324, 1.0, 1e-5), 10.0)
    assert "ramp travel" in validate_ramp(OpenLoopRamp(1, 0.5, 1.0, 5e-324), 10.0)
    with pytest.raises(ValueError, match="ramp rate"):
        m.OpenLoopRequest(direction=1, rate=5e-324, u_max=1.0, travel=1e-5)


@pytest.mark.parametrize(
    "cls",
    [m.GainsRequest, m.CompensationRequest, m.ProfileRequest, m.ScenarioRequest],
    ids=lambda c: c.__name__,
)
def test_requests_that_change_nothing_are_refused(cls: type[m.Msg]) -> None:
    for payload in (None, msgspec.msgpack.encode({"v": 1}), msgspec.msgpack.encode({"v": 1})):
        with pytest.raises(m.MalformedPayloadError, match="changes nothing"):
            m.decode_request(payload, cls)
    with pytest.raises(m.MalformedPayloadError, match="unknown field `bogus`"):
        m.decode_request(msgspec.msgpack.encode({"v": 1, "bogus": 1}), cls)
    with pytest.raises(m.MalformedPayloadError, match="changes nothing"):
        m.decode_request(None, m.EstimatorConfigRequest)


def test_scenario_request_on_the_wire_refuses_degenerate_mass() -> None:
    """The payload that killed the rig process (m = 5e-324) is refused before any handler."""
    for mass in (5e-324, 1e-12):
        data = msgspec.msgpack.encode({"v": 1, "m": mass})
        with pytest.raises(m.MalformedPayloadError, match=r"m \(moving mass\) must lie within"):
            m.decode_request(data, m.ScenarioRequest)
    assert m.validate_request(m.ScenarioRequest(m=0.8)) == ""


@pytest.mark.parametrize(
    ("section", "key", "value", "match"),
    [
        ("plant", "m", 1e-12, "plant.m"),
        ("plant", "m", 5e-324, "plant.m"),
        ("model", "m", 1e-12, "model.m"),
        ("profile", "duration", 5e-324, "profile.duration"),
        ("controller", "kp", 1e300, "controller.kp"),
        ("rig", "rate_hz", 1e-300, "rig.rate_hz"),
        ("runtime", "watchdog_ms", 1e-300, "runtime.watchdog_ms"),
    ],
)
def test_settings_refuse_degenerate_values(
    section: str, key: str, value: float, match: str
) -> None:
    with pytest.raises(ConfigError, match=match):
        load_settings(environ={}, **{section: {key: value}})


def test_settings_refuse_a_degenerate_time_constant() -> None:
    with pytest.raises(ConfigError, match="time constant"):
        load_settings(environ={}, plant={"m": 1e-3, "b": 1e4})


def test_scenario_file_refuses_degenerate_values(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        "[[moves]]\ntarget = 0.01\nduration = 5e-324\n\n"
        '[[schedule]]\ntype = "mass_step"\nt = 0.1\nm = 1e-12\n'
    )
    with pytest.raises(ConfigError) as err:
        load_scenario(bad)
    assert "moves.0.duration" in str(err.value) and "schedule.0.mass_step.m" in str(err.value)


def test_bounds_table_is_consistent() -> None:
    for key, b in BOUNDS.items():
        assert b.lo < b.hi, key
        assert check(key, b.lo) == b.lo and check(key, b.hi) == b.hi


def test_request_choices_are_checked() -> None:
    with pytest.raises(ValueError, match="noise_kind must be one of"):
        m.ScenarioRequest(noise_kind="pink")
    with pytest.raises(ValueError, match="kind must be one of"):
        m.ProfileRequest(kind="bogus")
    with pytest.raises(ValueError, match="profile must be one of"):
        m.MoveRequest(target=0.001, profile="bogus")


@pytest.mark.parametrize(
    ("field", "value"),
    [("settle_band", 5e-324), ("settle_timeout", 5e-324), ("u_max", 1e-300), ("u_max", 1e9)],
)
def test_servo_config_refuses_degenerate_values(field: str, value: float) -> None:
    from vcmrig.core.servo import ServoConfig

    with pytest.raises(ValueError, match=f"{field} .* must lie within"):
        ServoConfig(**{field: value})  # type: ignore[arg-type]
