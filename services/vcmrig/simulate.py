"""``vcmrig simulate``: run a scenario in-process (no Zenoh) and report metrics, CSV and plots."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vcmrig import build
from vcmrig.core.metrics import compute_move_metrics
from vcmrig.core.sim import PlannedMove, SimResult, run_closed_loop
from vcmrig.csvio import write_columns
from vcmrig.scenario import Scenario
from vcmrig.schedule import MovePlanEntry, plan_moves, run_length, scheduled_moves
from vcmrig.settings import Settings


@dataclass(slots=True)
class SimulationRun:
    settings: Settings
    scenario: Scenario
    plan: list[MovePlanEntry]
    result: SimResult
    metrics: list[dict[str, Any]]

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: per-move metrics, aggregates and final parameter estimates."""
        s = self.settings
        res = self.result
        truth_m = float(res.m_true[-1]) if res.n else float("nan")
        truth_b = float(res.b_true[-1]) if res.n else float("nan")
        est: dict[str, dict[str, Any] | None] = {}
        for name, tr in res.params.items():
            if tr.k.size == 0:
                est[name] = None
                continue
            est[name] = {
                "K": _f(tr.K[-1]),
                "Tm": _f(tr.Tm[-1]),
                "m": _f(tr.m[-1]),
                "b": _f(tr.b[-1]),
                "valid": bool(tr.valid[-1]),
                "m_error_pct": _f(100.0 * (tr.m[-1] - truth_m) / truth_m),
                "b_error_pct": _f(100.0 * (tr.b[-1] - truth_b) / truth_b),
            }
        rms = [m["rms_error"] for m in self.metrics if m.get("rms_error") is not None]
        return {
            "scenario": self.scenario.name,
            "description": self.scenario.scenario.description,
            "rate_hz": s.rig.rate_hz,
            "samples": res.n,
            "duration_s": res.n * res.T,
            "seed": s.rig.seed,
            "noise": s.noise.model_dump(),
            "compensation": s.compensation.model_dump(),
            "moves": self.metrics,
            "aggregate": {
                "moves": len(self.metrics),
                "rms_error_mean": _f(float(np.mean(rms))) if rms else None,
                "max_error": _f(max((m["max_error"] or 0.0) for m in self.metrics))
                if self.metrics
                else None,
                "saturated_fraction": _f(float(np.mean(res.saturated))) if res.n else None,
            },
            "truth": {"m": truth_m, "b": truth_b},
            "estimates": est,
            "faults": [e for e in res.events if e.get("type") == "fault"],
        }


def _f(x: float) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def run_scenario(s: Settings, scenario: Scenario) -> SimulationRun:
    """Build the core objects from settings + scenario and run the closed loop."""
    s = build.scenario_settings(s, scenario)
    plan = plan_moves(s, scenario)
    n = run_length(s, scenario)
    plant = build.build_plant(s, scenario=scenario)
    servo = build.build_servo(s)
    ests = build.build_estimators(s)
    moves = [PlannedMove(m.k, m.request) for m in scheduled_moves(s, scenario)]
    source = s.compensation_source() if s.compensation.adaptive else None
    result = run_closed_loop(
        plant,
        servo,
        ests,
        moves,
        n,
        Ka=s.plant.ka,
        Kf=s.plant.kf,
        Kbemf=s.plant.kbemf,
        params_every=max(1, int(round(s.rig.rate_hz / s.runtime.params_rate_hz))),
        params_delay=s.runtime.lockstep_params_delay,
        compensation_source=source,
        min_updates=s.compensation.min_updates,
    )
    metrics = move_metrics(result, plan, s)
    return SimulationRun(s, scenario, plan, result, metrics)


def move_metrics(res: SimResult, plan: list[MovePlanEntry], s: Settings) -> list[dict[str, Any]]:
    out = []
    for i, e in enumerate(plan):
        k0 = e.k_request
        k1 = plan[i + 1].k_request if i + 1 < len(plan) else res.n
        k1 = min(k1, res.n)
        if k0 >= res.n or k1 - k0 < 2:
            continue
        sl = slice(k0, k1)
        mm = compute_move_metrics(
            res.t[sl],
            res.r[sl],
            res.y[sl],
            res.u[sl],
            target=e.target,
            move_end_time=e.k_end * res.T,
            saturated=res.saturated[sl],
            band=s.controller.settle_band,
            u_pid=res.u_p[sl] + res.u_i[sl] + res.u_d[sl],
            u_ff=res.u_ff_inertia[sl] + res.u_ff_viscous[sl] + res.u_ff_coulomb[sl],
        )
        d = {"index": i + 1, "k_start": k0, "target": e.target, "profile": e.profile}
        d.update(mm.to_dict())
        out.append(d)
    return out


def write_outputs(run: SimulationRun, out_dir: Path, plots: bool = True) -> dict[str, str]:
    """Write ``samples.csv``, ``params.csv``, ``summary.json`` and PNG plots into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    res = run.result
    files = {"samples": str(write_columns(out_dir / "samples.csv", res.columns()))}
    pcols: dict[str, np.ndarray] = {}
    for name, tr in res.params.items():
        pcols[f"{name}_k"] = tr.k.astype(float)
        for key in ("K", "Tm", "m", "b"):
            pcols[f"{name}_{key}"] = getattr(tr, key)
    if pcols:
        files["params"] = str(write_columns(out_dir / "params.csv", pcols))
    summary_path = out_dir / "summary.json"
    summary_path.write_text(json.dumps(run.summary(), indent=2))
    files["summary"] = str(summary_path)
    if plots:
        from vcmrig.plots import plot_simulation

        files.update(plot_simulation(run, out_dir))
    return files
