"""A/B comparison on a running stack: the same moves with compensation off then on, estimator
A then B, or the continuous feedforward then the discrete-model inverse; and its pre-check on
the in-process loop (a variant predicted to trip the following-error limit is refused)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np

from vcmrig import build
from vcmrig.experiments.capture import capture_metrics, json_safe, mean_metrics
from vcmrig.experiments.friction import note_disturbed
from vcmrig.experiments.stack import ExperimentError, Stack

#: A/B pre-check: a variant whose predicted peak following error exceeds this fraction of the
#: controller's following-error limit is refused (the live rig adds noise, latency, stalls).
PRECHECK_MARGIN = 0.8
#: Longest move sequence [s] the pre-check simulates (longer ones run unchecked).
PRECHECK_MAX_S = 30.0


async def run_ab(stack: Stack, req: dict[str, Any]) -> dict[str, Any]:
    """The A/B experiment of request ``req`` (``moves``, ``repeats``, ``compare``,
    ``estimator_a``/``estimator_b``, ``return_to_start``)."""
    s = stack.settings
    moves = req["moves"]
    repeats = int(req.get("repeats", 1))
    compare = req.get("compare", "compensation")
    saved = await stack.compensation()
    variants: list[tuple[str, dict[str, bool | str]]]
    if compare == "estimator":
        try:
            a_name, b_name = resolve_ab_estimators(
                stack.latest_params,
                req.get("estimator_a"),
                req.get("estimator_b"),
                current=str(saved.get("source") or "") or None,
            )
        except ValueError as exc:
            raise ExperimentError(str(exc)) from exc
        on = {"inertia": True, "viscous": True, "coulomb": True, "adaptive": True}
        variants = [("A", {**on, "source": a_name}), ("B", {**on, "source": b_name})]
    else:
        variants = [(n, {**f}) for n, f in ab_variants(compare) or []]
    total = len(variants) * (repeats * len(moves) + 1)
    n = 0
    disturbed: list[dict[str, Any]] = []
    out: dict[str, Any] = {"compare": compare, "variants": {}, "disturbed": disturbed}
    st = stack.latest_status
    start = st.r if st is not None else 0.0
    stack.report("pre-check on the simulation")
    try:
        out["precheck"] = await stack.compute(ab_precheck, s, req, start)
    except ValueError as exc:
        raise ExperimentError(str(exc)) from exc
    try:
        for name, flags in variants:
            await stack.set_compensation(flags)
            rows: list[dict[str, Any]] = []
            if req.get("return_to_start", True):
                stack.report(f"{name}: back to the start")
                await stack.run_move(start, profile="quintic", duration=0.2)
                n += 1
            for rep in range(repeats):
                for i, mv in enumerate(moves):
                    stack.report(f"{name}: move {i + 1}/{len(moves)} (repeat {rep + 1})", n / total)
                    mid, data, ctl = await stack.run_move(
                        mv["target"],
                        profile=mv.get("profile") or s.profile.kind,
                        duration=mv.get("duration") or s.profile.duration,
                        post_s=0.02,
                    )
                    note_disturbed(disturbed, {"variant": name}, mid, ctl)
                    metrics = capture_metrics(data, mv["target"], s.rig.T, s.controller.settle_band)
                    rows.append(
                        {"move_id": mid, "index": i, "repeat": rep, **metrics, "controller": ctl}
                    )
                    n += 1
            out["variants"][name] = {
                "compensation": flags,
                "moves": rows,
                "mean": mean_metrics(rows),
            }
    finally:
        await stack.restore_compensation(saved)
    a, b = out["variants"]["A"]["mean"], out["variants"]["B"]["mean"]
    out["improvement"] = {
        key: (a[key] / b[key]) if a.get(key) and b.get(key) else None
        for key in ("rms_error", "max_error")
    }
    return json_safe(out)


def predict_max_error(
    s: Any, moves: list[dict[str, Any]], start: float, flags: dict[str, Any]
) -> float | None:
    """Peak |r - y| [m] of the move sequence from ``start`` on the in-process loop of the
    settings ``s`` (emulator physics, the configured gains and nominal model) with the
    compensation ``flags``; None when the sequence is longer than ``PRECHECK_MAX_S``."""
    from vcmrig.core.plant import VoiceCoilPlant
    from vcmrig.core.servo import MoveRequest, ServoController
    from vcmrig.core.sim import PlannedMove, run_closed_loop
    from vcmrig.settings import with_overrides

    T = s.rig.T
    durs = [float(mv.get("duration") or s.profile.duration) for mv in moves]
    total = sum(durs) + len(moves) * s.controller.settle_timeout + 0.2
    if total > PRECHECK_MAX_S:
        return None
    sim = with_overrides(s, controller={"following_error_limit": 0.0}, noise={"sigma": 0.0})
    pp = dataclasses.replace(build.plant_params(sim), x0=float(start))
    plant = VoiceCoilPlant(pp, np.random.default_rng(0))
    servo = ServoController(build.servo_config(sim), T, initial_position=float(start))
    servo.set_compensation(**{k: bool(v) for k, v in flags.items() if k != "source"})
    plan = [
        PlannedMove(
            1, MoveRequest(float(mv["target"]), mv.get("profile") or s.profile.kind, duration=d)
        )
        for mv, d in zip(moves, durs, strict=True)
    ]
    res = run_closed_loop(
        plant, servo, [], plan, int((total + 0.3) / T), Ka=s.plant.ka, Kf=s.plant.kf,
        Kbemf=s.plant.kbemf,
    )  # fmt: skip
    moving = np.asarray([st in ("moving", "settling") for st in res.state])
    if not np.any(moving):
        return 0.0
    return float(np.abs(res.error[moving]).max())


def ab_variants(compare: str) -> list[tuple[str, dict[str, bool]]] | None:
    """The compensation flags of variants A and B (None for compare=estimator: both on)."""
    if compare == "feedforward":
        on = {"inertia": True, "viscous": True, "coulomb": True}
        return [
            ("A", {**on, "discrete": False, "integrator_release": False}),
            ("B", {**on, "discrete": True, "integrator_release": True}),
        ]
    if compare == "compensation":
        return [
            ("A", {"inertia": False, "viscous": False, "coulomb": False}),
            ("B", {"inertia": True, "viscous": True, "coulomb": True}),
        ]
    return None


def ab_precheck(s: Any, req: dict[str, Any], start: float) -> dict[str, Any]:
    """Predict each variant's peak following error; ValueError (the message says which variant,
    the prediction and the limit) when one would trip the controller's following-error limit."""
    limit = float(s.controller.following_error_limit)
    out: dict[str, Any] = {"limit": limit, "margin": PRECHECK_MARGIN, "predicted_max_error": {}}
    variants = ab_variants(str(req.get("compare", "compensation")))
    if limit <= 0 or variants is None:
        out["checked"] = False
        return out
    for name, flags in variants:
        peak = predict_max_error(s, list(req["moves"]), start, flags)
        if peak is None:
            out["checked"] = False
            out["reason"] = f"sequence longer than {PRECHECK_MAX_S:g} s: not pre-checked"
            return out
        out["predicted_max_error"][name] = peak
        if peak > PRECHECK_MARGIN * limit:
            raise ValueError(
                f"variant {name} ({_flags_text(flags)}) would trip the following-error limit: "
                f"predicted peak error {peak * 1e3:.3f} mm on the emulator model > "
                f"{PRECHECK_MARGIN:g} x {limit * 1e3:.3f} mm (controller.following_error_limit); "
                "use longer or shorter moves"
            )
    out["checked"] = True
    return out


def _flags_text(flags: dict[str, bool]) -> str:
    if flags.get("discrete"):
        return "discrete-model feedforward"
    if not any(flags.get(k) for k in ("inertia", "viscous", "coulomb")):
        return "compensation off, PID only"
    return "compensation on"


def resolve_ab_estimators(
    running: Iterable[str], a: str | None, b: str | None, *, current: str | None = None
) -> tuple[str, str]:
    """Estimators A and B of an estimator A/B run: as given, else A = ``current`` (the
    controller's compensation source; the first running estimator without one) and B = the
    first other running estimator. Both must be publishing parameters and differ; ValueError
    says which rule failed."""
    names = sorted(running)
    a = a or current or (names[0] if names else "")
    if b is None:
        others = [n for n in names if n != a]
        if not others:
            raise ValueError(f"an estimator A/B needs two running estimators, not {names}")
        b = others[0]
    for label, name in (("estimator_a", a), ("estimator_b", b)):
        if name not in names:
            raise ValueError(
                f"{label} {name!r} publishes no parameters (running: {', '.join(names)})"
            )
    if a == b:
        raise ValueError(f"estimator_a and estimator_b are both {a!r}")
    return a, b
