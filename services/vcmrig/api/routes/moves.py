"""``/api/moves``: create, list, inspect, abort moves; export their recordings (CSV, .rrd).

Rig state policy (documented in docs/API.md):

* faulted or e-stopped controller/rig -> 409, nothing is queued (``POST /api/rig/reset`` first);
* a move already running -> ``api.busy_policy``: ``queue`` (default; up to
  ``controller.max_queue`` moves wait, then 409) or ``refuse`` (409);
* bad input (out-of-travel target, unknown profile, non-positive duration, NaN, wrong types,
  inconsistent limits) -> 422 with the reason, nothing moves.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, StreamingResponse

from vcmrig.api.deps import ContextDep, ReadAuth, ReaderDep, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.live import LiveMove
from vcmrig.api.schemas import (
    AbortOut,
    MoveAccepted,
    MoveCreate,
    MoveList,
    MoveMetrics,
    MoveOut,
    Recording,
)
from vcmrig.configuration.contents import ConfigError
from vcmrig.configuration.store import ConfigStore, Ref, store_path
from vcmrig.core.lifecycle import FINAL_STATES, OPEN_STATES, allowed
from vcmrig.recorder.export import MoveData, iter_csv_text, load_move_data, move_rrd
from vcmrig.recorder.store import OUTCOME_UNKNOWN, MoveRow, StoreReader
from vcmrig.runtime.messages import MovePlan

router = APIRouter(prefix="/api/moves", tags=["moves"])

FAULT_STATES = ("fault", "estop")
BUSY_STATES = ("moving", "settling")
WRITE_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "Missing or wrong bearer token; nothing changed."},
    409: {"description": "Refused because of the rig state (fault, e-stop, busy)."},
    503: {"description": "The controller is not running or not answering."},
}


def links(move_id: str) -> dict[str, str]:
    base = f"/api/moves/{move_id}"
    return {
        "self": base,
        "data_csv": f"{base}/data.csv",
        "data_rrd": f"{base}/data.rrd",
        "abort": f"{base}/abort",
    }


def _metrics(raw: dict[str, Any] | None, live: LiveMove | None) -> MoveMetrics | None:
    if raw:
        return MoveMetrics.model_validate(raw)
    if live is not None and live.controller_metrics:
        c = live.controller_metrics
        return MoveMetrics(
            max_error=c.get("max_abs_error"),
            rms_error=c.get("rms_error_moving"),
            settling_time=c.get("settle_time"),
            settled=c.get("settled"),
            controller=c,
        )
    return None


def merged_state(row: MoveRow | None, live: LiveMove | None) -> tuple[str, str | None]:
    """The one rule for the state (and reason) a move is shown in, from the recorder's row and
    the API's live state. Both follow the controller's events through the same reducer
    (:func:`vcmrig.core.lifecycle.advance`); the live state has nothing else, while a row may
    also be closed from the status stream, the liveliness, a deadline or a restart:

    * one of them only: that one;
    * an open row (queued, running): the live state wins -- its end when it has one, else the
      later of the two open states (the reducer's order: a move never goes back);
    * a final row and an open live state: the row (the API missed the end event);
    * both final and the same: that state, the row's reason (the live one if the row's is
      :data:`OUTCOME_UNKNOWN` or missing);
    * both final and different: the live, event-fed one (the row's came from elsewhere, e.g. a
      recorder restart that could not know the outcome).
    """
    if row is None and live is None:
        raise ValueError("nothing known about the move")
    if live is None:
        assert row is not None
        return row.state, row.reason
    if row is None:
        return live.state, live.reason
    if row.state in OPEN_STATES:
        if live.state in FINAL_STATES:
            return live.state, live.reason
        forward = allowed(row.state, live.state)  # type: ignore[arg-type]
        return (live.state, live.reason) if forward else (row.state, row.reason)
    if live.state not in FINAL_STATES:
        return row.state, row.reason
    if live.state != row.state:
        return live.state, live.reason
    if row.reason in (None, OUTCOME_UNKNOWN):
        return row.state, live.reason or row.reason
    return row.state, row.reason


def move_out(
    row: MoveRow | None,
    live: LiveMove | None,
    verdict: tuple[str, str] | None = None,
    rig_id: str | None = None,
) -> MoveOut:
    """The move as shown: the recorder's row merged with the API's live state by
    :func:`merged_state` (the one rule for state and reason; request, indices and metrics are
    the row's where it has them).

    ``verdict``: ``(state, reason)`` for an open row nobody is left to close
    (:meth:`LiveState.open_move_verdict`): shown terminal with that reason."""
    if row is None and live is None:
        raise ValueError("nothing known about the move")
    if row is not None:
        if verdict is not None and (live is None or live.state in ("queued", "running")):
            rec_status = {"recording": "incomplete", "pending": "not_recorded"}.get(
                row.recording, row.recording
            )
            row = replace(
                row,
                state=verdict[0],
                reason=row.reason or verdict[1],
                recording=rec_status,
                incomplete_reason=row.incomplete_reason
                or (verdict[1] if rec_status != row.recording else None),
            )
        state, reason = merged_state(row, live)
        recording = Recording(
            status=row.recording,
            complete=row.recording == "complete",
            incomplete_reason=row.incomplete_reason,
            k_first=row.rec_k_first,
            k_last=row.rec_k_last,
            samples=row.counts,
            gaps=row.gaps,
        )
        request = {**(live.request if live else {}), **row.request}
        return MoveOut(
            id=row.id,
            state=state,
            created_at=min(row.created_at, live.created_at) if live else row.created_at,
            request=request,
            k_start=row.k_start if row.k_start is not None else (live.k_start if live else None),
            k_end=row.k_end if row.k_end is not None else (live.k_end if live else None),
            period=row.period,
            reason=reason,
            metrics=_metrics(row.metrics, live),
            recording=recording,
            links=links(row.id),
            rig_id=row.rig_id,
            config_hash=row.config_hash,
        )
    assert live is not None
    status = "pending" if live.state in OPEN_STATES else "not_recorded"
    return MoveOut(
        id=live.id,
        state=live.state,
        created_at=live.created_at,
        request=live.request,
        k_start=live.k_start,
        k_end=live.k_end,
        period=None,
        reason=live.reason,
        metrics=_metrics(None, live),
        recording=Recording(status=status, complete=False),
        links=links(live.id),
        rig_id=rig_id,
    )


@router.post(
    "",
    status_code=202,
    response_model=MoveAccepted,
    dependencies=[WriteAuth],
    responses={
        **WRITE_ERRORS,
        422: {"description": "Invalid move: the reason names the field; nothing moves."},
    },
    summary="Start (or queue) a point-to-point move",
)
async def create_move(body: MoveCreate, ctx: ContextDep) -> MoveAccepted:
    s = ctx.settings
    limit = s.controller.soft_limit
    if abs(body.target) > limit:
        raise ApiError(
            422,
            f"target {body.target:.6g} m is outside the travel limits ±{limit:g} m "
            "(controller.soft_limit)",
        )
    st = ctx.live.latest_status
    if st is not None and st.state in FAULT_STATES:
        raise ApiError(
            409,
            f"the controller is in {st.state} ({st.fault or 'no reason given'}): "
            "POST /api/rig/reset first",
        )
    if s.api.busy_policy == "refuse" and st is not None and st.state in BUSY_STATES:
        raise ApiError(409, f"a move ({st.move_id}) is running and api.busy_policy is 'refuse'")
    t_posted = time.monotonic()
    # the controller names the move (its one allocator: ids unique across restarts and rigs),
    # plans it (profile, limits, start from the end of its queue) and refuses what it cannot
    # run (invalid profile parameters -> 422): the reply is its plan
    reply = await ctx.call(
        "controller",
        lambda c: c.move(
            body.target,
            profile=body.profile,
            duration=body.duration,
            v_max=body.v_max,
            a_max=body.a_max,
            j_max=body.j_max,
        ),
        what="move",
    )
    plan = MovePlan.of(reply.data)
    request = {
        "target": body.target,
        "profile": plan.profile,
        "start": plan.start,
        "duration": plan.duration,
        "v_max": body.v_max,
        "a_max": body.a_max,
        "j_max": body.j_max,
    }
    request = {k: v for k, v in request.items() if v is not None}
    live = ctx.live.register_move(plan.move_id, request, plan.k, plan.queued_position, t_posted)
    return MoveAccepted(
        id=plan.move_id,
        state="running" if live.state == "running" else "queued",
        queued_position=plan.queued_position,
        target=body.target,
        profile=plan.profile,
        start=plan.start,
        duration=plan.duration,
        k_queued=plan.k,
        links=links(plan.move_id),
    )


@router.get("", response_model=MoveList, dependencies=[ReadAuth], summary="Moves, newest first")
def list_moves(
    ctx: ContextDep,
    reader: ReaderDep,
    limit: int = Query(50, ge=1, le=500, description="Page size."),
    cursor: int | None = Query(None, ge=0, description="next_cursor of the previous page."),
    state: Literal["queued", "running", "done", "aborted", "failed"] | None = Query(None),
    config: str | None = Query(
        None, max_length=200, description="Only moves that ran with this saved NAME[@VERSION]."
    ),
    config_hash: str | None = Query(
        None,
        pattern=r"^[0-9a-fA-F]{6,64}$",
        description="Only moves whose configuration hash starts with this (6-64 hex digits).",
    ),
) -> MoveList:
    rig = ctx.rig.rig_id  # the path's rig (/api/rigs/{rig}/moves) or the default rig
    if config is not None and config_hash is not None:
        raise ApiError(422, "give config or config_hash, not both")
    if config is not None:
        config_hash = _saved_hash(ctx, config)
    rows = reader.list_moves(
        limit=limit, before_seq=cursor, state=state, rig_id=rig, config_hash=config_hash
    )
    recorded = {r.id for r in rows}
    items: list[MoveOut] = []
    if cursor is None and config_hash is None:
        # moves the recorder has not written (yet): queued, or no recorder running
        live_ids = [mid for mid in reversed(ctx.live.move_ids()) if mid not in recorded]
        stored = reader.existing_ids(live_ids)
        for mid in live_ids:
            mv = ctx.live.moves.get(mid)
            if mv is None or mid in stored or (state is not None and mv.state != state):
                continue
            items.append(move_out(None, mv, rig_id=rig))
    items.extend(
        move_out(r, ctx.live.moves.get(r.id), ctx.live.open_move_verdict(r.id, r.state))
        for r in rows
    )
    _label(ctx, items)
    next_cursor = rows[-1].seq if len(rows) == limit else None
    total = reader.count_moves(state, rig_id=rig, config_hash=config_hash)
    return MoveList(items=items, next_cursor=next_cursor, total=total)


def _saved_hash(ctx: Any, ref: str) -> str:
    """The hash of a saved NAME[@VERSION] (404 / 422 otherwise)."""
    try:
        r = Ref.parse(ref)
        if r.kind != "saved":
            raise ConfigError(f"config={ref!r}: give a saved NAME[@VERSION] (or use config_hash)")
        with ConfigStore(store_path(ctx.settings), create=False) as st:
            return st.get(r.name, r.version).hash
    except ConfigError as exc:
        raise ApiError(exc.status, str(exc)) from exc


def _label(ctx: Any, items: list[MoveOut]) -> None:
    """Name each move's configuration after the saved versions with its hash."""
    hashes = {m.config_hash for m in items if m.config_hash}
    if not hashes:
        return
    try:
        with ConfigStore(store_path(ctx.settings), create=False) as st:
            labels = st.labels(hashes)
    except ConfigError:
        return  # an unreadable store: the hashes are still there
    for m in items:
        if m.config_hash:
            m.config_labels = labels.get(m.config_hash, [])


def _live_owner(ctx: Any, move_id: str) -> str | None:
    """The rig whose live state knows ``move_id`` (not recorded yet), if any."""
    for h in ctx.rigs.all():
        if move_id in h.live.moves:
            return str(h.rig_id)
    return None


def _find(ctx: Any, reader: StoreReader, move_id: str, *, any_rig: bool = True) -> MoveOut:
    """A move by id: ids are unique across rigs, so ``/api/moves/{id}`` finds any rig's move;
    under ``/api/rigs/{rig}/moves/{id}`` (``any_rig`` False) only that rig's."""
    row = reader.get_move(move_id)
    if any_rig:  # merge with the live knowledge of the rig the move runs on
        owner = row.rig_id if row is not None else _live_owner(ctx, move_id)
        if owner is not None and owner != ctx.rig.rig_id and owner in ctx.rigs.ids():
            ctx = ctx.bound(owner)
    live = ctx.live.moves.get(move_id)
    if row is not None and not any_rig and row.rig_id != ctx.rig.rig_id:
        raise ApiError(
            404, f"no move {move_id!r} on rig {ctx.rig.rig_id!r} (it ran on {row.rig_id})"
        )
    if row is None and live is None:
        raise ApiError(404, f"no move with id {move_id!r}")
    verdict = ctx.live.open_move_verdict(row.id, row.state) if row is not None else None
    return move_out(row, live, verdict, rig_id=ctx.rig.rig_id)


@router.get("/{move_id}", response_model=MoveOut, dependencies=[ReadAuth], summary="One move")
def get_move(move_id: str, ctx: ContextDep, reader: ReaderDep, request: Request) -> MoveOut:
    """The move with its recording, metrics and the configuration it ran with (``config``)."""
    move = _find(ctx, reader, move_id, any_rig="rig" not in request.path_params)
    if move.config_hash:
        move.config = reader.get_config(move.config_hash)
        _label(ctx, [move])
    return move


@router.post(
    "/{move_id}/abort",
    response_model=AbortOut,
    dependencies=[WriteAuth],
    responses={**WRITE_ERRORS, 404: {"description": "Unknown move."}},
    summary="Abort a running (or queued) move: decelerate to rest, clear the queue",
)
async def abort_move(
    move_id: str, ctx: ContextDep, reader: ReaderDep, request: Request
) -> AbortOut:
    move = _find(ctx, reader, move_id, any_rig="rig" not in request.path_params)
    if move.state not in ("queued", "running"):
        raise ApiError(409, f"move {move_id} is already {move.state}")
    if move.rig_id is not None and move.rig_id != ctx.rig.rig_id:
        ctx = ctx.bound(move.rig_id)  # /api/moves/{id}/abort: the controller of the move's rig
    # the move ended meanwhile: a conflict with its state, like the check above
    reply = await ctx.call(
        "controller", lambda c: c.abort(move_id), what="abort", codes={"unknown": 409}
    )
    return AbortOut(aborted=bool(reply.data.get("aborted", True)), reason=reply.reason)


@router.post(
    "/abort",
    response_model=AbortOut,
    dependencies=[WriteAuth],
    responses=WRITE_ERRORS,
    summary="Abort whatever move runs and clear the queue",
    include_in_schema=True,
)
async def abort_current(ctx: ContextDep) -> AbortOut:
    reply = await ctx.call("controller", lambda c: c.abort(), what="abort")
    return AbortOut(aborted=bool(reply.data.get("aborted", True)), reason=reply.reason)


def _recorded(reader: StoreReader, move_id: str) -> MoveRow:
    row = reader.get_move(move_id)
    if row is None:
        raise ApiError(
            404, f"move {move_id!r} has no recording (unknown, or no recorder was running)"
        )
    return row


async def _load_recorded(ctx: Any, move_id: str) -> tuple[MoveRow, MoveData]:
    """The recording row and samples of a move (404 when there is none)."""
    reader = ctx.open_reader()
    try:
        row = _recorded(reader, move_id)
        data = await asyncio.to_thread(load_move_data, reader, move_id)
    finally:
        reader.close()
    if data is None:
        raise ApiError(404, f"no move with id {move_id!r}")
    return row, data


@router.get(
    "/{move_id}/data.csv",
    dependencies=[ReadAuth],
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {}}, "description": "Columns: see docs/API.md."},
        404: {"description": "No recording for this move."},
    },
    summary="Recorded samples of a move as CSV (SI units)",
)
async def move_csv(move_id: str, ctx: ContextDep) -> StreamingResponse:
    row, data = await _load_recorded(ctx, move_id)
    headers = {
        "Content-Disposition": f'attachment; filename="move-{move_id}.csv"',
        "X-Recording-Status": row.recording,
        "X-Recording-Gaps": str(sum(int(g.get("n", 0)) for g in row.gaps)),
    }
    return StreamingResponse(iter_csv_text(data), media_type="text/csv", headers=headers)


@router.get(
    "/{move_id}/data.rrd",
    dependencies=[ReadAuth],
    response_class=FileResponse,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "Rerun recording."},
        404: {"description": "No recording for this move."},
    },
    summary="Recorded samples of a move as a Rerun .rrd file",
)
async def move_rrd_file(move_id: str, ctx: ContextDep) -> FileResponse:
    row, data = await _load_recorded(ctx, move_id)
    out_dir = Path(ctx.settings.data_dir()) / "exports"
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in move_id)
    path = out_dir / f"move-{safe}.rrd"
    fresh = (
        path.exists()
        and path.stat().st_mtime >= row.updated_at
        and row.state
        in (
            "done",
            "aborted",
            "failed",
        )
    )
    if not fresh:
        tmp = out_dir / f".move-{safe}.{time.monotonic_ns()}.rrd"
        await asyncio.to_thread(move_rrd, data, tmp, f"vcmrig/{row.rig_id}")
        tmp.replace(path)
    return FileResponse(path, media_type="application/octet-stream", filename=f"move-{safe}.rrd")
