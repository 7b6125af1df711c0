"""Friction characterisation maths (core/friction.py) on synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core import friction as fr
from vcmrig.core.control import FeedforwardParams
from vcmrig.core.friction import (
    OnsetDetector,
    breakaway_levels,
    breakaway_ramp,
    detect_breakaway,
    fit_friction,
    fit_friction_points,
    steady_state_point,
    velocity_sweep_plan,
)
from vcmrig.core.plant import PlantParams, VoiceCoilPlant
from vcmrig.core.profiles import make_profile
from vcmrig.core.servo import MoveRequest, ServoConfig, ServoController

T = 1e-3
KA, KF, KBEMF = 1.0, 10.0, 10.0
KAKF = KA * KF
M, B = 0.5, 5.0
C = B + KAKF * KBEMF  # 105 N s/m total damping seen by the voltage drive
TM = M / C


def ramp_record(
    u: np.ndarray,
    Fs: float,
    Fc: float,
    rng: np.random.Generator,
    noise: float = 0.3e-6,
    res: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact simulation of m dv/dt = KaKf u - c v - Fc sign(v), stiction Fs, ZOH command.

    The command ramps monotonically, so once broken away the axis never reverses.
    """
    x = v = 0.0
    stuck = True
    s = 0.0
    ys = []
    tau = M / C
    e = math.exp(-T / tau)
    for uj in u.tolist():
        ys.append(round((x + rng.normal(0.0, noise)) / res) * res)
        F = KAKF * uj
        if stuck:
            if abs(F) < Fs:
                continue
            stuck = False
            s = 1.0 if F > 0 else -1.0
        vinf = (F - s * Fc) / C
        x += vinf * T + (v - vinf) * tau * (1.0 - e)
        v = vinf + (v - vinf) * e
    t = np.arange(u.size) * T
    return t, u, np.array(ys)


def test_breakaway_ramp_shape() -> None:
    u = breakaway_ramp(0.5, 0.1, T, direction=-1, pre_samples=20)
    assert np.all(u[:20] == 0.0)
    assert u[20] == pytest.approx(-0.5 * T)
    assert np.all(np.diff(u[20:]) <= 0.0) and u[-1] == pytest.approx(-0.1)
    assert u.size == 20 + 200
    with pytest.raises(ValueError, match="direction"):
        breakaway_ramp(0.5, 0.1, T, direction=0)
    with pytest.raises(ValueError, match="u_rate"):
        breakaway_ramp(0.0, 0.1, T)


def test_onset_detector_ignores_spikes_and_needs_persistence() -> None:
    det = OnsetDetector(threshold=3e-6, n_ref=5, persist=3)
    seq = [1e-6, 0.0, 1e-6, 0.0, 0.0]  # rest at ~0 (median)
    seq += [0.0, 10e-6, 0.0, 5e-6, 4e-6, 0.0]  # single spike and a 2-sample excursion
    seq += [4e-6, 5e-6, 6e-6, 7e-6]  # persistent motion, first sample at index 11
    fired = [det.update(y) for y in seq]
    assert det.y0 == 0.0
    assert fired.index(True) == 13 and det.onset_index == 11 and det.direction == 1
    assert det.update(0.0)  # latched


@pytest.mark.parametrize(("Fs", "Fc"), [(0.36, 0.30), (0.30, 0.30), (2.0, 1.5)])
@pytest.mark.parametrize("direction", [1, -1])
def test_breakaway_recovered_within_2_percent(Fs: float, Fc: float, direction: int) -> None:
    rng = np.random.default_rng(7)
    u_true = Fs / KAKF
    # Reach breakaway after 0.1 s (stiction: the axis jumps) or 0.5 s (no stiction: it creeps
    # away, and the onset is observable only to a few ms)
    rate = (10.0 if Fs > Fc else 2.0) * u_true
    u = breakaway_ramp(rate, 3.0 * u_true, T, direction=direction, pre_samples=50)
    t, u, y = ramp_record(u, Fs, Fc, rng)
    res = detect_breakaway(t, u, y, threshold=3e-6, Tm=TM, K=KAKF / C)
    assert res.direction == direction and res.refined
    assert abs(res.u_onset) == pytest.approx(u_true, rel=0.02)
    assert abs(res.u_detect) > abs(res.u_onset)
    # without K the fit is looser but still fine
    free = detect_breakaway(t, u, y, threshold=3e-6, Tm=TM)
    assert abs(free.u_onset) == pytest.approx(u_true, rel=0.03)
    crude = detect_breakaway(t, u, y, threshold=3e-6)
    assert not crude.refined
    if Fs == Fc:  # slow creep: the uncorrected value is biased high
        assert abs(crude.u_onset) - u_true > 0.03 * u_true
        assert abs(abs(crude.u_onset) - u_true) > abs(abs(res.u_onset) - u_true)
    assert res.fit_rms < 1e-6
    if Fs > Fc:
        assert res.stiction_step == pytest.approx((Fs - Fc) / C, rel=0.2)


