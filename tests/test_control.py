"""PID, feedforward, parameter guard and gain design (core/control.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from vcmrig.core.control import (
    PID,
    Feedforward,
    FeedforwardParams,
    GuardSettings,
    ParameterGuard,
    PIDGains,
    closed_loop_poles,
    design_pid,
    loop_frequency_metrics,
    propose_pid_gains,
)
from vcmrig.core.model import zoh_theta
from vcmrig.core.servo import DEFAULT_GAINS

T = 1e-3
K0 = 10.0 / 105.0  # default plant: Ka*Kf / (b + Ka*Kf*Kbemf)
TM0 = 0.5 / 105.0


class ZohPlant:
    """Exact ZOH difference equation of K/(s(Tm s+1)) (CONTRACTS timing, at rest at y0)."""

    def __init__(self, K: float, Tm: float, T: float, y0: float = 0.0) -> None:
        self.a1, self.a2, self.b1, self.b2 = (float(c) for c in zoh_theta(K, Tm, T))
        self.y = y0
        self.y_prev = y0
        self.u_prev = 0.0

    def measure(self) -> float:
        return self.y

    def advance(self, u: float) -> None:
        y_next = -self.a1 * self.y - self.a2 * self.y_prev + self.b1 * u + self.b2 * self.u_prev
        self.y_prev, self.y, self.u_prev = self.y, y_next, u


def pid_step_response(
    gains: PIDGains, r: float, n: int, u_max: float = 1e9, y0: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop PID + plant (at rest at y0) with one-sample computational delay.

    Returns y, u and the integrator state per sample.
    """
    plant = ZohPlant(K0, TM0, T, y0)
    pid = PID(gains, T, -u_max, u_max)
    pid.reset(y0)
    pending = 0.0
    ys, us, integ = [], [], []
    for _ in range(n):
        y = plant.measure()
        u = pid.step(r, y)
        plant.advance(pending)  # u(k) = command computed from y(k-1)
        pending = u
        ys.append(y)
        us.append(u)
        integ.append(pid.integrator)
    return np.array(ys), np.array(us), np.array(integ)


