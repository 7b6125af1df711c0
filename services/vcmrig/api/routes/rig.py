"""``/api/rig``: status (process liveliness, mode, rate, late commands, faults), e-stop, reset,
emulator scenario controls, recent events."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Request

from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.api.schemas import ActionOut, ProcessStatus, RigOut, ScenarioUpdate
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import ROLES

router = APIRouter(prefix="/api/rig", tags=["rig"])


@router.get("", response_model=RigOut, dependencies=[ReadAuth])
async def rig_status(ctx: ContextDep, request: Request) -> RigOut:
    """Answered from live telemetry (never queries the control loop)."""
    live = ctx.live
    rs = live.latest_rig_status
    st = live.latest_status
    state = live.latest_state
    faults = []
    if rs is not None and rs.fault:
        faults.append(f"rig: {rs.fault}")
    if st is not None and st.fault:
        faults.append(f"controller: {st.fault}")
    loop: dict[str, Any] = {}
    late_rate = late_10s = None
    if rs is not None:
        loop = {k: v for k, v in m.CODEC.to_builtins(rs).items() if k != "v"}
        if rs.ticks > 0:
            late_rate = rs.held / rs.ticks
        if rs.ticks_10s > 0:
            late_10s = rs.held_10s / rs.ticks_10s
    hardware = ctx.settings.rig.hardware or bool(rs.hardware if rs is not None else False)
    estop = bool(state is not None and state.flags & m.FLAG_ESTOP) or (
        st is not None and st.state == "estop"
    )
    processes = {
        role: ProcessStatus(alive=live.alive.get(role, False), since=live.alive_changed.get(role))
        for role in sorted(set(ROLES) | set(live.alive))
    }
    processes["api"] = ProcessStatus(alive=True, since=ctx.started_at)
    return RigOut(
        rig_id=ctx.settings.rig.id,
        hardware=hardware,
        mode=rs.mode if rs is not None else None,
        rate_hz=rs.rate_hz if rs is not None else ctx.settings.rig.rate_hz,
        state=rs.state if rs is not None else None,
        controller_state=st.state if st is not None else None,
        faults=faults,
        estop=estop,
        processes=processes,
        late_command_rate=late_rate,
        late_command_rate_10s=late_10s,
        realtime_ok=None if rs is None else rs.realtime_ok,
        loop=loop,
        telemetry={
            "ws_clients": len(ctx.hub.clients),
            "ws_frames": ctx.hub.frames_total,
            "ws_dropped": ctx.hub.dropped_total,
            "status_samples": live.samples,
            "malformed": live.malformed,
            **ctx.hub.stats(),
            **{f"guard_{k}": v for k, v in vars(request.app.state.guard_stats).items()},
        },
    )


@router.post("/estop", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS)
async def estop(ctx: ContextDep) -> ActionOut:
    """E-stop: rig output forced to zero and latched, controller in estop, queue cleared."""
    reply = await ctx.call("rig", lambda c: c.estop(), what="estop")
    return ActionOut(ok=reply.ok, reason=reply.reason, data=reply.data)


@router.post("/reset", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS)
async def reset(ctx: ContextDep) -> ActionOut:
    """Clear latched faults and e-stop (rig first, then controller)."""
    reply = await ctx.call("rig", lambda c: c.reset(), what="reset")
    return ActionOut(ok=reply.ok, reason=reply.reason, data=reply.data)


@router.post(
    "/scenario",
    response_model=ActionOut,
    dependencies=[WriteAuth],
    responses={**WRITE_ERRORS, 409: {"description": "Refused on a hardware rig."}},
)
async def scenario(body: ScenarioUpdate, ctx: ContextDep) -> ActionOut:
    """Emulator-only: payload (mass) change, friction drift (b, Coulomb), noise, disturbance."""
    rs = ctx.live.latest_rig_status
    if ctx.settings.rig.hardware or (rs is not None and rs.hardware):
        raise ApiError(409, "scenario controls are emulator-only: this is a hardware rig")
    changes = body.model_dump(exclude_none=True)
    reply = await ctx.call("rig", lambda c: c.scenario(**changes), what="scenario")
    return ActionOut(ok=True, reason=reply.reason, data=reply.data)


@router.get("/events", dependencies=[ReadAuth])
async def events(
    ctx: ContextDep, limit: int = Query(100, ge=1, le=500, description="Newest events.")
) -> list[dict[str, Any]]:
    """Recent events seen by the API (faults, moves, config changes), newest last."""
    return list(ctx.live.events)[-limit:]
