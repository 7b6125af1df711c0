"""Open-loop breakaway ramps in the servo (core/openloop.py, ServoController.request_open_loop)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.control import FeedforwardParams
from vcmrig.core.friction import breakaway_from_servo_ramp, breakaway_levels
from vcmrig.core.openloop import MAX_RAMP_S, OpenLoopRamp, ramp_command, validate_ramp
from vcmrig.core.plant import PlantParams, VoiceCoilPlant
from vcmrig.core.servo import (
    ESTOP,
    FAULT,
    IDLE,
    OPENLOOP,
    MoveRequest,
    ServoConfig,
    ServoController,
    ServoOutput,
)

T = 1e-3
KA, KF, KBEMF = 1.0, 10.0, 10.0
KAKF = KA * KF
C = 5.0 + KAKF * KBEMF
TM = 0.5 / C
RAMP = OpenLoopRamp(direction=1, rate=0.5, u_max=0.2, travel=20e-6)


def servo(**kw: Any) -> ServoController:
    nominal = FeedforwardParams(KAKF / C, TM, 0.0)
    return ServoController(ServoConfig(nominal=nominal, ff_coulomb=False, **kw), T)


def run(s: ServoController, plant: Any, n: int, k0: int = 0) -> list[ServoOutput]:
    """Closed loop with the one-sample computational delay of the runtime (CONTRACTS.md)."""
    pending = 0.0
    outs = []
    for k in range(k0, k0 + n):
        out = s.step(k, plant.measure())
        plant.advance(pending)
        pending = out.u
        outs.append(out)
    return outs


def events(outs: list[ServoOutput], kind: str) -> list[dict[str, Any]]:
    return [e for o in outs for e in o.events if e["type"] == kind]


class Still:
    """An axis that never moves (jammed, or friction above u_max)."""

    def measure(self) -> float:
        return 0.0

    def advance(self, u: float) -> None:
        pass


@pytest.mark.parametrize("direction", [1, -1])
def test_ramp_on_the_emulator_finds_breakaway_within_2_percent(direction: int) -> None:
    params = PlantParams(encoder_resolution=1e-6, noise_kind="white", noise_sigma=0.3e-6)
    plant = VoiceCoilPlant(params, np.random.default_rng(3))
    s = servo()
    d = s.request_open_loop(OpenLoopRamp(direction, 0.5, 0.2, 20e-6, ramp_id="b1"), 0)
    assert d.accepted and d.move_id == "b1" and s.state == OPENLOOP
    outs = run(s, plant, 1000)
    ramp = [o for o in outs if o.state == OPENLOOP]
    assert events(outs, "openloop_started")[0]["move_id"] == "b1"
    done = events(outs, "openloop_done")
    assert len(done) == 1 and done[0]["moved"] and done[0]["reason"] == "moved"
    assert abs(done[0]["y_end"] - done[0]["y0"]) >= 20e-6
    # the ramp bypasses PID and feedforward; the magnitude rises by rate*T per sample
    assert all(o.u_pid == 0.0 and o.u_ff_inertia == 0.0 and o.move_id == "b1" for o in ramp)
    u = np.array([o.u for o in ramp])
    assert np.allclose(np.diff(direction * u), 0.5 * T)
    # then the servo holds where the ramp stopped, in closed loop, and accepts moves again
    assert s.state == IDLE and outs[-1].state == IDLE and outs[-1].move_id is None
    assert abs(s.reference - done[0]["y_end"]) < 1e-12
    assert s.request_move(MoveRequest(0.0, "cubic", duration=0.05), 1000).accepted
    # the recorded ramp gives the breakaway level (the helper moves the command computed at k
    # onto [t_k+1, t_k+2), where it acts)
    onset = _onset(ramp)
    truth = params.breakaway_pos if direction > 0 else params.breakaway_neg
    assert KAKF * abs(onset.u_onset) == pytest.approx(truth, rel=0.02)


def _onset(ramp: list[ServoOutput]) -> Any:
    """Breakaway onset in the servo's ramp outputs (y = r - error)."""
    y = [o.r - o.error for o in ramp]
    u = [o.u for o in ramp]
    return breakaway_from_servo_ramp(np.arange(len(ramp)), y, u, T, 3e-6, Tm=TM, K=KAKF / C)


def test_breakaway_levels_from_two_servo_ramps() -> None:
    params = PlantParams(encoder_resolution=1e-6, noise_kind="none")
    onsets = []
    for direction in (1, -1):
        plant = VoiceCoilPlant(params, np.random.default_rng(0))
        s = servo()
        assert s.request_open_loop(OpenLoopRamp(direction, 0.5, 0.2, 20e-6), 0).accepted
        onsets.append(_onset([o for o in run(s, plant, 1000) if o.state == OPENLOOP]))
    lv = breakaway_levels(onsets[0], onsets[1], KA, KF)
    assert lv.force_pos == pytest.approx(params.breakaway_pos, rel=0.02)
    assert lv.force_neg == pytest.approx(params.breakaway_neg, rel=0.02)


def test_no_motion_times_out_and_holds() -> None:
    s = servo()
    ramp = OpenLoopRamp(-1, 1.0, 0.05, 10e-6, timeout=0.1)
    assert s.request_open_loop(ramp, 0).accepted
    outs = run(s, Still(), 200)
    done = events(outs, "openloop_done")
    assert len(done) == 1 and not done[0]["moved"] and "timeout" in done[0]["reason"]
    assert min(o.u for o in outs if o.state == OPENLOOP) == pytest.approx(-0.05)
    assert sum(o.state == OPENLOOP for o in outs) == 100
    assert s.state == IDLE


