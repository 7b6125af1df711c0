"""A/B pre-check on the in-process loop (vcmrig.experiments.ab.ab_precheck) with the shipped
configuration: the old dashboard defaults would latch a following-error fault with PID only."""

from __future__ import annotations

import pytest
from vcmrig.experiments.ab import PRECHECK_MARGIN, ab_precheck, predict_max_error
from vcmrig.settings import load_settings

OFF = {"inertia": False, "viscous": False, "coulomb": False}


def _moves(duration: float) -> list[dict[str, float]]:
    return [{"target": 0.005, "duration": duration}, {"target": -0.005, "duration": duration}]


def test_old_defaults_are_refused_with_the_prediction() -> None:
    s = load_settings(environ={})
    assert s.controller.following_error_limit == pytest.approx(1e-3)
    with pytest.raises(ValueError, match=r"variant A \(compensation off, PID only\).*1\.0\d\d mm"):
        ab_precheck(s, {"compare": "compensation", "moves": _moves(0.05)}, 0.0)


def test_new_defaults_pass_with_margin_and_b_is_far_smaller() -> None:
    s = load_settings(environ={})
    out = ab_precheck(s, {"compare": "compensation", "moves": _moves(0.1)}, 0.0)
    pred = out["predicted_max_error"]
    assert out["checked"] and pred["A"] < 0.5 * PRECHECK_MARGIN * out["limit"]
    assert pred["B"] < 0.05 * pred["A"]


def test_estimator_comparisons_and_long_sequences_are_not_prechecked() -> None:
    s = load_settings(environ={})
    assert ab_precheck(s, {"compare": "estimator", "moves": _moves(0.05)}, 0.0)["checked"] is False
    long = [{"target": 0.001 * (i % 2), "duration": 1.0} for i in range(40)]
    out = ab_precheck(s, {"compare": "compensation", "moves": long}, 0.0)
    assert out["checked"] is False and "not pre-checked" in out["reason"]
    assert predict_max_error(s, long, 0.0, OFF) is None
