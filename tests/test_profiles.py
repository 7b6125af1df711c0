"""Tests of the point-to-point motion profiles (vcmrig.core.profiles)."""

from __future__ import annotations

import dataclasses
import inspect
import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from vcmrig.core.profiles import (
    PROFILE_KINDS,
    CubicProfile,
    Profile,
    QuinticProfile,
    SCurveProfile,
    TrapezoidProfile,
    make_profile,
    profile_from_dict,
    profile_parameter_schema,
    sample_profile,
)

N_FINE = 20001
SMOOTH_ACCEL = ("quintic", "scurve")

# ---------------------------------------------------------------------- strategies
positions = st.floats(-0.05, 0.05, allow_nan=False)
magnitudes = st.floats(1e-7, 0.05)
distances = st.one_of(st.just(0.0), magnitudes, magnitudes.map(lambda x: -x))
durations = st.floats(1e-3, 5.0)
v_limits = st.floats(1e-3, 5.0)
a_limits = st.floats(1e-2, 1e3)
j_limits = st.floats(1.0, 1e6)
kinds = st.sampled_from(PROFILE_KINDS)


@st.composite
def limit_profiles(draw: st.DrawFn, kind: str | None = None) -> tuple[Profile, dict[str, float]]:
    """A limits-based profile and the limits it was built from."""
    k = draw(kinds) if kind is None else kind
    start = draw(positions)
    target = start + draw(distances.filter(lambda d: d != 0.0))
    lim = {"v_max": draw(v_limits), "a_max": draw(a_limits)}
    if k == "scurve":
        lim["j_max"] = draw(j_limits)
    return make_profile(k, start, target, **lim), lim


@st.composite
def any_profiles(draw: st.DrawFn, kind: str | None = None) -> Profile:
    """Duration-based, limits-based or explicitly shaped profiles of every kind."""
    k = draw(kinds) if kind is None else kind
    start = draw(positions)
    target = start + draw(distances)
    how = draw(st.sampled_from(["duration", "limits", "shape"]))
    if how == "limits":
        lim = {"v_max": draw(v_limits), "a_max": draw(a_limits)}
        if k == "scurve":
            lim["j_max"] = draw(j_limits)
        prof = make_profile(k, start, target, **lim)
        assume(prof.duration > 0.0)
        return prof
    dur = draw(durations)
    if how == "shape" and k == "trapezoid":
        return TrapezoidProfile.from_duration(
            start, target, dur, accel_fraction=draw(st.floats(1e-3, 0.5))
        )
    if how == "shape" and k == "scurve":
        return SCurveProfile.from_duration(
            start,
            target,
            dur,
            accel_fraction=draw(st.floats(1e-3, 0.5)),
            jerk_fraction=draw(st.floats(1e-3, 1.0)),
        )
    return make_profile(k, start, target, duration=dur)


def _fine_grid(prof: Profile, margin: float = 0.05) -> np.ndarray:
    T = prof.duration
    return np.linspace(-margin * T, (1.0 + margin) * T, N_FINE)


def _grid_with_breakpoints(prof: Profile) -> np.ndarray:
    """Fine grid on [0, T] plus every breakpoint, so that short segments are resolved too."""
    fine = np.linspace(0.0, prof.duration, N_FINE)
    knots = np.asarray(prof.breakpoints)
    # drop grid points that nearly coincide with a knot: tiny steps make finite differences noisy
    gap = np.min(np.abs(fine[:, None] - knots[None, :]), axis=1)
    keep = gap > 0.01 * (fine[1] - fine[0])
    return np.unique(np.concatenate([fine[keep], knots]))


def _scale(prof: Profile) -> float:
    return max(abs(prof.start), abs(prof.target), 1e-3)


