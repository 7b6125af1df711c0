"""Samples captured while an experiment's move runs, their metrics, JSON-safe results."""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vcmrig.core.metrics import compute_move_metrics
from vcmrig.runtime import messages as m

#: A run during which the rig applied a command STALL_AGE or more samples old (a host stall) is
#: listed in the result's ``disturbed``.
STALL_AGE = 10


@dataclass
class Capture:
    """Status samples captured while a move runs (filled from a Zenoh thread)."""

    k: list[int] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    r: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    u_pid: list[float] = field(default_factory=list)
    u_ff: list[float] = field(default_factory=list)
    sat: list[bool] = field(default_factory=list)
    state: list[str] = field(default_factory=list)
    move: list[str] = field(default_factory=list)
    age: list[int] = field(default_factory=list)

    def __call__(self, st: m.ControllerStatus) -> None:
        self.age.append(st.command_age)
        self.k.append(st.k)
        self.y.append(st.y)
        self.r.append(st.r)
        self.u.append(st.u)
        self.u_pid.append(st.u_pid)
        self.u_ff.append(st.u_ff)
        self.sat.append(st.saturated)
        self.state.append(st.state)
        self.move.append(str(st.move_id))

    async def wait_through(self, k: int, timeout: float) -> bool:
        """Wait (≤ ``timeout`` s) until a row of sample ``k`` or later has been captured: rows
        come in trace blocks, so a move's end event arrives before its last rows do."""
        deadline = time.monotonic() + timeout
        while not (self.k and self.k[-1] >= k):
            if time.monotonic() > deadline:
                return False
            await asyncio.sleep(0.01)
        return True

    def select(self, move_id: str) -> dict[str, np.ndarray]:
        """The samples of one move, from its first running sample to the end of the capture."""
        n = min(len(self.k), len(self.move), len(self.state))
        idx = [i for i in range(n) if self.move[i] == move_id]
        if not idx:
            return {}
        lo = idx[0]
        sl = slice(lo, n)
        out = {
            "k": np.asarray(self.k[sl], dtype=np.int64),
            "y": np.asarray(self.y[sl], dtype=np.float64),
            "r": np.asarray(self.r[sl], dtype=np.float64),
            "u": np.asarray(self.u[sl], dtype=np.float64),
            "u_pid": np.asarray(self.u_pid[sl], dtype=np.float64),
            "u_ff": np.asarray(self.u_ff[sl], dtype=np.float64),
            "sat": np.asarray(self.sat[sl], dtype=bool),
        }
        states = self.state[sl]
        moves = self.move[sl]
        settle = [
            i
            for i, (s, mv) in enumerate(zip(states, moves, strict=True))
            if s == "settling" and mv == move_id
        ]
        ends = [
            i
            for i, (s, mv) in enumerate(zip(states, moves, strict=True))
            if mv != move_id or s not in ("moving", "settling")
        ]
        out["i_ref_end"] = np.asarray([settle[0] if settle else (ends[0] if ends else n - lo - 1)])
        out["i_end"] = np.asarray([ends[0] if ends else n - lo - 1])
        out["state"] = np.asarray(states)
        out["command_age"] = np.asarray(self.age[sl], dtype=np.int64)
        return out


@dataclass
class RigCapture:
    """``rig/state`` samples: y(k) and the command the rig really applied over [t_k, t_k+1)."""

    k: list[int] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)

    def __call__(self, st: m.RigState) -> None:
        self.k.append(st.k)
        self.y.append(st.y)
        self.u.append(st.u)

    def arrays(self) -> dict[str, np.ndarray]:
        n = min(len(self.k), len(self.y), len(self.u))
        return {
            "k": np.asarray(self.k[:n], dtype=np.int64),
            "y": np.asarray(self.y[:n], dtype=np.float64),
            "u": np.asarray(self.u[:n], dtype=np.float64),
        }


def capture_metrics(
    data: dict[str, np.ndarray], target: float, T: float, band: float
) -> dict[str, Any]:
    """Move metrics (:func:`~vcmrig.core.metrics.compute_move_metrics`) of one move's captured
    samples (:meth:`Capture.select`), sampling period ``T`` [s] and settle band ``band`` [m];
    ``{"error": ...}`` when too few samples were captured or the metrics refuse them."""
    if not data or len(data["k"]) < 2:
        return {"error": "no samples captured"}
    k = data["k"]
    t = (k - k[0]) * T
    i_ref = int(data["i_ref_end"][0])
    try:
        res = compute_move_metrics(
            t=t,
            r=data["r"],
            y=data["y"],
            u=data["u"],
            target=target,
            move_end_time=float(t[min(i_ref, len(t) - 1)]),
            saturated=data["sat"],
            band=band,
            u_pid=data["u_pid"],
            u_ff=data["u_ff"],
        )
    except ValueError as exc:
        return {"error": str(exc)}
    return res.to_dict()


def mean_metrics(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    """Means over the rows of each move metric (``final_error`` by magnitude); None when no row
    has a finite value."""
    out: dict[str, float | None] = {}
    for key in ("rms_error", "max_error", "settling_time", "overshoot", "final_error", "rms_u"):
        vals = [
            abs(r[key]) if key == "final_error" else r[key]
            for r in rows
            if isinstance(r.get(key), int | float) and math.isfinite(r[key])
        ]
        out[key] = float(np.mean(vals)) if vals else None
    return out


def json_safe(x: Any) -> Any:
    """``x`` with numpy scalars and arrays as Python numbers and lists, non-finite floats None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.floating):
        return json_safe(float(x))
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return [json_safe(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x
