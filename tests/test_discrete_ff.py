"""Feedforward from the exact inverse of the discrete ZOH model (servo ``ff_discrete``) and the
integrator release at move start."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from vcmrig.core.control import FeedforwardParams, PIDGains, discrete_inverse_coefficients
from vcmrig.core.model import zoh_theta
from vcmrig.core.plant import PlantParams, VoiceCoilPlant
from vcmrig.core.servo import MoveRequest, ServoConfig, ServoController
from vcmrig.core.sim import PlannedMove, run_closed_loop

T = 1e-3
TRUE = FeedforwardParams.from_physical(0.5, 5.0, 1.0, 10.0, 10.0, Fc=0.0)


def _model_loop(cfg: ServoConfig, K: float, Tm: float, n: int = 140) -> np.ndarray:
    """Servo around the exact ZOH difference equation (one-sample delay); the error r - y."""
    a1, a2, b1, b2 = zoh_theta(K, Tm, T)
    s = ServoController(cfg, T, 0.0)
    assert s.request_move(MoveRequest(0.01, "cubic", duration=0.05), 0).accepted
    y = [0.0, 0.0]
    u = [0.0, 0.0]
    pending = 0.0
    errs = []
    for k in range(n):
        out = s.step(k, y[-1])
        errs.append(out.r - y[-1])
        u.append(pending)
        pending = out.u
        y.append(-a1 * y[-1] - a2 * y[-2] + b1 * u[-1] + b2 * u[-2])
    return np.asarray(errs)


@pytest.mark.parametrize("pid", [False, True], ids=["ff-only", "with-PID"])
def test_exact_inverse_tracks_the_zoh_model_exactly(pid: bool) -> None:
    gains = None if pid else PIDGains(kp=0.0, ki=0.0, kd=0.0)
    base = ServoConfig(nominal=TRUE, ff_coulomb=False, following_error_limit=0.0)
    if gains is not None:
        base = replace(base, gains=gains)
    disc = _model_loop(replace(base, ff_discrete=True), TRUE.K, TRUE.Tm)
    cont = _model_loop(base, TRUE.K, TRUE.Tm)
    assert np.abs(disc).max() < 1e-9  # exact at every sample
    assert np.abs(cont).max() > 0.2e-6  # the continuous inverse at the 1.5-sample lead is not


def test_zero_is_inside_the_unit_circle_and_the_coefficients_match_theta() -> None:
    for x in (0.01, 0.21, 1.0, 5.0):
        rho, cv, ca, radius = discrete_inverse_coefficients(0.1, T / x, T)
        _a1, a2, b1, b2 = zoh_theta(0.1, T / x, T)
        assert 0 < radius < 1 and rho == pytest.approx(b2 / b1)
        assert cv == pytest.approx((1 - a2) / b1) and ca == pytest.approx(a2 / b1)


def test_emulator_tracking_discrete_beats_continuous_without_noise() -> None:
    """The emulator (exact per-period integration, no friction or noise): the discrete inverse
    leaves only the PID's response to nothing, far below the continuous one."""
    pp = PlantParams(
        coulomb_pos=0.0, coulomb_neg=0.0, breakaway_pos=0.0, breakaway_neg=0.0,
        noise_sigma=0.0, encoder_resolution=0.0, T=T,
    )  # fmt: skip
    rms = {}
    for disc in (False, True):
        cfg = ServoConfig(nominal=TRUE, ff_coulomb=False, ff_discrete=disc)
        plant = VoiceCoilPlant(pp, np.random.default_rng(0))
        servo = ServoController(cfg, T, 0.0)
        moves = [PlannedMove(10, MoveRequest(0.01, "cubic", duration=0.05))]
        res = run_closed_loop(plant, servo, [], moves, 120, Ka=1.0, Kf=10.0, Kbemf=10.0)
        rms[disc] = float(np.sqrt(np.mean(res.error**2)))
    assert rms[True] < 0.02e-6
    assert rms[False] > 0.2e-6


def test_adaptive_parameters_reach_the_discrete_inverse() -> None:
    wrong = FeedforwardParams(TRUE.K * 0.6, TRUE.Tm * 0.6, 0.0)
    cfg = ServoConfig(
        nominal=wrong, ff_coulomb=False, ff_discrete=True, adaptive=True,
        gains=PIDGains(kp=0.0, ki=0.0, kd=0.0), following_error_limit=0.0,
    )  # fmt: skip
    s = ServoController(cfg, T, 0.0)
    s.request_move(MoveRequest(0.01, "cubic", duration=0.05), 0)
    before = s.step(0, 0.0), s.step(1, 0.0), s.step(2, 0.0)
    s2 = ServoController(cfg, T, 0.0)
    for _ in range(20):  # the guard wants a jump to persist
        s2.offer_params(TRUE.K, TRUE.Tm, 0.0)
    assert abs(s2.params_in_use.K - TRUE.K) < 1e-9 * TRUE.K, s2.guard.last_decision.reason
    s2.request_move(MoveRequest(0.01, "cubic", duration=0.05), 0)
    after = s2.step(0, 0.0), s2.step(1, 0.0), s2.step(2, 0.0)
    ref = ServoController(replace(cfg, nominal=TRUE, adaptive=False), T, 0.0)
    ref.request_move(MoveRequest(0.01, "cubic", duration=0.05), 0)
    exact = ref.step(0, 0.0), ref.step(1, 0.0), ref.step(2, 0.0)
    # the inverse follows the accepted estimate: the commands of the true-model servo
    assert [o.u for o in after] == pytest.approx([o.u for o in exact])
    assert abs(after[2].u - before[2].u) > 0.1 * abs(after[2].u)


def test_a_zero_too_close_to_the_circle_falls_back_to_the_continuous_inverse() -> None:
    common = {"nominal": TRUE, "ff_coulomb": False, "following_error_limit": 0.0}
    a = ServoController(ServoConfig(**common, ff_discrete=True, ff_discrete_max_zero=0.5), T)
    b = ServoController(ServoConfig(**common), T)
    for s in (a, b):
        s.request_move(MoveRequest(0.01, "cubic", duration=0.05), 0)
    for k in range(30):
        assert a.step(k, 0.0).u == b.step(k, 0.0).u
    with pytest.raises(ValueError, match="ff_discrete_max_zero"):
        ServoConfig(ff_discrete_max_zero=1.5)


def test_integrator_release_at_move_start_only_inside_the_stiction_band() -> None:
    ff = FeedforwardParams(TRUE.K, TRUE.Tm, 0.03)
    for held, released in ((0.02, True), (0.5, False)):
        s = ServoController(ServoConfig(nominal=ff, integrator_release=True), T, 0.0)
        s._pid.set_integrator(held)  # the state a stuck axis leaves behind
        s.step(0, 0.0)
        assert s.request_move(MoveRequest(0.001, "cubic", duration=0.05), 1).accepted
        s.step(1, 0.0)
        assert (s._pid.integrator == pytest.approx(0.0, abs=1e-3)) is released
    s = ServoController(ServoConfig(nominal=ff), T, 0.0)
    s.set_compensation(integrator_release=True, discrete=True)
    comp = s.status()["compensation"]
    assert comp["integrator_release"] is True and comp["discrete"] is True
