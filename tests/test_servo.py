"""ServoController state machine in closed loop with an exact ZOH plant (core/servo.py)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.control import FeedforwardParams, GuardSettings
from vcmrig.core.model import zoh_theta
from vcmrig.core.profiles import make_profile
from vcmrig.core.servo import (
    STATES,
    MoveRequest,
    ServoConfig,
    ServoController,
    ServoOutput,
)

T = 1e-3
K0 = 10.0 / 105.0
TM0 = 0.5 / 105.0
TRUE = FeedforwardParams(K0, TM0, 0.0)


class ZohPlant:
    """Exact ZOH difference equation of K/(s(Tm s+1)), at rest at y0 (CONTRACTS timing)."""

    def __init__(self, K: float = K0, Tm: float = TM0, y0: float = 0.0) -> None:
        self.a1, self.a2, self.b1, self.b2 = (float(c) for c in zoh_theta(K, Tm, T))
        self.y = y0
        self.y_prev = y0
        self.u_prev = 0.0

    def measure(self) -> float:
        return self.y

    def advance(self, u: float) -> None:
        y_next = -self.a1 * self.y - self.a2 * self.y_prev + self.b1 * u + self.b2 * self.u_prev
        self.y_prev, self.y, self.u_prev = self.y, y_next, u


class BlockedPlant:
    """An axis that does not move (jammed)."""

    def measure(self) -> float:
        return 0.0

    def advance(self, u: float) -> None:
        pass


def run(
    servo: ServoController,
    plant: Any,
    n: int,
    k0: int = 0,
    hook: Callable[[int, ServoOutput], None] | None = None,
    state: dict[str, float] | None = None,
) -> list[ServoOutput]:
    """Closed loop: the command computed from y(k) is applied over [t_{k+1}, t_{k+2})."""
    st_ = state if state is not None else {"pending": 0.0}
    outs = []
    for k in range(k0, k0 + n):
        y = plant.measure()
        out = servo.step(k, y)
        plant.advance(st_["pending"])
        st_["pending"] = out.u
        outs.append(out)
        if hook is not None:
            hook(k, out)
    return outs


def events(outs: list[ServoOutput], kind: str | None = None) -> list[dict[str, Any]]:
    return [e for o in outs for e in o.events if kind is None or e["type"] == kind]


def cfg(**kw: Any) -> ServoConfig:
    base: dict[str, Any] = {"nominal": TRUE, "ff_coulomb": False}
    base.update(kw)
    return ServoConfig(**base)


# ------------------------------------------------------------------------------------------
def test_cubic_move_completes_with_small_error() -> None:
    servo = ServoController(cfg(), T)
    d = servo.request_move(MoveRequest(0.01, "cubic", duration=0.05, move_id="a"), 0)
    assert d.accepted and d.move_id == "a" and d.queued_position == 0
    plant = ZohPlant()
    outs = run(servo, plant, 150)
    started = events(outs, "move_started")
    done = events(outs, "move_done")
    assert [e["move_id"] for e in started] == ["a"] and started[0]["k"] == 0
    assert len(done) == 1 and done[0]["settled"] is True and done[0]["move_id"] == "a"
    assert done[0]["max_abs_error"] < 5e-6
    assert done[0]["settle_time"] is not None and done[0]["settle_time"] < 0.01
    # done = profile end (k = 51) + hold time (5 samples) at most a few samples later
    assert 51 + 4 <= done[0]["k"] <= 51 + 15
    assert servo.state == "idle" and outs[-1].move_id is None
    assert plant.measure() == pytest.approx(0.01, abs=1e-6)
    assert max(abs(o.error) for o in outs) < 5e-6
    for o in outs:  # parts add up
        assert o.u_pid == pytest.approx(o.u_p + o.u_i + o.u_d)
        assert o.u == pytest.approx(o.u_pid + o.u_ff_inertia + o.u_ff_viscous + o.u_ff_coulomb)


def test_reference_and_feedforward_timing() -> None:
    """r(k) = p((k-k0-1)T); the feedforward uses the profile 1.5 samples ahead of r."""
    prof = make_profile("quintic", 0.0, 0.005, duration=0.03)
    servo = ServoController(cfg(), T)
    plant = ZohPlant()
    loop: dict[str, float] = {"pending": 0.0}
    outs = run(servo, plant, 5, state=loop)
    servo.request_move(MoveRequest(0.005, "quintic", duration=0.03), 5)
    outs += run(servo, plant, 40, k0=5, state=loop)
    k0 = events(outs, "move_started")[0]["k"]
    assert k0 == 5
    for o, k in zip(outs[5:], range(5, 45), strict=True):
        p, v, a = prof.sample((k - k0 - 1) * T)
        assert o.r == pytest.approx(p, abs=1e-15) and o.v_ref == pytest.approx(v)
        assert o.a_ref == pytest.approx(a)
        _, vf, af = prof.sample((k - k0 - 1 + 1.5) * T)
        assert o.u_ff_inertia == pytest.approx(TM0 / K0 * af, abs=1e-12)
        assert o.u_ff_viscous == pytest.approx(vf / K0, abs=1e-12)


def test_feedforward_with_true_model_beats_pid_only_by_10x() -> None:
    def rms(c: ServoConfig) -> float:
        servo = ServoController(c, T)
        servo.request_move(MoveRequest(0.01, "cubic", duration=0.05), 0)
        outs = run(servo, ZohPlant(), 120)
        return float(np.sqrt(np.mean([o.error**2 for o in outs])))

    with_ff = rms(cfg())
    pid_only = rms(cfg(ff_inertia=False, ff_viscous=False, following_error_limit=0.0))
    assert pid_only > 10.0 * with_ff
    assert pid_only > 1e-4 and with_ff < 2e-6


def test_out_of_travel_and_invalid_profiles_refused() -> None:
    servo = ServoController(cfg(), T)
    d = servo.request_move(MoveRequest(0.03, duration=0.05), 0)
    assert not d.accepted and "upper soft limit" in d.reason and d.queued_position == -1
    d = servo.request_move(MoveRequest(-0.025), 0)
    assert not d.accepted and "lower soft limit" in d.reason
    d = servo.request_move(MoveRequest(math.nan, duration=0.05), 0)
    assert not d.accepted and "finite" in d.reason
    d = servo.request_move(MoveRequest(0.01, duration=-1.0), 0)
    assert not d.accepted and "invalid profile" in d.reason and "duration" in d.reason
    d = servo.request_move(MoveRequest(0.01, kind="bogus", duration=0.05), 0)
    assert not d.accepted and "bogus" in d.reason
    d = servo.request_move(MoveRequest(0.01, kind="trapezoid", v_max=1e-6, a_max=1.0), 0)
    assert not d.accepted and "max_move_duration" in d.reason
    st_ = servo.status()
    assert st_["counters"]["moves_refused"] == 6 and st_["queue_length"] == 0


def test_following_error_trip_and_bumpless_reset() -> None:
    servo = ServoController(cfg(following_error_limit=1e-3), T)
    servo.request_move(MoveRequest(0.01, duration=0.05, move_id="j"), 0)
    servo.request_move(MoveRequest(0.0, duration=0.05, move_id="q"), 0)
    outs = run(servo, BlockedPlant(), 80)
    faults = events(outs, "fault")
    assert len(faults) == 1 and "following error" in faults[0]["reason"]
    assert faults[0]["move_id"] == "j" and faults[0]["cleared"] == ["q"]
    kf = faults[0]["k"]
    assert events(outs, "move_aborted")[0]["move_id"] == "j"
    assert abs(outs[kf].error) > 1e-3 and abs(outs[kf - 1].error) <= 1e-3
    assert all(o.u == 0.0 and o.state == "fault" for o in outs[kf:])
    d = servo.request_move(MoveRequest(0.0, duration=0.05), 80)
    assert not d.accepted and "faulted" in d.reason
    # the axis was pushed by hand to 3 mm meanwhile; reset: reference := measurement, bumpless
    plant = ZohPlant(y0=3e-3)
    outs2 = run(servo, plant, 1, k0=80)
    assert outs2[0].u == 0.0
    assert servo.reset_fault(81)
    outs3 = run(servo, plant, 20, k0=81)
    assert events(outs3, "reset")[0]["from"] == "fault"
    assert all(o.state == "idle" and o.r == pytest.approx(3e-3) for o in outs3)
    assert max(abs(o.u) for o in outs3) < 1e-9
    assert servo.request_move(MoveRequest(0.0, duration=0.05), 101).accepted


def test_travel_and_nonfinite_measurement_trip() -> None:
    servo = ServoController(cfg(following_error_limit=0.0, travel_trip_margin=1e-3), T)
    out = servo.step(0, 0.0251)
    assert out.state == "fault" and out.u == 0.0
    assert "outside travel" in out.events[-1]["reason"]
    assert servo.reset_fault()
    servo.step(1, 0.0)
    out = servo.step(2, math.nan)
    assert out.state == "fault" and "non-finite" in out.events[-1]["reason"]
    assert servo.reset_fault()  # falls back to the last finite reference
    out = servo.step(3, 0.0)
    assert out.state == "idle" and math.isfinite(out.u)


def test_estop_zeroes_command_until_reset() -> None:
    servo = ServoController(cfg(), T)
    servo.request_move(MoveRequest(0.01, duration=0.05, move_id="e"), 0)
    plant = ZohPlant()
    loop: dict[str, float] = {"pending": 0.0}
    outs = run(servo, plant, 20, state=loop)
    assert abs(outs[-1].u) > 0.1
    servo.estop()
    outs = run(servo, plant, 30, k0=20, state=loop)
    ev = events(outs, "estop")
    assert len(ev) == 1 and ev[0]["k"] == 20 and ev[0]["move_id"] == "e"
    assert all(o.u == 0.0 and o.state == "estop" for o in outs)
    assert not servo.request_move(MoveRequest(0.0, duration=0.05), 50).accepted
    assert not servo.abort(50)
    assert servo.reset_fault(50)
    y_reset = plant.measure()
    outs = run(servo, plant, 200, k0=50, state=loop)
    assert servo.request_move(MoveRequest(0.0, duration=0.05, move_id="back"), 250).accepted
    outs = run(servo, plant, 200, k0=250, state=loop)
    done = events(outs, "move_done")
    assert done[0]["move_id"] == "back" and done[0]["settled"]
    assert events(outs, "move_started")[0]["start"] == pytest.approx(y_reset, abs=2e-6)
    assert servo.status()["counters"]["estops"] == 1


def test_queue_order_start_positions_and_limit() -> None:
    servo = ServoController(cfg(max_queue=2), T)
    d1 = servo.request_move(MoveRequest(0.004, duration=0.03, move_id="1"), 0)
    d2 = servo.request_move(MoveRequest(-0.002, duration=0.03, move_id="2"), 0)
    d3 = servo.request_move(MoveRequest(0.001, kind="scurve", duration=0.03, move_id="3"), 0)
    d4 = servo.request_move(MoveRequest(0.0, duration=0.03), 0)
    assert [d.queued_position for d in (d1, d2, d3)] == [0, 1, 2]
    assert d1.reason == "accepted" and d2.reason == "queued"
    assert not d4.accepted and "queue full" in d4.reason
    assert servo.status()["queued_ids"] == ["1", "2", "3"]
    outs = run(servo, ZohPlant(), 300)
    started = events(outs, "move_started")
    done = events(outs, "move_done")
    assert [e["move_id"] for e in started] == ["1", "2", "3"]
    assert [e["start"] for e in started] == [0.0, 0.004, -0.002]
    assert all(e["settled"] for e in done) and len(done) == 3
    for prev, nxt in zip(done, started[1:], strict=False):
        assert nxt["k"] == prev["k"] + 1  # next move starts right after the previous is done
    assert servo.reference == pytest.approx(0.001)
    # generated ids
    d = servo.request_move(MoveRequest(0.0, duration=0.03), 300)
    assert d.move_id == "m1"


def test_abort_decelerates_smoothly_and_clears_queue() -> None:
    c = cfg(abort_decel=40.0)
    servo = ServoController(c, T)
    servo.request_move(MoveRequest(0.01, duration=0.05, move_id="a"), 0)
    servo.request_move(MoveRequest(0.0, duration=0.05, move_id="b"), 0)
    assert servo.holds("a") and servo.holds("b") and not servo.holds("c")
    plant = ZohPlant()
    loop: dict[str, float] = {"pending": 0.0}
    outs = run(servo, plant, 26, state=loop)
    p0, v0 = outs[-1].r, outs[-1].v_ref
    assert v0 > 0.25
    assert servo.abort(26)
    assert not servo.holds("a") and not servo.holds("b")
    outs = run(servo, plant, 60, k0=26, state=loop)
    ab = events(outs, "move_aborted")
    assert ab == [
        {"type": "move_aborted", "k": 26, "move_id": "a", "cleared": ["b"], "reason": "abort"}
    ]
    assert not events(outs, "move_done") and not events(outs, "move_started")
    v = np.array([o.v_ref for o in outs])
    r = np.array([o.r for o in outs])
    # two samples already committed to the old profile, then constant deceleration to rest
    prof = make_profile("cubic", 0.0, 0.01, duration=0.05)
    for i in (0, 1):
        assert (r[i], v[i]) == pytest.approx(prof.sample((26 + i - 1) * T)[:2])
    assert np.all(np.diff(v[1:]) <= 1e-12) and v[-1] == 0.0
    assert np.all(np.abs(np.diff(v)) <= 40.0 * T * (1 + 1e-9))
    t_stop = math.ceil(v[1] / 40.0 / T) * T  # whole samples, deceleration <= 40 m/s^2
    assert r[-1] == pytest.approx(r[1] + 0.5 * v[1] * t_stop, rel=1e-9)
    assert sum(1 for o in outs if o.a_ref != 0.0) == round(t_stop / T)
    assert abs(r[0] - p0) < v0 * T * 1.01  # continuous reference
    assert servo.state == "idle" and servo.status()["counters"]["moves_aborted"] == 1
    assert max(abs(o.error) for o in outs) < 3e-6  # feedforward keeps tracking the stop
    # a new move starts from where the stop ended
    d = servo.request_move(MoveRequest(0.0, duration=0.05), 86)
    assert d.accepted
    outs = run(servo, plant, 2, k0=86, state=loop)
    assert events(outs, "move_started")[0]["start"] == pytest.approx(r[-1])
    # nothing to abort
    servo2 = ServoController(cfg(), T)
    assert servo2.abort(0) is False


def test_abort_stops_inside_the_soft_limits() -> None:
    servo = ServoController(cfg(abort_decel=1.0), T)  # far too gentle to stop in time
    servo.request_move(MoveRequest(0.024, duration=0.08), 0)
    plant = ZohPlant()
    loop: dict[str, float] = {"pending": 0.0}
    run(servo, plant, 45, state=loop)
    servo.abort(45)
    outs = run(servo, plant, 100, k0=45, state=loop)
    assert max(o.r for o in outs) <= 0.024 + 1e-12
    assert outs[-1].v_ref == 0.0
    # infinite deceleration: hold at once
    servo = ServoController(cfg(abort_decel=math.inf), T)
    servo.request_move(MoveRequest(0.01, duration=0.05), 0)
    plant = ZohPlant()
    loop = {"pending": 0.0}
    run(servo, plant, 20, state=loop)
    servo.abort(20)
    outs2 = run(servo, plant, 30, k0=20, state=loop)
    assert [o.state for o in outs2[:3]] == ["moving", "moving", "idle"]
    assert all(o.r == outs2[1].r and o.v_ref == 0.0 for o in outs2[2:])
    # the velocity step (0.3 m/s -> 0) is left to the PID: large but below the 1 mm trip
    assert max(abs(o.error) for o in outs2) < 1e-3 and outs2[-1].state == "idle"


def test_settling_timeout_reports_not_settled() -> None:
    rng = np.random.default_rng(1)

    class Noisy(ZohPlant):
        def measure(self) -> float:
            return self.y + float(rng.normal(0.0, 5e-6))

    c = cfg(settle_band=1e-6, settle_timeout=0.05, following_error_limit=0.0)
    servo = ServoController(c, T)
    servo.request_move(MoveRequest(0.002, duration=0.02), 0)
    outs = run(servo, Noisy(), 200)
    done = events(outs, "move_done")
    assert len(done) == 1 and done[0]["settled"] is False and done[0]["settle_time"] is None
    k_end = 21  # first sample with the position reference at the target
    assert done[0]["k"] == k_end + 50 - 1
    assert [o.state for o in outs[22:70]] == ["settling"] * 48


def test_adaptive_parameters_through_the_guard() -> None:
    g = GuardSettings(K_bounds=(0.01, 1.0), Tm_bounds=(1e-4, 0.1), coulomb_bounds=(0.0, 1.0))
    servo = ServoController(cfg(guard=g, adaptive=True), T)
    assert servo.offer_params(K0 * 1.2, TM0 * 1.1, 0.02, 0)
    assert servo.params_in_use == FeedforwardParams(K0 * 1.2, TM0 * 1.1, 0.02)
    assert not servo.offer_params(math.nan, TM0, None, 1)
    assert not servo.offer_params(5.0, TM0, None, 2)
    k_used = servo.params_in_use.K
    assert k_used == pytest.approx(K0 * 1.2)
    st_ = servo.status()
    assert st_["guard"]["rejections"] == 2 and st_["params_source"] == "adaptive"
    assert st_["params"]["K"] == pytest.approx(K0 * 1.2)
    servo.set_compensation(adaptive=False)
    assert servo.params_in_use == TRUE
    servo.set_compensation(adaptive=True)
    assert servo.params_in_use == servo.guard.current
    # non-adaptive: the guard follows, the feedforward keeps the nominal parameters
    servo2 = ServoController(cfg(guard=g), T)
    assert servo2.offer_params(K0 * 1.2, TM0, None, 0)
    assert servo2.params_in_use == TRUE
    # wrong feedforward model -> larger tracking error than the true one
    bad = ServoController(cfg(nominal=FeedforwardParams(K0 * 1.3, TM0 * 0.6, 0.0)), T)
    good = ServoController(cfg(), T)
    for s in (bad, good):
        s.request_move(MoveRequest(0.01, duration=0.05), 0)
    eb = max(abs(o.error) for o in run(bad, ZohPlant(), 80))
    eg = max(abs(o.error) for o in run(good, ZohPlant(), 80))
    assert eb > 10 * eg


def test_set_compensation_and_gains() -> None:
    servo = ServoController(cfg(ff_coulomb=True, nominal=FeedforwardParams(K0, TM0, 0.03)), T)
    servo.request_move(MoveRequest(0.01, duration=0.05), 0)
    servo.set_compensation(inertia=False)
    outs = run(servo, ZohPlant(), 30)
    assert all(o.u_ff_inertia == 0.0 for o in outs)
    assert any(abs(o.u_ff_viscous) > 1.0 for o in outs)
    assert any(abs(o.u_ff_coulomb) > 0.029 for o in outs)
    new = replace(servo.gains, kp=servo.gains.kp * 0.5)
    servo.set_gains(new)
    assert servo.gains == new and servo.status()["gains"]["kp"] == new.kp


def test_hot_path_returns_plain_python_types() -> None:
    servo = ServoController(cfg(), T)
    servo.request_move(MoveRequest(0.01, kind="scurve", duration=0.05), 0)
    outs = run(servo, ZohPlant(), 60)
    for o in outs:
        for name in ("u", "r", "v_ref", "a_ref", "error", "u_p", "u_i", "u_d", "u_ff_inertia"):
            assert type(getattr(o, name)) is float, name
        assert type(o.saturated) is bool


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="soft_limits"):
        ServoConfig(soft_limits=(0.01, -0.01))
    with pytest.raises(ValueError, match="u_max"):
        ServoConfig(u_max=0.0)
    with pytest.raises(ValueError, match="max_queue"):
        ServoConfig(max_queue=-1)
    with pytest.raises(ValueError, match="T"):
        ServoController(ServoConfig(), 0.0)


_ops = st.lists(
    st.one_of(
        st.tuples(st.just("move"), st.floats(-0.03, 0.03), st.sampled_from(["cubic", "scurve"])),
        st.tuples(st.just("abort")),
        st.tuples(st.just("estop")),
        st.tuples(st.just("reset")),
        st.tuples(st.just("params"), st.floats(0.0, 0.3)),
        st.tuples(st.just("run"), st.integers(1, 60)),
    ),
    max_size=25,
)


@settings(max_examples=60, deadline=None)
@given(ops=_ops, limit=st.sampled_from([0.0, 2e-4, 1e-3]))
def test_state_machine_invariants(ops: list[tuple[Any, ...]], limit: float) -> None:
    c = cfg(max_queue=3, following_error_limit=limit, adaptive=True, u_max=5.0)
    servo = ServoController(c, T)
    plant = ZohPlant()
    loop: dict[str, float] = {"pending": 0.0}
    k = 0

    def check(_k: int, o: ServoOutput) -> None:
        assert o.state in STATES
        assert abs(o.u) <= c.u_max
        assert c.soft_limits[0] - 1e-12 <= o.r <= c.soft_limits[1] + 1e-12
        if o.state in ("fault", "estop"):
            assert o.u == 0.0
        assert all(e["k"] == _k for e in o.events)

    for op in ops:
        if op[0] == "move":
            d = servo.request_move(MoveRequest(op[1], kind=op[2], duration=0.03), k)
            if servo.state in ("fault", "estop") or abs(op[1]) > 0.024:
                assert not d.accepted
        elif op[0] == "abort":
            servo.abort(k)
        elif op[0] == "estop":
            servo.estop(k)
        elif op[0] == "reset":
            servo.reset_fault(k)
        elif op[0] == "params":
            servo.offer_params(K0 * (1 + op[1]), TM0, None, k)
        else:
            run(servo, plant, op[1], k0=k, hook=check, state=loop)
            k += op[1]
        st_ = servo.status()
        # waiting moves <= max_queue; while idle the first one has not been activated yet
        assert st_["queue_length"] <= (3 if st_["move_id"] is not None else 4)
        if st_["state"] in ("fault", "estop"):
            assert st_["queue_length"] == 0 and st_["move_id"] is None


def test_move_ids_are_unique_per_servo() -> None:
    servo = ServoController(cfg(), T)
    assert servo.request_move(MoveRequest(0.001, "cubic", duration=0.05, move_id="m2"), 0).accepted
    # generated ids skip the caller's; a caller's id is refused once used
    assert servo.request_move(MoveRequest(0.0, "cubic", duration=0.05), 0).move_id == "m1"
    assert servo.request_move(MoveRequest(0.001, "cubic", duration=0.05), 0).move_id == "m3"
    again = servo.request_move(MoveRequest(0.0, "cubic", duration=0.05, move_id="m2"), 0)
    assert not again.accepted and "already used" in again.reason


def test_plan_then_commit_equals_request_move_and_replans_when_the_queue_end_moved() -> None:
    """(Targets below the 1 mm following-error limit: the axis stands still at y = 0.)
    The real-time controller plans a move outside its lock and commits it under the lock:
    the result is the move request_move would have queued; if another move was queued in
    between, the commit re-plans from the new queue end."""
    from vcmrig import build
    from vcmrig.core.servo import MoveDecision
    from vcmrig.settings import load_settings

    s = load_settings(environ={})
    a, b = build.build_servo(s), build.build_servo(s)
    for k in range(3):
        a.step(k, 0.0)
        b.step(k, 0.0)
    planned = a.plan_move(build.move_request(0.0004, "quintic", 0.05, move_id="p1"), 3)
    assert not isinstance(planned, MoveDecision)
    dec_a = a.commit_move(planned, 3)
    dec_b = b.request_move(build.move_request(0.0004, "quintic", 0.05, move_id="p1"), 3)
    assert dec_a == dec_b and dec_a.accepted
    ra = [a.step(k, 0.0).r for k in range(3, 100)]
    rb = [b.step(k, 0.0).r for k in range(3, 100)]
    assert ra == rb and max(ra) == pytest.approx(0.0004)
    # a plan made before another move was queued is re-planned from the new queue end
    c = build.build_servo(s)
    c.step(0, 0.0)
    stale = c.plan_move(build.move_request(0.0002, "cubic", 0.05, move_id="late"), 1)
    assert not isinstance(stale, MoveDecision) and stale.start == 0.0
    assert c.request_move(build.move_request(0.0006, "cubic", 0.05, move_id="first"), 1).accepted
    dec = c.commit_move(stale, 1)
    assert dec.accepted and dec.queued_position == 1
    r = [c.step(k, 0.0).r for k in range(1, 400)]
    assert max(r) == pytest.approx(0.0006) and r[-1] == pytest.approx(0.0002)
    # a refusal found when planning is the same refusal request_move gives
    bad = c.plan_move(build.move_request(1.0, "cubic", 0.05), 400)
    assert isinstance(bad, MoveDecision) and not bad.accepted and "soft limit" in bad.reason


def test_every_refusal_says_whether_the_request_or_the_state_is_at_fault() -> None:
    from typing import get_args

    from vcmrig.core.servo import RefusalKind
    from vcmrig.runtime.messages import REFUSAL_CODES

    assert set(get_args(RefusalKind)) <= set(REFUSAL_CODES)
    servo = ServoController(cfg(max_queue=1), T)
    ok = servo.request_move(MoveRequest(0.001, duration=0.05, move_id="a"), 0)
    assert ok.accepted and ok.code is None
    invalid = [
        MoveRequest(10.0, duration=0.05),  # beyond the soft limit
        MoveRequest(float("nan"), duration=0.05),
        MoveRequest(0.001, kind="no-such-profile", duration=0.05),
        MoveRequest(0.001, duration=0.05, move_id="a"),  # id already used
    ]
    for req in invalid:
        dec = servo.request_move(req, 0)
        assert not dec.accepted and dec.code == "invalid", (req, dec)
    assert servo.request_move(MoveRequest(0.0, duration=0.05), 0).accepted
    full = servo.request_move(MoveRequest(0.002, duration=0.05), 0)
    assert not full.accepted and full.code == "state" and "queue full" in full.reason
    servo.estop(1)
    stopped = servo.request_move(MoveRequest(0.0, duration=0.05), 2)
    assert not stopped.accepted and stopped.code == "state"
