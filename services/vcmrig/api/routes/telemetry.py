"""``/ws/telemetry``: batched, decimated live frames (see :mod:`vcmrig.api.hub` for the format).

Query parameters: ``channels`` (comma-separated: position, reference, error, command, pid,
feedforward, model, servo, params, truth, status, rig; default all), ``rate_hz``
(1..api.ws_max_rate_hz, default api.ws_rate_hz), ``decimate`` (keep every n-th sample, newest
always kept; default 1), ``token`` (only needed from non-loopback clients). Send a JSON object
with the same keys to change the subscription. Bad parameters close the socket with code 1008
and the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from vcmrig.api.deps import websocket_allowed
from vcmrig.api.errors import ApiError
from vcmrig.api.hub import Client, Subscription, SubscriptionError

router = APIRouter(tags=["telemetry"])


def _parse(ws: WebSocket, msg: dict[str, Any] | None, current: Subscription | None) -> Subscription:
    ctx = ws.app.state.ctx
    api = ctx.settings.api
    if msg is None:
        q = ws.query_params
        chans = q.get("channels")
        rate = q.get("rate_hz")
        dec = q.get("decimate")
        try:
            return Subscription.parse(
                [c for c in chans.split(",") if c] if chans else None,
                float(rate) if rate else None,
                int(dec) if dec else None,
                default_rate=api.ws_rate_hz,
                max_rate=api.ws_max_rate_hz,
            )
        except ValueError as exc:
            raise SubscriptionError(str(exc)) from exc
    assert current is not None
    chans_v = msg.get("channels", sorted(current.channels))
    if not isinstance(chans_v, list) or not all(isinstance(c, str) for c in chans_v):
        raise SubscriptionError("channels must be a list of strings")
    rate_v = msg.get("rate_hz", current.rate_hz)
    dec_v = msg.get("decimate", current.decimate)
    if not isinstance(rate_v, int | float) or isinstance(rate_v, bool):
        raise SubscriptionError("rate_hz must be a number [Hz]")
    if not isinstance(dec_v, int) or isinstance(dec_v, bool):
        raise SubscriptionError("decimate must be an integer")
    return Subscription.parse(
        chans_v, float(rate_v), dec_v, default_rate=api.ws_rate_hz, max_rate=api.ws_max_rate_hz
    )


@router.websocket("/ws/telemetry")
async def telemetry(ws: WebSocket) -> None:
    ctx = ws.app.state.ctx
    if not websocket_allowed(ws, ctx.token):
        await ws.close(code=1008, reason="non-loopback clients need ?token=<token>")
        return
    try:
        sub = _parse(ws, None, None)
    except SubscriptionError as exc:
        await ws.accept()
        await ws.close(code=1008, reason=str(exc)[:120])
        return
    rig = ws.query_params.get("rig")
    if rig:  # another rig of the fleet (?rig=<id>); default: rig.id
        try:
            ctx = ctx.bound(rig)
        except ApiError as exc:
            await ws.accept()
            await ws.close(code=1008, reason=exc.detail[:120])
            return
    await ws.accept()
    hub = ctx.telemetry_hub()
    client = hub.add(sub)
    await ws.send_text(
        json.dumps(
            {
                "type": "hello",
                "channels": sorted(sub.channels),
                "rate_hz": sub.rate_hz,
                "decimate": sub.decimate,
                "rig_rate_hz": ctx.settings.rig.rate_hz,
                "units": {
                    "t": "s",
                    "position": "m",
                    "reference": "m, m/s, m/s^2",
                    "error": "m",
                    "command": "V",
                    "pid": "V",
                    "feedforward": "V",
                    "model": "K m/(V s), Tm s, coulomb_volts V",
                    "servo": "command_age samples, degraded 0/1",
                    "params": "K m/(V s), Tm s, m kg, b N s/m, coulomb N",
                    "truth": "SI",
                    "rig": "y m, u V, flags bit mask, ck sample index, tw s (wall clock)",
                },
            }
        )
    )
    sender = asyncio.create_task(_send_loop(ws, client))
    try:
        while True:
            text = await ws.receive_text()
            try:
                msg = json.loads(text)
                if not isinstance(msg, dict):
                    raise SubscriptionError("send a JSON object")
                new = _parse(ws, msg, client.sub)
            except (ValueError, SubscriptionError) as exc:
                _control(client, json.dumps({"type": "error", "detail": str(exc)}))
                continue
            hub.change(client, new)
            _control(
                client,
                json.dumps(
                    {
                        "type": "subscribed",
                        "channels": sorted(new.channels),
                        "rate_hz": new.rate_hz,
                        "decimate": new.decimate,
                    }
                ),
            )
    except WebSocketDisconnect:
        pass
    finally:
        hub.remove(client)
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
            await sender


def _control(client: Client, text: str) -> None:
    """Queue a control message behind the frames (dropping the oldest frame if full)."""
    q = client.queue
    if q.full():
        with contextlib.suppress(asyncio.QueueEmpty):
            q.get_nowait()
            client.dropped += 1
    q.put_nowait(text)


async def _send_loop(ws: WebSocket, client: Client) -> None:
    while True:
        frame = await client.queue.get()
        await ws.send_text(frame)
        client.mark_sent(time.monotonic())