def test_breakaway_no_motion_raises() -> None:
    rng = np.random.default_rng(0)
    u = breakaway_ramp(0.1, 0.02, T)
    t, u, y = ramp_record(u, 0.36, 0.3, rng)  # never reaches 0.036 V
    with pytest.raises(ValueError, match="no motion"):
        detect_breakaway(t, u, y, threshold=3e-6)


def test_breakaway_on_the_plant_emulator_both_directions() -> None:
    """The runtime recipe: ramp open loop, stop 60 samples after the online detector fires."""
    params = PlantParams(encoder_resolution=1e-6, noise_kind="white", noise_sigma=0.3e-6)
    onsets = []
    for direction in (1, -1):
        plant = VoiceCoilPlant(params, np.random.default_rng(3))
        cmd = breakaway_ramp(0.5, 0.2, T, direction=direction)
        det = OnsetDetector(3e-6)
        ts, us, ys = [], [], []
        after = 0
        for j, uj in enumerate(cmd.tolist()):
            y = plant.measure()
            ts.append(j * T)
            ys.append(y)
            us.append(uj)
            plant.advance(uj)
            if det.update(y):
                after += 1
                if after > 60:
                    break
        assert det.detected
        onsets.append(detect_breakaway(ts, us, ys, threshold=3e-6, Tm=TM, K=KAKF / C))
    lv = breakaway_levels(onsets[0], onsets[1], KA, KF)
    assert lv.force_pos == pytest.approx(params.breakaway_pos, rel=0.02)
    assert lv.force_neg == pytest.approx(params.breakaway_neg, rel=0.02)
    assert lv.volts_pos == pytest.approx(lv.force_pos / KAKF)
    with pytest.raises(ValueError, match="positive and a negative"):
        breakaway_levels(onsets[1], onsets[0], KA, KF)


def test_viscous_fit_recovers_coulomb_and_b_within_2_percent() -> None:
    rng = np.random.default_rng(11)
    fc_pos, fc_neg = 0.30, 0.25
    speeds = np.array([0.01, 0.02, 0.05, 0.1, 0.15, 0.2])
    v = np.concatenate([speeds, -speeds])
    F = np.where(v > 0, fc_pos, -fc_neg) + C * v
    u = F / KAKF + rng.normal(0.0, 0.2e-3, v.size)  # 0.2 mV noise on each mean command
    fit = fit_friction(v, u, KA, KF, KBEMF)
    assert fit.coulomb_pos == pytest.approx(fc_pos, rel=0.02)
    assert fit.coulomb_neg == pytest.approx(fc_neg, rel=0.02)
    assert fit.c_total == pytest.approx(C, rel=1e-3)
    assert fit.b == pytest.approx(B, rel=0.02)
    assert fit.coulomb_volts_pos == pytest.approx(fit.coulomb_pos / KAKF)
    assert fit.slope_pos == pytest.approx(C, rel=2e-3) and fit.slope_neg == pytest.approx(C, 2e-3)
    assert fit.intercept_pos == pytest.approx(fc_pos, rel=0.05)
    assert fit.r2 > 0.9999 and fit.n_points == 12
    assert fit.residual_rms < 5e-3 and 0 < fit.c_total_se < 0.05
    # b is ~20x more sensitive than c: a 1 % error in Kbemf moves b by 20 %
    off = fit_friction(v, u, KA, KF, KBEMF * 1.01)
    assert off.b == pytest.approx(B - KAKF * KBEMF * 0.01, rel=0.05)
    # plot data
    assert fit.plot.velocity.shape == (12,) and np.allclose(fit.plot.force, KAKF * u)
    assert fit.plot.line_pos_f[0] == pytest.approx(fit.coulomb_pos)
    assert fit.plot.line_neg_f[-1] == pytest.approx(-fit.coulomb_neg)


def test_viscous_fit_input_checks() -> None:
    with pytest.raises(ValueError, match="per direction"):
        fit_friction([0.1, 0.2, -0.1], [1.0, 2.0, -1.0], KA, KF, KBEMF)
    with pytest.raises(ValueError, match="velocity 0"):
        fit_friction([0.0, 0.1, 0.2, -0.1, -0.2], [0.0, 1.0, 2.0, -1.0, -2.0], KA, KF, KBEMF)
    with pytest.raises(ValueError, match="length"):
        fit_friction([0.1, 0.2], [1.0], KA, KF, KBEMF)


def test_steady_state_point_from_a_noisy_record() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(0, 0.3, T)
    y = 0.001 + 0.05 * t + rng.normal(0, 1e-6, t.size)
    u = 0.5 + rng.normal(0, 0.01, t.size)
    p = steady_state_point(t, y, u, 0.1, 0.25)
    assert p.velocity == pytest.approx(0.05, rel=1e-3)
    assert p.u_mean == pytest.approx(0.5, abs=3e-3) and p.n == 151
    assert p.u_std == pytest.approx(0.01, rel=0.2)
    with pytest.raises(ValueError, match="samples in window"):
        steady_state_point(t, y, u, 0.1, 0.1005)