# ---------------------------------------------------------------------- boundary conditions
@settings(deadline=None)
@given(any_profiles())
def test_boundary_conditions(prof: Profile) -> None:
    T = prof.duration
    p0, v0, _ = prof.sample(0.0)
    assert p0 == prof.start
    assert v0 == 0.0
    pT, vT, aT = prof.sample(T)
    assert (pT, vT, aT) == (prof.target, 0.0, 0.0)
    # one-sided limits at both ends: the motion itself must arrive, not just the hold
    delta = 1e-9 * T
    eps_p = 1e-14 * _scale(prof)
    for t_edge, p_edge in ((delta, prof.start), (T - delta, prof.target)):
        p, v, a = prof.sample(t_edge)
        assert abs(p - p_edge) <= prof.peak_velocity * delta * 1.01 + eps_p
        assert abs(v) <= prof.peak_acceleration * delta * 1.01 + 1e-12 * prof.peak_velocity
        if prof.kind in SMOOTH_ACCEL:
            assert abs(a) <= prof.peak_jerk * delta * 1.01 + 1e-9 * prof.peak_acceleration
    # holds outside the move
    ts = np.array([-1.0, -1e-12, T + 1e-12, T + 1.0])
    pa, va, aa = prof.sample(ts)
    np.testing.assert_array_equal(pa, [prof.start, prof.start, prof.target, prof.target])
    np.testing.assert_array_equal(va, 0.0)
    np.testing.assert_array_equal(aa, 0.0)


def test_cubic_acceleration_is_right_continuous_at_the_ends() -> None:
    prof = CubicProfile(0.0, 0.01, 0.1)
    assert prof.sample(0.0)[2] == pytest.approx(6 * 0.01 / 0.1**2)
    assert prof.sample(-1e-12)[2] == 0.0
    assert prof.sample(0.1 - 1e-12)[2] == pytest.approx(-6 * 0.01 / 0.1**2)
    assert prof.sample(0.1)[2] == 0.0
    assert prof.accel_step == pytest.approx(6.0)


def test_trapezoid_acceleration_is_right_continuous_at_corners() -> None:
    prof = TrapezoidProfile(0.0, 0.01, 0.3, t_accel=0.1)
    ap = prof.peak_acceleration
    assert prof.sample(0.1)[2] == 0.0  # cruise starts at t_a
    assert prof.sample(0.2)[2] == pytest.approx(-ap)  # decel starts at T - t_a
    tri = TrapezoidProfile(0.0, 0.01, 0.2, t_accel=0.1)
    assert tri.sample(0.1)[2] == pytest.approx(-tri.peak_acceleration)
    assert tri.accel_step == pytest.approx(2 * tri.peak_acceleration)
    assert prof.accel_step == pytest.approx(ap)


# ---------------------------------------------------------------------- peaks and limits
@settings(deadline=None)
@given(any_profiles())
def test_analytic_peaks_bound_and_are_attained(prof: Profile) -> None:
    t = _grid_with_breakpoints(prof)
    _, v, a = prof.sample(t)
    assert np.max(np.abs(v)) <= prof.peak_velocity * (1 + 1e-9) + 1e-300
    assert np.max(np.abs(a)) <= prof.peak_acceleration * (1 + 1e-9) + 1e-300
    if prof.distance != 0.0:
        assert np.max(np.abs(v)) >= prof.peak_velocity * (1 - 1e-4)
        assert np.max(np.abs(a)) >= prof.peak_acceleration * (1 - 1e-4)
    if prof.kind in SMOOTH_ACCEL and prof.distance != 0.0:
        jerk = np.diff(a) / np.diff(t)
        assert np.max(np.abs(jerk)) <= prof.peak_jerk * (1 + 1e-6)
        assert np.max(np.abs(jerk)) >= prof.peak_jerk * (1 - 1e-3)
    if prof.kind in ("cubic", "trapezoid"):
        assert prof.peak_jerk == (math.inf if prof.distance != 0.0 else 0.0)


@settings(deadline=None)
@given(limit_profiles())
def test_limits_are_never_exceeded(case: tuple[Profile, dict[str, float]]) -> None:
    prof, lim = case
    v_max, a_max = lim["v_max"], lim["a_max"]
    assert prof.peak_velocity <= v_max * (1 + 1e-9)
    assert prof.peak_acceleration <= a_max * (1 + 1e-9)
    t = _grid_with_breakpoints(prof)
    _, v, a = prof.sample(t)
    assert np.max(np.abs(v)) <= v_max * (1 + 1e-9)
    assert np.max(np.abs(a)) <= a_max * (1 + 1e-9)
    if prof.kind == "scurve":
        j_max = lim["j_max"]
        assert prof.peak_jerk <= j_max * (1 + 1e-9)
        jerk = np.diff(a) / np.diff(t)
        assert np.max(np.abs(jerk)) <= j_max * (1 + 1e-6)


