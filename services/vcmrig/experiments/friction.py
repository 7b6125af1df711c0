"""The paper's friction characterisation on a running stack: breakaway ramps both ways and a
constant-velocity sweep, fitted by :mod:`vcmrig.core.friction` (see :mod:`vcmrig.experiments`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from vcmrig import build
from vcmrig.core import friction as fr
from vcmrig.experiments.capture import STALL_AGE, Capture, json_safe
from vcmrig.experiments.stack import ExperimentError, Stack

DEFAULT_SPEEDS = (0.01, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2)

_OFF = {"inertia": False, "viscous": False, "coulomb": False, "adaptive": False}


async def run_friction(stack: Stack, req: dict[str, Any]) -> dict[str, Any]:
    """The friction experiment of request ``req`` (``velocities``, ``distance``, ``accel``,
    ``breakaway``, ``compensation_off``, ``ramp_rate``, ``ramp_u_max``)."""
    s = stack.settings
    p = s.plant
    KaKf = p.ka * p.kf
    T = s.rig.T
    lim = s.controller.soft_limit
    speeds = req.get("velocities") or list(DEFAULT_SPEEDS)
    dist = float(req.get("distance", 0.02))
    accel = float(req.get("accel", 2.0))
    half = min(dist / 2 + 1e-3, lim)
    plan = fr.velocity_sweep_plan(speeds, (-half, half), accel, margin=1e-3)
    if not plan.segments:
        raise ExperimentError(f"no sweep speed fits {dist * 1e3:.1f} mm of travel: {plan.skipped}")
    saved = await stack.compensation()
    n_steps = len(plan.segments) + (2 if req.get("breakaway", True) else 0) + 1
    done = 0

    def step(text: str) -> None:
        nonlocal done
        stack.report(text, done / n_steps)
        done += 1

    try:
        if req.get("compensation_off", True):
            await stack.set_compensation(_OFF)
        breakaway: dict[str, Any] | None = None
        if req.get("breakaway", True):
            breakaway = await run_breakaway(stack, req, step)
        step("moving to the sweep start")
        first = plan.segments[0]
        await stack.run_move(first.start, profile="quintic", duration=0.3)
        points: list[dict[str, Any]] = []
        vps: list[fr.VelocityPoint] = []
        disturbed: list[dict[str, Any]] = []
        for seg in plan.segments:
            step(f"constant velocity {seg.velocity * 1e3:+.1f} mm/s")
            mid, data, ctl = await stack.run_move(
                seg.end, profile="trapezoid", v_max=abs(seg.velocity), a_max=seg.accel
            )
            note_disturbed(disturbed, {"speed": seg.velocity}, mid, ctl)
            vp = sweep_point(data, seg, T)
            vps.append(vp)
            points.append(
                {
                    "velocity_set": seg.velocity,
                    "velocity": vp.velocity,
                    "u_mean": vp.u_mean,
                    "u_std": vp.u_std,
                    "force": KaKf * vp.u_mean,
                    "n": vp.n,
                }
            )
        step("fitting")
        fit = fr.fit_friction_points(vps, p.ka, p.kf, p.kbemf)
    finally:
        await stack.restore_compensation(saved)
    truth = stack.latest_truth
    result: dict[str, Any] = {
        "points": points,
        "fit": {
            "coulomb_pos": fit.coulomb_pos,
            "coulomb_neg": fit.coulomb_neg,
            "coulomb_volts_pos": fit.coulomb_volts_pos,
            "coulomb_volts_neg": fit.coulomb_volts_neg,
            "c_total": fit.c_total,
            "b": fit.b,
            "slope_pos": fit.slope_pos,
            "slope_neg": fit.slope_neg,
            "c_total_se": fit.c_total_se,
            "coulomb_pos_se": fit.coulomb_pos_se,
            "coulomb_neg_se": fit.coulomb_neg_se,
            "r2": fit.r2,
            "residual_rms": fit.residual_rms,
            "n_points": fit.n_points,
        },
        "fig2": {
            "velocity": fit.plot.velocity,
            "force": fit.plot.force,
            "line_pos": {"velocity": fit.plot.line_pos_v, "force": fit.plot.line_pos_f},
            "line_neg": {"velocity": fit.plot.line_neg_v, "force": fit.plot.line_neg_f},
        },
        "breakaway": breakaway,
        "skipped": [{"speed": v, "reason": why} for v, why in plan.skipped],
        "disturbed": disturbed,
        "units": {
            "velocity": "m/s",
            "force": "N",
            "u": "V",
            "b": "N s/m",
            "c_total": "N s/m",
            "coulomb": "N",
        },
        "truth": None
        if truth is None
        else {
            "coulomb_pos": truth.coulomb_pos,
            "coulomb_neg": truth.coulomb_neg,
            "breakaway_pos": truth.breakaway_pos,
            "breakaway_neg": truth.breakaway_neg,
            "b": truth.b,
            "c_total": truth.b + KaKf * p.kbemf,
        },
    }
    return json_safe(result)


def note_disturbed(
    disturbed: list[dict[str, Any]], label: dict[str, Any], move_id: str, ctl: dict[str, Any]
) -> None:
    """Append a run during which the rig applied a command ``STALL_AGE`` or more samples old (a
    host stall, not the plant or the configuration) to ``disturbed`` with ``label``, for the
    result to say so."""
    age = int(ctl.get("max_command_age") or 0)
    if age >= STALL_AGE:
        disturbed.append({**label, "move_id": move_id, "max_command_age": age})


def sweep_point(data: dict[str, np.ndarray], seg: fr.VelocitySegment, T: float) -> fr.VelocityPoint:
    """The steady-state point (v, u) of one constant-velocity move's captured samples."""
    if not data:
        raise ExperimentError(f"no samples captured at v={seg.velocity:g} m/s")
    k = data["k"]
    if np.any(np.diff(k) != 1):
        raise ExperimentError(
            f"v={seg.velocity:g} m/s: controller rows missing from the capture "
            f"({int(k[-1] - k[0] + 1 - k.size)} samples); repeat the experiment"
        )
    # reference time: r(k) = p((k - k0 - 1) T); the command applied over
    # [t_k, t_k+1) is the one computed at k-1, or an older one the rig held
    t = (k - k[0] - 1) * T
    u_applied = fr.applied_commands(data["u"], data["command_age"])
    try:
        return fr.steady_state_point(t, data["y"], u_applied, seg.window_start, seg.window_end)
    except ValueError as exc:
        raise ExperimentError(f"v={seg.velocity:g} m/s: {exc}") from exc


