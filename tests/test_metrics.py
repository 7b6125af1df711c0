"""Tests of the move metrics (vcmrig.core.metrics) on synthetic signals with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.metrics import (
    DEFAULT_BAND_ABS,
    MoveMetrics,
    compute_move_metrics,
    default_band,
)
from vcmrig.core.profiles import make_profile, sample_profile

T = 1e-3


def _record(n: int) -> np.ndarray:
    return np.arange(n) * T


# ---------------------------------------------------------------------- tracking error
@settings(deadline=None)
@given(
    offset=st.floats(-1e-3, 1e-3).filter(lambda c: abs(c) > 1e-12),
    n=st.integers(2, 500),
    end_frac=st.floats(0.0, 1.0),
)
def test_constant_offset_gives_rms_equal_max(offset: float, n: int, end_frac: float) -> None:
    t = _record(n)
    r = np.linspace(0.0, 1e-3, n)
    y = r - offset
    m = compute_move_metrics(t, r, y, np.zeros(n), target=1e-3, move_end_time=end_frac * t[-1])
    assert m.rms_error == pytest.approx(abs(offset), rel=1e-9)
    assert m.max_error == pytest.approx(abs(offset), rel=1e-9)
    assert m.n_move_samples == int(np.count_nonzero(t <= end_frac * t[-1]))


def test_error_window_stops_at_move_end() -> None:
    t = _record(10)
    r = np.zeros(10)
    y = np.zeros(10)
    y[6:] = 1e-3  # error only after the move end at t = 5 ms
    m = compute_move_metrics(t, r, y, np.zeros(10), target=0.0, move_end_time=5 * T)
    assert m.n_move_samples == 6
    assert m.rms_error == 0.0
    assert m.max_error == 0.0
    # moving the end later brings the errors in: 2 of 8 samples with 1 mm error
    m2 = compute_move_metrics(t, r, y, np.zeros(10), target=0.0, move_end_time=7 * T)
    assert m2.max_error == pytest.approx(1e-3)
    assert m2.rms_error == pytest.approx(1e-3 * math.sqrt(2 / 8))


# ---------------------------------------------------------------------- settling
@settings(deadline=None)
@given(
    dist=st.floats(1e-4, 1e-2),
    tau=st.floats(2e-3, 2e-2),
    band_frac=st.floats(1e-3, 0.3),
    sign=st.sampled_from([1.0, -1.0]),
)
def test_exponential_settle_time(dist: float, tau: float, band_frac: float, sign: float) -> None:
    """y approaches the target as D exp(-(t - te)/tau): enters the band at te + tau ln(D/b)."""
    te = 0.05
    t = _record(int((te + 12 * tau) / T) + 50)
    target = sign * dist
    lag = dist * 0.5  # position error left when the reference stops
    r = np.where(t < te, target * t / te, target)
    y = np.where(t < te, r - sign * lag, target - sign * lag * np.exp(-(t - te) / tau))
    band = band_frac * lag
    m = compute_move_metrics(t, r, y, np.zeros_like(t), target, te, band=band)
    expected = tau * math.log(lag / band)
    assert m.settled
    assert expected - 1e-9 <= m.settling_time <= expected + T + 1e-9
    assert m.overshoot == 0.0
    assert abs(m.final_error) <= band


def test_default_band() -> None:
    assert default_band(1e-2) == pytest.approx(1e-4)
    assert default_band(-1e-2) == pytest.approx(1e-4)
    assert default_band(1e-5) == DEFAULT_BAND_ABS
    assert default_band(0.0) == DEFAULT_BAND_ABS
    t = _record(5)
    m = compute_move_metrics(t, np.zeros(5), np.zeros(5), np.zeros(5), -2e-2, 0.0, start=0.0)
    assert m.band == pytest.approx(2e-4)


def test_never_settles_gives_nan_and_none() -> None:
    t = _record(100)
    y = np.full(100, 0.9e-3)  # 100 µm short of the target, band 10 µm
    r = np.full(100, 1e-3)
    m = compute_move_metrics(t, r, y, np.zeros(100), 1e-3, 0.02, start=0.0)
    assert not m.settled
    assert math.isnan(m.settling_time)
    d = m.to_dict()
    assert d["settling_time"] is None
    assert d["settled"] is False


def test_settled_before_move_end_counts_zero() -> None:
    t = _record(50)
    r = np.full(50, 1e-3)
    m = compute_move_metrics(t, r, r.copy(), np.zeros(50), 1e-3, 0.02, start=0.0)
    assert m.settled
    assert m.settling_time == 0.0


def test_late_excursion_restarts_settling() -> None:
    t = _record(100)
    target = 1e-3
    y = np.full(100, target)
    y[:10] = 0.0
    y[60] = target + 1e-4  # a disturbance at t = 60 ms leaves the 10 µm band for one sample
    m = compute_move_metrics(t, np.full(100, target), y, np.zeros(100), target, 0.02, start=0.0)
    assert m.settled
    assert m.settling_time == pytest.approx(61 * T - 0.02)
    assert m.overshoot == pytest.approx(1e-4)


def test_record_ending_before_move_end_is_not_settled() -> None:
    t = _record(10)
    r = np.full(10, 1e-3)
    m = compute_move_metrics(t, r, r.copy(), np.zeros(10), 1e-3, 1.0, start=0.0)
    assert not m.settled
    assert math.isnan(m.settling_time)


# ---------------------------------------------------------------------- overshoot
@pytest.mark.parametrize(
    ("start", "target", "peak", "expected"),
    [
        (0.0, 1e-3, 1e-3 + 2e-6, 2e-6),  # positive move, goes beyond: overshoot
        (0.0, 1e-3, 1e-3 - 2e-6, 0.0),  # positive move, stays short: none
        (1e-3, 0.0, -2e-6, 2e-6),  # negative move, goes below the target: overshoot
        (1e-3, 0.0, 2e-6, 0.0),  # negative move, stays above: none
    ],
)
def test_overshoot_sign_convention(
    start: float, target: float, peak: float, expected: float
) -> None:
    t = _record(30)
    y = np.concatenate([np.linspace(start, peak, 10), np.full(10, peak), np.full(10, target)])
    r = np.where(t < 0.005, start + (target - start) * t / 0.005, target)
    m = compute_move_metrics(t, r, y, np.zeros(30), target, 0.005)
    assert m.start == start
    assert m.overshoot == pytest.approx(expected, abs=1e-18)
    assert m.overshoot_pct == pytest.approx(100 * expected / 1e-3, abs=1e-12)


def test_zero_distance_overshoot_is_undefined() -> None:
    t = _record(10)
    y = np.full(10, 1e-6)
    m = compute_move_metrics(t, np.zeros(10), y, np.zeros(10), 0.0, 0.0)
    assert math.isnan(m.overshoot) and math.isnan(m.overshoot_pct)
    assert m.to_dict()["overshoot"] is None
    assert m.final_error == pytest.approx(1e-6)
    assert m.settled  # 1 µm is inside the default 5 µm band


signals = st.lists(st.floats(-1e-3, 1e-3), min_size=1, max_size=60)


@settings(deadline=None)
@given(
    ys=signals,
    target=st.floats(-2e-3, 2e-3),
    start=st.floats(-2e-3, 2e-3),
    end_frac=st.floats(0.0, 1.2),
)
def test_mirroring_a_move_mirrors_its_metrics(
    ys: list[float], target: float, start: float, end_frac: float
) -> None:
    n = len(ys)
    t = _record(n)
    y = np.array(ys)
    r = np.linspace(start, target, n)
    u = np.sin(np.arange(n))
    te = end_frac * t[-1]
    m = compute_move_metrics(t, r, y, u, target, te, start=start)
    mm = compute_move_metrics(t, -r, -y, -u, -target, te, start=-start)
    for name in ("rms_error", "max_error", "overshoot", "overshoot_pct", "rms_u", "band"):
        a, b = getattr(m, name), getattr(mm, name)
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-12, abs=0)
    assert m.settled == mm.settled
    assert m.final_error == -mm.final_error
    # invariants
    assert m.rms_error <= m.max_error * (1 + 1e-12)
    assert m.n_move_samples <= m.n_samples == n
    if m.distance != 0.0:
        assert m.overshoot >= 0.0
    if m.settled:
        assert m.settling_time >= 0.0
        assert abs(m.final_error) <= m.band
    json.dumps(m.to_dict(), allow_nan=False)


# ---------------------------------------------------------------------- control effort
def test_control_effort_parts_and_saturation() -> None:
    n = 1000
    t = _record(n)
    k = np.arange(n)
    u_pid = 0.3 * np.sin(2 * np.pi * k / 100)  # integer number of periods: rms = A / sqrt(2)
    u_ff = np.full(n, -0.4)
    u = u_pid + u_ff
    sat = np.zeros(n, dtype=bool)
    sat[:250] = True
    r = np.zeros(n)
    m = compute_move_metrics(t, r, r, u, 0.0, 0.0, saturated=sat, u_pid=u_pid, u_ff=u_ff)
    assert m.rms_u_pid == pytest.approx(0.3 / math.sqrt(2), rel=1e-9)
    assert m.rms_u_ff == pytest.approx(0.4)
    assert m.rms_u == pytest.approx(math.sqrt(0.3**2 / 2 + 0.4**2), rel=1e-9)
    assert m.max_abs_u == pytest.approx(np.max(np.abs(u)))
    assert m.saturated_fraction == pytest.approx(0.25)
    bare = compute_move_metrics(t, r, r, u, 0.0, 0.0)
    assert math.isnan(bare.saturated_fraction)
    assert math.isnan(bare.rms_u_pid) and math.isnan(bare.rms_u_ff)
    d = bare.to_dict()
    assert d["saturated_fraction"] is None and d["rms_u_pid"] is None


def test_perfect_tracking_of_a_profile() -> None:
    prof = make_profile("scurve", 1e-3, -2e-3, duration=0.08)
    t, p, _, _ = sample_profile(prof, T)
    t_all = np.concatenate([t, t[-1] + T * np.arange(1, 21)])
    r = np.concatenate([p, np.full(20, prof.target)])
    m = compute_move_metrics(t_all, r, r.copy(), np.zeros_like(r), prof.target, prof.duration)
    assert m.start == 1e-3
    assert m.distance == pytest.approx(-3e-3)
    assert (m.rms_error, m.max_error, m.overshoot, m.final_error) == (0.0, 0.0, 0.0, 0.0)
    assert m.settled and m.settling_time == 0.0


def test_to_dict_types() -> None:
    t = _record(5)
    r = np.linspace(0, 1e-3, 5)
    m = compute_move_metrics(t, r, r, np.ones(5), 1e-3, 4 * T, saturated=[0, 1, 0, 0, 1])
    d = m.to_dict()
    assert set(d) == set(MoveMetrics.__dataclass_fields__)
    assert type(d["n_samples"]) is int and d["n_samples"] == 5
    assert type(d["settled"]) is bool
    assert type(d["rms_u"]) is float and d["rms_u"] == pytest.approx(1.0)
    assert d["saturated_fraction"] == pytest.approx(0.4)
    json.dumps(d, allow_nan=False)


# ---------------------------------------------------------------------- validation
def _args(n: int = 5) -> dict[str, object]:
    return {
        "t": _record(n),
        "r": np.zeros(n),
        "y": np.zeros(n),
        "u": np.zeros(n),
        "target": 1e-3,
        "move_end_time": 2 * T,
    }


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"t": np.array([]), "r": [], "y": [], "u": []}, "t is empty"),
        ({"r": np.zeros(4)}, "r has 4 samples, expected 5"),
        ({"y": np.zeros(6)}, "y has 6 samples"),
        ({"u": np.zeros(3)}, "u has 3 samples"),
        ({"t": np.zeros((5, 1))}, "t must be 1-D"),
        ({"t": np.array([0.0, 1.0, 1.0, 2.0, 3.0])}, "strictly increasing"),
        ({"t": np.array([0.0, 2.0, 1.0, 3.0, 4.0])}, "strictly increasing"),
        ({"y": np.array([0.0, np.nan, 0.0, 0.0, 0.0])}, "y contains non-finite"),
        ({"u": ["a"] * 5}, "u must be a 1-D array of numbers"),
        ({"target": math.nan}, "target must be finite"),
        ({"move_end_time": math.inf}, "move_end_time must be finite"),
        ({"move_end_time": -1.0}, "no sample with t <= move_end_time"),
        ({"band": 0.0}, r"band must be > 0"),
        ({"band": -1e-6}, r"band must be > 0"),
        ({"band": math.nan}, "band must be finite"),
        ({"start": math.inf}, "start must be finite"),
        ({"saturated": np.zeros(4, dtype=bool)}, "saturated must be 1-D with 5 samples"),
        ({"u_pid": np.zeros(7)}, "u_pid has 7 samples"),
        ({"u_ff": np.zeros(2)}, "u_ff has 2 samples"),
    ],
)
def test_validation_errors(change: dict[str, object], match: str) -> None:
    args = _args()
    args.update(change)
    with pytest.raises(ValueError, match=match):
        compute_move_metrics(**args)  # type: ignore[arg-type]


def test_single_sample_record_is_valid() -> None:
    m = compute_move_metrics([0.0], [0.0], [0.0], [0.5], 0.0, 0.0)
    assert m.n_samples == 1
    assert m.rms_u == pytest.approx(0.5)
    assert m.settled and m.settling_time == 0.0


def test_repeat_statistics_counts_passes_and_treats_nan_as_a_failure() -> None:
    from vcmrig.core.metrics import repeat_statistics

    r = repeat_statistics([1.0, -2.0, 3.0, float("nan")], limit=2.5, bins=2)
    assert (r["n"], r["n_nan"], r["n_pass"], r["passed"]) == (4, 1, 2, False)
    assert (r["worst"], r["best"], r["mean"]) == (3.0, 1.0, 2.0)
    assert r["hist"] == {"edges": [1.0, 2.0, 3.0], "counts": [1, 2]}
    assert repeat_statistics([0.1, 0.2], limit=0.2)["passed"] is True
    assert repeat_statistics([0.1])["passed"] is None and repeat_statistics([0.1])["std"] == 0.0
    empty = repeat_statistics([float("nan")], limit=1.0)
    assert empty["worst"] is None and empty["passed"] is False
    with pytest.raises(ValueError, match="limit"):
        repeat_statistics([1.0], limit=float("inf"))


@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=50), st.floats(0.0, 1.0))
def test_repeat_statistics_invariants(xs: list[float], limit: float) -> None:
    from vcmrig.core.metrics import repeat_statistics

    out = repeat_statistics(xs, limit=limit)
    assert out["best"] <= out["p50"] <= out["p95"] <= out["worst"]
    assert out["n_pass"] == sum(1 for x in xs if abs(x) <= limit)
    assert out["passed"] == (out["n_pass"] == len(xs))
    assert sum(out["hist"]["counts"]) == len(xs)