def test_abort_and_estop_end_the_ramp() -> None:
    s = servo()
    assert s.request_open_loop(RAMP, 0).accepted
    run(s, Still(), 10)
    assert s.abort(10)
    outs = run(s, Still(), 5, k0=10)
    assert outs[0].state == IDLE and abs(outs[0].u) < 1e-9
    assert [e["reason"] for e in events(outs, "openloop_done")] == ["abort"]
    assert events(outs, "move_aborted")[0]["move_id"] == "ol1"
    # e-stop: zero output at once, latched, the ramp reported ended
    assert s.request_open_loop(RAMP, 20).accepted
    run(s, Still(), 10, k0=20)
    s.estop(30)
    outs = run(s, Still(), 5, k0=30)
    assert all(o.u == 0.0 and o.state == ESTOP for o in outs)
    assert [e["reason"] for e in events(outs, "openloop_done")] == ["e-stop"]
    assert not s.request_open_loop(RAMP, 40).accepted


class Glitch:
    """An encoder that jumps outside the travel after 5 samples."""

    def __init__(self, y: float) -> None:
        self.y, self.n = y, 0

    def measure(self) -> float:
        return 0.0 if self.n < 5 else self.y

    def advance(self, u: float) -> None:
        self.n += 1


@pytest.mark.parametrize("y_bad", [0.05, math.nan])
def test_travel_trip_faults_during_the_ramp(y_bad: float) -> None:
    s = servo(soft_limits=(-0.02, 0.02), travel_trip_margin=0.001)
    assert s.request_open_loop(OpenLoopRamp(1, 0.5, 0.2, 0.01), 0).accepted
    outs = run(s, Glitch(y_bad), 20)
    assert s.state == FAULT and all(o.u == 0.0 for o in outs[5:])
    assert [e["moved"] for e in events(outs, "openloop_done")] == [False]
    reason = events(outs, "fault")[0]["reason"]
    assert ("outside travel" in reason) if not math.isnan(y_bad) else ("non-finite" in reason)


@pytest.mark.parametrize(
    ("ramp", "match"),
    [
        (OpenLoopRamp(0, 0.5, 0.2, 1e-5), "direction"),
        (OpenLoopRamp(1, 0.0, 0.2, 1e-5), "rate"),
        (OpenLoopRamp(1, math.nan, 0.2, 1e-5), "rate"),
        (OpenLoopRamp(1, 0.5, -1.0, 1e-5), "u_max"),
        (OpenLoopRamp(1, 0.5, 99.0, 1e-5), "output limit"),
        (OpenLoopRamp(1, 0.5, 0.2, math.inf), "travel"),
        (OpenLoopRamp(1, 0.5, 0.2, 1e-5, u_start=0.3), "u_start"),
        (OpenLoopRamp(1, 0.5, 0.2, 1e-5, timeout=-1.0), "timeout"),
        (OpenLoopRamp(1, 1e-4, 0.2, 1e-5), "ramp rate"),  # below the physical bound
        (OpenLoopRamp(1, 2e-3, 0.2, 1e-5), "raise rate"),  # 100 s
        (OpenLoopRamp(1, 0.5, 0.2, 0.05), "soft limits"),
    ],
)
def test_invalid_ramps_are_refused_with_the_reason(ramp: OpenLoopRamp, match: str) -> None:
    s = servo(soft_limits=(-0.02, 0.02))
    d = s.request_open_loop(ramp, 0)
    assert not d.accepted and match in d.reason
    assert s.state == IDLE and s.step(0, 0.0).state == IDLE


def test_ramps_only_from_rest() -> None:
    s = servo()
    assert s.request_move(MoveRequest(0.001, "cubic", duration=0.05), 0).accepted
    d = s.request_open_loop(RAMP, 0)
    assert not d.accepted and "busy" in d.reason
    s2 = servo()
    assert s2.request_open_loop(RAMP, 0).accepted
    assert "busy (openloop)" in s2.request_open_loop(RAMP, 1).reason


@settings(deadline=None, max_examples=60)
@given(
    direction=st.sampled_from([1, -1]),
    rate=st.floats(0.01, 100.0),
    u_max=st.floats(0.001, 10.0),
    frac=st.floats(0.0, 0.99),
    i=st.integers(0, 100_000),
)
def test_ramp_command_is_bounded_monotone_and_signed(
    direction: int, rate: float, u_max: float, frac: float, i: int
) -> None:
    ramp = OpenLoopRamp(direction, rate, u_max, 1e-5, u_start=frac * u_max)
    u0, u1 = ramp_command(ramp, i, T), ramp_command(ramp, i + 1, T)
    assert abs(u0) <= u_max and abs(u1) <= u_max
    assert direction * u1 >= direction * u0 >= 0.0
    assert ramp_command(ramp, 0, T) == pytest.approx(direction * frac * u_max)
    assert (validate_ramp(ramp, 10.0) == "") == (ramp.duration <= MAX_RAMP_S)
    assert validate_ramp(ramp, u_max / 2) != ""  # above the output limit


def test_breakaway_from_servo_ramp_checks_its_record() -> None:
    with pytest.raises(ValueError, match="equal length"):
        breakaway_from_servo_ramp([0, 1, 2], [0.0, 0.0, 0.0], [0.0, 0.1], T, 3e-6)
    with pytest.raises(ValueError, match=">= 2"):
        breakaway_from_servo_ramp([0], [0.0], [0.0], T, 3e-6)
    # a record with rows lost in transit: refused, not fitted on the wrong time base
    with pytest.raises(ValueError, match=r"not consecutive \(1 gap\(s\), 20 samples missing\)"):
        breakaway_from_servo_ramp([0, 1, 22, 23], [0.0] * 4, [0.0, 0.1, 0.2, 0.3], T, 3e-6)
