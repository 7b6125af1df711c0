"""The API's experiment jobs: a queue of experiments (:mod:`vcmrig.experiments`) run one at a time
through the controller's queryables (never inside the loop).

The procedures and their analysis live in :mod:`vcmrig.experiments`; here they reach the stack
through :class:`JobStack` (the API's Zenoh requests, its live state and its move ids), and a
job's progress, cancellation and result are kept. Jobs run one at a time (a second one waits);
progress and results are kept in memory (the last ``api.experiments_max``) and written to
``<data_dir>/experiments/<id>.json``. Heavy computation (simulations, FRF estimates) runs in a
worker process.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import secrets
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from vcmrig.api.errors import ApiError
from vcmrig.experiments.ab import run_ab
from vcmrig.experiments.capture import json_safe
from vcmrig.experiments.frequency import run_frf
from vcmrig.experiments.friction import run_friction
from vcmrig.experiments.sequence import run_sequence
from vcmrig.experiments.stack import Cancelled, ExperimentError, Stack
from vcmrig.runtime import messages as m
from vcmrig.settings import Settings

if TYPE_CHECKING:
    from vcmrig.api.context import ApiContext
    from vcmrig.core.lifecycle import MoveLife
    from vcmrig.runtime.ops import RigClient

log = logging.getLogger("vcmrig.api.experiments")

R = TypeVar("R")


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


def _worker_ready() -> bool:
    """Run once in a fresh worker process: the imports the experiments' computations need."""
    import vcmrig.experiments.ab
    import vcmrig.experiments.frequency  # noqa: F401

    return True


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

    def _worker_pool(self) -> Any:
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                max_workers=1, mp_context=multiprocessing.get_context("spawn")
            )
        return self._pool

    def warm(self) -> None:
        """Start the worker process now, in the background: spawning it (a new interpreter
        importing numpy and the experiments) takes 1-2 s on a quiet host and over 15 s on a
        loaded one, which the first A/B request's pre-check would otherwise wait for."""
        self._worker_pool().submit(_worker_ready)

    async def compute(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run a CPU-heavy pure function (a simulation) in a worker *process*: in a thread it
        would hold the GIL for seconds and starve the API's Zenoh callbacks and replies."""
        loop = asyncio.get_running_loop()
        pool = self._worker_pool()
        return await loop.run_in_executor(pool, functools.partial(fn, *args, **kwargs))

    async def _run(self, job: Job) -> None:
        async with self._lock:
            if job.cancel:
                job.state = "cancelled"
                job.finished_at = time.time()
                return
            job.state = "running"
            stack = JobStack(self, job)
            try:
                if job.kind == "friction":
                    job.result = await run_friction(stack, job.request)
                elif job.kind == "frf":
                    job.result = await run_frf(stack, job.request)
                elif job.kind == "sequence":
                    job.result = await run_sequence(stack, job.request, job.id)
                else:
                    job.result = await run_ab(stack, job.request)
                job.state = "done"
                job.progress = 1.0
                job.step = "done"
            except Cancelled:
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
            data = json_safe({k: v for k, v in job.as_dict().items()})
            (self.dir / f"{job.id}.json").write_text(json.dumps(data))
        except OSError as exc:
            log.warning("cannot save experiment %s: %s", job.id, exc)


class JobStack(Stack):
    """The running stack as one job's experiment sees it (:class:`vcmrig.experiments.stack.Stack`
    over the API's context): requests through the API's Zenoh client, samples and move ends from
    its live state (the controller names the moves: the id comes with its reply; an accepted one
    is listed among the live moves)."""

    refused = (ApiError,)

    def __init__(self, manager: ExperimentManager, job: Job) -> None:
        self.manager = manager
        self.ctx = manager.ctx
        self.job = job

    @property
    def settings(self) -> Settings:
        return self.ctx.settings

    @property
    def latest_status(self) -> m.ControllerStatus | None:
        return self.ctx.live.latest_status

    @property
    def latest_params(self) -> Mapping[str, m.EstimatorParams]:
        return self.ctx.live.latest_params

    @property
    def latest_truth(self) -> m.RigTruth | None:
        return self.ctx.live.latest_truth

    def check(self) -> None:
        if self.job.cancel:
            raise Cancelled

    def report(self, step: str, progress: float | None = None) -> None:
        self.job.step = step
        if progress is not None:
            self.job.progress = progress

    def partial(self, result: dict[str, Any]) -> None:
        self.job.result = result

    async def compute(self, fn: Callable[..., R], *args: Any, **kwargs: Any) -> R:
        result: R = await self.manager.compute(fn, *args, **kwargs)
        return result

    @property
    def status_listeners(self) -> list[Callable[[m.ControllerStatus], None]]:
        return self.ctx.live.status_listeners

    @property
    def state_listeners(self) -> list[Callable[[m.RigState], None]]:
        return self.ctx.live.state_listeners

    async def _request(self, fn: Callable[[RigClient], m.Reply], what: str) -> m.Reply:
        return await self.ctx.call("controller", fn, what=what)

    def _accepted(self, plan: m.MovePlan, request: Mapping[str, Any]) -> None:
        self.ctx.live.register_move(plan.move_id, request, None, 0)

    def _move_life(self, move_id: str) -> MoveLife | None:
        mv = self.ctx.live.moves.get(move_id)
        return None if mv is None else mv.life

    def _move_metrics(self, move_id: str) -> dict[str, Any]:
        mv = self.ctx.live.moves.get(move_id)
        return {} if mv is None else mv.controller_metrics

    def _ramp_end(self, ramp_id: str) -> dict[str, Any] | None:
        for ev in reversed(self.ctx.live.events):
            if ev["kind"] == "openloop_done" and ev["data"].get("move_id") == ramp_id:
                return {**ev["data"], "k": ev["k"]}
        return None