def test_sweep_plan_fits_travel_and_matches_trapezoid_profile() -> None:
    plan = velocity_sweep_plan([0.2, -0.05, 0.05, 5.0], (-0.024, 0.024), accel=20.0)
    assert [s.velocity for s in plan.segments] == [0.05, -0.05, 0.2, -0.2]
    assert plan.skipped and plan.skipped[0][0] == 5.0 and "travel" in plan.skipped[0][1]
    pos = -0.023
    for seg in plan.segments:
        assert seg.start == pytest.approx(pos)
        pos = seg.end
        assert min(seg.start, seg.end) > -0.024 and max(seg.start, seg.end) < 0.024
        assert seg.window_end - seg.window_start >= 0.02
        prof = make_profile("trapezoid", seg.start, seg.end, v_max=abs(seg.velocity), a_max=20.0)
        assert prof.duration == pytest.approx(seg.duration, rel=1e-9)
        for t in np.linspace(0.0, seg.duration, 37):
            assert seg.sample(float(t)) == pytest.approx(prof.sample(float(t)), abs=1e-12)
        for t in np.linspace(seg.window_start, seg.window_end, 5):
            assert seg.sample(float(t))[1] == seg.velocity
    assert plan.total_duration == pytest.approx(
        sum(s.duration for s in plan.segments) + 3 * plan.pause
    )
    with pytest.raises(ValueError, match="travel"):
        velocity_sweep_plan([0.1], (0.01, -0.01), accel=10.0)


def test_closed_loop_sweep_on_the_emulator_recovers_friction() -> None:
    """End to end: plan -> servo trapezoid moves on the emulator -> windows -> fit."""
    params = PlantParams(coulomb_pos=0.3, coulomb_neg=0.25, breakaway_pos=0.36, breakaway_neg=0.3)
    plant = VoiceCoilPlant(params, np.random.default_rng(2))
    servo = ServoController(
        ServoConfig(nominal=FeedforwardParams.from_physical(M, B, KA, KF, KBEMF, Fc=0.3)), T
    )
    plan = velocity_sweep_plan([0.02, 0.05, 0.1, 0.2], (-0.024, 0.024), accel=20.0)
    ys: list[float] = []
    us: list[float] = []
    pending = 0.0
    k = 0

    def loop(n: int) -> None:
        nonlocal pending, k
        for _ in range(n):
            y = plant.measure()
            out = servo.step(k, y)
            us.append(pending)  # u(k): applied over [t_k, t_k+1)
            ys.append(y)
            plant.advance(pending)
            pending = out.u
            k += 1

    assert servo.request_move(MoveRequest(plan.segments[0].start, duration=0.1), 0).accepted
    loop(300)
    points = []
    for seg in plan.segments:
        req = MoveRequest(seg.end, kind="trapezoid", v_max=abs(seg.velocity), a_max=seg.accel)
        assert servo.request_move(req, k).accepted
        # activation at the next step k0 = k; the position reference starts one sample later
        t0 = (k + 1) * T
        loop(math.ceil(seg.duration / T) + 150)
        t = np.arange(len(ys)) * T
        points.append(steady_state_point(t, ys, us, t0 + seg.window_start, t0 + seg.window_end))
    assert servo.status()["counters"]["faults"] == 0
    for p, seg in zip(points, plan.segments, strict=True):
        assert p.velocity == pytest.approx(seg.velocity, rel=1e-3)
    fit = fit_friction_points(points, KA, KF, KBEMF)
    assert fit.coulomb_pos == pytest.approx(0.30, rel=0.02)
    assert fit.coulomb_neg == pytest.approx(0.25, rel=0.02)
    assert fit.b == pytest.approx(B, rel=0.02)


# ----------------------------------------------------------------------------- applied commands
@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(min_value=1, max_value=60),
    seed=st.integers(min_value=0, max_value=2**31 - 1),
)
def test_applied_commands_are_what_a_holding_rig_applies(n: int, seed: int) -> None:
    """A rig that applies, at each tick, the newest command it has received: the applied
    sequence rebuilt from the reported ages is exactly that one (held commands in, catch-up
    answers the plant never got out)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=n)
    arrival = np.arange(n) + 1 + rng.integers(0, 4, size=n) * (rng.random(n) < 0.3)
    arrival[0] = 1  # the capture starts on a served loop (before it, no age is known)
    applied, ages, last = [], [], 0  # command j (from y(j)) arrives before tick arrival[j]
    for i in range(n):
        got = [j for j in range(n) if arrival[j] <= i]
        last = max(got) if got else 0
        ages.append(max(0, i - 1 - last) if got else 0)
        applied.append(u[last])
    out = fr.applied_commands(u, ages)
    np.testing.assert_array_equal(out[1:], np.asarray(applied)[1:])
    if not np.any(ages):
        np.testing.assert_array_equal(out[1:], u[:-1])


def test_applied_commands_refuse_bad_input() -> None:
    with pytest.raises(ValueError, match="equal length"):
        fr.applied_commands([0.0, 1.0], [0])
    with pytest.raises(ValueError, match=">= 0"):
        fr.applied_commands([0.0, 1.0], [0, -1])
    assert fr.applied_commands([], []).size == 0
