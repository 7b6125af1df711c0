"""What an experiment procedure needs from a running stack, the move procedures they share, and
how they fail.

:class:`Stack` runs a move, an open-loop ramp and an excitation to their ends and captures their
samples, once for every driver; a driver gives it the transport and where samples and move ends
come from. The API drives it over its Zenoh session and live state, one per job
(:mod:`vcmrig.api.experiments`, which also keeps the job queue); the command line
(``vcmrig experiment``) over plain Zenoh (:mod:`vcmrig.experiments.zenoh_stack`).
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from vcmrig.experiments.capture import Capture, RigCapture
from vcmrig.runtime import messages as m
from vcmrig.settings import Settings

if TYPE_CHECKING:
    from vcmrig.core.lifecycle import MoveLife
    from vcmrig.runtime.ops import RigClient

log = logging.getLogger("vcmrig.experiments")

R = TypeVar("R")

#: (move id, its captured samples (:meth:`Capture.select`), the controller's end-of-move
#: metrics with ``max_command_age``)
MoveRun = tuple[str, dict[str, np.ndarray], dict[str, Any]]

#: how often a waiting procedure looks at the move's state and the cancel flag [s]
POLL_S = 0.01
#: how often an excitation reports its progress while it runs [s]
EXCITE_POLL_S = 0.05


class AtRest:
    """Listens to ``controller/status`` rows: done once the servo has been idle with the axis
    within ``band`` [m] of one position for ``samples`` consecutive samples."""

    def __init__(self, band: float, samples: int) -> None:
        self.band = band
        self.samples = samples
        self.n = 0
        self.y0 = float("nan")
        self.done = False

    def __call__(self, st: m.ControllerStatus) -> None:
        if st.state != "idle" or not abs(st.y - self.y0) <= self.band:
            self.y0, self.n = st.y, 0  # moving (or not idle): anchor again here
            return
        self.n += 1
        if self.n >= self.samples:
            self.done = True


class ExperimentError(RuntimeError):
    """An experiment step failed (the message says which and why)."""


class Cancelled(Exception):  # noqa: N818 -- a request, not an error
    """The experiment was cancelled (raised by :meth:`Stack.check`)."""


def compensation_flags(status: Mapping[str, Any]) -> dict[str, bool | str]:
    """The compensation flags and source in the controller's ``status`` reply ``data``, as
    :meth:`Stack.set_compensation` takes them (what an experiment restores afterwards)."""
    comp = status.get("compensation") or {}
    out: dict[str, bool | str] = {
        k: bool(comp.get(k, True)) for k in ("inertia", "viscous", "coulomb", "adaptive")
    }
    for k in ("discrete", "integrator_release"):  # newer flags: restore only if reported
        if k in comp:
            out[k] = bool(comp[k])
    if status.get("adaptive_source"):
        out["source"] = str(status["adaptive_source"])
    return out


class Stack(abc.ABC):
    """A running stack as an experiment sees it (every method may raise the driver's own
    refusal errors, :attr:`refused`; the procedures let them through).

    A driver implements the abstract members: the state the procedures read, cancellation and
    progress, the worker, and the primitives the move procedures here are built on -- a
    controller request (:meth:`_request`), the lists its captures join (:attr:`status_listeners`,
    :attr:`state_listeners`), a move's life and end metrics (:meth:`_move_life`,
    :meth:`_move_metrics`) and a ramp's end event (:meth:`_ramp_end`)."""

    #: what a refused request raises (:meth:`restore_compensation` logs and swallows it)
    refused: tuple[type[Exception], ...] = (ExperimentError,)

    # ------------------------------------------------------------------ what procedures read
    @property
    @abc.abstractmethod
    def settings(self) -> Settings: ...

    @property
    @abc.abstractmethod
    def latest_status(self) -> m.ControllerStatus | None: ...

    @property
    @abc.abstractmethod
    def latest_params(self) -> Mapping[str, m.EstimatorParams]: ...

    @property
    @abc.abstractmethod
    def latest_truth(self) -> m.RigTruth | None:
        """The emulator's truth (None on hardware)."""

    @abc.abstractmethod
    def check(self) -> None:
        """Raise :class:`Cancelled` when the experiment was cancelled."""

    @abc.abstractmethod
    def report(self, step: str, progress: float | None = None) -> None:
        """What the experiment is doing now and its progress in [0, 1]."""

    @abc.abstractmethod
    def partial(self, result: dict[str, Any]) -> None:
        """A partial result, visible while the experiment runs."""

    @abc.abstractmethod
    async def compute(self, fn: Callable[..., R], *args: Any, **kwargs: Any) -> R:
        """``fn(*args, **kwargs)`` (CPU-heavy and pure) in a worker process."""

    # ------------------------------------------------------------------ the driver's primitives
    @property
    @abc.abstractmethod
    def status_listeners(self) -> list[Callable[[m.ControllerStatus], None]]:
        """Called with every ``controller/status`` row (a capture joins while its move runs)."""

    @property
    @abc.abstractmethod
    def state_listeners(self) -> list[Callable[[m.RigState], None]]:
        """Called with every ``rig/state`` row (while an excitation captures them)."""

    @abc.abstractmethod
    async def _request(self, fn: Callable[[RigClient], m.Reply], what: str) -> m.Reply:
        """``fn`` (a controller request) on the driver's client; a refusal raises one of
        :attr:`refused`, naming ``what``."""

    @abc.abstractmethod
    def _move_life(self, move_id: str) -> MoveLife | None:
        """Where the move is in its life (from its events; None: not seen yet)."""

    @abc.abstractmethod
    def _move_metrics(self, move_id: str) -> dict[str, Any]:
        """The controller's numeric ``move_done`` fields of the move (empty when not seen)."""

    @abc.abstractmethod
    def _ramp_end(self, ramp_id: str) -> dict[str, Any] | None:
        """The ramp's ``openloop_done`` event fields with its sample ``k`` (None: not yet)."""

    @abc.abstractmethod
    def _accepted(self, plan: m.MovePlan, request: Mapping[str, Any]) -> None:
        """The controller accepted the move ``request`` (target and profile) with ``plan``:
        what the driver keeps of it (the API lists it among its live moves)."""

    # ------------------------------------------------------------------ the move procedures
    async def _wait_end(
        self,
        move_id: str,
        timeout: float,
        what: str,
        *,
        poll: float = POLL_S,
        tick: Callable[[], None] | None = None,
    ) -> MoveLife:
        """The move's life once it has ended ``done`` (:class:`ExperimentError` when it ended
        otherwise or not within ``timeout`` s); ``tick`` is called every ``poll`` s until then."""
        deadline = time.monotonic() + timeout
        while True:
            self.check()
            life = self._move_life(move_id)
            if life is not None and life.final:
                break
            if time.monotonic() > deadline:
                raise ExperimentError(f"{what} {move_id} did not finish in {timeout:.0f} s")
            if tick is not None:
                tick()
            await asyncio.sleep(poll)
        if life.state != "done":
            raise ExperimentError(f"{what} {move_id} {life.state}: {life.reason or 'no reason'}")
        return life

    async def run_move(
        self,
        target: float,
        *,
        profile: str,
        duration: float | None = None,
        v_max: float | None = None,
        a_max: float | None = None,
        post_s: float = 0.0,
    ) -> MoveRun:
        """Run one move to its end (:class:`ExperimentError` unless it ends ``done``), with
        ``post_s`` seconds of samples after its end: (id, captured samples, controller end
        metrics). It may take 30 s + 20 times its planned duration."""
        self.check()
        cap = Capture()
        self.status_listeners.append(cap)
        try:
            reply = await self._request(
                lambda c: c.move(
                    target, profile=profile, duration=duration, v_max=v_max, a_max=a_max
                ),
                "move",
            )
            plan = m.MovePlan.of(reply.data)
            mid = plan.move_id
            self._accepted(plan, {"target": target, "profile": profile})
            life = await self._wait_end(mid, 30.0 + 20.0 * plan.duration, "move")
            T = self.settings.rig.T
            await cap.wait_through((life.k_end or 0) + int(post_s / T), 5.0 + post_s * 20)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(cap)
        data = cap.select(mid)
        age = int(data["command_age"].max()) if data and data["command_age"].size else 0
        return mid, data, {**self._move_metrics(mid), "max_command_age": age}

    async def wait_at_rest(self, band: float, samples: int = 50, timeout: float = 10.0) -> None:
        """Wait until the servo is idle and the axis has stayed within ``band`` [m] of one
        position for ``samples`` consecutive samples (:class:`ExperimentError` after
        ``timeout`` s). The servo takes an open-loop ramp whenever it is idle, but after a ramp
        it holds, in closed loop, the position where the ramp stopped, so the axis, still
        moving then, coasts back: a ramp the other way started at once found the kinetic
        Coulomb level (0.31 N) instead of the breakaway (0.36 N)."""
        rest = AtRest(band, samples)
        self.status_listeners.append(rest)
        try:
            deadline = time.monotonic() + timeout
            while not rest.done:
                self.check()
                if time.monotonic() > deadline:
                    raise ExperimentError(
                        f"the axis did not come to rest (within {band * 1e6:g} um for "
                        f"{samples} samples) in {timeout:g} s"
                    )
                await asyncio.sleep(POLL_S)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(rest)

    async def open_loop(
        self, sign: int, rate: float, u_max: float, travel: float
    ) -> tuple[str, dict[str, Any], Capture]:
        """An open-loop ramp in direction ``sign`` to its end: its id, its ``openloop_done``
        event data (with the sample ``k``) and the capture holding its samples."""
        self.check()
        cap = Capture()
        self.status_listeners.append(cap)
        try:
            reply = await self._request(
                lambda c: c.open_loop(sign, rate, u_max, travel), "breakaway ramp"
            )
            rid = str(reply.data.get("move_id"))
            deadline = time.monotonic() + 30.0 + 5.0 * float(reply.data.get("duration") or 1.0)
            while (done := self._ramp_end(rid)) is None:
                self.check()
                if time.monotonic() > deadline:
                    raise ExperimentError(f"{rid}: no openloop_done event in time")
                await asyncio.sleep(POLL_S)
            # the event overtakes the trace block holding the ramp's last rows: wait for them
            await cap.wait_through(int(done.get("k") or 0), 5.0)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(cap)
        return rid, done, cap

    async def excite(
        self, centre: float, params: m.ExcitationParams, duration: float
    ) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray], int | None]:
        """An ``excitation`` move around ``centre`` to its end (:class:`ExperimentError` unless
        it ends ``done``, or after 30 s + 5 ``duration``): its id, its ``controller/status``
        samples (:meth:`Capture.select`), the ``rig/state`` samples (:meth:`RigCapture.arrays`)
        and its activation sample (None when unknown). Progress is reported while it runs."""
        self.check()
        T = self.settings.rig.T
        cap = Capture()
        rig = RigCapture()
        self.status_listeners.append(cap)
        self.state_listeners.append(rig)

        def progress() -> None:
            n = len(cap.k)
            self.report(f"exciting ({n * T:.1f} / {duration:.1f} s)", min(0.95, n * T / duration))

        try:
            reply = await self._request(
                lambda c: c.move(centre, profile="excitation", excitation=params), "excitation"
            )
            plan = m.MovePlan.of(reply.data)
            mid = plan.move_id
            self._accepted(plan, {"target": centre, "profile": "excitation"})
            life = await self._wait_end(
                mid, 30.0 + 5.0 * duration, "excitation", poll=EXCITE_POLL_S, tick=progress
            )
            await cap.wait_through(life.k_end or 0, 5.0)
        finally:
            with contextlib.suppress(ValueError):
                self.status_listeners.remove(cap)
            with contextlib.suppress(ValueError):
                self.state_listeners.remove(rig)
        return mid, cap.select(mid), rig.arrays(), life.k_start

    async def compensation(self) -> dict[str, bool | str]:
        """The controller's compensation flags and source (to restore after an experiment)."""
        reply = await self._request(lambda c: c.status("controller"), "status")
        return compensation_flags(reply.data)

    async def set_compensation(self, flags: Mapping[str, bool | str]) -> None:
        await self._request(lambda c: c.set_compensation(**flags), "compensation")

    async def restore_compensation(self, flags: Mapping[str, bool | str]) -> None:
        """:meth:`set_compensation` that never raises (an experiment's clean-up): a refusal is
        logged."""
        try:
            await self.set_compensation(flags)
        except self.refused as exc:
            log.warning("compensation not restored: %s", exc)