# ------------------------------------------------------------------------------------------
# PIDGains / PID basics
# ------------------------------------------------------------------------------------------
def test_gains_validation() -> None:
    with pytest.raises(ValueError, match="kp"):
        PIDGains(kp=-1.0, ki=0.0, kd=0.0)
    with pytest.raises(ValueError, match="anti_windup"):
        PIDGains(kp=1.0, ki=0.0, kd=0.0, anti_windup="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        PIDGains(kp=math.nan, ki=0.0, kd=0.0)
    with pytest.raises(ValueError, match="kaw"):
        PID(PIDGains(1.0, 1.0, 0.0, anti_windup="backcalc", kaw=2000.0), T, -1.0, 1.0)
    with pytest.raises(ValueError, match="u_min < u_max"):
        PID(PIDGains(1.0, 0.0, 0.0), T, 1.0, 1.0)


def test_pid_difference_equations() -> None:
    """P, forward-Euler I and backward-Euler filtered D exactly as documented."""
    tf = 2e-3
    g = PIDGains(kp=10.0, ki=100.0, kd=0.5, d_filter_tau=tf, anti_windup="none")
    pid = PID(g, T, -100.0, 100.0)
    pid.reset(0.0)
    out = pid.update(1.0, 0.2)
    # k=0: e=0.8; integrator state before update is 0; y jumped 0 -> 0.2
    assert out.u_p == pytest.approx(8.0)
    assert out.u_i == 0.0
    yd = 0.2 / (tf + T)
    assert out.u_d == pytest.approx(-0.5 * yd)
    assert out.u == pytest.approx(out.u_p + out.u_i + out.u_d)
    out2 = pid.update(1.0, 0.2)
    assert out2.u_i == pytest.approx(100.0 * T * 0.8)
    yd2 = tf / (tf + T) * yd  # no further change in y: filter decays
    assert out2.u_d == pytest.approx(-0.5 * yd2)


def test_reference_velocity_makes_derivative_act_on_error() -> None:
    """Tracking r = y = v t exactly: the D term with v_ref cancels; without v_ref it brakes."""
    g = PIDGains(kp=0.0, ki=0.0, kd=2.0, d_filter_tau=0.0)
    with_ref = PID(g, T, -1e3, 1e3)
    meas_only = PID(g, T, -1e3, 1e3)
    v = 0.3
    for k in range(5):
        y = v * k * T
        u1 = with_ref.step(y, y, 0.0, v)
        u2 = meas_only.step(y, y, 0.0)
    assert u1 == pytest.approx(0.0, abs=1e-12)
    assert u2 == pytest.approx(-2.0 * v)


def test_reset_is_bumpless_and_set_gains_keeps_integrator() -> None:
    pid = PID(DEFAULT_GAINS, T, -10.0, 10.0)
    for _ in range(50):
        pid.step(1e-3, 0.5e-3)
    ui = pid.integrator
    assert ui != 0.0
    pid.set_gains(replace(DEFAULT_GAINS, ki=3.0 * DEFAULT_GAINS.ki, kp=0.0, kd=0.0))
    out = pid.update(1e-3, 0.5e-3)
    assert out.u_i == ui  # integrator contribution continuous across the change
    # reset at a far-away position: no derivative kick on the next sample
    pid.reset(0.02)
    out = pid.update(0.02, 0.02)
    assert out.u == 0.0 and out.u_d == 0.0


@settings(max_examples=200, deadline=None)
@given(
    kp=st.floats(0.0, 1e4),
    ki=st.floats(0.0, 1e6),
    kd=st.floats(0.0, 50.0),
    tf=st.floats(0.0, 5e-3),
    mode=st.sampled_from(["clamp", "backcalc", "none"]),
    kaw=st.floats(0.0, 1000.0),
    lim=st.tuples(st.floats(-20.0, 0.0), st.floats(0.01, 20.0)),
    seq=st.lists(
        st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-30.0, 30.0)),
        min_size=1,
        max_size=60,
    ),
)
def test_output_always_within_limits(
    kp: float,
    ki: float,
    kd: float,
    tf: float,
    mode: str,
    kaw: float,
    lim: tuple[float, float],
    seq: list[tuple[float, float, float]],
) -> None:
    g = PIDGains(kp, ki, kd, tf, mode, kaw)  # type: ignore[arg-type]
    pid = PID(g, T, lim[0], lim[1])
    for r, y, uff in seq:
        out = pid.update(r, y, uff)
        assert lim[0] <= out.u <= lim[1]
        v = out.u_p + out.u_i + out.u_d + uff
        assert out.saturated == (v > lim[1] or v < lim[0])
        if not out.saturated:
            assert out.u == pytest.approx(v)


@settings(max_examples=60, deadline=None)
@given(
    err=st.floats(1e-4, 0.05) | st.floats(-0.05, -1e-4),
    u_max=st.floats(0.5, 10.0),
    u_ff=st.floats(-0.4, 0.4),
    n=st.integers(2000, 5000),
)
def test_antiwindup_keeps_integrator_bounded(err: float, u_max: float, u_ff: float, n: int) -> None:
    """Constant error and saturated output for n samples (a blocked axis)."""
    g0 = DEFAULT_GAINS
    up = g0.kp * err
    assume(abs(up) > 2.0 * u_max)  # saturated throughout
    bound_clamp = u_max + abs(up) + abs(u_ff) + g0.ki * T * abs(err)
    bound_back = u_max + abs(up) + abs(u_ff) + g0.ki * abs(err) / g0.kaw
    finals = {}
    for mode in ("none", "clamp", "backcalc"):
        pid = PID(replace(g0, anti_windup=mode), T, -u_max, u_max)
        pid.reset(0.0)
        for _ in range(n):
            out = pid.update(err, 0.0, u_ff)
            assert out.saturated
        finals[mode] = pid.integrator
    assert abs(finals["clamp"]) <= bound_clamp
    assert abs(finals["backcalc"]) <= bound_back * (1.0 + 1e-9)
    # without anti-windup the integrator grows linearly: ki*T*err per sample
    assert finals["none"] == pytest.approx(g0.ki * T * err * n, rel=1e-9)
    assert abs(finals["none"]) > 10.0 * max(abs(finals["clamp"]), abs(finals["backcalc"]))


