"""The in-process closed loop: timing convention, determinism, adaptation through the guard."""

from __future__ import annotations

import numpy as np
import pytest
from vcmrig import build
from vcmrig.core.model import zoh_theta
from vcmrig.core.sim import PlannedMove, run_closed_loop
from vcmrig.scenario import load_scenario
from vcmrig.settings import load_settings
from vcmrig.simulate import plan_moves, run_scenario


def _linear_settings():  # no friction, no noise, no quantisation: the plant is exactly G(z)
    return load_settings(
        environ={},
        plant={"coulomb_pos": 0.0, "coulomb_neg": 0.0, "breakaway": 0.0, "encoder_resolution": 0.0},
        noise={"kind": "none", "sigma": 0.0},
        estimators=[{"name": "default", "preset": "default"}],
    )


def test_timing_convention_one_sample_delay_and_zoh() -> None:
    """y(k) depends on u(k-1), u(k-2) through the ZOH model; u(k) is the command computed at k-1."""
    s = _linear_settings()
    plant = build.build_plant(s)
    servo = build.build_servo(s)
    res = run_closed_loop(
        plant,
        servo,
        [],
        [PlannedMove(5, build.move_request(0.005, "cubic", 0.05))],
        200,
        Ka=1.0,
        Kf=10.0,
        Kbemf=10.0,
    )
    # one-sample computational delay: the applied command is the previous sample's output
    assert res.u[0] == 0.0
    np.testing.assert_allclose(res.u[1:], np.clip(res.u_cmd[:-1], -10, 10))
    a1, a2, b1, b2 = zoh_theta(s.plant.kf / (s.plant.b + 100.0), s.plant.m / 105.0, 1e-3)
    pred = -a1 * res.y[1:-1] - a2 * res.y[:-2] + b1 * res.u[1:-1] + b2 * res.u[:-2]
    np.testing.assert_allclose(res.y[2:], pred, atol=1e-12)
    assert np.max(np.abs(res.y)) > 0.004  # it really moved


def test_same_seed_same_samples_different_seed_differs() -> None:
    s = load_settings(environ={})
    sc = load_scenario("default")
    a = run_scenario(s, sc).result
    b = run_scenario(s, sc).result
    for key, col in a.columns().items():
        np.testing.assert_array_equal(col, b.columns()[key], err_msg=key)
    c = run_scenario(load_settings(environ={}, rig={"seed": 2}), sc).result
    assert not np.array_equal(a.y, c.y)


def test_moves_complete_and_track() -> None:
    s = load_settings(environ={})
    run = run_scenario(s, load_scenario("default"))
    n = run.result.n
    issued = [e for e in plan_moves(s, load_scenario("default")) if e.k_request < n]
    finished = [e for e in issued if e.k_end + 30 < n]
    done = [e for e in run.result.events if e["type"] == "move_done"]
    started = [e for e in run.result.events if e["type"] == "move_started"]
    assert len(started) == len(issued)
    assert len(done) >= len(finished) >= 7
    late = run.metrics[-4:]
    assert all(m["rms_error"] < 20e-6 for m in late), [m["rms_error"] for m in late]


def test_adaptation_only_through_guard_and_after_warmup() -> None:
    """A wrong nominal model gives large errors without adaptation and much smaller ones with it."""
    wrong = {"m": 0.3, "b": 3.0, "coulomb": 0.0}
    sc = load_scenario("default")
    fixed = run_scenario(
        load_settings(environ={}, model=wrong, compensation={"adaptive": False}), sc
    )
    adapt = run_scenario(
        load_settings(environ={}, model=wrong, compensation={"adaptive": True}), sc
    )
    e_fixed = np.mean([m["rms_error"] for m in fixed.metrics[-3:]])
    e_adapt = np.mean([m["rms_error"] for m in adapt.metrics[-3:]])
    assert e_adapt < 0.5 * e_fixed, (e_adapt, e_fixed)


def test_unknown_compensation_source_and_bad_counts() -> None:
    s = _linear_settings()
    with pytest.raises(ValueError, match="compensation_source"):
        run_closed_loop(
            build.build_plant(s),
            build.build_servo(s),
            [],
            [],
            10,
            Ka=1,
            Kf=10,
            Kbemf=10,
            compensation_source="nope",
        )
    with pytest.raises(ValueError, match="n_samples"):
        run_closed_loop(
            build.build_plant(s), build.build_servo(s), [], [], -1, Ka=1, Kf=10, Kbemf=10
        )


class _OfferLog(build.ServoController):
    """The real servo, noting before which step each estimate was offered."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.next_k = 0
        self.offers: list[tuple[int, int]] = []  # (step it precedes, sample it is from)

    def step(self, k, y):  # type: ignore[no-untyped-def]
        out = super().step(k, y)
        self.next_k = k + 1
        return out

    def offer_params(self, K, Tm, coulomb_volts=None, k=None):  # type: ignore[no-untyped-def]
        self.offers.append((self.next_k, k))
        return super().offer_params(K, Tm, coulomb_volts, k)


@pytest.mark.parametrize("delay", [0, 20, 37])
def test_params_delay_offers_estimate_of_j_before_step_j_plus_1_plus_delay(delay: int) -> None:
    s = load_settings(environ={})
    servo = _OfferLog(build.servo_config(s), s.rig.T)
    sc = load_scenario("default")
    plan = plan_moves(s, sc)
    moves = [
        PlannedMove(e.k_request, build.move_request(0.005, "cubic", e.duration)) for e in plan[:2]
    ]
    run_closed_loop(
        build.build_plant(s),
        servo,
        build.build_estimators(s),
        moves,
        600,
        Ka=s.plant.ka,
        Kf=s.plant.kf,
        Kbemf=s.plant.kbemf,
        params_every=20,
        params_delay=delay,
        compensation_source=s.compensation_source(),
    )
    assert servo.offers, "no estimate was offered"
    assert all(step == j + 1 + delay for step, j in servo.offers), servo.offers[:5]
    assert all((j + 1) % 20 == 0 for _, j in servo.offers)
    assert max(step for step, _ in servo.offers) < 600
    with pytest.raises(ValueError, match="params_delay"):
        run_closed_loop(
            build.build_plant(s), servo, [], [], 1, Ka=1, Kf=10, Kbemf=10, params_delay=-1
        )


def test_estimators_fed_in_blocks_equal_one_update_per_sample() -> None:
    """The loop gives the estimators their samples in blocks of params_every (update_many, as the
    runtime's estimator does); an estimator fed (y(k), u(k), r(k)) one sample at a time ends in
    the same state, and its estimates at the trace samples are the traced ones, bit for bit."""
    s = load_settings(environ={})
    sc = load_scenario("default")
    res = run_scenario(s, sc).result
    assert set(res.params) == {e.name for e in build.build_estimators(s)}
    u_seen = np.concatenate(([0.0], res.u_cmd[:-1]))  # the command computed at k - 1
    for est in build.build_estimators(s):
        tr = res.params[est.name]
        j = 0
        for k in range(res.n):
            est.update(float(res.y[k]), float(u_seen[k]), float(res.r[k]))
            if j < tr.k.size and tr.k[j] == k:
                e = est.estimate(s.plant.ka, s.plant.kf, s.plant.kbemf)
                assert (e.K, e.Tm, e.m, e.b) == (tr.K[j], tr.Tm[j], tr.m[j], tr.b[j]) or (
                    not e.valid and not tr.valid[j]
                )
                np.testing.assert_array_equal(est.theta, tr.theta[j])
                j += 1
        assert j == tr.k.size > 10
