"""``/api/estimators``: the on-line estimators (method, λ, prefilter, rate), reconfigure, reset."""

from __future__ import annotations

from fastapi import APIRouter

from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.api.schemas import ActionOut, EstimatorsOut, EstimatorUpdate
from vcmrig.runtime.keys import check_id

router = APIRouter(prefix="/api/estimators", tags=["estimators"])


@router.get("", response_model=EstimatorsOut, dependencies=[ReadAuth])
async def list_estimators(ctx: ContextDep) -> EstimatorsOut:
    """Every running estimator with its configuration and current estimate."""
    reply = await ctx.call("estimator", lambda c: c.status("estimator"), what="status")
    data = dict(reply.data)
    ests = data.pop("estimators", [])
    return EstimatorsOut(estimators=list(ests), status=data)


def _name(name: str) -> str:
    try:
        return check_id(name, "estimator name")
    except ValueError as exc:
        raise ApiError(422, str(exc)) from exc


@router.put("/{name}", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS)
async def configure(name: str, body: EstimatorUpdate, ctx: ContextDep) -> ActionOut:
    """Change method, λ, prefilter (0 = off), decimation (rate), instrument; or reset."""
    est = _name(name)
    fields = body.model_dump(exclude_none=True, exclude={"preset", "reset"})
    if "prefilter_tau" in fields and fields["prefilter_tau"] == 0:
        fields["prefilter_tau"] = None
    if not fields and body.preset is None and not body.reset:
        raise ApiError(422, "give at least one field, a preset, or reset=true")
    reply = await ctx.call(
        "estimator",
        lambda c: c.configure_estimator(est, reset=body.reset, preset=body.preset, **fields),
        what="estimator config",
    )
    return ActionOut(ok=True, reason=reply.reason, data=reply.data)


@router.post(
    "/{name}/reset", response_model=ActionOut, dependencies=[WriteAuth], responses=WRITE_ERRORS
)
async def reset(name: str, ctx: ContextDep) -> ActionOut:
    """Reset one estimator (covariance and parameters back to their initial values)."""
    est = _name(name)
    reply = await ctx.call(
        "estimator", lambda c: c.configure_estimator(est, reset=True), what="estimator reset"
    )
    return ActionOut(ok=True, reason=reply.reason, data=reply.data)