@settings(max_examples=25, deadline=None)
@given(step=st.floats(3e-3, 0.02), u_max=st.floats(1.0, 5.0))
def test_antiwindup_reduces_recovery_overshoot(step: float, u_max: float) -> None:
    """Saturating position step on the default plant: anti-windup overshoots less."""
    assume(DEFAULT_GAINS.kp * step > 3.0 * u_max)
    over = {}
    for mode in ("none", "clamp", "backcalc"):
        y, u, _ = pid_step_response(replace(DEFAULT_GAINS, anti_windup=mode), step, 800, u_max)
        assert np.all(np.abs(u) <= u_max)
        if mode != "none":  # recovers within 0.8 s (without anti-windup it may still ring)
            assert y[-1] == pytest.approx(step, rel=1e-2)
        over[mode] = y.max() / step - 1.0
    assert over["clamp"] < over["none"] - 0.05
    assert over["backcalc"] < over["none"] - 0.05


# ------------------------------------------------------------------------------------------
# Feedforward
# ------------------------------------------------------------------------------------------
def test_feedforward_params_from_physical() -> None:
    p = FeedforwardParams.from_physical(0.5, 5.0, 1.0, 10.0, 10.0, Fc=0.3)
    assert (p.K, p.Tm) == pytest.approx((K0, TM0))
    assert p.coulomb_volts == pytest.approx(0.03)
    for bad in ({"K": 0.0, "Tm": 1e-3}, {"K": 1.0, "Tm": -1.0}, {"K": math.inf, "Tm": 1e-3}):
        with pytest.raises(ValueError):
            FeedforwardParams(**bad)


def test_feedforward_parts_and_enables() -> None:
    p = FeedforwardParams(K=0.1, Tm=5e-3, coulomb_volts=0.05)
    ff = Feedforward(p, coulomb_velocity_eps=1e-3)
    ui, uv, uc = ff.compute(0.2, 10.0)
    assert ui == pytest.approx(5e-3 / 0.1 * 10.0)
    assert uv == pytest.approx(0.2 / 0.1)
    assert uc == pytest.approx(0.05 * math.tanh(200.0))
    assert ff.compute(0.0, 0.0) == (0.0, 0.0, 0.0)  # no Coulomb chatter at rest
    assert ff.compute(-1e-3, 0.0)[2] == pytest.approx(-0.05 * math.tanh(1.0))
    hard = Feedforward(p, coulomb_velocity_eps=0.0)
    assert hard.compute(-1e-9, 0.0)[2] == -0.05
    ff.enable_inertia = ff.enable_viscous = ff.enable_coulomb = False
    assert ff.compute(0.2, 10.0) == (0.0, 0.0, 0.0)


def test_feedforward_is_exact_inverse_on_linear_plant() -> None:
    """Continuous inverse evaluated mid-interval (lead 1.5 samples) tracks a cubic to < 1 um."""
    plant = ZohPlant(K0, TM0, T)
    ff = Feedforward(FeedforwardParams(K0, TM0), enable_coulomb=False)
    d, D = 0.01, 0.05

    def ref(t: float) -> tuple[float, float, float]:
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= D:
            return d, 0.0, 0.0
        s = t / D
        return d * (3 * s * s - 2 * s**3), d * (6 * s - 6 * s * s) / D, d * (6 - 12 * s) / D**2

    pending = 0.0
    err = []
    for k in range(80):
        y = plant.measure()
        err.append(ref((k - 1) * T)[0] - y)
        _, v, a = ref((k - 1 + 1.5) * T)
        plant.advance(pending)
        pending = sum(ff.compute(v, a))
    assert max(abs(e) for e in err) < 3e-6


