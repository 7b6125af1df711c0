"""Excitation signals (core/excitation.py) and the servo's excitation moves."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vcmrig.core.excitation import (
    ExcitationSpec,
    analysis_bins,
    crest_factor,
    excitation_signal,
    multisine,
    prbs,
)
from vcmrig.core.servo import MoveRequest, ServoConfig, ServoController

T = 1e-3


def test_multisine_lines_and_flat_amplitude() -> None:
    spec = ExcitationSpec(amplitude=1e-5, lines=0, f_lo=5, f_hi=50, period_samples=200)
    x, bins = multisine(spec, T)
    X = np.abs(np.fft.rfft(x)) * 2 / x.size
    assert np.allclose(X[bins], 1e-5, rtol=1e-9)
    off = np.setdiff1d(np.arange(X.size), bins)
    assert X[off].max() < 1e-15
    assert bins[0] == 1 and bins[-1] == 10  # 5 Hz .. 50 Hz on a 5 Hz grid


def test_schroeder_and_clipping_lower_the_crest_factor() -> None:
    base = {"amplitude": 1.0, "lines": 0, "f_lo": 1, "f_hi": 200, "period_samples": 1000}
    schroeder = crest_factor(multisine(ExcitationSpec(**base), T)[0])
    zero_phase = ExcitationSpec(**base, phases="random", seed=1)
    rnd = crest_factor(multisine(zero_phase, T)[0])
    tuned = crest_factor(multisine(ExcitationSpec(**base, crest_iterations=40), T)[0])
    assert schroeder < 2.0 < rnd
    assert tuned <= schroeder


def test_prbs_is_maximum_length() -> None:
    spec = ExcitationSpec(kind="prbs", amplitude=1.0, prbs_order=7, prbs_hold=1)
    x = prbs(spec)
    assert x.size == 127
    assert int(np.sum(x > 0)) == 64  # 2^(n-1) ones per period
    c = np.real(np.fft.ifft(np.abs(np.fft.fft(x)) ** 2))
    assert np.allclose(c[1:], -1.0, atol=1e-9)  # two-valued autocorrelation


def test_sweep_and_prbs_bins_in_band() -> None:
    for spec in (
        ExcitationSpec(kind="sweep", f_lo=5, f_hi=100),
        ExcitationSpec(kind="prbs", f_lo=5, f_hi=100),
    ):
        b = analysis_bins(spec, T)
        f = b / (spec.n_period * T)
        assert b.size > 10 and f.min() >= 5 and f.max() <= 100


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(["multisine", "sweep", "prbs"]),
    periods=st.integers(1, 4),
    settle=st.integers(1, 3),
)
def test_signal_starts_and_ends_at_rest(kind: str, periods: int, settle: int) -> None:
    spec = ExcitationSpec(
        kind=kind,
        periods=periods,
        settle_periods=settle,
        prbs_order=6,
        f_lo=20.0,
        f_hi=200.0,
        period_samples=200,
    )
    sig = excitation_signal(spec, T)
    assert sig.size == spec.n_total
    assert sig[0] == 0.0 and sig[-1] == 0.0
    n = spec.n_period
    one = sig[spec.measure_start : spec.measure_start + n]
    assert np.array_equal(one, sig[spec.measure_start + n * (periods - 1) :][:n])


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("kind", "chirp", "kind"),
        ("amplitude", -1.0, "amplitude"),
        ("f_hi", 900.0, "band"),
        ("f_lo", 0.5, "resolution"),
        ("periods", 0, "periods"),
        ("injection", "torque", "injection"),
    ],
)
def test_bad_specs_are_refused(field: str, value: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ExcitationSpec(**{field: value}).validate(T)  # type: ignore[arg-type]


def _servo() -> ServoController:
    return ServoController(ServoConfig(), T, 0.0)


def test_servo_runs_reference_and_command_excitation() -> None:
    for injection, amp in (("reference", 1e-5), ("command", 0.05)):
        servo = _servo()
        spec = ExcitationSpec(injection=injection, amplitude=amp, periods=1, settle_periods=1)
        dec = servo.request_move(MoveRequest(0.0, "excitation", excitation=spec), 0)
        assert dec.accepted, dec.reason
        sig = excitation_signal(spec, T)
        rs, us = [], []
        for k in range(sig.size + 3):
            out = servo.step(k, 0.0)
            rs.append(out.r)
            us.append(out.u_exc)
        got = np.asarray(rs if injection == "reference" else us)[1 : sig.size + 1]
        assert np.allclose(got, sig)


def test_servo_refuses_bad_excitation_and_changes_nothing() -> None:
    servo = _servo()
    before = servo.status()
    spec = ExcitationSpec()
    for req, why in (
        (MoveRequest(1e-3, "excitation", excitation=spec), "holds where it starts"),
        (MoveRequest(0.0, "excitation"), "specification"),
        (MoveRequest(0.0, "excitation", duration=1.0, excitation=spec), "no duration"),
        (MoveRequest(0.0, "excitation", excitation=ExcitationSpec(amplitude=0.01)), "soft limits"),
        (MoveRequest(0.0, "excitation", excitation=ExcitationSpec(f_hi=2000.0)), "band"),
    ):
        dec = servo.request_move(req, 0)
        assert not dec.accepted and why in dec.reason
    after = servo.status()
    assert after["queue_length"] == before["queue_length"] == 0
    assert after["state"] == "idle"