def _reached(prof: Profile, lim: dict[str, float]) -> set[str]:
    tol = 1e-9
    out = set()
    if prof.peak_velocity >= lim["v_max"] * (1 - tol):
        out.add("v_max")
    if prof.peak_acceleration >= lim["a_max"] * (1 - tol):
        out.add("a_max")
    if "j_max" in lim and prof.peak_jerk >= lim["j_max"] * (1 - tol):
        out.add("j_max")
    return out


@settings(deadline=None)
@given(limit_profiles())
def test_minimum_time_profile_reaches_a_limit(case: tuple[Profile, dict[str, float]]) -> None:
    prof, lim = case
    reached = _reached(prof, lim)
    assert reached, "a limits-based profile that reaches no limit could be made faster"
    if prof.kind == "trapezoid":
        assert "a_max" in reached
    if prof.kind == "scurve":
        assert "j_max" in reached


@settings(deadline=None)
@given(positions, magnitudes, v_limits, a_limits)
def test_polynomial_minimum_times_match_formulas(
    start: float, dist: float, v: float, a: float
) -> None:
    cub = make_profile("cubic", start, start - dist, v_max=v, a_max=a)
    assert cub.duration == pytest.approx(max(1.5 * dist / v, math.sqrt(6 * dist / a)), rel=1e-12)
    qui = make_profile("quintic", start, start + dist, v_max=v, a_max=a)
    expected = max(15 / 8 * dist / v, math.sqrt(10 / math.sqrt(3) * dist / a))
    assert qui.duration == pytest.approx(expected, rel=1e-12)


@settings(deadline=None)
@given(positions, magnitudes, v_limits, a_limits, j_limits)
def test_time_optimal_ordering(start: float, dist: float, v: float, a: float, j: float) -> None:
    """The trapezoid is time-optimal under (v, a): nothing built on the same limits is faster."""
    target = start + dist
    trap = make_profile("trapezoid", start, target, v_max=v, a_max=a)
    expected = dist / v + v / a if dist >= v * v / a else 2 * math.sqrt(dist / a)
    assert trap.duration == pytest.approx(expected, rel=1e-12)
    for kind in ("cubic", "quintic"):
        assert make_profile(kind, start, target, v_max=v, a_max=a).duration >= trap.duration
    sc = make_profile("scurve", start, target, v_max=v, a_max=a, j_max=j)
    assert sc.duration >= trap.duration * (1 - 1e-12)
    # an S-curve with a practically unlimited jerk is the trapezoid
    j_huge = 1e9 * max(a * a / v, a**3 / dist, (a / dist) ** 0.5 * a)
    # (beyond the physical jerk bound of make_profile: the class constructor itself)
    sc_fast = SCurveProfile.from_limits(start, target, v, a, j_huge)
    assert sc_fast.duration == pytest.approx(trap.duration, rel=1e-6)


@settings(deadline=None)
@given(
    start=positions,
    dist=magnitudes,
    v=v_limits,
    a=a_limits,
    j=j_limits,
    fa=st.floats(1e-3, 0.5),
    fj=st.floats(1e-3, 1.0),
)
def test_scurve_is_fastest_of_its_family(
    *, start: float, dist: float, v: float, a: float, j: float, fa: float, fj: float
) -> None:
    """Any other 7-segment shape, scaled to just respect the limits, takes at least as long."""
    opt = make_profile("scurve", start, start + dist, v_max=v, a_max=a, j_max=j)
    unit = SCurveProfile.from_duration(
        start, start + dist, 1.0, accel_fraction=fa, jerk_fraction=fj
    )
    # time-scaling a shape to duration c: v ~ 1/c, a ~ 1/c^2, j ~ 1/c^3
    c_min = max(
        unit.peak_velocity / v,
        math.sqrt(unit.peak_acceleration / a),
        (unit.peak_jerk / j) ** (1 / 3),
    )
    assert opt.duration <= c_min * (1 + 1e-9)
    trap_unit = TrapezoidProfile.from_duration(start, start + dist, 1.0, accel_fraction=fa)
    trap = make_profile("trapezoid", start, start + dist, v_max=v, a_max=a)
    c_trap = max(trap_unit.peak_velocity / v, math.sqrt(trap_unit.peak_acceleration / a))
    assert trap.duration <= c_trap * (1 + 1e-9)