# ------------------------------------------------------------------------------------------
# Guard
# ------------------------------------------------------------------------------------------
def _guard(persist: int = 0) -> ParameterGuard:
    return ParameterGuard(
        FeedforwardParams(K0, TM0, 0.03),
        GuardSettings(
            K_bounds=(0.01, 1.0),
            Tm_bounds=(1e-4, 0.1),
            coulomb_bounds=(0.0, 1.0),
            max_rel_jump=0.5,
            jump_persistence=persist,
        ),
    )


def test_guard_rejects_and_keeps_last_valid() -> None:
    g = _guard()
    assert g.offer(math.nan, TM0).accepted is False
    assert g.offer(K0, math.inf).accepted is False
    d = g.offer(2.0, TM0)
    assert not d.accepted and "K=" in d.reason and "outside" in d.reason
    d = g.offer(K0 * 1.7, TM0)
    assert not d.accepted and "jumps" in d.reason
    assert g.current == FeedforwardParams(K0, TM0, 0.03)  # still nominal
    d = g.offer(K0 * 1.3, TM0 * 0.8, None)
    assert d.accepted and d.reason == "ok"
    assert g.current == FeedforwardParams(K0 * 1.3, TM0 * 0.8, 0.03)  # None keeps Coulomb
    # jumps are relative to the last *accepted* set: 1.3*1.4 = 1.82 K0 is fine now
    assert g.offer(K0 * 1.3 * 1.4, TM0 * 0.8, 0.03).accepted
    assert g.rejections == 4
    assert g.rejections_by_reason == {"non-finite": 2, "out-of-bounds": 1, "jump": 1}
    assert g.accepted == 2
    g.reset()
    assert g.current == g.nominal


def test_guard_follows_a_persistent_jump() -> None:
    g = _guard(persist=5)
    for _ in range(4):
        assert not g.offer(K0 * 2.0, TM0).accepted
    d = g.offer(K0 * 2.0 * 1.01, TM0)
    assert d.accepted and "consistent" in d.reason
    assert (g.current.K, g.current.Tm) == pytest.approx((K0 * 2.02, TM0))
    # an inconsistent run restarts the count
    g2 = _guard(persist=3)
    g2.offer(K0 * 2.0, TM0)
    g2.offer(K0 * 4.0, TM0)  # not within 50 % of the pending 2.0: restart
    assert not g2.offer(K0 * 4.0, TM0).accepted
    assert g2.offer(K0 * 4.0, TM0).accepted


def test_guard_nominal_must_satisfy_bounds() -> None:
    with pytest.raises(ValueError, match="nominal"):
        ParameterGuard(FeedforwardParams(5.0, TM0), GuardSettings())


# ------------------------------------------------------------------------------------------
# Gain design
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("f_bw", [20.0, 30.0, 35.0])
@pytest.mark.parametrize("tf", [0.0, 2.5e-4])
def test_design_places_triple_pole_and_simulates_stable(f_bw: float, tf: float) -> None:
    d = design_pid(K0, TM0, f_bw, T, d_filter_tau=tf)
    z0 = math.exp(-2 * math.pi * f_bw * T)
    assert d.warnings == ()
    assert d.max_pole_radius == pytest.approx(z0, rel=1e-9)
    # independent check: np.roots of the full characteristic polynomial
    poles = closed_loop_poles(d.gains, K0, TM0, T)
    assert len(poles) == 5
    assert np.max(np.abs(poles)) == pytest.approx(z0, rel=1e-3)
    near = np.abs(poles - z0) < 1e-3
    assert near.sum() == 3
    # simulate the discrete closed loop with the PID class: stable, zero steady-state error,
    # and, once the faster poles have died out, e(k) = (c0 + c1 k + c2 k^2) z0^k (triple pole).
    # Regulating an initial offset to r = 0 gives the step-response error without cancellation.
    y, _, _ = pid_step_response(d.gains, 1e-3, 600)
    assert np.all(np.isfinite(y)) and y[-1] == pytest.approx(1e-3, rel=1e-6)
    r_free = np.sort(np.abs(poles))[-4]
    k1 = max(80, math.ceil(math.log(1e-8) / math.log(r_free / z0)))
    e, _, _ = pid_step_response(d.gains, 0.0, k1 + 61, y0=-1e-3)
    k = np.arange(k1, k1 + 61)
    scaled = e[k] / z0**k
    fit = np.polyval(np.polyfit(k, scaled, 2), k)
    assert np.max(np.abs(fit - scaled)) < 1e-5 * np.max(np.abs(scaled))
    # ... which a 5 % different pole would not satisfy
    wrong = e[k] / (1.05 * z0) ** k
    fit_w = np.polyval(np.polyfit(k, wrong, 2), k)
    assert np.max(np.abs(fit_w - wrong)) > 1e-3 * np.max(np.abs(wrong))


