"""In-process simulation throughput and tracking accuracy (issue 2 benchmark).

Prints:
- steps/s of the closed loop plant + servo (PID + feedforward) + one estimator (the default), and
  with all configured estimators; goal >= 100k steps/s (100x real time at 1 kHz);
- mean RMS tracking error on the default cubic moves for PID only, adaptive compensation (from a
  nominal model 40 % off), and true-parameter feedforward; goals: adaptive >= 20x better than PID
  only and within 1.5x of true-parameter feedforward.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from vcmrig.scenario import load_scenario
from vcmrig.settings import Settings, load_settings
from vcmrig.simulate import run_scenario


def _with(s: Settings, **sections: dict[str, Any]) -> Settings:
    data = s.model_dump()
    for sec, vals in sections.items():
        if isinstance(vals, dict) and isinstance(data.get(sec), dict):
            data[sec] = {**data[sec], **vals}
        else:
            data[sec] = vals
    return Settings.model_validate(data)


def _rms(run: Any) -> float:
    return float(np.mean([m["rms_error"] for m in run.metrics]))


def main() -> None:
    base = load_settings(environ={})
    sc = load_scenario("default")
    one = _with(base, estimators=[{"name": "default", "preset": "default"}])
    rows = []
    for label, s in (("1 estimator (default)", one), ("3 estimators", base)):
        best = 0.0
        for _ in range(3):
            t0 = time.perf_counter()
            run = run_scenario(s, sc)
            dt = time.perf_counter() - t0
            best = max(best, run.result.n / dt)
        rows.append((label, best))
    print(f"{'closed loop (plant+servo+estimators)':40s} {'steps/s':>12s} {'x real time':>12s}")
    for label, v in rows:
        print(f"{label:40s} {v:12,.0f} {v / base.rig.rate_hz:12.1f}")

    wrong = {"m": base.plant.m * 0.6, "b": base.plant.b * 0.6, "coulomb": 0.0}
    truth = {"m": base.plant.m, "b": base.plant.b, "coulomb": base.plant.coulomb_pos}
    off = {"inertia": False, "viscous": False, "coulomb": False, "adaptive": False}
    cases = {
        "PID only": _with(one, compensation=off),
        "adaptive (nominal 40 % off)": _with(one, model=wrong, compensation={"adaptive": True}),
        "true-parameter feedforward": _with(one, model=truth, compensation={"adaptive": False}),
    }
    rms = {k: _rms(run_scenario(s, sc)) for k, s in cases.items()}
    print()
    print(f"{'tracking (default scenario)':40s} {'RMS err um':>12s} {'PID/case':>12s}")
    for k, v in rms.items():
        print(f"{k:40s} {v * 1e6:12.3f} {rms['PID only'] / v:12.1f}")
    ratio = rms["adaptive (nominal 40 % off)"] / rms["true-parameter feedforward"]
    print(f"adaptive / true-parameter feedforward = {ratio:.2f} (goal <= 1.5)")


if __name__ == "__main__":
    main()