@pytest.mark.parametrize(
    "case",
    [
        (0.1, 2.0, 200.0, {"v_max", "a_max", "j_max"}, True, True),  # full 7 segments
        (0.1, 20.0, 200.0, {"v_max", "j_max"}, False, True),  # v*j < a^2: a_max unreachable
        (10.0, 2.0, 200.0, {"a_max", "j_max"}, True, False),  # v_max unreachable
        (10.0, 50.0, 200.0, {"j_max"}, False, False),  # only the jerk limit binds
    ],
)
def test_scurve_degenerate_cases(case: tuple[float, float, float, set[str], bool, bool]) -> None:
    v, a, j, reached, const_accel, cruise = case
    prof = make_profile("scurve", 0.0, -0.02, v_max=v, a_max=a, j_max=j)
    assert isinstance(prof, SCurveProfile)
    assert _reached(prof, {"v_max": v, "a_max": a, "j_max": j}) == reached
    assert (prof.t_const_accel > 1e-12) is const_accel
    assert (prof.t_cruise > 1e-12) is cruise
    assert prof.sample(prof.duration) == (-0.02, 0.0, 0.0)
    assert prof.sample(prof.duration * (1 - 1e-9))[0] == pytest.approx(-0.02, abs=1e-12)


def test_known_values_of_duration_shapes() -> None:
    d, T = 0.01, 0.2
    cub = make_profile("cubic", 0.0, d, duration=T)
    assert cub.sample(T / 2) == pytest.approx((d / 2, 1.5 * d / T, 0.0), abs=1e-15)
    assert cub.peak_acceleration == pytest.approx(6 * d / T**2)
    qui = make_profile("quintic", 0.0, d, duration=T)
    assert qui.sample(T / 2) == pytest.approx((d / 2, 15 / 8 * d / T, 0.0), abs=1e-15)
    assert qui.peak_jerk == pytest.approx(60 * d / T**3)
    trap = make_profile("trapezoid", 0.0, d, duration=T)
    assert isinstance(trap, TrapezoidProfile)
    assert trap.t_accel == pytest.approx(T / 3)
    assert (trap.peak_velocity, trap.peak_acceleration) == pytest.approx(
        (1.5 * d / T, 4.5 * d / T**2)
    )
    sc = make_profile("scurve", 0.0, d, duration=T)
    assert isinstance(sc, SCurveProfile)
    assert (sc.t_accel, sc.t_jerk) == pytest.approx((T / 3, T / 12))
    assert (sc.peak_velocity, sc.peak_acceleration, sc.peak_jerk) == pytest.approx(
        (1.5 * d / T, 6 * d / T**2, 72 * d / T**3)
    )


# ---------------------------------------------------------------------- continuity, monotonicity
@settings(deadline=None)
@given(any_profiles())
def test_continuity_on_fine_grid_and_at_breakpoints(prof: Profile) -> None:
    assume(prof.duration > 0.0)
    t = _fine_grid(prof)
    dt = np.diff(t)
    p, v, a = prof.sample(t)
    eps_p = 1e-14 * _scale(prof)
    eps_v = 1e-12 * prof.peak_velocity + 1e-300
    eps_a = 1e-12 * prof.peak_acceleration + 1e-300
    # a jump anywhere would violate these Lipschitz bounds on some grid interval
    assert np.all(np.abs(np.diff(p)) <= prof.peak_velocity * dt * (1 + 1e-6) + eps_p)
    assert np.all(np.abs(np.diff(v)) <= prof.peak_acceleration * dt * (1 + 1e-6) + eps_v)
    smooth = prof.kind in SMOOTH_ACCEL
    if smooth:
        assert np.all(np.abs(np.diff(a)) <= prof.peak_jerk * dt * (1 + 1e-6) + eps_a)
    delta = 1e-9 * prof.duration
    for b in prof.breakpoints:
        pl, vl, al = prof.sample(b - delta)
        pr, vr, ar = prof.sample(b + delta)
        assert abs(pr - pl) <= 2 * delta * prof.peak_velocity * 1.01 + eps_p
        assert abs(vr - vl) <= 2 * delta * prof.peak_acceleration * 1.01 + eps_v
        if smooth:
            assert abs(ar - al) <= 2 * delta * prof.peak_jerk * 1.01 + eps_a


@settings(deadline=None)
@given(any_profiles())
def test_position_is_monotonic_and_velocity_never_reverses(prof: Profile) -> None:
    assume(prof.duration > 0.0)
    p, v, _ = prof.sample(_fine_grid(prof))
    s = prof.direction
    if s == 0.0:
        np.testing.assert_array_equal(p, prof.start)
        np.testing.assert_array_equal(v, 0.0)
        return
    assert np.all(s * np.diff(p) >= -4 * np.spacing(_scale(prof)))
    assert np.all(s * v >= -1e-12 * prof.peak_velocity)


