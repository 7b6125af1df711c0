"""``/api/controller``: gains, anti-windup, compensation parts, default profile, proposed gains."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Query

from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.api.schemas import (
    ActionOut,
    Compensation,
    CompensationUpdate,
    ControllerOut,
    DefaultProfile,
    DefaultProfileUpdate,
    Gains,
    GainsUpdate,
    ProposedGains,
    bounded_query,
)
from vcmrig.build import pid_gains
from vcmrig.core.control import design_pid

router = APIRouter(prefix="/api/controller", tags=["controller"])


def _finite(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else None


def _gains(d: dict[str, Any] | None) -> Gains | None:
    if not d:
        return None
    try:
        return Gains(
            kp=d["kp"],
            ki=d["ki"],
            kd=d["kd"],
            d_filter_tau=d.get("d_filter_tau", 0.0),
            anti_windup=str(d.get("anti_windup", "backcalc")),
            kaw=d.get("kaw", 0.0),
        )
    except KeyError:
        return None


@router.get("", response_model=ControllerOut, dependencies=[ReadAuth])
async def get_controller(ctx: ContextDep) -> ControllerOut:
    """The controller's live status: state, gains, compensation, model in use, queue."""
    reply = await ctx.call("controller", lambda c: c.status("controller"), what="status")
    d = dict(reply.data)
    comp = d.get("compensation")
    prof = d.get("default_profile")
    params = dict(d.get("params") or {})
    params["source"] = d.get("params_in_use_from") or d.get("params_source") or "nominal"
    return ControllerOut(
        state=str(d.get("state", "unknown")),
        fault=str(d.get("fault") or d.get("fault_reason") or ""),
        degraded=bool(d.get("degraded", False)),
        gains=_gains(d.get("gains")),
        compensation=Compensation.model_validate(
            {
                k: bool(comp.get(k, False))
                for k in (
                    "inertia",
                    "viscous",
                    "coulomb",
                    "adaptive",
                    "discrete",
                    "integrator_release",
                )
            }
            | {"source": str(d.get("adaptive_source") or "")}
        )
        if isinstance(comp, dict)
        else None,
        default_profile=DefaultProfile.model_validate(prof) if isinstance(prof, dict) else None,
        params_in_use=params,
        queue_length=d.get("queue_length"),
        move_id=d.get("move_id") or None,
        status=d,
    )


@router.put("/gains", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS)
async def put_gains(body: GainsUpdate, ctx: ContextDep) -> ActionOut:
    """Change PID gains (fields not given keep their value). Applied at the next sample."""
    changes = body.model_dump(exclude_none=True)
    if not changes:
        raise ApiError(422, "give at least one of kp, ki, kd, d_filter_tau, kaw")
    reply = await ctx.call("controller", lambda c: c.set_gains(**changes), what="gains")
    return ActionOut(ok=True, reason=reply.reason, data=reply.data)


@router.put(
    "/compensation", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS
)
async def put_compensation(body: CompensationUpdate, ctx: ContextDep) -> ActionOut:
    """Switch compensation parts on/off: inertia, viscous, Coulomb, adaptive (live estimates), and
    the estimator that feeds them (``source``; an unknown name is refused with 409)."""
    changes = body.model_dump(exclude_none=True)
    if not changes:
        raise ApiError(422, "give at least one of inertia, viscous, coulomb, adaptive, source")
    reply = await ctx.call(
        "controller",
        lambda c: c.set_compensation(**changes),
        what="compensation",
        codes={"unknown": 409},  # documented: an estimator that is not running is a conflict
    )
    return ActionOut(ok=True, reason=reply.reason, data=reply.data)


@router.put("/profile", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS)
async def put_profile(body: DefaultProfileUpdate, ctx: ContextDep) -> ActionOut:
    """The default profile kind and duration [s] used when a move gives none."""
    if body.kind is None and body.duration is None:
        raise ApiError(422, "give kind and/or duration [s]")
    reply = await ctx.call(
        "controller", lambda c: c.set_profile(body.kind, body.duration), what="profile"
    )
    return ActionOut(ok=True, reason=reply.reason, data=reply.data)


@router.get(
    "/proposed-gains",
    response_model=ProposedGains,
    dependencies=[ReadAuth],
    responses={422: {"description": "No usable model (estimate invalid) or bad bandwidth."}},
)
def proposed_gains(
    ctx: ContextDep,
    bandwidth_hz: float = bounded_query("bandwidth_hz", 30.0, "Closed-loop pole [Hz]"),
    estimator: str | None = Query(
        None, description="Use this estimator's latest K, Tm; default: the compensation source."
    ),
    nominal: bool = Query(False, description="Use the nominal (configured) model instead."),
) -> ProposedGains:
    """PID gains for a triple closed-loop pole at ``bandwidth_hz`` from the identified model."""
    s = ctx.settings
    name: str | None = None
    if nominal:
        from vcmrig.build import nominal_feedforward

        ff = nominal_feedforward(s)
        K, Tm = ff.K, ff.Tm
    else:
        name = estimator or s.compensation_source()
        p = ctx.live.latest_params.get(name or "")
        if p is None:
            known = ", ".join(sorted(ctx.live.latest_params)) or "none received yet"
            raise ApiError(
                422, f"no parameters from estimator {name!r} (known: {known}); or use nominal=true"
            )
        if not (p.valid and math.isfinite(p.K) and math.isfinite(p.Tm)):
            raise ApiError(
                422, f"estimator {name!r} has no valid model now: {p.reason or 'invalid'}"
            )
        K, Tm = p.K, p.Tm
    g0 = pid_gains(s)
    try:
        design = design_pid(
            K,
            Tm,
            bandwidth_hz,
            s.rig.T,
            d_filter_tau=g0.d_filter_tau,
            anti_windup=g0.anti_windup,
        )
    except ValueError as exc:
        raise ApiError(422, f"cannot design gains: {exc}") from exc
    g = design.gains
    return ProposedGains(
        estimator=name,
        K=K,
        Tm=Tm,
        bandwidth_hz=bandwidth_hz,
        gains=Gains(
            kp=g.kp,
            ki=g.ki,
            kd=g.kd,
            d_filter_tau=g.d_filter_tau,
            anti_windup=str(g.anti_windup),
            kaw=g.kaw,
        ),
        phase_margin_deg=_finite(design.phase_margin_deg),
        bandwidth_3db_hz=_finite(design.bandwidth_3db_hz),
        crossover_hz=_finite(design.crossover_hz),
        sensitivity_peak=_finite(design.sensitivity_peak),
        warnings=list(design.warnings),
    )
