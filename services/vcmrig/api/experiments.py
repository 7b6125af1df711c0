"""Experiment jobs run by the API through the controller's queryables (never inside the loop).

``friction``
    The paper's friction characterisation (§II, Fig. 2), planned and analysed by
    :mod:`vcmrig.core.friction`:

    * *breakaway both ways*, as in the paper ("an open-loop constant control signal ... until it
      just starts to move"): an open-loop command ramp (``controller/request/openloop``) from
      rest in each direction until the axis has moved a few encoder counts; the command at
      motion onset, fitted from the recorded trace, gives the breakaway (static) force
      ``Ka Kf |u_onset|``;
    * *constant-velocity sweep*: trapezoid moves at each speed, both ways; the steady-state window
      of each gives a point (v, Ka Kf u); :func:`~vcmrig.core.friction.fit_friction` fits the
      Coulomb levels (per direction) and the total damping c, and ``b = c - Ka Kf Kbemf``.

    The compensation is switched off during the runs (and restored), so ``u`` is the PID output
    holding the axis at constant velocity. Result: the Fig. 2 data (force vs velocity points and
    fitted lines), the fit, the breakaway levels and, on the emulator, the truth to compare with.

``ab``
    The same move sequence with compensation off then on (or estimator A then B, or the
    continuous feedforward then the exact discrete-model inverse with the integrator release):
    both metric sets per move and their means.

``frf``
    Frequency response (:mod:`vcmrig.frf`): ``source="live"`` sends one ``excitation`` move
    (``profile="excitation"``, the signal of :mod:`vcmrig.core.excitation` added to the reference
    or the command while the axis holds where it is) and estimates P, S, T from the captured
    ``controller/status`` samples; ``source="simulation"`` runs the same excitation on the
    in-process loop built from the API's settings. The compensation is off during a live run
    unless asked (restored afterwards). Result: measured and model Bode data with coherence,
    predicted (python-control, from the identified model) and measured margins and bandwidth,
    and on the emulator the deviation of the measured plant from the true G(z).

A run during which the rig applied a command ``STALL_AGE`` or more samples old
(``command_age`` of ``controller/status``: a stall of the host, not a property of the plant) is
listed in the result's ``disturbed`` (it is not repeated: the rig pauses emulated time through a
host stall longer than half its watchdog, so a stall cannot coast the axis on a stale command).

Jobs run one at a time (a second one waits); progress and results are kept in memory (the last
``api.experiments_max``) and written to ``<data_dir>/experiments/<id>.json``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import json
import logging
import math
import secrets
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vcmrig import build
from vcmrig.api.errors import ApiError
from vcmrig.core import friction as fr
from vcmrig.core.metrics import compute_move_metrics
from vcmrig.runtime import messages as m

if TYPE_CHECKING:
    from vcmrig.api.context import ApiContext

log = logging.getLogger("vcmrig.api.experiments")

#: A run during which the rig applied a command STALL_AGE or more samples old (a host stall) is
#: listed in the result's ``disturbed``.
STALL_AGE = 10
DEFAULT_SPEEDS = (0.01, 0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2)


class ExperimentError(RuntimeError):
    """An experiment step failed (the message says which and why)."""


class CancelledError(Exception):
    pass


@dataclass
class Job:
    id: str
    kind: str
    request: dict[str, Any]
    state: str = "queued"
    progress: float = 0.0
    step: str = "waiting"
    created_at: float = field(default_factory=time.time)
    finished_at: float | None = None
    error: str | None = None
    result: dict[str, Any] | None = None
    task: asyncio.Task[None] | None = None
    cancel: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "state": self.state,
            "progress": self.progress,
            "step": self.step,
            "created_at": self.created_at,
            "finished_at": self.finished_at,
            "error": self.error,
            "request": self.request,
            "result": self.result,
        }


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


def _json_safe(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.floating):
        return _json_safe(float(x))
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return [_json_safe(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


class ExperimentManager:
    def __init__(self, ctx: ApiContext) -> None:
        self.ctx = ctx
        self.jobs: dict[str, Job] = {}
        self._lock = asyncio.Lock()
        self.dir = Path(ctx.settings.data_dir()) / "experiments"
        self._pool: Any = None  # ProcessPoolExecutor for simulations, created on first use

    # ------------------------------------------------------------------ jobs
    def submit(self, kind: str, request: dict[str, Any]) -> Job:
        running = [j for j in self.jobs.values() if j.state in ("queued", "running")]
        if len(running) >= 4:
            raise ApiError(409, f"{len(running)} experiments are already waiting or running")
        job = Job(id=f"x{int(time.time())}-{secrets.token_hex(3)}", kind=kind, request=request)
        self.jobs[job.id] = job
        self._trim()
        job.task = asyncio.create_task(self._run(job), name=f"experiment-{job.id}")
        return job

    def _trim(self) -> None:
        keep = self.ctx.settings.api.experiments_max
        done = [j for j in self.jobs.values() if j.state not in ("queued", "running")]
        for job in sorted(done, key=lambda j: j.created_at)[: max(0, len(self.jobs) - keep)]:
            self.jobs.pop(job.id, None)

    def get(self, job_id: str) -> Job:
        job = self.jobs.get(job_id)
        if job is None:
            path = self.dir / f"{job_id}.json"
            if path.exists() and job_id.replace("-", "").isalnum():
                data = json.loads(path.read_text())
                return Job(**{k: v for k, v in data.items() if k in Job.__dataclass_fields__})
            raise ApiError(404, f"no experiment with id {job_id!r}")
        return job

    def listing(self, kind: str, limit: int = 50) -> list[Job]:
        """Jobs of ``kind``, newest first: this API's and those saved by earlier runs (its
        ``experiments/`` directory), at most ``limit``. A saved file that cannot be read is
        skipped (and logged)."""
        jobs = {j.id: j for j in self.jobs.values() if j.kind == kind}
        if self.dir.is_dir():
            files = sorted(self.dir.glob("*.json"), key=lambda p: p.stat().st_mtime, reverse=True)
            for path in files:
                if len(jobs) >= limit:
                    break
                if path.stem in jobs:
                    continue
                try:
                    data = json.loads(path.read_text())
                except (OSError, ValueError) as exc:
                    log.warning("skipping saved experiment %s: %s", path.name, exc)
                    continue
                if not isinstance(data, dict) or data.get("kind") != kind:
                    continue
                fields = {k: v for k, v in data.items() if k in Job.__dataclass_fields__}
                try:
                    jobs[path.stem] = Job(**fields)
                except TypeError as exc:
                    log.warning("skipping saved experiment %s: %s", path.name, exc)
        return sorted(jobs.values(), key=lambda j: j.created_at, reverse=True)[:limit]

    def cancel(self, job_id: str) -> Job:
        job = self.get(job_id)
        if job.state in ("queued", "running"):
            job.cancel = True
        return job

    async def stop(self) -> None:
        for job in self.jobs.values():
            if job.task is not None and not job.task.done():
                job.cancel = True
                job.task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await job.task
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    async def compute(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run a CPU-heavy pure function (a simulation) in a worker *process*: in a thread it
        would hold the GIL for seconds and starve the API's Zenoh callbacks and replies."""
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                max_workers=1, mp_context=multiprocessing.get_context("spawn")
            )
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._pool, functools.partial(fn, *args, **kwargs))

    async def _run(self, job: Job) -> None:
        async with self._lock:
            if job.cancel:
                job.state = "cancelled"
                job.finished_at = time.time()
                return
            job.state = "running"
            try:
                if job.kind == "friction":
                    job.result = await self._friction(job)
                elif job.kind == "frf":
                    job.result = await self._frf(job)
                elif job.kind == "sequence":
                    from vcmrig.api.sequences import run_sequence

                    job.result = await run_sequence(self, job)
                else:
                    job.result = await self._ab(job)
                job.state = "done"
                job.progress = 1.0
                job.step = "done"
            except CancelledError:
                job.state = "cancelled"
                job.step = "cancelled"
            except (ExperimentError, ApiError, ValueError) as exc:
                job.state = "failed"
                job.error = str(getattr(exc, "detail", None) or exc)
                log.warning("experiment %s failed: %s", job.id, job.error)
            finally:
                job.finished_at = time.time()
                self._save(job)

    def _save(self, job: Job) -> None:
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            data = _json_safe({k: v for k, v in job.as_dict().items()})
            (self.dir / f"{job.id}.json").write_text(json.dumps(data))
        except OSError as exc:
            log.warning("cannot save experiment %s: %s", job.id, exc)

    # ------------------------------------------------------------------ helpers
    def _check(self, job: Job) -> None:
        if job.cancel:
            raise CancelledError

    async def _call(self, role: str, fn: Callable[[Any], m.Reply], what: str) -> m.Reply:
        return await self.ctx.call(role, fn, what=what)

    async def _run_move(
        self,
        job: Job,
        target: float,
        *,
        profile: str,
        duration: float | None = None,
        vmax: float | None = None,
        amax: float | None = None,
        post_s: float = 0.0,
    ) -> tuple[str, dict[str, np.ndarray], dict[str, Any]]:
        """Run one move to its end and return (id, captured samples, controller end event)."""
        self._check(job)
        cap = Capture()
        live = self.ctx.live
        live.status_listeners.append(cap)
        new_id = self.ctx.next_move_id()
        try:
            reply = await self._call(
                "controller",
                lambda c: c.move(
                    target,
                    profile=profile,
                    duration=duration,
                    vmax=vmax,
                    amax=amax,
                    move_id=new_id,
                ),
                "move",
            )
            mid = str(reply.data.get("move_id"))
            live.register_move(mid, {"target": target, "profile": profile}, None, 0)
            expected = duration or 1.0
            if vmax:
                expected = abs(target - (live.latest_status.r if live.latest_status else 0.0))
                expected = expected / vmax + vmax / (amax or 1.0)
            T = self.ctx.settings.rig.T
            deadline = time.monotonic() + 30.0 + 20.0 * expected
            while True:
                self._check(job)
                mv = live.moves.get(mid)
                if mv is not None and mv.state in ("done", "aborted", "failed"):
                    break
                if time.monotonic() > deadline:
                    raise ExperimentError(f"move {mid} did not finish in time")
                await asyncio.sleep(0.01)
            if mv.state != "done":
                raise ExperimentError(f"move {mid} {mv.state}: {mv.reason or 'no reason'}")
            await cap.wait_through((mv.k_end or 0) + int(post_s / T), 5.0 + post_s * 20)
        finally:
            with contextlib.suppress(ValueError):
                live.status_listeners.remove(cap)
        data = cap.select(mid)
        age = int(data["command_age"].max()) if data and data["command_age"].size else 0
        return mid, data, {**mv.controller_metrics, "max_command_age": age}

    async def _run_move_noted(
        self,
        job: Job,
        target: float,
        *,
        disturbed: list[dict[str, Any]],
        label: dict[str, Any],
        **move: Any,
    ) -> tuple[str, dict[str, np.ndarray], dict[str, Any]]:
        """:meth:`_run_move`; a run during which the rig applied a command ``STALL_AGE`` or more
        samples old (a host stall, not the plant or the configuration) is appended to
        ``disturbed`` with ``label``, for the result to say so."""
        mid, data, ctl = await self._run_move(job, target, **move)
        age = int(ctl.get("max_command_age") or 0)
        if age >= STALL_AGE:
            disturbed.append({**label, "move_id": mid, "max_command_age": age})
        return mid, data, ctl

    async def _compensation(self) -> dict[str, bool | str]:
        """The controller's compensation flags and source (to restore after an experiment)."""
        reply = await self._call("controller", lambda c: c.status("controller"), "status")
        comp = reply.data.get("compensation") or {}
        out: dict[str, bool | str] = {
            k: bool(comp.get(k, True)) for k in ("inertia", "viscous", "coulomb", "adaptive")
        }
        for k in ("discrete", "integrator_release"):  # newer flags: restore only if reported
            if k in comp:
                out[k] = bool(comp[k])
        if reply.data.get("adaptive_source"):
            out["source"] = str(reply.data["adaptive_source"])
        return out

    async def _set_compensation(self, flags: dict[str, bool | str]) -> None:
        await self._call("controller", lambda c: c.set_compensation(**flags), "compensation")

    def _metrics(self, data: dict[str, np.ndarray], target: float) -> dict[str, Any]:
        if not data or len(data["k"]) < 2:
            return {"error": "no samples captured"}
        T = self.ctx.settings.rig.T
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
                band=self.ctx.settings.controller.settle_band,
                u_pid=data["u_pid"],
                u_ff=data["u_ff"],
            )
        except ValueError as exc:
            return {"error": str(exc)}
        return res.to_dict()

    # ------------------------------------------------------------------ friction
    async def _friction(self, job: Job) -> dict[str, Any]:
        s = self.ctx.settings
        req = job.request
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
            raise ExperimentError(
                f"no sweep speed fits {dist * 1e3:.1f} mm of travel: {plan.skipped}"
            )
        saved = await self._compensation()
        n_steps = len(plan.segments) + (2 if req.get("breakaway", True) else 0) + 1
        done = 0

        def step(text: str) -> None:
            nonlocal done
            job.step = text
            job.progress = done / n_steps
            done += 1

        try:
            if req.get("compensation_off", True):
                await self._set_compensation(
                    {"inertia": False, "viscous": False, "coulomb": False, "adaptive": False}
                )
            breakaway: dict[str, Any] | None = None
            if req.get("breakaway", True):
                breakaway = await self._breakaway(job, step)
            step("moving to the sweep start")
            first = plan.segments[0]
            await self._run_move(job, first.start, profile="quintic", duration=0.3)
            points: list[dict[str, Any]] = []
            vps: list[fr.VelocityPoint] = []
            disturbed: list[dict[str, Any]] = []
            for seg in plan.segments:
                step(f"constant velocity {seg.velocity * 1e3:+.1f} mm/s")
                _, data, _ = await self._run_move_noted(
                    job,
                    seg.end,
                    disturbed=disturbed,
                    label={"speed": seg.velocity},
                    profile="trapezoid",
                    vmax=abs(seg.velocity),
                    amax=seg.accel,
                )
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
                    vp = fr.steady_state_point(
                        t, data["y"], u_applied, seg.window_start, seg.window_end
                    )
                except ValueError as exc:
                    raise ExperimentError(f"v={seg.velocity:g} m/s: {exc}") from exc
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
            with contextlib.suppress(ApiError):
                await self._set_compensation(saved)
        truth = self.ctx.live.latest_truth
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
        return _json_safe(result)

    async def _breakaway(self, job: Job, step: Callable[[str], None]) -> dict[str, Any]:
        """The paper's breakaway test: an open-loop command ramp each way until the axis just
        moves; the command at motion onset comes from the recorded trace
        (:func:`vcmrig.core.friction.detect_breakaway`, onset fit with the nominal K, Tm)."""
        s = self.ctx.settings
        req = job.request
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
            out[name] = await self._breakaway_ramp(job, sign, rate, u_max, travel, threshold)
        return out

    async def _breakaway_ramp(
        self, job: Job, sign: int, rate: float, u_max: float, travel: float, threshold: float
    ) -> dict[str, Any]:
        """One open-loop ramp in direction ``sign`` and the breakaway level from its trace
        (onset fit with the nominal K, Tm)."""
        self._check(job)
        s = self.ctx.settings
        nominal = build.nominal_feedforward(s)
        live = self.ctx.live
        cap = Capture()
        live.status_listeners.append(cap)
        try:
            reply = await self._call(
                "controller", lambda c: c.open_loop(sign, rate, u_max, travel), "breakaway ramp"
            )
            rid = str(reply.data.get("move_id"))
            done = await self._wait_event("openloop_done", rid, job, reply.data)
            # the event overtakes the trace block holding the ramp's last rows: wait for them
            await cap.wait_through(int(done.get("k") or 0), 5.0)
        finally:
            with contextlib.suppress(ValueError):
                live.status_listeners.remove(cap)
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

    async def _wait_event(
        self, kind: str, move_id: str, job: Job, reply: dict[str, Any]
    ) -> dict[str, Any]:
        """Wait for the controller event ``kind`` of ``move_id``; its data and sample ``k``."""
        live = self.ctx.live
        deadline = time.monotonic() + 30.0 + 5.0 * float(reply.get("duration") or 1.0)
        while True:
            self._check(job)
            for ev in reversed(live.events):
                if ev["kind"] == kind and ev["data"].get("move_id") == move_id:
                    return {**ev["data"], "k": ev["k"]}
            if time.monotonic() > deadline:
                raise ExperimentError(f"{move_id}: no {kind} event in time")
            await asyncio.sleep(0.01)

    # ------------------------------------------------------------------ FRF
    async def _frf(self, job: Job) -> dict[str, Any]:
        from vcmrig import frf

        s = self.ctx.settings
        req = job.request
        T = s.rig.T
        try:
            spec = frf.spec_from_dict(req.get("excitation"), T)
        except (TypeError, ValueError) as exc:
            raise ExperimentError(f"excitation: {exc}") from exc
        min_coh = float(req.get("min_coherence", 0.9))
        comp = bool(req.get("compensation", False))
        if req.get("source", "live") == "simulation":
            job.step = f"simulating {spec.duration(T):.1f} s of excitation"
            try:
                out = await self.compute(
                    frf.run_frf_sim, s, spec, compensation=comp, min_coherence=min_coh
                )
            except ValueError as exc:
                raise ExperimentError(str(exc)) from exc
            return _json_safe(out)
        live = self.ctx.live
        st = live.latest_status
        if st is None:
            raise ExperimentError("no controller status received: is the controller running?")
        if st.state != "idle":
            raise ExperimentError(f"the controller is {st.state}, not idle")
        centre = float(st.r)
        saved = await self._compensation()
        cap = Capture()
        rig = RigCapture()
        try:
            if not comp:
                await self._set_compensation(
                    {"inertia": False, "viscous": False, "coulomb": False, "adaptive": False}
                )
            self._check(job)
            live.status_listeners.append(cap)
            live.state_listeners.append(rig)
            new_id = self.ctx.next_move_id()
            params = m.ExcitationParams(**{f: getattr(spec, f) for f in frf.SPEC_FIELDS})
            reply = await self._call(
                "controller",
                lambda c: c.move(centre, profile="excitation", move_id=new_id, excitation=params),
                "excitation",
            )
            mid = str(reply.data.get("move_id"))
            live.register_move(mid, {"target": centre, "profile": "excitation"}, None, 0)
            dur = spec.duration(T)
            deadline = time.monotonic() + 30.0 + 5.0 * dur
            while True:
                self._check(job)
                mv = live.moves.get(mid)
                if mv is not None and mv.state in ("done", "aborted", "failed"):
                    break
                if time.monotonic() > deadline:
                    raise ExperimentError(f"excitation {mid} did not finish in time")
                n = len(cap.k)
                job.progress = min(0.95, n * T / dur)
                job.step = f"exciting ({n * T:.1f} / {dur:.1f} s)"
                await asyncio.sleep(0.05)
            if mv.state != "done":
                raise ExperimentError(f"excitation {mid} {mv.state}: {mv.reason or 'no reason'}")
            await cap.wait_through(mv.k_end or 0, 5.0)
        finally:
            with contextlib.suppress(ValueError):
                live.status_listeners.remove(cap)
            with contextlib.suppress(ValueError):
                live.state_listeners.remove(rig)
            with contextlib.suppress(ApiError):
                await self._set_compensation(saved)
        job.step = "estimating"
        data = cap.select(mid)
        if not data:
            raise ExperimentError(f"no samples of {mid} captured")
        k0 = mv.k_start if mv.k_start is not None else int(data["k"][0])
        # the Welch estimates and the model overlay take seconds on a loaded host: in a worker
        # process (in a thread they would hold the GIL and starve the API's Zenoh callbacks)
        out = await self.compute(
            live_frf, data, rig.arrays(), spec, centre, s, self._model(), min_coh, k0
        )
        out["move_id"] = mid
        return _json_safe(out)

    def _model(self) -> tuple[dict[str, float], str, dict[str, float] | None]:
        """(K, Tm) of the compensation source's last valid estimate (else nominal), its name, and
        the emulator's truth (None on hardware)."""
        from vcmrig import frf

        live = self.ctx.live
        s = self.ctx.settings
        model, source = frf.nominal_KTm(s), "nominal"
        st = live.latest_status
        names = [st.params_source] if st is not None and st.params_source else []
        names += [s.compensation_source() or "", *sorted(live.latest_params)]
        for name in names:
            p = live.latest_params.get(name)
            if p is not None and p.valid and math.isfinite(p.K) and math.isfinite(p.Tm):
                model, source = {"K": p.K, "Tm": p.Tm}, f"estimator {name}"
                break
        tr = live.latest_truth
        truth = None if tr is None else {"K": tr.K, "Tm": tr.Tm}
        return model, source, truth

    # ------------------------------------------------------------------ A/B
    async def _ab(self, job: Job) -> dict[str, Any]:
        req = job.request
        moves = req["moves"]
        repeats = int(req.get("repeats", 1))
        compare = req.get("compare", "compensation")
        saved = await self._compensation()
        variants: list[tuple[str, dict[str, bool | str]]]
        if compare == "estimator":
            try:
                a_name, b_name = resolve_ab_estimators(
                    self.ctx.live.latest_params,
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
        st = self.ctx.live.latest_status
        start = st.r if st is not None else 0.0
        job.step = "pre-check on the simulation"
        try:
            out["precheck"] = await self.compute(ab_precheck, self.ctx.settings, req, start)
        except ValueError as exc:
            raise ExperimentError(str(exc)) from exc
        try:
            for name, flags in variants:
                await self._set_compensation(flags)
                rows: list[dict[str, Any]] = []
                if req.get("return_to_start", True):
                    job.step = f"{name}: back to the start"
                    await self._run_move(job, start, profile="quintic", duration=0.2)
                    n += 1
                for rep in range(repeats):
                    for i, mv in enumerate(moves):
                        job.step = f"{name}: move {i + 1}/{len(moves)} (repeat {rep + 1})"
                        job.progress = n / total
                        mid, data, ctl = await self._run_move_noted(
                            job,
                            mv["target"],
                            disturbed=disturbed,
                            label={"variant": name},
                            profile=mv.get("profile") or self.ctx.settings.profile.kind,
                            duration=mv.get("duration") or self.ctx.settings.profile.duration,
                            post_s=0.02,
                        )
                        metrics = self._metrics(data, mv["target"])
                        rows.append(
                            {
                                "move_id": mid,
                                "index": i,
                                "repeat": rep,
                                **metrics,
                                "controller": ctl,
                            }
                        )
                        n += 1
                out["variants"][name] = {
                    "compensation": flags,
                    "moves": rows,
                    "mean": _means(rows),
                }
        finally:
            with contextlib.suppress(ApiError):
                await self._set_compensation(saved)
        a, b = out["variants"]["A"]["mean"], out["variants"]["B"]["mean"]
        out["improvement"] = {
            key: (a[key] / b[key]) if a.get(key) and b.get(key) else None
            for key in ("rms_error", "max_error")
        }
        return _json_safe(out)


def live_frf(
    data: dict[str, np.ndarray],
    rig: dict[str, np.ndarray],
    spec: Any,
    centre: float,
    s: Any,
    model: tuple[dict[str, float], str, dict[str, float] | None],
    min_coherence: float,
    k0: int,
) -> dict[str, Any]:
    """FRF result from the ``controller/status`` samples of one excitation move.

    ``k0`` is the move's activation step (its ``move_started`` event); signal sample ``j`` is the
    reference at ``k0 + 1 + j`` (CONTRACTS.md). ``y`` and the command the rig really applied
    over ``[t_k, t_k+1)`` come from ``rig/state`` (a late controller command is held by the rig;
    the status ``u`` of ``k - 1`` would then be wrong), ``r`` from ``controller/status``.
    Missing samples in the analysed window are an error (no guessing).
    """
    from vcmrig import frf
    from vcmrig.core.excitation import excitation_signal

    T = s.rig.T
    off, length = frf.window(spec)
    want = k0 + 1 + off + np.arange(length)

    def index(k: np.ndarray, what: str) -> np.ndarray:
        pos = np.searchsorted(k, want)
        if k.size == 0 or pos[-1] >= k.size or not np.array_equal(k[pos], want):
            got = int(np.count_nonzero(np.isin(want, k)))
            raise ExperimentError(
                f"{want.size - got} of {want.size} {what} samples of the analysed window are "
                "missing (subscriber overrun?); repeat the run"
            )
        return pos

    ps = index(data["k"], "controller/status")
    pr = index(rig["k"], "rig/state")
    y = rig["y"][pr]
    u_applied = rig["u"][pr]
    r = data["r"][ps]
    if spec.injection == "reference":
        x = r - centre
    else:
        sig = np.concatenate([[0.0], excitation_signal(spec, T)])
        x = sig[want - k0 - 1]
    est = frf.estimate_frf(spec, T, x, y, u_applied, r - y)
    (mdl, source, truth) = model
    out = frf.frf_result(
        spec,
        est,
        T=T,
        gains=build.pid_gains(s),
        model=mdl,
        truth=truth,
        min_coherence=min_coherence,
    )
    out["model"]["source"] = source
    out["source"] = "live"
    out["max_abs_u"] = float(np.abs(u_applied).max())
    out["max_abs_error"] = float(np.abs(r - y).max())
    out["max_command_age"] = int(data["command_age"][ps].max())
    return out


#: A/B pre-check: a variant whose predicted peak following error exceeds this fraction of the
#: controller's following-error limit is refused (the live rig adds noise, latency, stalls).
PRECHECK_MARGIN = 0.8
#: Longest move sequence [s] the pre-check simulates (longer ones run unchecked).
PRECHECK_MAX_S = 30.0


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


def _means(rows: list[dict[str, Any]]) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for key in ("rms_error", "max_error", "settling_time", "overshoot", "final_error", "rms_u"):
        vals = [
            abs(r[key]) if key == "final_error" else r[key]
            for r in rows
            if isinstance(r.get(key), int | float) and math.isfinite(r[key])
        ]
        out[key] = float(np.mean(vals)) if vals else None
    return out