@settings(deadline=None)
@given(any_profiles())
def test_integrated_velocity_and_acceleration(prof: Profile) -> None:
    assume(prof.duration > 0.0)
    t = _grid_with_breakpoints(prof)
    p, v, a = prof.sample(t)
    d = prof.distance
    h = float(np.max(np.diff(t)))
    # trapezoid-rule error on a grid with the knots: about (h**2 / 12) * total variation of v'
    # (<= 4 peak |a| for these shapes); a wrong shape or scaling is off by far more
    tol_p = h * h * prof.peak_acceleration + 1e-9 * abs(d) + 1e-14 * _scale(prof)
    assert np.trapezoid(v, t) == pytest.approx(d, abs=tol_p)
    # cumulative: the integral of v tracks p everywhere
    cum_v = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
    assert np.max(np.abs(prof.start + cum_v - p)) <= tol_p
    cum_a = np.concatenate(([0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(t))))
    # the cubic's acceleration steps at the grid ends cost half a grid interval of error
    jerk_term = h * h * prof.peak_jerk if math.isfinite(prof.peak_jerk) else 0.0
    tol_v = jerk_term + prof.accel_step * h + 1e-9 * prof.peak_velocity
    assert np.max(np.abs(cum_a - v)) <= tol_v + 1e-300


