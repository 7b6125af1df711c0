"""Tests for vcmrig.core.model: ZOH discretisation and physical-parameter maps."""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import cont2discrete
from vcmrig.core.model import (
    SERIES_THRESHOLD,
    KTm_to_physical,
    ModelEstimate,
    physical_to_KTm,
    theta_to_KTm_batch,
    theta_to_model,
    zoh_theta,
)

# Nominal rig: m = 0.5 kg, b = 5 N s/m, Ka = 1 A/V, Kf = 10 N/A, Kbemf = 10 V s/m, T = 1 ms.
M, B, KA, KF, KBEMF, T = 0.5, 5.0, 1.0, 10.0, 10.0, 1e-3
C = B + KA * KF * KBEMF  # 105 N s/m

X_GRID = np.concatenate(
    [
        np.logspace(-6, 1, 141),
        [SERIES_THRESHOLD * (1 - 1e-12), SERIES_THRESHOLD, SERIES_THRESHOLD * (1 + 1e-12)],
    ]
)


def _mp_theta(K: float, Tm: float, Tp: float) -> list[mpmath.mpf]:
    """Reference [a1, a2, b1, b2] in 60-digit arithmetic from the same float inputs."""
    with mpmath.workdps(60):
        Km, Tmm, Tpm = mpmath.mpf(K), mpmath.mpf(Tm), mpmath.mpf(Tp)
        x = Tpm / Tmm
        e = mpmath.exp(-x)
        return [-(1 + e), e, Km * Tmm * (x - 1 + e), Km * Tmm * (1 - e - x * e)]


def _naive_theta(K: float, Tm: float, Tp: float) -> np.ndarray:
    x = Tp / Tm
    e = math.exp(-x)
    return np.array([-(1 + e), e, K * Tm * (x - 1 + e), K * Tm * (1 - e - x * e)])


# ---------------------------------------------------------------------------------------- zoh_theta


@pytest.mark.parametrize("x", np.logspace(-6, 1, 29))
def test_zoh_matches_scipy_cont2discrete_absolute(x: float) -> None:
    K = KA * KF / C
    Tm = T / x
    theta = zoh_theta(K, Tm, T)
    numd, dend, _ = cont2discrete(([K], [Tm, 1.0, 0.0]), T, method="zoh")
    numd = np.ravel(numd) / dend[0]
    dend = np.asarray(dend) / dend[0]
    # scipy goes through expm of a state-space model: accurate in absolute, not relative, terms
    assert abs(numd[0]) <= 5e-11 * K * T
    np.testing.assert_allclose(theta[:2], dend[1:], rtol=0, atol=1e-13)
    np.testing.assert_allclose(theta[2:], numd[1:], rtol=0, atol=5e-11 * K * T)


@pytest.mark.parametrize("x", X_GRID)
def test_zoh_relative_accuracy_against_mpmath(x: float) -> None:
    K, Tm = 0.0952, T / x
    theta = zoh_theta(K, Tm, T)
    ref = _mp_theta(K, Tm, T)
    for got, want in zip(theta, ref, strict=True):
        rel = abs((mpmath.mpf(float(got)) - want) / want)
        assert rel <= 1e-12, (x, float(got), float(want), float(rel))


def test_naive_closed_form_fails_the_relative_check() -> None:
    """The mpmath check is sharp enough to catch the cancellation the series avoids."""
    K, Tm = 0.0952, T / 1e-5
    naive = _naive_theta(K, Tm, T)
    ref = _mp_theta(K, Tm, T)
    rel_b1 = abs((mpmath.mpf(float(naive[2])) - ref[2]) / ref[2])
    assert rel_b1 > 1e-8


@pytest.mark.parametrize("x", np.logspace(-6, 1, 36))
def test_zoh_identities(x: float) -> None:
    K, Tm = 0.3, T / x
    a1, a2, b1, b2 = zoh_theta(K, Tm, T)
    assert abs(1.0 + a1 + a2) <= 4 * np.finfo(float).eps
    expected_sum = K * T * -math.expm1(-T / Tm)
    assert b1 + b2 == pytest.approx(expected_sum, rel=1e-13)
    assert b1 > 0.0
    assert b2 > 0.0
    assert 0.0 < a2 < 1.0


def test_zoh_default_rig_values() -> None:
    K, Tm = KA * KF / C, M / C
    theta = zoh_theta(K, Tm, T)
    x = T / Tm
    assert x == pytest.approx(0.21)
    e = math.exp(-0.21)
    assert theta[0] == pytest.approx(-(1 + e), rel=1e-15)
    assert theta[1] == pytest.approx(e, rel=1e-15)
    assert theta.dtype == np.float64
    assert theta.shape == (4,)


