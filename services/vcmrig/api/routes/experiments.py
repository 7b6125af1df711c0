"""``/api/experiments``: friction characterisation (Fig. 2), A/B runs and frequency response as
jobs with progress."""

from __future__ import annotations

from fastapi import APIRouter

from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.api.schemas import (
    ABExperimentCreate,
    ExperimentList,
    ExperimentOut,
    FrfExperimentCreate,
    FrictionExperimentCreate,
)
from vcmrig.experiments.ab import ab_precheck, resolve_ab_estimators

router = APIRouter(prefix="/api/experiments", tags=["experiments"])


@router.post(
    "/friction",
    status_code=202,
    response_model=ExperimentOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
)
async def friction(body: FrictionExperimentCreate, ctx: ContextDep) -> ExperimentOut:
    """Breakaway both ways + constant-velocity sweep; poll the job for the Fig. 2 data."""
    job = ctx.experiments.submit("friction", body.model_dump())
    return ExperimentOut.model_validate(job.as_dict())


@router.post(
    "/ab",
    status_code=202,
    response_model=ExperimentOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
)
async def ab(body: ABExperimentCreate, ctx: ContextDep) -> ExperimentOut:
    """The same move sequence twice, both metric sets.

    ``compare="compensation"``: A without, B with the feedforward compensation.
    ``compare="estimator"``: compensation on, fed by ``estimator_a`` then ``estimator_b``
    (defaults: the controller's current source and the first other running estimator); a name
    that publishes no parameters, or A = B, is 422 and nothing runs.
    ``compare="feedforward"``: A the continuous, B the discrete-model feedforward.

    Pre-check: each variant runs first on the in-process loop of the API's settings; one whose
    predicted peak error exceeds 0.8 x ``controller.following_error_limit`` (it would latch a
    fault on the rig) is 422 with the prediction, and nothing runs."""
    if body.compare == "estimator":
        reply = await ctx.call("controller", lambda c: c.status("controller"), what="status")
        try:
            resolve_ab_estimators(
                ctx.live.latest_params,
                body.estimator_a,
                body.estimator_b,
                current=str(reply.data.get("adaptive_source") or "") or None,
            )
        except ValueError as exc:
            raise ApiError(422, str(exc)) from exc
    st = ctx.live.latest_status
    try:
        await ctx.experiments.compute(
            ab_precheck, ctx.settings, body.model_dump(), st.r if st is not None else 0.0
        )
    except ValueError as exc:
        raise ApiError(422, str(exc)) from exc
    job = ctx.experiments.submit("ab", body.model_dump())
    return ExperimentOut.model_validate(job.as_dict())


@router.post(
    "/frf",
    status_code=202,
    response_model=ExperimentOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
)
async def frf(body: FrfExperimentCreate, ctx: ContextDep) -> ExperimentOut:
    """Frequency response (multisine / sweep / PRBS added to the reference or the command):
    measured P, S, T with coherence, the identified model's Bode and predicted vs measured
    margins and bandwidth. An excitation the servo would refuse is 422 and nothing runs."""
    from vcmrig.frf import spec_from_dict

    try:
        spec_from_dict(body.excitation.model_dump(), ctx.settings.rig.T)
    except ValueError as exc:
        raise ApiError(422, f"excitation: {exc}") from exc
    job = ctx.experiments.submit("frf", body.model_dump())
    return ExperimentOut.model_validate(job.as_dict())


@router.get("", response_model=ExperimentList, dependencies=[ReadAuth])
async def list_experiments(ctx: ContextDep) -> ExperimentList:
    jobs = sorted(ctx.experiments.jobs.values(), key=lambda j: j.created_at, reverse=True)
    return ExperimentList(items=[ExperimentOut.model_validate(j.as_dict()) for j in jobs])


@router.get("/{job_id}", response_model=ExperimentOut, dependencies=[ReadAuth])
async def get_experiment(job_id: str, ctx: ContextDep) -> ExperimentOut:
    return ExperimentOut.model_validate(ctx.experiments.get(job_id).as_dict())


@router.post(
    "/{job_id}/cancel",
    response_model=ExperimentOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
)
async def cancel(job_id: str, ctx: ContextDep) -> ExperimentOut:
    return ExperimentOut.model_validate(ctx.experiments.cancel(job_id).as_dict())
