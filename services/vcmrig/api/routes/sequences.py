"""``/api/sequences``: live move sequences (moves, dwells, repeats) as jobs with progress/abort."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated

from fastapi import APIRouter, Query

from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.api.schemas import ExperimentList, ExperimentOut, SequenceCreate
from vcmrig.experiments.sequence import plan_steps

router = APIRouter(prefix="/api/sequences", tags=["sequences"])


@router.post(
    "",
    status_code=202,
    response_model=ExperimentOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
)
async def create(body: SequenceCreate, ctx: ContextDep) -> ExperimentOut:
    """Run ``steps`` (or the moves of a shipped ``scenario``) ``repeats`` times on the live
    stack: one recording per move, grouped in the job's result. Exactly one of ``steps`` and
    ``scenario``; a step outside the soft limits, an unknown scenario or a sequence of more than
    10,000 moves is 422 and nothing runs."""
    req = body.model_dump()
    if (body.steps is None) == (body.scenario is None):
        raise ApiError(422, "give exactly one of 'steps' and 'scenario'")
    try:
        steps, repeats, _ = plan_steps(req)
    except ValueError as exc:
        raise ApiError(422, str(exc)) from exc
    lim = ctx.settings.controller.soft_limit
    for i, st in enumerate(steps):
        if not -lim <= float(st["target"]) <= lim:
            raise ApiError(422, f"step {i}: target {st['target']:.6g} m outside +-{lim:g} m")
    if len(steps) * repeats > 10_000:
        raise ApiError(422, f"{len(steps) * repeats} moves: at most 10,000 per sequence")
    job = ctx.experiments.submit("sequence", req)
    return ExperimentOut.model_validate(job.as_dict())


@router.get("", response_model=ExperimentList, dependencies=[ReadAuth])
async def list_sequences(
    ctx: ContextDep,
    limit: Annotated[int, Query(ge=1, le=200, description="At most this many, newest first.")] = 50,
    moves: Annotated[
        bool, Query(description="Include each sequence's per-move rows (result.moves).")
    ] = True,
) -> ExperimentList:
    """Sequences of this API and those saved by earlier runs, newest first."""
    jobs = await asyncio.to_thread(ctx.experiments.listing, "sequence", limit)
    items = []
    for j in jobs:
        out = j.as_dict()
        if not moves and isinstance(out.get("result"), dict):
            out["result"] = {k: v for k, v in out["result"].items() if k != "moves"}
        items.append(ExperimentOut.model_validate(out))
    return ExperimentList(items=items)


@router.get("/{seq_id}", response_model=ExperimentOut, dependencies=[ReadAuth])
async def get_sequence(seq_id: str, ctx: ContextDep) -> ExperimentOut:
    job = ctx.experiments.get(seq_id)
    if job.kind != "sequence":
        raise ApiError(404, f"no sequence with id {seq_id!r}")
    return ExperimentOut.model_validate(job.as_dict())


@router.post(
    "/{seq_id}/abort",
    response_model=ExperimentOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
)
async def abort(seq_id: str, ctx: ContextDep) -> ExperimentOut:
    """Cancel the sequence and abort its running move at once (controller abort)."""
    job = ctx.experiments.get(seq_id)
    if job.kind != "sequence":
        raise ApiError(404, f"no sequence with id {seq_id!r}")
    running = job.state == "running"
    ctx.experiments.cancel(seq_id)
    if running:
        with contextlib.suppress(ApiError):
            await ctx.call("controller", lambda c: c.abort(), what="abort")
    return ExperimentOut.model_validate(job.as_dict())
