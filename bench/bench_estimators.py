"""Throughput of the on-line estimators (updates per second), with statsmodels as a peer.

Run: ``.venv/bin/python bench/bench_estimators.py [--quick]`` (about 20-40 s; ``--quick`` ~5 s).

Data: a closed-loop record of the default plant (1 um white noise, 1 um quantisation, cubic moves,
servo PID + feedforward) from ``tests/_closed_loop.py``, tiled to the required length.  Every
estimator sees the same samples.  Rows:

* single estimators in the hand-unrolled kernel (``update_many`` over the whole array), the
  per-sample ``update()`` call used by the live loop, and the numpy reference implementation;
* ``BatchEstimator`` with n = 1000 rows sharing the stream (rows differ in ``lam``); the figure
  is row-updates per second;
* ``statsmodels.api.RecursiveLS(...).fit()`` on the paper's regression built from the same data
  (no forgetting; the fit includes its Kalman smoother), with the ratio of each row to it.

Each row is the best of ``--repeat`` runs, in updates per second of *CPU time*
(``time.process_time``: what the estimator costs, independent of other load on a shared VM) and
of wall-clock time (``time.perf_counter``: lower when the machine is busy).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _closed_loop import T, closed_loop, plant_params
from vcmrig.core.estimators import (
    DEFAULT_ESTIMATOR,
    PRESETS,
    EstimatorConfig,
    make_estimator,
)
from vcmrig.core.estimators.batch import BatchEstimator


def _best(fn: Callable[[], int], repeat: int) -> tuple[float, float]:
    """Best (CPU, wall) updates/s of ``fn`` (which returns the number of updates performed)."""
    cpu = wall = 0.0
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        n = fn()
        c1, w1 = time.process_time(), time.perf_counter()
        cpu = max(cpu, n / max(c1 - c0, 1e-9))
        wall = max(wall, n / max(w1 - w0, 1e-9))
    return cpu, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller workloads (~5 s)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    n_single = 40_000 if args.quick else 200_000
    n_batch_steps = 100 if args.quick else 500
    n_sm = 20_000 if args.quick else 50_000

    rec = closed_loop(20_000, 1, plant_params("white", 1e-6, 1e-6))
    reps = -(-n_single // rec.y.size)
    assert rec.r is not None
    y = np.tile(rec.y, reps)[:n_single].tolist()
    u = np.tile(rec.u, reps)[:n_single].tolist()
    r = np.tile(rec.r, reps)[:n_single].tolist()

    rows: list[tuple[str, tuple[float, float]]] = []

    def single(cfg: EstimatorConfig, n: int = n_single) -> Callable[[], int]:
        def run() -> int:
            est = make_estimator(cfg, T)
            est.update_many(y[:n], u[:n], r[:n])
            return n

        return run

    def per_sample(cfg: EstimatorConfig, n: int) -> Callable[[], int]:
        def run() -> int:
            est = make_estimator(cfg, T)
            upd = est.update
            for k in range(n):
                upd(y[k], u[k], r[k])
            return n

        return run

    rls = PRESETS["rls"]
    paper = PRESETS["rive_paper"]
    rows.append(("RLS, fast kernel (update_many)", _best(single(rls), args.repeat)))
    rows.append(("RIVE paper, fast kernel", _best(single(paper), args.repeat)))
    rows.append(("RIVE default, fast kernel", _best(single(DEFAULT_ESTIMATOR), args.repeat)))
    rows.append(
        (
            "RIVE default, per-sample update()",
            _best(per_sample(DEFAULT_ESTIMATOR, n_single // 4), args.repeat),
        )
    )
    slow = EstimatorConfig(**{**DEFAULT_ESTIMATOR.__dict__, "fast": False})
    rows.append(("RIVE default, numpy reference path", _best(single(slow, 20_000), 1)))
    rows.append(
        (
            "RIVE reference-instrument (generic)",
            _best(single(PRESETS["rive_reference"], 20_000), 1),
        )
    )

    def batch(cfg: EstimatorConfig, n: int) -> Callable[[], int]:
        kp = make_estimator(cfg, T)._kp
        assert kp is not None

        def run() -> int:
            b = BatchEstimator(kp, n, lam=np.linspace(0.99, 1.0, n))
            upd = b.update
            for k in range(n_batch_steps):
                upd(y[k], u[k], r[k])
            return n * n_batch_steps

        return run

    rows.append(("batch RLS, n=1000 (row-updates)", _best(batch(rls, 1000), args.repeat)))
    rows.append(
        ("batch RIVE default, n=1000 (row-updates)", _best(batch(DEFAULT_ESTIMATOR, 1000), 2))
    )

    # statsmodels peer: RecursiveLS on the paper's regression, same samples (scaled to um)
    import statsmodels.api as sm

    ys = np.asarray(y[:n_sm]) * 1e6
    ua = np.asarray(u[:n_sm])
    X = np.column_stack((-ys[1:-1], -ys[:-2], ua[1:-1], ua[:-2]))
    target = ys[2:]

    def sm_run() -> int:
        sm.RecursiveLS(target, X).fit()
        return target.size

    # best of --repeat like the other rows: a single run included its first-call costs and
    # made the peer look 2-3x slower than it is (42-66k vs 135k updates/s measured 2026-12-25)
    sm_rate = _best(sm_run, args.repeat)
    rows.append(("statsmodels RecursiveLS.fit()", sm_rate))

    ours = make_estimator(EstimatorConfig(method="rls"), T)
    ours.update_many(y[:n_sm], u[:n_sm])
    sm_theta = np.asarray(sm.RecursiveLS(target, X).fit().params)
    agree = float(np.max(np.abs(ours.theta_internal - sm_theta) / np.abs(sm_theta)))

    width = max(len(name) for name, _ in rows)
    head = f"{'estimator':<{width}}  {'updates/s CPU':>14}  {'vs statsmodels':>14}  {'wall':>11}"
    print(head)
    print("-" * len(head))
    for name, (cpu, wall) in rows:
        print(f"{name:<{width}}  {cpu:>14,.0f}  {cpu / sm_rate[0]:>13.1f}x  {wall:>11,.0f}")
    print(f"\nRLS theta vs statsmodels on {target.size} samples: max rel. difference {agree:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