@settings(deadline=None)
@given(any_profiles())
def test_reverse_move_mirrors(prof: Profile) -> None:
    """p_AB(t) + p_BA(t) = A + B and v_AB = -v_BA for every kind and shape."""
    rev = dataclasses.replace(prof, start=prof.target, target=prof.start)
    t = _fine_grid(prof) if prof.duration > 0.0 else np.array([-1.0, 0.0, 1.0])
    p, v, a = prof.sample(t)
    pr, vr, ar = rev.sample(t)
    np.testing.assert_allclose(p + pr, prof.start + prof.target, rtol=0, atol=1e-14 * _scale(prof))
    np.testing.assert_allclose(v, -vr, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(a, -ar, rtol=1e-12, atol=1e-300)


@settings(deadline=None)
@given(any_profiles(), st.lists(st.floats(-0.2, 1.2), min_size=1, max_size=20))
def test_scalar_and_array_paths_agree(prof: Profile, fractions: list[float]) -> None:
    t = np.array(fractions) * prof.duration
    pa, va, aa = prof.sample(t)
    assert pa.shape == va.shape == aa.shape == t.shape
    for i, ti in enumerate(t):
        ps, vs, as_ = prof.sample(float(ti))
        assert isinstance(ps, float)
        assert isinstance(vs, float)
        assert isinstance(as_, float)
        assert ps == pytest.approx(pa[i], rel=1e-13, abs=1e-16)
        assert vs == pytest.approx(va[i], rel=1e-12, abs=1e-13 * prof.peak_velocity + 1e-300)
        assert as_ == pytest.approx(aa[i], rel=1e-12, abs=1e-12 * prof.peak_acceleration + 1e-300)


def test_sample_keeps_array_shape_and_propagates_nan() -> None:
    prof = make_profile("scurve", 0.0, 0.01, duration=0.1)
    t = np.linspace(-0.01, 0.11, 12).reshape(3, 4)
    p, v, a = prof.sample(t)
    assert p.shape == v.shape == a.shape == (3, 4)
    p, v, a = prof.sample(np.array([np.nan]))
    assert np.isnan(p[0]) and np.isnan(v[0]) and np.isnan(a[0])
    assert all(math.isnan(x) for x in prof.sample(math.nan))


# ---------------------------------------------------------------------- zero distance
@pytest.mark.parametrize("kind", PROFILE_KINDS)
def test_zero_distance_holds(kind: str) -> None:
    jm = {"j_max": 100.0} if kind == "scurve" else {}
    by_limits = make_profile(kind, 0.003, 0.003, v_max=0.1, a_max=1.0, **jm)
    assert by_limits.duration == 0.0
    by_time = make_profile(kind, -0.003, -0.003, duration=0.5)
    for prof in (by_limits, by_time):
        p, v, a = prof.sample(np.linspace(-1.0, 1.0, 101))
        np.testing.assert_array_equal(p, prof.start)
        np.testing.assert_array_equal(v, 0.0)
        np.testing.assert_array_equal(a, 0.0)
        assert (prof.peak_velocity, prof.peak_acceleration, prof.peak_jerk) == (0.0, 0.0, 0.0)
    t, p, v, a = sample_profile(by_limits, 1e-3)
    np.testing.assert_array_equal(t, [0.0])
    np.testing.assert_array_equal(p, [0.003])


# ---------------------------------------------------------------------- sample_profile
@settings(deadline=None)
@given(any_profiles(), st.floats(1e-4, 0.05))
def test_sample_profile_grid(prof: Profile, T: float) -> None:
    assume(prof.duration / T < 2e5)
    t, p, v, a = sample_profile(prof, T)
    assert t[0] == 0.0
    np.testing.assert_array_equal(t, np.arange(len(t)) * T)
    assert t[-1] >= prof.duration
    if len(t) > 1:
        assert t[-2] < prof.duration
    assert (p[-1], v[-1], a[-1]) == (prof.target, 0.0, 0.0)
    pr, vr, ar = prof.sample(t)
    np.testing.assert_array_equal(p, pr)
    np.testing.assert_array_equal(v, vr)
    np.testing.assert_array_equal(a, ar)


def test_sample_profile_includes_exact_end() -> None:
    prof = make_profile("cubic", 0.0, 0.01, duration=0.1)
    t, p, v, _ = sample_profile(prof, 1e-3)
    assert len(t) == 101
    assert t[-1] == pytest.approx(0.1)
    assert p[-1] == 0.01 and v[-1] == 0.0
    t2, *_ = sample_profile(make_profile("cubic", 0.0, 0.01, duration=0.1005), 1e-3)
    assert len(t2) == 102


def test_sample_profile_rejects_bad_period() -> None:
    prof = make_profile("cubic", 0.0, 0.01, duration=0.1)
    for bad in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="T must"):
            sample_profile(prof, bad)


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kind": "sine"}, "unknown profile kind 'sine'"),
        ({"kind": "Cubic"}, "unknown profile kind"),
        ({"start": math.nan}, "start must be finite"),
        ({"target": math.inf}, "target must be finite"),
        ({"start": "abc"}, "start must be a number"),
        ({"target": True}, "target must be a number"),
        ({"duration": math.nan}, "duration must be finite"),
        ({"duration": 0.0}, r"duration \(move time\) must lie within \[0.001, 60\] s"),
        ({"duration": -1.0}, r"duration \(move time\) must lie within"),
        ({"duration": 5e-324}, r"duration \(move time\) must lie within"),
        ({"duration": None}, "give either duration or the limits"),
        ({"v_max": 1.0}, "not both"),
        ({"duration": None, "v_max": 1.0}, "a_max is required"),
        ({"duration": None, "a_max": 1.0}, "v_max is required"),
        (
            {"duration": None, "v_max": 0.0, "a_max": 1.0},
            r"v_max \(velocity limit\)",
        ),
        (
            {"duration": None, "v_max": 1.0, "a_max": -2.0},
            r"a_max \(acceleration limit\)",
        ),
        ({"duration": None, "v_max": math.inf, "a_max": 1.0}, "v_max must be finite"),
        ({"duration": None, "v_max": 1.0, "a_max": math.nan}, "a_max must be finite"),
        ({"j_max": 10.0}, "j_max is only accepted by kind 'scurve'"),
    ],
)
def test_make_profile_validation(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"kind": "cubic", "start": 0.0, "target": 0.01, "duration": 0.1}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_profile(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"duration": None, "v_max": 1.0, "a_max": 1.0}, "j_max is required for kind 'scurve'"),
        (
            {"duration": None, "v_max": 1.0, "a_max": 1.0, "j_max": 0.0},
            r"j_max \(jerk limit\)",
        ),
        ({"duration": None, "v_max": 1.0, "a_max": 1.0, "j_max": math.inf}, "j_max must be finite"),
        ({"j_max": 10.0}, "not both"),
        ({"duration": None}, r"limits \(v_max, a_max, j_max\)"),
    ],
)
def test_make_profile_scurve_validation(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"kind": "scurve", "start": 0.0, "target": 0.01, "duration": 0.1}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_profile(**args)  # type: ignore[arg-type]