async def run_breakaway(
    stack: Stack, req: dict[str, Any], step: Callable[[str], None]
) -> dict[str, Any]:
    """The paper's breakaway test: an open-loop command ramp each way until the axis just
    moves; the command at motion onset comes from the recorded trace
    (:func:`vcmrig.core.friction.detect_breakaway`, onset fit with the nominal K, Tm)."""
    s = stack.settings
    rate = float(req.get("ramp_rate", 0.5))
    u_max = min(float(req.get("ramp_u_max", 1.0)), s.plant.u_max)
    threshold = max(3 * s.plant.encoder_resolution, 3 * s.noise.sigma, 2e-6)
    travel = 12 * threshold  # the onset fit uses the first 10 thresholds of motion
    out: dict[str, Any] = {
        "method": "open-loop ramp",
        "threshold": threshold,
        "ramp_rate": rate,
        "travel": travel,
    }
    for sign, name in ((1, "pos"), (-1, "neg")):
        step(f"breakaway {'+' if sign > 0 else '-'} (open-loop ramp)")
        stack.check()
        await stack.wait_at_rest(2.0 * threshold)  # the breakaway is measured from rest
        rid, done, cap = await stack.open_loop(sign, rate, u_max, travel)
        out[name] = breakaway_result(stack, rid, done, cap, u_max, threshold)
    return out


def breakaway_result(
    stack: Stack, rid: str, done: dict[str, Any], cap: Capture, u_max: float, threshold: float
) -> dict[str, Any]:
    """The breakaway level from one open-loop ramp's trace (onset fit with the nominal K, Tm)."""
    s = stack.settings
    if not done.get("moved"):
        return {"error": f"no motion up to {u_max:g} V ({done.get('reason')})"}
    data = cap.select(rid)
    if not data or not np.any(data["state"] == "openloop"):
        raise ExperimentError("no samples captured during the breakaway ramp")
    ramp = data["state"] == "openloop"
    n_ramp = int(np.count_nonzero(ramp))
    if done.get("samples") is not None and n_ramp != int(done["samples"]):
        # a truncated record biases the onset fit (measured: -11 % with 19 rows missing)
        raise ExperimentError(
            f"breakaway ramp {rid}: {n_ramp} of its {int(done['samples'])} samples arrived"
        )
    age = int(data["command_age"][ramp].max())
    if age >= STALL_AGE:
        # the rig applied a command that many samples old: the record's u is not what acted
        raise ExperimentError(
            f"breakaway ramp {rid}: the rig applied a command {age} samples old (a host "
            "stall); run it again on a quieter host"
        )
    nominal = build.nominal_feedforward(s)
    try:
        onset = fr.breakaway_from_servo_ramp(
            data["k"][ramp], data["y"][ramp], data["u"][ramp], s.rig.T, threshold,
            Tm=nominal.Tm, K=nominal.K,
        )  # fmt: skip
    except ValueError as exc:
        return {"error": str(exc)}
    return {
        "force": s.plant.ka * s.plant.kf * abs(onset.u_onset),
        "volts": abs(onset.u_onset),
        "t_onset": onset.t_onset,
        "u_end": done.get("u_end"),
        "move_id": rid,
        "samples": n_ramp,
        "max_command_age": age,
    }
