"""A scenario's schedule: when each move is requested and when the run ends.

One rule for every runner of a scenario: ``vcmrig simulate`` (in-process), and the lock-step rig
and controller processes, which must issue the same requests at the same samples and stop at the
same sample to reproduce the simulation bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vcmrig import build
from vcmrig.core.profiles import make_profile
from vcmrig.core.servo import MoveRequest
from vcmrig.scenario import Scenario
from vcmrig.settings import Settings

#: samples run after the last move's profile ends [s]; a scenario without moves runs END_EMPTY_S
END_TAIL_S = 0.1
END_EMPTY_S = 0.5


@dataclass(frozen=True, slots=True)
class MovePlanEntry:
    k_request: int
    k_end: int  # sample index at which the profile ends
    target: float
    profile: str
    duration: float


@dataclass(frozen=True, slots=True)
class ScheduledMove:
    """A move request and the sample index at which it is issued."""

    k: int
    request: MoveRequest


def plan_moves(s: Settings, scenario: Scenario) -> list[MovePlanEntry]:
    """Sample indices of every move request (deterministic; ``s`` with the scenario's
    overrides applied, see :func:`vcmrig.build.scenario_settings`)."""
    T = s.rig.T
    k = int(round(scenario.scenario.start_delay / T))
    pos = 0.0
    out: list[MovePlanEntry] = []
    for _ in range(scenario.repeat):
        for mv in scenario.moves:
            duration = mv.duration
            if duration is None and mv.v_max is None:
                duration = s.profile.duration
            prof = make_profile(
                mv.profile,
                pos,
                mv.target,
                duration=duration,
                v_max=mv.v_max,
                a_max=mv.a_max,
                j_max=mv.j_max,
            )
            n_move = int(math.ceil(prof.duration / T - 1e-9))
            out.append(MovePlanEntry(k, k + n_move, mv.target, mv.profile, prof.duration))
            k += n_move + int(round(mv.dwell / T))
            pos = mv.target
    return out


def scheduled_moves(s: Settings, scenario: Scenario) -> list[ScheduledMove]:
    """The scenario's move requests at their sample indices (unnamed: the servo's allocator
    names them, as it names every other move)."""
    out = []
    for i, e in enumerate(plan_moves(s, scenario)):
        mv = scenario.moves[i % len(scenario.moves)]
        req = build.move_request(mv.target, mv.profile, e.duration)
        out.append(ScheduledMove(e.k_request, req))
    return out


def run_length(s: Settings, scenario: Scenario) -> int:
    """Samples a run of ``scenario`` lasts: its ``duration``, else until END_TAIL_S after the last
    move's profile ends (END_EMPTY_S without moves)."""
    T = s.rig.T
    if scenario.scenario.duration:
        return int(round(scenario.scenario.duration / T))
    plan = plan_moves(s, scenario)
    return plan[-1].k_end + int(round(END_TAIL_S / T)) if plan else int(round(END_EMPTY_S / T))
