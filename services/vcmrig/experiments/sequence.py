"""Live move sequences (``POST /api/sequences``): moves with dwells, repeated, on the running stack.

A sequence is a job of the API's experiment manager (one job at a time, progress and results kept
like the experiments'): each step is one move through the controller's ``move`` queryable, so the
recorder keeps one recording per move; the sequence groups them (its result lists every move id
with the step, the repeat and the move's metrics) and is written to
``<data_dir>/experiments/<id>.json``. Abort (``POST /api/sequences/{id}/abort``) stops the running
move at once (controller abort) and ends the sequence as ``cancelled``.

A shipped scenario (``config/scenarios/<name>.toml``) can give the steps: its ``[[moves]]`` with
their dwells and its ``repeat``; its emulator schedule and overrides belong to the simulation and
are not applied (the result says so).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

from vcmrig.core.metrics import REPEAT_METRICS, repeat_statistics
from vcmrig.experiments.capture import capture_metrics
from vcmrig.experiments.stack import Stack
from vcmrig.settings import ConfigError


def plan_steps(req: dict[str, Any]) -> tuple[list[dict[str, Any]], int, list[str]]:
    """(steps, repeats, notes) of a sequence request: the given steps or a scenario's moves.

    Raises ValueError naming the problem (unknown scenario, no steps)."""
    from vcmrig.scenario import load_scenario

    notes: list[str] = []
    name = req.get("scenario")
    if name:
        try:
            sc = load_scenario(str(name))
        except ConfigError as exc:
            raise ValueError(str(exc)) from exc
        steps = [
            {
                "target": mv.target,
                "profile": mv.profile,
                "duration": mv.duration,
                "v_max": mv.v_max,
                "a_max": mv.a_max,
                "dwell": mv.dwell,
            }
            for mv in sc.moves
        ]
        repeats = int(req.get("repeats") or sc.repeat)
        if sc.schedule or sc.overrides:
            notes.append(
                f"scenario {sc.name!r}: its emulator schedule and overrides are not applied on "
                "the live stack (moves and dwells only)"
            )
        if any(mv.j_max is not None for mv in sc.moves):
            notes.append("j_max of scenario moves is not sent (the move request takes none)")
    else:
        steps = [dict(s) for s in req.get("steps") or []]
        repeats = int(req.get("repeats") or 1)
    if not steps:
        raise ValueError("a sequence needs at least one step")
    return steps, repeats, notes


async def run_sequence(stack: Stack, req: dict[str, Any], sequence_id: str) -> dict[str, Any]:
    """Run the steps of request ``req`` ``repeats`` times; one result row per move (grouped under
    ``sequence_id``, the job's id)."""
    steps, repeats, notes = plan_steps(req)
    s = stack.settings
    total = len(steps) * repeats
    rows: list[dict[str, Any]] = []
    t0 = time.time()
    out: dict[str, Any] = {
        "sequence_id": sequence_id,
        "steps": len(steps),
        "repeats": repeats,
        "notes": notes,
        "moves": rows,
    }
    stack.partial(out)  # partial results are visible while it runs
    for rep in range(repeats):
        for i, st in enumerate(steps):
            n = rep * len(steps) + i
            stack.report(f"move {n + 1}/{total} (step {i + 1}, repeat {rep + 1})", n / total)
            duration = st.get("duration")
            if duration is None and st.get("v_max") is None:
                duration = s.profile.duration
            mid, data, ctl = await stack.run_move(
                float(st["target"]),
                profile=st.get("profile") or s.profile.kind,
                duration=duration,
                v_max=st.get("v_max"),
                a_max=st.get("a_max"),
            )
            rows.append(
                {
                    "move_id": mid,
                    "step": i,
                    "repeat": rep,
                    "target": float(st["target"]),
                    **capture_metrics(data, float(st["target"]), s.rig.T, s.controller.settle_band),
                    "controller": ctl,
                }
            )
            dwell = float(st.get("dwell") or 0.0)
            end = time.monotonic() + dwell
            while time.monotonic() < end:
                stack.check()
                await asyncio.sleep(min(0.02, max(0.0, end - time.monotonic())))
    rms = [r["rms_error"] for r in rows if isinstance(r.get("rms_error"), float)]
    out["elapsed_s"] = time.time() - t0
    out["summary"] = {
        "moves": len(rows),
        "rms_error_mean": sum(rms) / len(rms) if rms else None,
        "max_error_worst": max(
            (r["max_error"] for r in rows if isinstance(r.get("max_error"), float)),
            default=None,
        ),
        "settled": sum(1 for r in rows if (r.get("controller") or {}).get("settled")),
    }
    if out["summary"]["rms_error_mean"] is not None and not math.isfinite(
        out["summary"]["rms_error_mean"]
    ):
        out["summary"]["rms_error_mean"] = None
    out["statistics"] = cycle_statistics(rows, len(steps), req.get("limits") or {})
    out["passed"] = out["statistics"]["passed"]
    return out


def cycle_statistics(
    rows: list[dict[str, Any]], n_steps: int, limits: dict[str, float | None]
) -> dict[str, Any]:
    """Per metric of :data:`~vcmrig.core.metrics.REPEAT_METRICS`: its distribution over every
    move (``overall``) and per step over the repeats (``per_step``), pass/fail against
    ``limits``; ``passed`` is None without limits, else True when every limited metric of every
    move is within its limit (a move without metrics fails)."""

    def values(sel: list[dict[str, Any]], name: str) -> list[float]:
        out = []
        for r in sel:
            v = r.get(name)
            out.append(float(v) if isinstance(v, int | float) else math.nan)
        return out

    stats: dict[str, Any] = {"units": dict(REPEAT_METRICS), "overall": {}, "per_step": []}
    for name in REPEAT_METRICS:
        stats["overall"][name] = repeat_statistics(values(rows, name), limits.get(name))
    for i in range(n_steps):
        sel = [r for r in rows if r.get("step") == i]
        stats["per_step"].append(
            {
                name: repeat_statistics(values(sel, name), limits.get(name))
                for name in REPEAT_METRICS
            }
        )
    verdicts = [v["passed"] for v in stats["overall"].values() if v["passed"] is not None]
    stats["passed"] = all(verdicts) if verdicts else None
    stats["limits"] = {k: v for k, v in limits.items() if v is not None}
    return stats
