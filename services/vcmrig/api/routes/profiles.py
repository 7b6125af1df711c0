"""``/api/profiles``: the profile kinds with their parameter schemas, and a sampled preview."""

from __future__ import annotations

import math

from fastapi import APIRouter, Query

from vcmrig.api.deps import ReadAuth, SettingsDep
from vcmrig.api.errors import ApiError
from vcmrig.api.schemas import (
    ProfileKind,
    ProfileKindOut,
    ProfileParameter,
    ProfilePreview,
    bounded_query,
)
from vcmrig.core.profiles import (
    PROFILE_KINDS,
    make_profile,
    profile_parameter_schema,
    sample_profile,
)

router = APIRouter(prefix="/api/profiles", tags=["profiles"])


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


@router.get("", response_model=list[ProfileKindOut], dependencies=[ReadAuth])
async def list_profiles() -> list[ProfileKindOut]:
    """Every profile kind with the parameters ``make_profile`` accepts (name, unit, mode)."""
    schema = profile_parameter_schema()
    return [
        ProfileKindOut(
            kind=kind,
            description=str(schema[kind]["description"]),
            parameters=[
                ProfileParameter.model_validate(p)
                for p in schema[kind]["parameters"]  # type: ignore[attr-defined]
            ],
        )
        for kind in PROFILE_KINDS
    ]


@router.get(
    "/{kind}/preview",
    response_model=ProfilePreview,
    dependencies=[ReadAuth],
    responses={422: {"description": "Invalid parameters (the reason names the parameter)."}},
)
def preview(
    kind: ProfileKind,
    settings: SettingsDep,
    target: float = bounded_query("position", description="End position [m]"),
    start: float = bounded_query("position", 0.0, "Start position [m]"),
    duration: float | None = bounded_query("duration", None, "Move time [s]"),
    v_max: float | None = bounded_query("v_max", None, "Velocity limit [m/s]"),
    a_max: float | None = bounded_query("a_max", None, "Acceleration limit [m/s²]"),
    j_max: float | None = bounded_query("j_max", None, "Jerk limit [m/s³] (scurve)"),
    period: float | None = bounded_query(
        "period", None, "Sample period [s]; default: the rig's 1/rate_hz"
    ),
    max_points: int = Query(2000, ge=2, le=100000, description="Decimate to at most this."),
) -> ProfilePreview:
    """The profile sampled at ``t_k = k T`` from rest to rest (nothing moves)."""
    for name, value in (("target", target), ("start", start)):
        if not math.isfinite(value):
            raise ApiError(422, f"{name} must be a finite number [m]")
    if duration is None and v_max is None and a_max is None and j_max is None:
        duration = settings.profile.duration
    T = period or settings.rig.T
    try:
        prof = make_profile(kind, start, target, duration, v_max, a_max, j_max)
        if prof.duration / T > 1e6:
            raise ValueError(f"the move takes {prof.duration:g} s: too many samples at T={T:g} s")
        t, p, v, a = (
            sample_profile(prof, T) if prof.duration > 0 else ([0.0], [start], [0.0], [0.0])
        )
    except ValueError as exc:
        raise ApiError(422, f"invalid profile parameters: {exc}") from exc
    n = len(t)
    step = max(1, math.ceil(n / max_points))
    sel = slice(None, None, step)
    return ProfilePreview(
        kind=kind,
        start=start,
        target=target,
        duration=prof.duration,
        period=T,
        peak_velocity=prof.peak_velocity,
        peak_acceleration=prof.peak_acceleration,
        peak_jerk=_finite_or_none(prof.peak_jerk),
        t=[float(x) for x in list(t)[sel]],
        p=[float(x) for x in list(p)[sel]],
        v=[float(x) for x in list(v)[sel]],
        a=[float(x) for x in list(a)[sel]],
        decimated=step,
    )
