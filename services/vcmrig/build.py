"""Builders: typed settings (and scenarios) -> configured core objects.

The only place that knows both the settings schema and the core's constructors, so the CLI, the
in-process simulation and the runtime processes build identical objects from identical settings.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vcmrig.core.control import FeedforwardParams, PIDGains
from vcmrig.core.estimators import (
    EstimatorConfig,
    RecursiveEstimator,
    make_estimator,
    preset_config,
)
from vcmrig.core.excitation import ExcitationSpec
from vcmrig.core.lifecycle import MoveIds
from vcmrig.core.plant import (
    Disturbance,
    FrictionRamp,
    MassStep,
    PlantParams,
    ScheduleEvent,
    VoiceCoilPlant,
)
from vcmrig.core.servo import MoveRequest, ServoConfig, ServoController
from vcmrig.scenario import Scenario
from vcmrig.settings import ConfigError, Settings, with_overrides


def plant_params(s: Settings) -> PlantParams:
    """Emulator physics from ``[plant]`` and ``[noise]``."""
    p, n = s.plant, s.noise
    try:
        return PlantParams(
            m=p.m,
            b=p.b,
            Ka=p.ka,
            Kf=p.kf,
            Kbemf=p.kbemf,
            coulomb_pos=p.coulomb_pos,
            coulomb_neg=p.coulomb_neg,
            breakaway_pos=p.breakaway,
            breakaway_neg=p.breakaway,
            u_max=p.u_max,
            T=s.rig.T,
            substeps=p.substeps,
            x_min=-p.travel,
            x_max=p.travel,
            encoder_resolution=p.encoder_resolution,
            noise_kind=n.kind,
            noise_sigma=n.sigma if n.kind != "none" else 0.0,
            ar1_pole=n.ar1_pole,
        )
    except ValueError as exc:
        raise ConfigError(f"plant: {exc}") from exc


def schedule_events(scenario: Scenario | None) -> list[ScheduleEvent]:
    """Scenario ``[[schedule]]`` entries as plant schedule events."""
    if scenario is None:
        return []
    out: list[ScheduleEvent] = []
    for ev in scenario.schedule:
        if ev.type == "mass_step":
            out.append(MassStep(t=ev.t, m=ev.m))
        elif ev.type == "friction_ramp":
            out.append(
                FrictionRamp(
                    t_start=ev.t_start, t_end=ev.t_end, b_end=ev.b_end, coulomb_end=ev.coulomb_end
                )
            )
        else:
            out.append(Disturbance(t_start=ev.t_start, t_end=ev.t_end, force=ev.force))
    return out


def build_plant(
    s: Settings, rng: np.random.Generator | None = None, scenario: Scenario | None = None
) -> VoiceCoilPlant:
    """The emulator plant; ``rng`` defaults to ``default_rng(settings.rig.seed)``."""
    gen = np.random.default_rng(s.rig.seed) if rng is None else rng
    return VoiceCoilPlant(plant_params(s), gen, schedule_events(scenario))


def nominal_feedforward(s: Settings) -> FeedforwardParams:
    """Feedforward parameters from the controller's nominal model ``[model]``."""
    p = s.plant
    return FeedforwardParams.from_physical(
        s.model.m, s.model.b, p.ka, p.kf, p.kbemf, Fc=s.model.coulomb
    )


def pid_gains(s: Settings) -> PIDGains:
    c = s.controller
    return PIDGains(
        kp=c.kp,
        ki=c.ki,
        kd=c.kd,
        d_filter_tau=c.d_filter_tau,
        anti_windup=c.anti_windup,
        kaw=c.kaw,
    )


def servo_config(s: Settings) -> ServoConfig:
    c, comp = s.controller, s.compensation
    try:
        return ServoConfig(
            gains=pid_gains(s),
            u_max=s.plant.u_max,
            soft_limits=(-c.soft_limit, c.soft_limit),
            following_error_limit=c.following_error_limit,
            ff_inertia=comp.inertia,
            ff_viscous=comp.viscous,
            ff_coulomb=comp.coulomb,
            adaptive=comp.adaptive,
            nominal=nominal_feedforward(s),
            settle_band=c.settle_band,
            settle_hold_time=c.settle_time,
            settle_timeout=c.settle_timeout,
            max_queue=c.max_queue,
            ff_discrete=comp.discrete,
            integrator_release=comp.integrator_release,
        )
    except ValueError as exc:
        raise ConfigError(f"controller: {exc}") from exc


def build_servo(s: Settings, ids: MoveIds | None = None) -> ServoController:
    """The servo of the settings (``ids``: the move-id allocator to share, default its own)."""
    return ServoController(servo_config(s), s.rig.T, ids=ids)


def estimator_configs(s: Settings) -> list[EstimatorConfig]:
    """Every ``[[estimators]]`` entry as a validated core config.

    The reference-instrument controller copy takes the servo's gains unless overridden.
    """
    c = s.controller
    out = []
    for i, es in enumerate(s.estimators):
        over = {
            "ref_kp": c.kp,
            "ref_ki": c.ki,
            "ref_kd": c.kd,
            "ref_d_tau": c.d_filter_tau,
            "ref_kaw": c.kaw,
            "ref_u_max": s.plant.u_max,
            "ref_feedforward": s.compensation.inertia or s.compensation.viscous,
        }
        over.update(es.overrides())
        try:
            out.append(preset_config(es.preset, name=es.name, **over))
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"estimators[{i}] ({es.name}): {exc}") from exc
    return out


def build_estimators(s: Settings) -> list[RecursiveEstimator]:
    return [make_estimator(cfg, s.rig.T) for cfg in estimator_configs(s)]


def move_request(
    target: float,
    profile: str,
    duration: float | None,
    v_max: float | None = None,
    a_max: float | None = None,
    j_max: float | None = None,
    move_id: str | None = None,
    excitation: object | None = None,
) -> MoveRequest:
    """A core move request; ``profile="excitation"`` takes ``excitation`` (any object or mapping
    with the fields of :class:`~vcmrig.core.excitation.ExcitationSpec`, e.g. the wire
    ``ExcitationParams``) and ignores ``duration`` (the controller fills in its default profile
    duration; an excitation's length is its own)."""
    if profile == "excitation":
        return MoveRequest(
            target=target,
            kind=profile,
            move_id=move_id,
            excitation=None if excitation is None else excitation_spec(excitation),
        )
    return MoveRequest(
        target=target,
        kind=profile,
        duration=duration,
        v_max=v_max,
        a_max=a_max,
        j_max=j_max,
        move_id=move_id,
    )


def excitation_spec(x: object) -> ExcitationSpec:
    """:class:`ExcitationSpec` from a mapping or an object with its fields (missing: default)."""
    fields = ExcitationSpec.__dataclass_fields__
    if isinstance(x, dict):
        return ExcitationSpec(**{k: v for k, v in x.items() if k in fields})
    return ExcitationSpec(**{k: getattr(x, k) for k in fields if hasattr(x, k)})


def scenario_settings(s: Settings, scenario: Scenario) -> Settings:
    """Settings with the scenario's ``[overrides]`` applied (validated)."""
    if not scenario.overrides:
        return s
    try:
        return with_overrides(s, **scenario.overrides)
    except ConfigError as exc:
        raise ConfigError(f"scenario {scenario.name}: {exc}") from exc


def names(objs: Sequence[RecursiveEstimator]) -> list[str]:
    return [o.name for o in objs]
