"""``/api/configurations``: named, versioned configurations (gains, compensation, default
profile, estimator settings): save, list, show, diff, load onto the live stack.

Versions are immutable: saving an existing name adds version n+1. Invalid contents are 422 and
nothing is stored; a load that cannot be applied (a move running, an estimator of the
configuration not running, a different anti-windup scheme) is 409 and nothing is changed
(:mod:`vcmrig.configuration.live`). The configuration each recorded move ran with is in its record
(``GET /api/moves/{id}``: ``config``); ``GET /api/moves?config=NAME[@V]`` or ``?config_hash=HEX``
filter by it.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import APIRouter, Query

from vcmrig.api.config_schemas import (
    ConfigurationDetail,
    ConfigurationDiff,
    ConfigurationList,
    ConfigurationSave,
    ConfigurationSummary,
    ConfigurationVersion,
    CurrentConfiguration,
    LoadOut,
    RecordedConfiguration,
    RecordedConfigurations,
    VersionSummary,
)
from vcmrig.api.deps import ContextDep, ReadAuth, WriteAuth
from vcmrig.api.errors import ApiError
from vcmrig.api.routes.moves import WRITE_ERRORS
from vcmrig.configuration.contents import ConfigError, content_hash, diff, with_changes
from vcmrig.configuration.live import capture, load
from vcmrig.configuration.store import ConfigStore, Ref, Version, resolve, store_path

router = APIRouter(prefix="/api/configurations", tags=["configurations"])
T = TypeVar("T")
_LOAD_LOCK = threading.Lock()  # one load at a time (they read the stack, then change it)

READ_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"description": "No such configuration or version."},
    422: {"description": "Invalid name or reference."},
}
LIVE_ERRORS: dict[int | str, dict[str, Any]] = {
    409: {"description": "The stack cannot give or take the configuration now (reason)."},
    503: {"description": "The controller or the estimator is not running or not answering."},
}


def _store(ctx: Any, *, create: bool = True) -> ConfigStore:
    return ConfigStore(store_path(ctx.settings), create=create)


def _recorded(ctx: Any) -> Callable[[str], list[tuple[str, dict[str, Any]]]]:
    def find(prefix: str) -> list[tuple[str, dict[str, Any]]]:
        with ctx.open_reader() as reader:
            return reader.find_configs(prefix)

    return find


async def _run(fn: Callable[[], T]) -> T:
    """``fn`` in a thread (it may query the stack or wait for SQLite); ConfigError -> ApiError."""
    try:
        return await asyncio.to_thread(fn)
    except ConfigError as exc:
        raise ApiError(exc.status, str(exc), **exc.extra) from exc


def _version_out(v: Version, same_as: list[str] | None = None) -> ConfigurationVersion:
    return ConfigurationVersion(**v.summary(), contents=v.contents, same_as=same_as or [])


def _others(st: ConfigStore, v: Version) -> list[str]:
    """The other saved versions with the contents of ``v``."""
    return [lb for lb in st.labels({v.hash}).get(v.hash, []) if lb != v.label]


def _parse_ref(text: str) -> Ref:
    try:
        return Ref.parse(text)
    except ConfigError as exc:
        raise ApiError(exc.status, str(exc)) from exc


@router.get("", response_model=ConfigurationList, dependencies=[ReadAuth])
async def list_configurations(ctx: ContextDep) -> ConfigurationList:
    """Every saved name with its latest version, newest first."""

    def work() -> list[dict[str, Any]]:
        with _store(ctx, create=False) as st:
            return st.names()

    items = await _run(work)
    return ConfigurationList(items=[ConfigurationSummary(**i) for i in items])


@router.post(
    "",
    status_code=201,
    response_model=ConfigurationVersion,
    dependencies=[WriteAuth],
    responses={
        **WRITE_ERRORS,
        404: {"description": "The base names no saved configuration."},
        422: {"description": "Invalid name, contents, base or changes: nothing is saved."},
    },
    summary="Save a new version: the live configuration, a changed one, or given contents",
)
async def save_configuration(body: ConfigurationSave, ctx: ContextDep) -> ConfigurationVersion:
    rig = ctx.rig.rig_id

    def work() -> tuple[Version, list[str]]:
        with _store(ctx) as st:
            if body.contents is not None:
                doc, origin = body.contents, "contents"
            else:
                ref = Ref.parse(body.base or "current")
                res = resolve(st, ref, live=lambda: capture(ctx.client), recorded=_recorded(ctx))
                doc = res.contents
                origin = f"live:{rig}" if ref.kind == "current" else str(ref)
                if body.changes:
                    doc = with_changes(doc, body.changes)
                    origin += " + " + ", ".join(sorted(body.changes))
            v = st.save(body.name, doc, note=body.note, origin=origin, period=ctx.settings.rig.T)
            same = _others(st, v)
        return v, same

    v, same = await _run(work)
    return _version_out(v, same)


@router.get(
    "/current",
    response_model=CurrentConfiguration,
    dependencies=[ReadAuth],
    responses=LIVE_ERRORS,
    summary="The configuration the stack runs with now (read back from controller + estimator)",
)
async def current_configuration(ctx: ContextDep) -> CurrentConfiguration:
    def work() -> CurrentConfiguration:
        doc = capture(ctx.client)
        h = content_hash(doc)
        with _store(ctx, create=False) as st:
            labels = st.labels({h}).get(h, [])
        return CurrentConfiguration(rig_id=ctx.rig.rig_id, hash=h, contents=doc, saved_as=labels)

    return await _run(work)


@router.get(
    "/diff",
    response_model=ConfigurationDiff,
    dependencies=[ReadAuth],
    responses={**READ_ERRORS, **LIVE_ERRORS},
    summary="Field-by-field differences of two configurations",
)
async def diff_configurations(
    ctx: ContextDep,
    a: str = Query(..., max_length=200, description="NAME, NAME@VERSION, current or hash:HEX"),
    b: str = Query(..., max_length=200, description="NAME, NAME@VERSION, current or hash:HEX"),
) -> ConfigurationDiff:
    ra, rb = _parse_ref(a), _parse_ref(b)

    def work() -> ConfigurationDiff:
        with _store(ctx, create=False) as st:
            sides = [
                resolve(st, r, live=lambda: capture(ctx.client), recorded=_recorded(ctx))
                for r in (ra, rb)
            ]
        changes = diff(sides[0].contents, sides[1].contents)
        out = [
            {"ref": s.ref, "hash": s.hash, "labels": s.labels, "contents": s.contents}
            for s in sides
        ]
        return ConfigurationDiff.model_validate(
            {"a": out[0], "b": out[1], "equal": not changes, "changes": changes}
        )

    return await _run(work)


@router.get(
    "/recorded",
    response_model=RecordedConfigurations,
    dependencies=[ReadAuth],
    summary="The configurations recorded moves of this rig ran with",
)
async def recorded_configurations(ctx: ContextDep) -> RecordedConfigurations:
    rig = ctx.rig.rig_id

    def work() -> RecordedConfigurations:
        with ctx.open_reader() as reader:
            usage = reader.config_usage(rig)
        with _store(ctx, create=False) as st:
            labels = st.labels({u["hash"] for u in usage})
        return RecordedConfigurations(
            items=[RecordedConfiguration(**u, labels=labels.get(u["hash"], [])) for u in usage]
        )

    return await _run(work)


@router.get(
    "/{name}",
    response_model=ConfigurationDetail,
    dependencies=[ReadAuth],
    responses=READ_ERRORS,
    summary="Every version of a name, and the latest with its contents",
)
async def show_configuration(name: str, ctx: ContextDep) -> ConfigurationDetail:
    ref = _parse_ref(name)
    if ref.kind != "saved" or ref.version is not None:
        raise ApiError(422, f"{name!r} is not a configuration name")

    def work() -> ConfigurationDetail:
        with _store(ctx, create=False) as st:
            latest = st.get(ref.name)
            versions = st.versions(ref.name)
            same = _others(st, latest)
        return ConfigurationDetail(
            name=ref.name,
            versions=[VersionSummary(**v.summary()) for v in versions],
            latest=_version_out(latest, same),
        )

    return await _run(work)


def _version_ref(name: str, version: str) -> Ref:
    ref = _parse_ref(f"{name}@{version}")
    if ref.kind != "saved":
        raise ApiError(422, f"{name!r} is not a configuration name")
    return ref


@router.get(
    "/{name}/{version}",
    response_model=ConfigurationVersion,
    dependencies=[ReadAuth],
    responses=READ_ERRORS,
    summary="One version (a number, or latest) with its contents",
)
async def show_version(name: str, version: str, ctx: ContextDep) -> ConfigurationVersion:
    ref = _version_ref(name, version)

    def work() -> ConfigurationVersion:
        with _store(ctx, create=False) as st:
            v = st.get(ref.name, ref.version)
            same = _others(st, v)
        return _version_out(v, same)

    return await _run(work)


@router.post(
    "/{name}/load",
    response_model=LoadOut,
    dependencies=[WriteAuth],
    responses={**WRITE_ERRORS, **READ_ERRORS, **LIVE_ERRORS},
    summary="Apply a saved version to the live controller and estimator, then read it back",
)
async def load_configuration(
    name: str,
    ctx: ContextDep,
    version: int | None = Query(None, ge=1, le=1_000_000, description="Default: the latest."),
) -> LoadOut:
    ref = _version_ref(name, "latest" if version is None else str(version))

    def work() -> LoadOut:
        with _store(ctx, create=False) as st:
            v = st.get(ref.name, ref.version)
        with _LOAD_LOCK:
            result = load(ctx.client, v.contents)
        return LoadOut.model_validate(
            {"name": v.name, "version": v.version, "hash": v.hash, **result.as_dict()}
        )

    return await _run(work)
