"""Identification accuracy on the generated family (issue 12): every method, every cell.

Run: ``.venv/bin/python bench/bench_ident.py [--seeds N] [--cells a,b] [--methods x,y]``
(default 10 seeds per cell for the error table, 30 for the coverage table).

Records: ``tests/ident_family.py`` (closed-loop emulator runs varied one factor at a time around
a PID-only base cell -- 5 mm cubic moves of 60 ms, 20 ms dwells, 1 um white noise, 1.2 s, the
servo's gains -- a second plant m = 0.8 kg, b = 3 N s/m, and open-loop PRBS/chirp).  Per cell and
method: median and worst |error| of m and b over the seeds [%], and for methods reporting a
standard deviation the share of runs with the truth inside +-2 sigma (m and b both); then the
coverage table: the share of runs with the truth inside +-2 sigma for m, for b and for both, per
cell and over all cells but the uninformative one, for ``identify`` (the offline default), the
on-line ``default`` and ``rive_reference``.
``clriv`` is the offline default of ``vcmrig identify``; ``rls_pf4Tm`` is the baseline (plain
RLS with a first-order prefilter of 4 Tm).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from ident_family import CELLS, METHODS, UNINFORMATIVE, Cell, errors, generate, inside, within


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--cells", default="", help="comma-separated cell names (default: all)")
    ap.add_argument("--methods", default="", help="comma-separated methods (default: all)")
    ap.add_argument(
        "--cover-seeds",
        type=int,
        default=30,
        help="seeds per cell for the coverage table (identify, default, rive_reference; 0 = off)",
    )
    ap.add_argument(
        "--cover-methods",
        default=",".join(COVER_METHODS),
        help="comma-separated methods of the coverage table",
    )
    args = ap.parse_args(argv)
    cells = [c for c in CELLS if not args.cells or c.name in args.cells.split(",")]
    methods = [m for m in METHODS if not args.methods or m in args.methods.split(",")]
    t0 = time.perf_counter()
    print(f"{args.seeds} seeds per cell; |error| median / worst [%]; cov = truth within +-2 sigma")
    head = f"{'cell':28s} {'a_pk':>6s}  " + "  ".join(f"{m:>22s}" for m in methods)
    print(head)
    print(" " * 37 + "  ".join(f"{'m':>9s} {'b':>9s}   " for _ in methods))
    for cell in cells if args.seeds > 0 else []:
        errs: dict[str, list[tuple[float, float]]] = {m: [] for m in methods}
        cover: dict[str, list[bool]] = {m: [] for m in methods}
        for seed in range(args.seeds):
            rec = generate(cell, seed)
            for m in methods:
                est = METHODS[m](cell, rec)
                em, eb = errors(cell, est)
                errs[m].append((abs(em) * 100, abs(eb) * 100))
                if np.isfinite(est.sm):
                    cover[m].append(within(cell, est))
        acc = "  ol" if cell.open_loop else f"{cell.peak_accel:6.1f}"
        row = f"{cell.name:28s} {acc:>6s}  "
        parts = []
        for m in methods:
            a = np.array(errs[m])
            a = np.where(np.isfinite(a), a, np.inf)
            med, worst = np.median(a, axis=0), np.max(a, axis=0)
            parts.append(f"{_f(med[0])}/{_f(worst[0])} {_f(med[1])}/{_f(worst[1])}")
        print(row + "  ".join(f"{p:>22s}" for p in parts), end="")
        cv = [f"{m} cov {100 * np.mean(c):.0f}%" for m, c in cover.items() if c]
        print("   " + ", ".join(cv), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.cover_seeds > 0:
        coverage_table(cells, args.cover_seeds, tuple(args.cover_methods.split(",")))
    return 0


COVER_METHODS = ("identify", "default", "rive_reference")


def coverage_table(cells: list[Cell], seeds: int, methods: tuple[str, ...] = COVER_METHODS) -> None:
    """Share of runs with the truth inside the reported +-2 sigma: m, b, both (per cell, all)."""
    t0 = time.perf_counter()
    print(
        f"\ncoverage: truth inside +-2 sigma, {seeds} seeds per cell, m / b / both [%] "
        "(a 95 % interval per parameter gives ~90 % for both)"
    )
    print(f"{'cell':28s} " + "  ".join(f"{m:>16s}" for m in methods))
    tot: dict[str, list[tuple[bool, bool]]] = {m: [] for m in methods}
    for cell in cells:
        row: dict[str, list[tuple[bool, bool]]] = {m: [] for m in methods}
        for seed in range(seeds):
            rec = generate(cell, seed)
            for m in methods:
                row[m].append(inside(cell, METHODS[m](cell, rec)))
        parts = []
        for m in methods:
            a = np.array(row[m], dtype=bool)
            parts.append(_cov(a))
            if cell.name not in UNINFORMATIVE:
                tot[m] += row[m]
        print(f"{cell.name:28s} " + "  ".join(f"{p:>16s}" for p in parts), flush=True)
    print(
        f"{'all but ' + ','.join(UNINFORMATIVE):28s} "
        + "  ".join(f"{_cov(np.array(tot[m], dtype=bool)):>16s}" for m in methods)
    )
    print(f"({time.perf_counter() - t0:.0f} s)")


def _cov(a: np.ndarray) -> str:
    return f"{100 * a[:, 0].mean():.0f}/{100 * a[:, 1].mean():.0f}/{100 * a.all(axis=1).mean():.0f}"


def _f(v: float) -> str:
    if not np.isfinite(v):
        return "inf"
    return f"{v:.1f}" if v < 100 else f"{v:.0f}"


if __name__ == "__main__":
    raise SystemExit(main())
