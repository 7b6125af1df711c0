"""In-process simulation throughput and tracking accuracy (issue 2 benchmark).

Prints:
- steps/s of ``vcmrig simulate``'s closed loop (plant + servo (PID + feedforward) + one estimator,
  the default, set-up and move metrics included), and with all configured estimators; best of 3
  in CPU time (what the loop costs, whatever else runs on the machine) and in wall-clock time;
  goal >= 100k steps/s with one estimator (100x real time at 1 kHz), judged on the CPU figure;
- mean RMS tracking error on the default cubic moves for PID only, adaptive compensation (from a
  nominal model 40 % off), and true-parameter feedforward; goals: adaptive >= 20x better than PID
  only and within 1.5x of true-parameter feedforward;
- the same with the feedforward from the exact inverse of the discrete ZOH model
  (``compensation.discrete``), alone and with the integrator release at move start
  (``compensation.integrator_release``); goal (issue 11): <= 1.2 um where true-parameter
  continuous feedforward gives ~2.07 um.
"""

from __future__ import annotations

import os
import time

import numpy as np
from vcmrig.scenario import load_scenario
from vcmrig.settings import load_settings, with_overrides
from vcmrig.simulate import run_scenario


def main() -> None:
    base = load_settings(environ={})
    sc = load_scenario("default")
    one = with_overrides(base, estimators=[{"name": "default", "preset": "default"}])
    rows = []
    for label, s in (("1 estimator (default)", one), ("3 estimators", base)):
        cpu = wall = 0.0
        for _ in range(3):
            c0, w0 = time.process_time(), time.perf_counter()
            run = run_scenario(s, sc)
            c1, w1 = time.process_time(), time.perf_counter()
            cpu = max(cpu, run.result.n / max(c1 - c0, 1e-9))
            wall = max(wall, run.result.n / max(w1 - w0, 1e-9))
        rows.append((label, cpu, wall))
    print(
        f"{'closed loop (plant+servo+estimators)':40s} {'steps/s CPU':>12s} {'x real time':>12s} "
        f"{'steps/s wall':>13s}"
    )
    for label, cpu, wall in rows:
        print(f"{label:40s} {cpu:12,.0f} {cpu / base.rig.rate_hz:12.1f} {wall:13,.0f}")
    one_cpu, one_wall = rows[0][1], rows[0][2]
    load = os.getloadavg()[0]
    print(
        f"in-process closed loop, 1 estimator: {one_cpu:,.0f} steps/s CPU time "
        f"({one_wall:,.0f} wall, load {load:.1f} on {os.cpu_count()} CPUs): goal >= 100,000 "
        f"{'met' if one_cpu >= 100_000 else 'missed'}"
    )

    # Tracking: 6 rounds of the default moves; "converged" = mean over the last round (3 moves).
    long_sc = sc.model_copy(
        update={"repeat": 6, "scenario": sc.scenario.model_copy(update={"duration": None})}
    )
    wrong = {"m": base.plant.m * 0.6, "b": base.plant.b * 0.6, "coulomb": 0.0}
    truth = {"m": base.plant.m, "b": base.plant.b, "coulomb": base.plant.coulomb_pos}
    off = {"inertia": False, "viscous": False, "coulomb": False, "adaptive": False}
    adaptive = {"adaptive": True}
    fixed = {"adaptive": False}
    disc = {"discrete": True}
    rel = {"integrator_release": True}
    cases = {
        "PID only": with_overrides(one, compensation=off),
        "fixed feedforward, nominal 40 % off": with_overrides(one, model=wrong, compensation=fixed),
        "adaptive (nominal 40 % off)": with_overrides(one, model=wrong, compensation=adaptive),
        "true-parameter feedforward": with_overrides(one, model=truth, compensation=fixed),
        "true-param. ff + integrator release": with_overrides(
            one, model=truth, compensation={**fixed, **rel}
        ),
        "discrete inverse, true parameters": with_overrides(
            one, model=truth, compensation={**fixed, **disc}
        ),
        "discrete inverse + release, true param.": with_overrides(
            one, model=truth, compensation={**fixed, **disc, **rel}
        ),
        "adaptive discrete + release (40 % off)": with_overrides(
            one, model=wrong, compensation={**adaptive, **disc, **rel}
        ),
    }
    rms_all: dict[str, float] = {}
    rms_last: dict[str, float] = {}
    for name, st in cases.items():
        run = run_scenario(st, long_sc)
        errs = [m["rms_error"] for m in run.metrics]
        rms_all[name] = float(np.mean(errs))
        rms_last[name] = float(np.mean(errs[-3:]))
    print()
    print(
        f"{'tracking, 10 mm / 50 ms cubic moves':40s} {'RMS all um':>11s} {'RMS conv um':>12s} "
        f"{'PID/case':>9s}"
    )
    for name in cases:
        print(
            f"{name:40s} {rms_all[name] * 1e6:11.3f} {rms_last[name] * 1e6:12.3f} "
            f"{rms_last['PID only'] / rms_last[name]:9.1f}"
        )
    ratio = rms_last["adaptive (nominal 40 % off)"] / rms_last["true-parameter feedforward"]
    gain = rms_last["PID only"] / rms_last["adaptive (nominal 40 % off)"]
    print(f"adaptive vs PID only: {gain:.1f}x better (goal >= 20x)")
    print(f"adaptive / true-parameter feedforward = {ratio:.2f} (goal <= 1.5)")
    best = rms_last["discrete inverse + release, true param."]
    print(
        f"discrete-model inverse + integrator release: {best * 1e6:.3f} um vs true-parameter "
        f"continuous feedforward {rms_last['true-parameter feedforward'] * 1e6:.3f} um and PID "
        f"only {rms_last['PID only'] * 1e6:.3f} um (goal <= 1.2 um)"
    )


if __name__ == "__main__":
    main()
