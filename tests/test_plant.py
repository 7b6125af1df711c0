"""Tests for vcmrig.core.plant: the voice-coil emulator."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.model import zoh_theta
from vcmrig.core.plant import (
    Disturbance,
    FrictionRamp,
    MassStep,
    PlantParams,
    PlantTruth,
    ScheduleEvent,
    VoiceCoilPlant,
)

INF = math.inf


def ideal_params(**kw: Any) -> PlantParams:
    """Linear plant: no friction, no noise, no quantisation, no end stops."""
    base: dict[str, Any] = dict(
        coulomb_pos=0.0,
        coulomb_neg=0.0,
        breakaway_pos=0.0,
        breakaway_neg=0.0,
        encoder_resolution=0.0,
        noise_kind="none",
        x_min=-INF,
        x_max=INF,
    )
    base.update(kw)
    return PlantParams(**base)


def clean_params(**kw: Any) -> PlantParams:
    """Default friction, but exact measurements and no end stops."""
    base: dict[str, Any] = dict(encoder_resolution=0.0, x_min=-INF, x_max=INF)
    base.update(kw)
    return PlantParams(**base)


def run(plant: VoiceCoilPlant, u: Any) -> np.ndarray:
    """Return y(0..N) for commands u(0..N-1)."""
    ys = []
    for uk in u:
        ys.append(plant.measure())
        plant.advance(float(uk))
    ys.append(plant.measure())
    return np.array(ys)


def zoh_response(theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """y(k) = -a1 y(k-1) - a2 y(k-2) + b1 u(k-1) + b2 u(k-2), zero initial conditions."""
    a1, a2, b1, b2 = theta
    n = len(u)
    y = np.zeros(n + 1)
    for k in range(1, n + 1):
        y[k] = -a1 * y[k - 1] + b1 * u[k - 1]
        if k >= 2:
            y[k] += -a2 * y[k - 2] + b2 * u[k - 2]
    return y


def zoh_response_mp(p: PlantParams, u: np.ndarray) -> np.ndarray:
    """ZOH difference equation evaluated in 40-digit arithmetic from the physical parameters.

    The float recursion itself accumulates rounding (~1e-12 relative for slow poles), so the
    plant's exactness is judged against this high-precision reference.
    """
    with mpmath.workdps(40):
        c = mpmath.mpf(p.b) + mpmath.mpf(p.Ka) * mpmath.mpf(p.Kf) * mpmath.mpf(p.Kbemf)
        K = mpmath.mpf(p.Ka) * mpmath.mpf(p.Kf) / c
        Tm = mpmath.mpf(p.m) / c
        x = mpmath.mpf(p.T) / Tm
        e = mpmath.exp(-x)
        a1, a2, b1, b2 = -(1 + e), e, K * Tm * (x - 1 + e), K * Tm * (1 - e - x * e)
        um = [mpmath.mpf(float(v)) for v in u]
        y = [mpmath.mpf(0)] * (len(u) + 1)
        for k in range(1, len(u) + 1):
            y[k] = -a1 * y[k - 1] + b1 * um[k - 1]
            if k >= 2:
                y[k] += -a2 * y[k - 2] + b2 * um[k - 2]
        return np.array([float(v) for v in y])


def fine_reference(p: PlantParams, u: list[float], n_fine: int = 4000) -> np.ndarray:
    """Independent brute-force integration (tiny explicit steps) with stiction, for comparison."""
    c = p.b + p.Ka * p.Kf * p.Kbemf
    dt = p.T / n_fine
    x, v = p.x0, 0.0
    xs = [x]
    for uk in u:
        us = max(-p.u_max, min(p.u_max, uk))
        F = p.Ka * p.Kf * us
        for _ in range(n_fine):
            if v == 0.0:
                if -p.breakaway_neg < F < p.breakaway_pos:
                    continue
                fr = p.coulomb_pos if F > 0 else -p.coulomb_neg
            else:
                fr = p.coulomb_pos if v > 0 else -p.coulomb_neg
            vn = v + (F - c * v - fr) / p.m * dt
            if v != 0.0 and vn * v < 0.0:
                vn = 0.0
            x += 0.5 * (v + vn) * dt
            v = vn
        xs.append(x)
    return np.array(xs)


# ------------------------------------------------------------------------------------ linear part


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"m": 2.0, "b": 0.0, "Kbemf": 1.0},
        {"m": 0.05, "b": 50.0, "Kbemf": 0.0, "T": 2e-4},
        {"substeps": 1},
    ],
)
def test_frictionless_plant_matches_zoh_difference_equation(kw: dict[str, Any]) -> None:
    p = ideal_params(**kw)
    rng = np.random.default_rng(1)
    u = rng.uniform(-3.0, 3.0, 3000)  # frequent velocity reversals
    y = run(VoiceCoilPlant(p, np.random.default_rng(0)), u)
    y_ref = zoh_response_mp(p, u)
    scale = np.max(np.abs(y_ref))
    assert scale > 0
    assert np.max(np.abs(y - y_ref)) <= 1e-12 * scale
    # and the float recursion with model.zoh_theta agrees to its own rounding level
    y_float = zoh_response(zoh_theta(p.K, p.Tm, p.T), u)
    assert np.max(np.abs(y - y_float)) <= 1e-10 * scale


def test_zoh_match_with_initial_offset() -> None:
    p = ideal_params(x0=0.003)
    u = np.sin(np.arange(1000) * 0.05)
    y = run(VoiceCoilPlant(p, np.random.default_rng(0)), u)
    y_ref = zoh_response(zoh_theta(p.K, p.Tm, p.T), u) + 0.003
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-12 * np.max(np.abs(y_ref)))


def test_zoh_check_is_sensitive() -> None:
    """A 1 % error in Tm is far outside the tolerance used above."""
    p = ideal_params()
    u = np.random.default_rng(1).uniform(-3.0, 3.0, 500)
    y = run(VoiceCoilPlant(p, np.random.default_rng(0)), u)
    y_bad = zoh_response(zoh_theta(p.K, p.Tm * 1.01, p.T), u)
    assert np.max(np.abs(y - y_bad)) > 1e-6 * np.max(np.abs(y))


# --------------------------------------------------------------------------------------- friction


def test_friction_integration_matches_fine_reference() -> None:
    p = clean_params(coulomb_pos=0.3, coulomb_neg=0.5, breakaway_pos=0.36, breakaway_neg=0.6)
    # break away (+), reverse inside a period (-), weak command: decelerate and stick; a force
    # between Coulomb and breakaway (stays stuck); then above breakaway (moves again)
    u = [1.0] * 8 + [-1.0] * 8 + [0.02] * 40 + [-0.055] * 10 + [-0.065] * 10
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    y = run(plant, u)
    y_ref = fine_reference(p, u)
    scale = np.max(np.abs(y_ref))
    assert scale > 1e-4
    # the reference is first order in its step (error ~1.3e-5 at 4000 steps/sample, 10x less
    # at 40000); the exact plant agrees with its limit
    assert np.max(np.abs(y - y_ref)) <= 5e-5 * scale
    assert np.all(y[50:67] == y[50])  # at rest from the +0.02 V phase through the -0.055 V phase
    assert y[-1] < y[66]


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_stiction_below_breakaway_never_moves(direction: float) -> None:
    p = clean_params(x0=0.001)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    # 0.33 N: above the Coulomb level (0.3 N) but below breakaway (0.36 N)
    u = direction * 0.33 / (p.Ka * p.Kf)
    for _ in range(2000):
        plant.advance(u)
        assert plant.velocity == 0.0
        assert plant.position == 0.001


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_above_breakaway_moves_in_the_force_direction(direction: float) -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    u = direction * 0.37 / (p.Ka * p.Kf)
    for _ in range(200):
        plant.advance(u)
    assert direction * plant.velocity > 0.0
    assert direction * plant.position > 0.0
    # kinetic friction is lower than breakaway: v_ss = (0.37 - 0.3) / c
    assert plant.velocity == pytest.approx(direction * 0.07 / p.c, rel=1e-6)


def test_asymmetric_levels_are_honoured() -> None:
    p = clean_params(coulomb_pos=0.2, breakaway_pos=0.25, coulomb_neg=0.5, breakaway_neg=0.6)
    F = 0.4  # breaks away in + (0.25), sticks in - (0.6)
    pos = VoiceCoilPlant(p, np.random.default_rng(0))
    neg = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(300):
        pos.advance(F / (p.Ka * p.Kf))
        neg.advance(-F / (p.Ka * p.Kf))
    assert pos.velocity == pytest.approx((F - 0.2) / p.c, rel=1e-9)
    assert neg.velocity == 0.0
    assert neg.position == 0.0


@pytest.mark.parametrize(
    ("u", "fc_pos", "fc_neg"),
    [(0.2, 0.3, 0.3), (-0.2, 0.3, 0.3), (0.3, 0.3, 0.7), (-0.3, 0.3, 0.7), (2.0, 0.0, 0.0)],
)
def test_coulomb_steady_state_velocity(u: float, fc_pos: float, fc_neg: float) -> None:
    p = clean_params(
        coulomb_pos=fc_pos, coulomb_neg=fc_neg, breakaway_pos=fc_pos, breakaway_neg=fc_neg
    )
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(200):  # 42 Tm
        plant.advance(u)
    fc = fc_pos if u > 0 else -fc_neg
    v_ss = (p.Ka * p.Kf * u - fc) / p.c
    assert plant.velocity == pytest.approx(v_ss, rel=1e-9)
    x0 = plant.position
    plant.advance(u)
    assert plant.position - x0 == pytest.approx(v_ss * p.T, rel=1e-9)


def test_moving_mass_keeps_moving_between_coulomb_and_breakaway() -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(20):
        plant.advance(1.0)
    for _ in range(300):
        plant.advance(0.033)  # 0.33 N: would not break away from rest, but sustains motion
    assert plant.velocity == pytest.approx(0.03 / p.c, rel=1e-9)


def test_weak_reverse_force_stops_without_reversing_or_chattering() -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(20):
        plant.advance(1.0)
    vs, xs = [], []
    for _ in range(200):
        plant.advance(-0.03)  # -0.3 N: below the 0.36 N breakaway
        vs.append(plant.velocity)
        xs.append(plant.position)
    v = np.array(vs)
    assert np.all(v >= 0.0)
    assert v[-1] == 0.0
    stop = int(np.argmax(v == 0.0))
    assert stop > 0
    assert np.all(v[stop:] == 0.0)
    assert np.all(np.array(xs[stop:]) == xs[stop])


def test_strong_reverse_force_reverses() -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(20):
        plant.advance(1.0)
    for _ in range(300):
        plant.advance(-0.05)  # -0.5 N > breakaway
    assert plant.velocity == pytest.approx((-0.5 + 0.3) / p.c, rel=1e-9)


def test_dithering_below_breakaway_stays_stuck() -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(10):
        plant.advance(1.0)
    for _ in range(100):
        plant.advance(0.0)
    x_rest = plant.position
    assert plant.velocity == 0.0
    for k in range(1000):
        plant.advance(0.035 if k % 2 else -0.035)
        assert plant.velocity == 0.0
        assert plant.position == x_rest


# ------------------------------------------------------------------------------------ saturation


def test_saturation_applies_limit_and_sets_flag() -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    assert plant.applied_command == 0.0
    assert plant.saturated is False
    plant.advance(25.0)
    assert plant.applied_command == p.u_max
    assert plant.saturated is True
    plant.advance(-1e9)
    assert plant.applied_command == -p.u_max
    assert plant.saturated is True
    plant.advance(5.0)
    assert plant.applied_command == 5.0
    assert plant.saturated is False
    plant.advance(p.u_max)
    assert plant.saturated is False


def test_saturated_command_gives_same_motion_as_limit() -> None:
    a = VoiceCoilPlant(clean_params(), np.random.default_rng(0))
    b = VoiceCoilPlant(clean_params(), np.random.default_rng(0))
    for _ in range(30):
        a.advance(100.0)
        b.advance(10.0)
    assert a.position == b.position


@settings(max_examples=200, deadline=None)
@given(u=st.floats(allow_nan=False, allow_infinity=False))
def test_saturation_invariant(u: float) -> None:
    p = clean_params(u_max=7.5)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    plant.advance(u)
    assert abs(plant.applied_command) <= p.u_max
    assert plant.applied_command == min(p.u_max, max(-p.u_max, u))
    assert plant.saturated == (abs(u) > p.u_max)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_raises_and_leaves_state(bad: float) -> None:
    plant = VoiceCoilPlant(clean_params(), np.random.default_rng(0))
    plant.advance(1.0)
    x, v, k = plant.position, plant.velocity, plant.k
    with pytest.raises(ValueError, match="finite"):
        plant.advance(bad)
    assert (plant.position, plant.velocity, plant.k) == (x, v, k)


# -------------------------------------------------------------------------------- measurement


def test_quantisation_to_encoder_resolution() -> None:
    res = 1e-6
    p = PlantParams(encoder_resolution=res)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    u = 2.0 * np.sin(np.arange(3000) * 2 * np.pi / 500)
    for uk in u:
        y = plant.measure()
        n = y / res
        assert abs(n - round(n)) <= 1e-6
        assert abs(y - plant.position) <= res / 2 * (1 + 1e-9)
        plant.advance(float(uk))
    assert len({plant.measure()}) == 1


def test_zero_resolution_means_no_quantisation() -> None:
    plant = VoiceCoilPlant(clean_params(x0=1.234567891e-3), np.random.default_rng(0))
    assert plant.measure() == 1.234567891e-3


def test_white_noise_statistics() -> None:
    sigma = 2e-6
    p = clean_params(noise_kind="white", noise_sigma=sigma, x0=0.001)
    plant = VoiceCoilPlant(p, np.random.default_rng(42))
    n = np.empty(40000)
    for k in range(n.size):
        n[k] = plant.measure() - 0.001
        plant.advance(0.0)  # stuck: true position constant
    assert np.std(n) == pytest.approx(sigma, rel=0.03)
    assert abs(np.mean(n)) < 4 * sigma / math.sqrt(n.size)
    r1 = np.corrcoef(n[:-1], n[1:])[0, 1]
    assert abs(r1) < 0.03


def test_ar1_noise_stationary_std_and_autocorrelation() -> None:
    sigma, pole = 1e-6, 0.9
    p = clean_params(noise_kind="ar1", noise_sigma=sigma, ar1_pole=pole)
    plant = VoiceCoilPlant(p, np.random.default_rng(7))
    n = np.empty(100000)
    for k in range(n.size):
        n[k] = plant.measure()
        plant.advance(0.0)
    assert np.std(n) == pytest.approx(sigma, rel=0.05)
    r1 = np.corrcoef(n[:-1], n[1:])[0, 1]
    assert r1 == pytest.approx(pole, abs=0.02)
    # the very first sample is drawn from the stationary distribution (no start-up transient)
    firsts = []
    for seed in range(400):
        q = VoiceCoilPlant(p, np.random.default_rng(seed))
        firsts.append(q.measure())
    assert np.std(firsts) == pytest.approx(sigma, rel=0.15)


def test_ar1_noise_consistent_when_samples_are_skipped() -> None:
    sigma, pole, gap = 1e-6, 0.9, 5
    p = clean_params(noise_kind="ar1", noise_sigma=sigma, ar1_pole=pole)
    plant = VoiceCoilPlant(p, np.random.default_rng(3))
    n = []
    for k in range(150000):
        if k % gap == 0:
            n.append(plant.measure())
        plant.advance(0.0)
    arr = np.array(n)
    assert np.std(arr) == pytest.approx(sigma, rel=0.05)
    assert np.corrcoef(arr[:-1], arr[1:])[0, 1] == pytest.approx(pole**gap, abs=0.03)


def test_measure_is_idempotent_and_draws_no_extra_noise() -> None:
    p = clean_params(noise_kind="white", noise_sigma=1e-6)
    a = VoiceCoilPlant(p, np.random.default_rng(5))
    b = VoiceCoilPlant(p, np.random.default_rng(5))
    ya, yb = [], []
    for k in range(2000):
        y1 = a.measure()
        assert a.measure() == y1
        ya.append(y1)
        yb.append(b.measure())
        a.advance(math.sin(k * 0.01))
        b.advance(math.sin(k * 0.01))
    assert ya == yb


def test_reproducible_from_seed() -> None:
    p = PlantParams(noise_kind="white", noise_sigma=1e-6)
    u = 1.5 * np.sin(np.arange(3000) * 0.01)
    y1 = run(VoiceCoilPlant(p, np.random.default_rng(123)), u)
    y2 = run(VoiceCoilPlant(p, np.random.default_rng(123)), u)
    y3 = run(VoiceCoilPlant(p, np.random.default_rng(124)), u)
    assert np.array_equal(y1, y2)
    assert not np.array_equal(y1, y3)


# ---------------------------------------------------------------------------------- schedules


def test_mass_step_changes_Tm_at_scheduled_sample() -> None:
    p = ideal_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0), [MassStep(t=0.05, m=1.0)])
    u = np.random.default_rng(2).uniform(-2.0, 2.0, 150)
    ys = [plant.measure()]
    for k, uk in enumerate(u):
        assert plant.truth().m == (0.5 if k < 50 else 1.0)
        assert plant.truth().Tm == pytest.approx((0.5 if k < 50 else 1.0) / p.c, rel=1e-14)
        plant.advance(float(uk))
        ys.append(plant.measure())
    y = np.array(ys)

    def residual(theta: np.ndarray, k: int) -> float:
        a1, a2, b1, b2 = theta
        return float(y[k] + a1 * y[k - 1] + a2 * y[k - 2] - b1 * u[k - 1] - b2 * u[k - 2])

    th_old = zoh_theta(p.K, p.Tm, p.T)
    th_new = zoh_theta(p.K, 1.0 / p.c, p.T)
    scale = np.max(np.abs(y))
    assert max(abs(residual(th_old, k)) for k in range(2, 51)) <= 1e-12 * scale
    assert max(abs(residual(th_new, k)) for k in range(52, 151)) <= 1e-12 * scale
    assert max(abs(residual(th_old, k)) for k in range(52, 151)) > 1e-7 * scale


def test_friction_ramp_is_linear_and_keeps_breakaway_ratio() -> None:
    p = clean_params()
    ramp = FrictionRamp(t_start=0.1, t_end=0.2, b_end=15.0, coulomb_end=0.6)
    plant = VoiceCoilPlant(p, np.random.default_rng(0), [ramp])
    seen: dict[int, PlantTruth] = {}
    for k in range(301):
        seen[k] = plant.truth()
        plant.advance(0.0)
    assert seen[99].b == 5.0
    assert seen[100].b == pytest.approx(5.0)
    assert seen[150].b == pytest.approx(10.0)
    assert seen[200].b == pytest.approx(15.0)
    assert seen[300].b == pytest.approx(15.0)
    assert seen[150].coulomb_pos == pytest.approx(0.45)
    assert seen[150].coulomb_neg == pytest.approx(0.45)
    assert seen[150].breakaway_pos == pytest.approx(0.54)
    assert seen[250].Tm == pytest.approx(0.5 / (15.0 + 100.0))
    bs = [seen[k].b for k in range(100, 201)]
    assert np.allclose(np.diff(bs), 0.1)


def test_disturbance_window_and_breakaway() -> None:
    p = clean_params()
    plant = VoiceCoilPlant(p, np.random.default_rng(0), [Disturbance(0.01, 0.02, 1.0)])
    forces, xs = [], []
    for _ in range(100):
        forces.append(plant.truth().disturbance)
        xs.append(plant.position)
        plant.advance(0.0)
    assert forces[:10] == [0.0] * 10
    assert forces[10:20] == [1.0] * 10
    assert forces[20:] == [0.0] * 80
    assert xs[10] == 0.0
    assert xs[20] > 0.0  # 1 N exceeds the breakaway level
    assert plant.velocity == 0.0  # friction stops it again afterwards


def test_overlapping_disturbances_add_and_user_force() -> None:
    events = [Disturbance(0.0, 0.01, 0.5), Disturbance(0.005, INF, -0.2)]
    plant = VoiceCoilPlant(clean_params(), np.random.default_rng(0), events)
    plant.set_disturbance(0.1)
    f = []
    for _ in range(20):
        f.append(plant.truth().disturbance)
        plant.advance(0.0)
    assert f[0] == pytest.approx(0.6)
    assert f[5] == pytest.approx(0.4)
    assert f[15] == pytest.approx(-0.1)


# ---------------------------------------------------------------------------------- end stops


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_end_stop_clamps_and_releases(direction: float) -> None:
    p = PlantParams()
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    limit = p.x_max if direction > 0 else p.x_min
    for _ in range(300):
        plant.advance(5.0 * direction)
        assert p.x_min <= plant.position <= p.x_max
        assert abs(plant.measure()) <= p.x_max + p.encoder_resolution / 2
    assert plant.position == limit
    assert plant.velocity == 0.0
    assert plant.at_end_stop
    assert plant.truth().at_end_stop
    assert plant.truth().end_stop_hits == 1
    for _ in range(50):
        plant.advance(-0.03 * direction)  # pulling away below breakaway: stays at the stop
    assert plant.at_end_stop
    plant.advance(-5.0 * direction)
    assert not plant.at_end_stop
    assert direction * plant.velocity < 0.0
    assert plant.truth().end_stop_hits == 1


def test_end_stop_impact_localised_within_period() -> None:
    """Approaching the stop at constant speed, the contact is found within T/substeps."""
    p = clean_params(coulomb_pos=0, coulomb_neg=0, breakaway_pos=0, breakaway_neg=0, x_max=0.001)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(500):
        plant.advance(1.0)
    assert plant.position == 0.001
    assert plant.at_end_stop


# ------------------------------------------------------------------------------ setters / params


def test_runtime_setters() -> None:
    plant = VoiceCoilPlant(clean_params(), np.random.default_rng(0))
    plant.set_mass(1.05)
    assert plant.truth().Tm == pytest.approx(1.05 / 105.0)
    assert plant.mass == 1.05
    plant.set_viscous(10.0)
    assert plant.truth().b == 10.0
    assert plant.viscous == 10.0
    assert math.isclose(plant.truth().K, 10.0 / 110.0, rel_tol=1e-12)
    plant.set_coulomb(0.6)
    t = plant.truth()
    assert (t.coulomb_pos, t.coulomb_neg) == (0.6, 0.6)
    assert t.breakaway_pos == pytest.approx(0.72)  # ratio 1.2 kept
    assert t.Fc == t.coulomb == 0.6
    plant.set_coulomb(0.2, fc_neg=0.4, breakaway=0.3, breakaway_neg=0.5)
    t = plant.truth()
    assert (t.coulomb_pos, t.coulomb_neg, t.breakaway_pos, t.breakaway_neg) == (0.2, 0.4, 0.3, 0.5)
    plant.set_noise(3e-6, kind="white")
    assert plant.current_params().noise_sigma == 3e-6
    assert plant.current_params().noise_kind == "white"


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda pl: pl.set_mass(0.0), "m"),
        (lambda pl: pl.set_mass(math.nan), "m"),
        (lambda pl: pl.set_viscous(-1.0), "b"),
        (lambda pl: pl.set_coulomb(-0.1), "fc"),
        (lambda pl: pl.set_coulomb(0.5, breakaway=0.4), "breakaway"),
        (lambda pl: pl.set_noise(-1e-6), "sigma"),
        (lambda pl: pl.set_noise(1e-6, kind="pink"), "kind"),
        (lambda pl: pl.set_noise(1e-6, ar1_pole=1.0), "ar1_pole"),
        (lambda pl: pl.set_disturbance(math.inf), "force"),
    ],
)
def test_setters_validate(call: Any, match: str) -> None:
    plant = VoiceCoilPlant(clean_params(), np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        call(plant)


def test_setter_takes_effect_on_next_advance_only() -> None:
    p = clean_params()
    a = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(30):
        a.advance(1.0)
    v_before = a.velocity
    a.set_mass(5.0)
    assert a.velocity == v_before
    a.advance(1.0)
    assert a.truth().m == 5.0


def test_current_params_round_trip() -> None:
    p = PlantParams(noise_kind="ar1", noise_sigma=1e-6, x0=0.002)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    assert plant.current_params() == p
    plant.set_mass(0.7)
    assert plant.current_params() == dataclasses.replace(p, m=0.7)
    assert plant.params is p


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("m", 0.0),
        ("m", math.nan),
        ("b", -1.0),
        ("Ka", 0.0),
        ("Kf", -1.0),
        ("Kbemf", -0.1),
        ("coulomb_pos", -0.1),
        ("coulomb_neg", math.inf),
        ("breakaway_pos", 0.1),
        ("breakaway_neg", 0.2),
        ("u_max", 0.0),
        ("T", -1e-3),
        ("substeps", 0),
        ("substeps", 2.5),
        ("x_max", -0.03),
        ("x0", 0.1),
        ("encoder_resolution", -1e-6),
        ("noise_kind", "pink"),
        ("noise_sigma", -1.0),
        ("ar1_pole", 1.0),
    ],
)
def test_params_validation_names_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(PlantParams(), **{field: value})


def test_params_reject_zero_total_damping() -> None:
    with pytest.raises(ValueError, match="damping"):
        PlantParams(b=0.0, Kbemf=0.0)


def test_param_properties() -> None:
    p = PlantParams()
    assert p.c == 105.0
    assert math.isclose(p.K, 10.0 / 105.0, rel_tol=1e-12)
    assert p.Tm == pytest.approx(0.5 / 105.0)
    assert p.coulomb == pytest.approx(0.3)


@pytest.mark.parametrize(
    "make",
    [
        lambda: MassStep(t=-1.0, m=1.0),
        lambda: MassStep(t=0.0, m=0.0),
        lambda: FrictionRamp(t_start=0.2, t_end=0.1, b_end=1.0),
        lambda: FrictionRamp(t_start=0.1, t_end=0.2),
        lambda: FrictionRamp(t_start=0.1, t_end=0.2, b_end=-1.0),
        lambda: Disturbance(t_start=0.1, t_end=0.1, force=1.0),
        lambda: Disturbance(t_start=0.0, t_end=1.0, force=math.nan),
    ],
)
def test_schedule_event_validation(make: Any) -> None:
    with pytest.raises(ValueError):
        make()


def test_constructor_type_checks() -> None:
    with pytest.raises(TypeError):
        VoiceCoilPlant(PlantParams(), np.random.default_rng(0), [object()])  # type: ignore[list-item]
    with pytest.raises(TypeError):
        VoiceCoilPlant(PlantParams(), 42)  # type: ignore[arg-type]


def test_time_and_index() -> None:
    plant = VoiceCoilPlant(PlantParams(T=2e-4), np.random.default_rng(0))
    for _ in range(7):
        plant.advance(0.0)
    assert plant.k == 7
    assert plant.t == pytest.approx(7 * 2e-4)
    assert plant.T == 2e-4


def test_schedule_event_at_time_zero_applies_immediately() -> None:
    events: list[ScheduleEvent] = [MassStep(t=0.0, m=1.0), Disturbance(0.0, 1.0, 0.2)]
    plant = VoiceCoilPlant(PlantParams(), np.random.default_rng(0), events)
    assert plant.truth().m == 1.0
    assert plant.truth().disturbance == 0.2


@settings(max_examples=100, deadline=None)
@given(
    fc_pos=st.floats(0.0, 2.0),
    fc_neg=st.floats(0.0, 2.0),
    extra_pos=st.floats(0.0, 1.0),
    extra_neg=st.floats(0.0, 1.0),
    frac=st.floats(-0.999, 0.999),
)
def test_property_no_motion_below_breakaway(
    fc_pos: float, fc_neg: float, extra_pos: float, extra_neg: float, frac: float
) -> None:
    p = clean_params(
        coulomb_pos=fc_pos,
        coulomb_neg=fc_neg,
        breakaway_pos=fc_pos + extra_pos,
        breakaway_neg=fc_neg + extra_neg,
    )
    force = frac * (p.breakaway_pos if frac > 0 else p.breakaway_neg)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for _ in range(50):
        plant.advance(force / (p.Ka * p.Kf))
    assert plant.position == 0.0
    assert plant.velocity == 0.0


@settings(max_examples=60, deadline=None)
@given(
    u=st.lists(st.floats(-20.0, 20.0), min_size=1, max_size=60),
    hold=st.integers(1, 40),
)
def test_property_state_stays_within_travel(u: list[float], hold: int) -> None:
    p = PlantParams(x_min=-0.002, x_max=0.003)
    plant = VoiceCoilPlant(p, np.random.default_rng(0))
    for uk in u:
        for _ in range(hold):
            plant.advance(uk)
            assert p.x_min <= plant.position <= p.x_max
            assert math.isfinite(plant.velocity)
            if plant.at_end_stop:
                assert plant.velocity == 0.0