@pytest.mark.parametrize(
    ("K", "Tm", "Tp", "name"),
    [
        (0.0, 1e-3, 1e-3, "K"),
        (-1.0, 1e-3, 1e-3, "K"),
        (math.nan, 1e-3, 1e-3, "K"),
        (1.0, 0.0, 1e-3, "Tm"),
        (1.0, math.inf, 1e-3, "Tm"),
        (1.0, 1e-3, -1e-3, "T"),
        (1.0, 1e-3, math.inf, "T"),
        (1.0, 1e-300, 1e10, "T/Tm"),
    ],
)
def test_zoh_rejects_bad_inputs(K: float, Tm: float, Tp: float, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        zoh_theta(K, Tm, Tp)


# ------------------------------------------------------------------------- physical <-> (K, Tm)


def test_physical_to_KTm_paper_equations() -> None:
    gain, tm = physical_to_KTm(M, B, KA, KF, KBEMF)
    assert gain == pytest.approx(10.0 / 105.0, rel=1e-15)
    assert tm == pytest.approx(0.5 / 105.0, rel=1e-15)


def test_KTm_to_physical_inverts() -> None:
    K, Tm = physical_to_KTm(M, B, KA, KF, KBEMF)
    m, b = KTm_to_physical(K, Tm, KA, KF, KBEMF)
    assert m == pytest.approx(M, rel=1e-14)
    assert b == pytest.approx(B, rel=1e-13)


def test_KTm_to_physical_can_report_negative_b() -> None:
    # K larger than 1/Kbemf means less total damping than back-emf alone: b < 0
    m, b = KTm_to_physical(0.2, 1e-3, KA, KF, KBEMF)
    assert b == pytest.approx(10.0 / 0.2 - 100.0)
    assert b < 0
    assert m > 0


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((0.0, B, KA, KF, KBEMF), "m"),
        ((M, -1.0, KA, KF, KBEMF), "b"),
        ((M, B, 0.0, KF, KBEMF), "Ka"),
        ((M, B, KA, math.nan, KBEMF), "Kf"),
        ((M, B, KA, KF, -1.0), "Kbemf"),
        ((M, 0.0, KA, KF, 0.0), "damping"),
    ],
)
def test_physical_to_KTm_rejects_bad_inputs(args: tuple[float, ...], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        physical_to_KTm(*args)


# ------------------------------------------------------------------------------- theta_to_model


@pytest.mark.parametrize(
    ("m", "b", "Tp"),
    [(0.5, 5.0, 1e-3), (0.5, 5.0, 1e-4), (2.0, 0.5, 1e-3), (0.05, 20.0, 5e-3), (1.0, 0.0, 1e-3)],
)
def test_round_trip_physical_theta_model(m: float, b: float, Tp: float) -> None:
    K, Tm = physical_to_KTm(m, b, KA, KF, KBEMF)
    est = theta_to_model(zoh_theta(K, Tm, Tp), Tp, KA, KF, KBEMF)
    assert isinstance(est, ModelEstimate)
    assert est.valid, est.reason
    assert est.reason == ""
    assert math.isclose(est.K, K, rel_tol=1e-10)
    assert est.Tm == pytest.approx(Tm, rel=1e-10)
    assert est.m == pytest.approx(m, rel=1e-9)
    if b == 0.0:
        assert abs(est.b) <= 1e-9 * (b + KA * KF * KBEMF)
    else:
        assert est.b == pytest.approx(b, rel=1e-9)
    assert est.mismatch <= 1e-15
    assert est.e_from_a1 == pytest.approx(est.e_from_a2, rel=1e-15)


@settings(max_examples=300, deadline=None)
@given(
    m=st.floats(0.01, 20.0),
    b_over_c=st.floats(0.01, 0.99),
    kakf=st.floats(0.1, 100.0),
    c=st.floats(1.0, 1000.0),
    x=st.floats(1e-3, 5.0),
)
def test_round_trip_property(m: float, b_over_c: float, kakf: float, c: float, x: float) -> None:
    b = b_over_c * c
    Kbemf = (c - b) / kakf
    Ka, Kf = 1.0, kakf
    K, Tm = physical_to_KTm(m, b, Ka, Kf, Kbemf)
    Tp = x * Tm
    est = theta_to_model(zoh_theta(K, Tm, Tp), Tp, Ka, Kf, Kbemf)
    assert est.valid, est.reason
    assert est.m == pytest.approx(m, rel=1e-9)
    assert est.b == pytest.approx(b, rel=1e-9)


def test_negative_viscous_friction_flagged_but_KTm_kept() -> None:
    K, Tm = 0.2, 5e-3  # c = Ka Kf / K = 50 < Ka Kf Kbemf = 100
    est = theta_to_model(zoh_theta(K, Tm, T), T, KA, KF, KBEMF)
    assert not est.valid
    assert "negative viscous friction" in est.reason
    assert math.isclose(est.K, K, rel_tol=1e-12)
    assert est.Tm == pytest.approx(Tm, rel=1e-12)
    assert est.b < 0


@pytest.mark.parametrize(
    ("theta", "fragment"),
    [
        ([math.nan, 0.8, 1e-6, 1e-6], "non-finite"),
        ([-1.8, math.inf, 1e-6, 1e-6], "non-finite"),
        ([-1.0, 0.0, 1e-6, 1e-6], "a2"),
        ([-0.5, -0.5, 1e-6, 1e-6], "a2"),
        ([-2.0, 1.0, 1e-6, 1e-6], "a2"),
        ([-2.2, 1.2, 1e-6, 1e-6], "a2"),
        ([-1.8, 0.8, -1e-6, 1e-6], "b1 + b2"),
        ([-1.8, 0.8, -2e-6, 1e-6], "b1 + b2"),
        ([-1.8, 0.8, 0.0, 0.0], "b1 + b2"),
        ([-1.8, 0.8, 1e308, 1e308], "overflow"),
    ],
)
def test_degenerate_theta_flagged_with_nan(theta: list[float], fragment: str) -> None:
    est = theta_to_model(theta, T, KA, KF, KBEMF)
    assert not est.valid
    assert fragment in est.reason
    assert math.isnan(est.K)
    assert math.isnan(est.Tm)
    assert math.isnan(est.m)
    assert math.isnan(est.b)


def test_tiny_a2_does_not_raise() -> None:
    est = theta_to_model([-1.0, 1e-300, 1e-6, 1e-6], T, KA, KF, KBEMF)
    assert est.Tm == pytest.approx(-T / math.log(1e-300), rel=1e-14)
    assert math.isclose(est.K, 2e-6 / T, rel_tol=1e-14)


def test_mismatch_diagnostic_measures_pole_disagreement() -> None:
    theta = zoh_theta(KA * KF / C, M / C, T)
    theta[0] += 1e-4  # a1 no longer consistent with an integrator pole at z = 1
    est = theta_to_model(theta, T, KA, KF, KBEMF)
    assert est.mismatch == pytest.approx(1e-4, rel=1e-9)
    assert est.e_from_a1 == pytest.approx(est.e_from_a2 - 1e-4, rel=1e-12)


def test_theta_to_model_validation() -> None:
    with pytest.raises(ValueError, match="4 elements"):
        theta_to_model([1.0, 2.0, 3.0], T, KA, KF, KBEMF)
    with pytest.raises(ValueError, match="T"):
        theta_to_model([-1.8, 0.8, 1e-6, 1e-6], 0.0, KA, KF, KBEMF)
    with pytest.raises(ValueError, match="Ka"):
        theta_to_model([-1.8, 0.8, 1e-6, 1e-6], T, -1.0, KF, KBEMF)


# --------------------------------------------------------------------------------------- batch


def test_batch_matches_scalar_and_flags_degenerate_rows() -> None:
    rows = [zoh_theta(K, Tm, T) for K, Tm in [(0.1, 5e-3), (0.05, 1e-2), (1.0, 1e-4)]]
    bad = [
        [math.nan, 0.5, 1e-6, 1e-6],
        [-1.0, 0.0, 1e-6, 1e-6],
        [-2.0, 1.0, 1e-6, 1e-6],
        [-1.8, 0.8, -1e-6, 0.0],
    ]
    theta = np.vstack([*rows, *bad])
    K, Tm = theta_to_KTm_batch(theta, T)
    assert K.shape == Tm.shape == (7,)
    for i, row in enumerate(rows):
        est = theta_to_model(row, T, KA, KF, KBEMF)
        assert K[i] == pytest.approx(est.K, rel=1e-15)
        assert Tm[i] == pytest.approx(est.Tm, rel=1e-15)
    assert np.isnan(K[3:]).all()
    assert np.isnan(Tm[3:]).all()
    assert np.allclose(K[:3], [0.1, 0.05, 1.0], rtol=1e-10)
    assert np.allclose(Tm[:3], [5e-3, 1e-2, 1e-4], rtol=1e-10)


def test_batch_accepts_single_row_and_rejects_bad_shape() -> None:
    K, Tm = theta_to_KTm_batch(zoh_theta(0.1, 5e-3, T), T)
    assert K.shape == (1,)
    assert K[0] == pytest.approx(0.1, rel=1e-10)
    assert Tm[0] == pytest.approx(5e-3, rel=1e-10)
    with pytest.raises(ValueError, match="shape"):
        theta_to_KTm_batch(np.zeros((3, 5)), T)