@pytest.mark.parametrize("f_bw", [20.0, 30.0, 35.0])
def test_design_step_response_speed_matches_bandwidth(f_bw: float) -> None:
    """10-90 % rise time of the (derivative-on-measurement) step ~ 0.35 / f_3dB."""
    d = design_pid(K0, TM0, f_bw, T, d_filter_tau=2.5e-4)
    bw_meas = loop_frequency_metrics(d.gains, K0, TM0, T, derivative_on_error=False)[0]
    assert 1.4 * f_bw < bw_meas < 2.0 * f_bw
    y, _, _ = pid_step_response(d.gains, 1.0, 400)
    t10 = np.argmax(y > 0.1) * T
    t90 = np.argmax(y > 0.9) * T
    rise = t90 - t10
    assert 0.5 * 0.35 / bw_meas < rise < 1.5 * 0.35 / bw_meas
    assert d.phase_margin_deg > 40.0 and d.sensitivity_peak < 1.8


def test_design_limits() -> None:
    with pytest.raises(ValueError, match=r"1/\(10T\)"):
        propose_pid_gains(K0, TM0, 150.0, T)
    with pytest.raises(ValueError, match="negative gain"):
        propose_pid_gains(K0, TM0, 5.0, T)
    d = design_pid(K0, TM0, 45.0, T)
    assert d.warnings and "too high" in d.warnings[0]
    assert d.max_pole_radius > math.exp(-2 * math.pi * 45.0 * T)


def test_default_gains_are_the_documented_design() -> None:
    g = propose_pid_gains(K0, TM0, 30.0, T, d_filter_tau=2.5e-4)
    for name in ("kp", "ki", "kd", "kaw"):
        assert getattr(DEFAULT_GAINS, name) == pytest.approx(getattr(g, name), rel=1e-4)
    assert DEFAULT_GAINS.d_filter_tau == g.d_filter_tau
    assert DEFAULT_GAINS.anti_windup == "backcalc"
    bw, pm, fc, ms = loop_frequency_metrics(DEFAULT_GAINS, K0, TM0, T)
    assert 40.0 < bw < 70.0 and pm > 45.0 and 25.0 < fc < 40.0 and ms < 1.6


def test_guard_coulomb_floor_and_tight_jump() -> None:
    """A near-zero Coulomb estimate (low excitation) is neither accepted at once nor below 25 %."""
    g = _guard(persist=3)
    assert g.coulomb_floor == pytest.approx(0.25 * 0.03)
    d = g.offer(K0, TM0, 0.0)
    assert not d.accepted and "coulomb_volts jumps" in d.reason
    assert g.current.coulomb_volts == 0.03
    g.offer(K0, TM0, 0.0)
    d = g.offer(K0, TM0, 0.0)  # persistent: followed, but only down to the floor
    assert d.accepted and g.current.coulomb_volts == pytest.approx(0.0075)
    assert g.offer(K0, TM0, 0.001).accepted  # raised to the floor: no jump from the floor
    assert g.current.coulomb_volts == pytest.approx(0.0075)
    assert GuardSettings().coulomb_bounds == (0.0, 1.0)
    with pytest.raises(ValueError, match="coulomb_floor_fraction"):
        GuardSettings(coulomb_floor_fraction=1.5)
    with pytest.raises(ValueError, match="coulomb_jump_floor"):
        GuardSettings(coulomb_jump_floor=0.0)