def test_direct_constructor_validation() -> None:
    with pytest.raises(ValueError, match="duration must be > 0 for a move"):
        CubicProfile(0.0, 0.01, 0.0)
    with pytest.raises(ValueError, match="duration must be >= 0"):
        QuinticProfile(0.0, 0.01, -1.0)
    with pytest.raises(ValueError, match="start must be finite"):
        QuinticProfile(math.nan, 0.01, 1.0)
    with pytest.raises(ValueError, match="t_accel must satisfy"):
        TrapezoidProfile(0.0, 0.01, 1.0, t_accel=0.6)
    with pytest.raises(ValueError, match="t_accel must be > 0"):
        TrapezoidProfile(0.0, 0.01, 1.0, t_accel=0.0)
    with pytest.raises(ValueError, match="t_jerk must satisfy"):
        SCurveProfile(0.0, 0.01, 1.0, t_accel=0.3, t_jerk=0.2)
    with pytest.raises(ValueError, match="t_accel must satisfy"):
        SCurveProfile(0.0, 0.01, 1.0, t_accel=0.7, t_jerk=0.1)
    with pytest.raises(ValueError, match="t_jerk must be > 0"):
        SCurveProfile(0.0, 0.01, 1.0, t_accel=0.3, t_jerk=0.0)
    with pytest.raises(ValueError, match="accel_fraction"):
        TrapezoidProfile.from_duration(0.0, 0.01, 1.0, accel_fraction=0.6)
    with pytest.raises(ValueError, match="accel_fraction"):
        SCurveProfile.from_duration(0.0, 0.01, 1.0, accel_fraction=0.0)
    with pytest.raises(ValueError, match="jerk_fraction"):
        SCurveProfile.from_duration(0.0, 0.01, 1.0, jerk_fraction=1.5)
    with pytest.raises(ValueError, match="j_max must be > 0"):
        SCurveProfile.from_limits(0.0, 0.01, 1.0, 1.0, -5.0)


def test_profiles_are_immutable() -> None:
    prof = make_profile("trapezoid", 0.0, 0.01, duration=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        prof.target = 1.0  # type: ignore[misc]


# ---------------------------------------------------------------------- serialisation & schema
@settings(deadline=None)
@given(any_profiles())
def test_to_dict_round_trip(prof: Profile) -> None:
    data = prof.to_dict()
    assert data["kind"] == prof.kind
    again = profile_from_dict(json.loads(json.dumps(data)))
    assert again == prof
    assert type(again) is type(prof)


def test_profile_from_dict_errors() -> None:
    with pytest.raises(ValueError, match="unknown profile kind"):
        profile_from_dict({"kind": "nope", "start": 0.0, "target": 1.0, "duration": 1.0})
    with pytest.raises(ValueError, match="lacks t_jerk"):
        profile_from_dict(
            {"kind": "scurve", "start": 0.0, "target": 1.0, "duration": 1.0, "t_accel": 0.3}
        )


def test_parameter_schema_matches_factory() -> None:
    schema = profile_parameter_schema()
    json.dumps(schema)  # plain JSON
    assert tuple(schema) == PROFILE_KINDS
    factory_params = set(inspect.signature(make_profile).parameters) - {"kind"}
    values = {
        "start": 0.0,
        "target": 0.01,
        "duration": 0.1,
        "v_max": 0.1,
        "a_max": 2.0,
        "j_max": 100.0,
    }
    for kind, entry in schema.items():
        assert isinstance(entry["description"], str) and entry["description"]
        params = entry["parameters"]
        assert isinstance(params, list)
        names = {p["name"] for p in params}
        assert names <= factory_params
        assert ("j_max" in names) is (kind == "scurve")
        for p in params:
            assert set(p) == {"name", "unit", "required", "mode", "description"}
            assert p["mode"] in ("always", "duration", "limits")
        for mode in ("duration", "limits"):
            chosen = {p["name"]: values[p["name"]] for p in params if p["mode"] in ("always", mode)}
            prof = make_profile(kind, **chosen)
            assert prof.kind == kind
        required = {p["name"] for p in params if p["required"]}
        assert required == {"start", "target"}


def test_profile_kinds_cover_classes() -> None:
    assert PROFILE_KINDS == ("cubic", "quintic", "trapezoid", "scurve")
    classes: tuple[type[Profile], ...] = (
        CubicProfile,
        QuinticProfile,
        TrapezoidProfile,
        SCurveProfile,
    )
    for kind, cls in zip(PROFILE_KINDS, classes, strict=True):
        assert cls.kind == kind
        assert type(make_profile(kind, 0.0, 1.0, duration=1.0)) is cls
