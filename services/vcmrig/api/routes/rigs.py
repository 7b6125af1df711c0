"""``/api/rigs``: the fleet. ``GET /api/rigs`` lists every rig seen (liveliness) with its state;
``POST /api/rigs/estop`` e-stops every rig; ``/api/rigs/{rig}/...`` is every per-rig resource of
the default rig's paths (``/api/rig`` -> ``/api/rigs/{rig}``, ``/api/moves`` ->
``/api/rigs/{rig}/moves``, controller, estimator, params) served by the same handlers with the
context bound to that rig (:func:`vcmrig.api.deps.get_context`; unknown rig -> 404)."""

from __future__ import annotations

import asyncio
import math
from typing import Any

from fastapi import APIRouter, Depends
from fastapi import Path as PathParam
from fastapi.routing import APIRoute

from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.fleet import RigHandle
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.api.schemas import ActionOut, FleetEstopOut, FleetOut, RigSummary
from vcmrig.runtime import messages as m

router = APIRouter(prefix="/api/rigs", tags=["rigs"])

RIG_ROLES = ("rig", "controller", "estimator", "recorder")


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summary(h: RigHandle, default: str) -> RigSummary:
    live = h.live
    rs, st, state = live.latest_rig_status, live.latest_status, live.latest_state
    faults = []
    if rs is not None and rs.fault:
        faults.append(f"rig: {rs.fault}")
    if st is not None and st.fault:
        faults.append(f"controller: {st.fault}")
    estop = bool(state is not None and state.flags & m.FLAG_ESTOP) or (
        st is not None and st.state == "estop"
    )
    late = rs.held_10s / rs.ticks_10s if rs is not None and rs.ticks_10s > 0 else None
    running = st is not None and st.state in ("moving", "settling") and st.move_id not in (0, "")
    base = f"/api/rigs/{h.rig_id}"
    names = [st.params_source] if st is not None and st.params_source else []
    names += [h.settings.compensation_source() or "", *sorted(live.latest_params)]
    source = next(
        (n for n in names if (p := live.latest_params.get(n)) is not None and p.valid), None
    )
    est = live.latest_params.get(source) if source else None
    tr = live.latest_truth
    return RigSummary(
        params_source=source,
        m=_num(est.m) if est is not None else None,
        b=_num(est.b) if est is not None else None,
        m_true=_num(tr.m) if tr is not None else None,
        b_true=_num(tr.b) if tr is not None else None,
        rig_id=h.rig_id,
        default=h.rig_id == default,
        alive={
            role: live.alive.get(role, False) for role in sorted(set(RIG_ROLES) | set(live.alive))
        },
        state=rs.state if rs is not None else None,
        controller_state=st.state if st is not None else None,
        estop=estop,
        faults=faults,
        late_command_rate_10s=late,
        current_move=str(st.move_id) if running and st is not None else None,
        position=float(state.y) if state is not None else None,
        links={"self": base, "moves": f"{base}/moves", "estop": f"{base}/estop"},
    )


@router.get("", response_model=FleetOut, dependencies=[ReadAuth], summary="Every rig and its state")
async def list_rigs(ctx: ContextDep) -> FleetOut:
    """Rigs discovered from their liveliness tokens (``vcmrig/*/alive/*``), from live telemetry."""
    ctx.rigs.poll()
    default = ctx.default_rig_id
    return FleetOut(rigs=[summary(h, default) for h in ctx.rigs.all()], default_rig=default)


@router.post(
    "/estop",
    response_model=FleetEstopOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
    summary="E-stop every rig",
)
async def estop_all(ctx: ContextDep) -> FleetEstopOut:
    """Each rig's e-stop request, concurrently; one rig not answering does not stop the others
    (its entry says why)."""

    async def one(h: RigHandle) -> ActionOut:
        try:
            reply = await ctx.for_handle(h).call("rig", lambda c: c.estop(), what="estop")
        except ApiError as exc:
            return ActionOut(ok=False, reason=exc.detail, data={})
        return ActionOut(ok=reply.ok, reason=reply.reason, data=reply.data)

    handles = ctx.rigs.all()
    results = await asyncio.gather(*(one(h) for h in handles))
    return FleetEstopOut(results={h.rig_id: r for h, r in zip(handles, results, strict=True)})


def _rig_param(
    rig: str = PathParam(description="Rig id (GET /api/rigs lists them).", max_length=64),
) -> str:
    return rig


def per_rig_path(path: str) -> str:
    """``/api/rig[/x]`` -> ``/api/rigs/{rig}[/x]``; ``/api/<resource>...`` ->
    ``/api/rigs/{rig}/<resource>...``."""
    if path == "/api/rig" or path.startswith("/api/rig/"):
        return "/api/rigs/{rig}" + path[len("/api/rig") :]
    if not path.startswith("/api/"):
        raise ValueError(f"not an /api path: {path}")
    return "/api/rigs/{rig}/" + path[len("/api/") :]


def per_rig_router(*routers: APIRouter) -> APIRouter:
    """The routes of ``routers`` again under ``/api/rigs/{rig}`` (same handlers)."""
    out = APIRouter(tags=["rigs"])
    for r in routers:
        for route in r.routes:
            if not isinstance(route, APIRoute):
                continue
            kwargs: dict[str, Any] = {
                "response_model": route.response_model,
                "status_code": route.status_code,
                "dependencies": [Depends(_rig_param), *route.dependencies],
                "responses": route.responses,
                "summary": f"{route.summary} (one rig)" if route.summary else None,
                "description": route.description,
                "methods": sorted(route.methods or ()),
                "name": f"{route.name}_of_rig",
                "include_in_schema": route.include_in_schema,
                "response_class": route.response_class,
            }
            out.add_api_route(per_rig_path(route.path), route.endpoint, **kwargs)
    return out
