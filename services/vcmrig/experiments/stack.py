"""What an experiment procedure needs from a running stack, and how it fails.

The API implements :class:`Stack` over its Zenoh session and live state, one per job
(:mod:`vcmrig.api.experiments`, which also keeps the job queue); the command line
(``vcmrig experiment``) over plain Zenoh (:mod:`vcmrig.experiments.zenoh_stack`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Protocol, TypeVar

import numpy as np

from vcmrig.experiments.capture import Capture
from vcmrig.runtime import messages as m
from vcmrig.settings import Settings

R = TypeVar("R")

#: (move id, its captured samples (:meth:`Capture.select`), the controller's end-of-move
#: metrics with ``max_command_age``)
MoveRun = tuple[str, dict[str, np.ndarray], dict[str, Any]]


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


class Stack(Protocol):
    """A running stack as an experiment sees it (every method may raise the driver's own
    refusal errors; the procedures let them through)."""

    @property
    def settings(self) -> Settings: ...

    @property
    def latest_status(self) -> m.ControllerStatus | None: ...

    @property
    def latest_params(self) -> Mapping[str, m.EstimatorParams]: ...

    @property
    def latest_truth(self) -> m.RigTruth | None:
        """The emulator's truth (None on hardware)."""
        ...

    def check(self) -> None:
        """Raise :class:`Cancelled` when the experiment was cancelled."""
        ...

    def report(self, step: str, progress: float | None = None) -> None:
        """What the experiment is doing now and its progress in [0, 1]."""
        ...

    def partial(self, result: dict[str, Any]) -> None:
        """A partial result, visible while the experiment runs."""
        ...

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
        ``post_s`` seconds of samples after its end."""
        ...

    async def open_loop(
        self, sign: int, rate: float, u_max: float, travel: float
    ) -> tuple[str, dict[str, Any], Capture]:
        """An open-loop ramp to its end: its id, its ``openloop_done`` event data (with the
        sample ``k``) and the capture holding its samples."""
        ...

    async def excite(
        self, centre: float, params: m.ExcitationParams, duration: float
    ) -> tuple[str, dict[str, np.ndarray], dict[str, np.ndarray], int | None]:
        """An ``excitation`` move around ``centre`` to its end: its id, its ``controller/status``
        samples (:meth:`Capture.select`), the ``rig/state`` samples (:meth:`RigCapture.arrays`)
        and its activation sample (None when unknown)."""
        ...

    async def compensation(self) -> dict[str, bool | str]:
        """The controller's compensation flags and source (to restore after an experiment)."""
        ...

    async def set_compensation(self, flags: Mapping[str, bool | str]) -> None: ...

    async def restore_compensation(self, flags: Mapping[str, bool | str]) -> None:
        """:meth:`set_compensation` that never raises (an experiment's clean-up)."""
        ...

    async def compute(self, fn: Callable[..., R], *args: Any, **kwargs: Any) -> R:
        """``fn(*args, **kwargs)`` (CPU-heavy and pure) in a worker process."""
        ...
