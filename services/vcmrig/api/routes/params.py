"""``/api/params``: latest estimates per estimator (+ emulator truth) and their history."""

from __future__ import annotations

import math
import time
from typing import Literal

from fastapi import APIRouter, Query

from vcmrig.api.deps import ContextDep, ReadAuth, ReaderDep
from vcmrig.api.errors import ApiError
from vcmrig.api.schemas import ParamsHistory, ParamsLatest, ParamsOut, TruthOut

router = APIRouter(prefix="/api/params", tags=["parameters"])


def _f(x: float) -> float | None:
    return x if math.isfinite(x) else None


@router.get("", response_model=ParamsLatest, dependencies=[ReadAuth])
async def latest(ctx: ContextDep) -> ParamsLatest:
    live = ctx.live
    now = time.time()
    ests = {}
    for name, p in sorted(live.latest_params.items()):
        wall = live.latest_wall.get(f"params/{name}")
        ests[name] = ParamsOut(
            name=name,
            k=p.k,
            t=p.t,
            K=_f(p.K),
            Tm=_f(p.Tm),
            m=_f(p.m),
            b=_f(p.b),
            coulomb=_f(p.coulomb),
            theta=[_f(x) for x in p.theta],
            Ts=p.Ts,
            valid=p.valid,
            reason=p.reason,
            health=p.health,
            updates=p.updates,
            age_s=None if wall is None else now - wall,
        )
    tr = live.latest_truth
    truth = None
    if tr is not None:
        truth = TruthOut(
            k=tr.k,
            m=tr.m,
            b=tr.b,
            coulomb=tr.coulomb,
            coulomb_pos=tr.coulomb_pos,
            coulomb_neg=tr.coulomb_neg,
            K=tr.K,
            Tm=tr.Tm,
        )
    return ParamsLatest(estimators=ests, truth=truth)


@router.get("/history", response_model=ParamsHistory, dependencies=[ReadAuth])
def history(
    ctx: ContextDep,
    reader: ReaderDep,
    estimator: str = Query(description="Estimator name."),
    source: Literal["live", "recorded"] = Query(
        "live", description="live: last api.live_buffer_s at full rate; recorded: the database."
    ),
    limit: int = Query(1000, ge=1, le=100000, description="Newest samples returned."),
) -> ParamsHistory:
    if source == "live":
        ring = ctx.live.params_rings.get(estimator)
        if ring is None:
            known = ", ".join(sorted(ctx.live.params_rings)) or "none yet"
            raise ApiError(404, f"no live parameters for estimator {estimator!r} (known: {known})")
        block = ring.last(limit)
        col = {f: block[i] for i, f in enumerate(ring.fields)}
        return ParamsHistory(
            estimator=estimator,
            source="live",
            k=[int(x) for x in col["k"].tolist()],
            t=[_f(x) for x in col["t"].tolist()],
            K=[_f(x) for x in col["K"].tolist()],
            Tm=[_f(x) for x in col["Tm"].tolist()],
            m=[_f(x) for x in col["m"].tolist()],
            b=[_f(x) for x in col["b"].tolist()],
            coulomb=[_f(x) for x in col["coulomb"].tolist()],
            valid=[bool(x) for x in col["valid"].tolist()],
        )
    rows = reader.params_history(estimator, limit=limit, rig_id=ctx.rig.rig_id)
    if not rows:
        raise ApiError(404, f"no recorded parameter history for estimator {estimator!r}")

    def num(d: dict[str, object], key: str) -> float | None:
        v = d.get(key)
        return _f(float(v)) if isinstance(v, int | float) and not isinstance(v, bool) else None

    return ParamsHistory(
        estimator=estimator,
        source="recorded",
        k=[r[1] for r in rows],
        t=[num(r[3], "t") for r in rows],
        K=[num(r[3], "K") for r in rows],
        Tm=[num(r[3], "Tm") for r in rows],
        m=[num(r[3], "m") for r in rows],
        b=[num(r[3], "b") for r in rows],
        coulomb=[num(r[3], "coulomb") for r in rows],
        valid=[bool(r[3].get("valid")) for r in rows],
    )
