"""The experiments' capture and analysis helpers on real ``controller/status`` messages (the
procedures themselves run on the operator stack: tests/api/test_api_stack.py)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from vcmrig.core import friction as fr
from vcmrig.experiments.capture import STALL_AGE, Capture, capture_metrics, mean_metrics
from vcmrig.experiments.friction import note_disturbed, sweep_point
from vcmrig.experiments.stack import AtRest, ExperimentError
from vcmrig.runtime import messages as m

T = 1e-3


def _status(k: int, state: str, move_id: str, r: float = 0.0, age: int = 0) -> m.ControllerStatus:
    zero = dict.fromkeys(
        ("v_ref", "a_ref", "error", "u", "u_pid", "u_p", "u_i", "u_d", "u_ff", "u_ff_inertia",
         "u_ff_viscous", "u_ff_coulomb"),
        0.0,
    )  # fmt: skip
    return m.ControllerStatus(
        k=k, t=k * T, y=r, r=r, saturated=False, move_id=move_id, state=state,
        command_age=age, **zero,
    )  # fmt: skip


def _capture(rows: list[tuple[str, str]]) -> Capture:
    cap = Capture()
    for k, (state, mid) in enumerate(rows):
        cap(_status(k, state, mid, r=1e-3 * k))
    return cap


ROWS = [("idle", ""), ("moving", "m1"), ("moving", "m1"), ("settling", "m1"), ("settling", "m1")]
ROWS += [("idle", "m1"), ("moving", "m2")]


def test_select_bounds_one_move_by_its_states() -> None:
    data = _capture(ROWS).select("m1")
    assert data["k"].tolist() == [1, 2, 3, 4, 5, 6]  # from its first row to the capture's end
    assert int(data["i_ref_end"][0]) == 2  # the first settling row: the reference has ended
    assert int(data["i_end"][0]) == 4  # the first row not moving/settling m1
    assert data["state"].tolist()[:2] == ["moving", "moving"]
    assert _capture(ROWS).select("nope") == {}


def test_wait_through_sees_the_row_or_times_out() -> None:
    cap = _capture(ROWS)
    assert asyncio.run(cap.wait_through(6, timeout=1.0))
    assert not asyncio.run(cap.wait_through(7, timeout=0.05))


def test_metrics_of_too_few_samples_say_so() -> None:
    cap = _capture([("moving", "m1")])
    assert capture_metrics(cap.select("m1"), 1e-3, T, 1e-5) == {"error": "no samples captured"}
    assert capture_metrics({}, 1e-3, T, 1e-5) == {"error": "no samples captured"}
    got = capture_metrics(_capture(ROWS).select("m1"), 5e-3, T, 1e-5)
    assert "rms_error" in got and got["rms_error"] == 0.0  # y = r on every row


def test_means_skip_missing_and_non_finite_values() -> None:
    rows = [{"rms_error": 1.0, "final_error": -2.0}, {"rms_error": float("nan")}, {"x": 1}]
    got = mean_metrics(rows)
    assert got["rms_error"] == 1.0 and got["final_error"] == 2.0 and got["max_error"] is None


def test_a_stalled_run_is_noted_disturbed() -> None:
    disturbed: list[dict[str, object]] = []
    note_disturbed(disturbed, {"speed": 0.1}, "m1", {"max_command_age": STALL_AGE - 1})
    note_disturbed(disturbed, {"speed": 0.2}, "m2", {"max_command_age": STALL_AGE})
    note_disturbed(disturbed, {"speed": 0.3}, "m3", {})
    assert disturbed == [{"speed": 0.2, "move_id": "m2", "max_command_age": STALL_AGE}]


def test_a_sweep_point_with_rows_missing_is_refused() -> None:
    plan = fr.velocity_sweep_plan([0.05], (-0.011, 0.011), 2.0, margin=1e-3)
    seg = plan.segments[0]
    cap = Capture()
    for k in [*range(0, 100), *range(103, 400)]:  # three rows lost
        cap(_status(k, "moving", "m1", r=seg.start + seg.velocity * k * T))
    with pytest.raises(ExperimentError, match=r"rows missing from the capture \(3 samples\)"):
        sweep_point(cap.select("m1"), seg, T)
    with pytest.raises(ExperimentError, match="no samples captured"):
        sweep_point({}, seg, T)
    data = cap.select("m1")
    assert np.diff(data["k"]).max() == 4


def test_at_rest_needs_the_servo_idle_and_the_axis_still_for_the_whole_window() -> None:
    """The breakaway ramps start from rest (Stack.wait_at_rest): an axis coasting back after the
    previous ramp, or a servo not idle, restarts the window; noise within the band does not."""
    rest = AtRest(band=6e-6, samples=50)
    k = 0
    for y in np.linspace(36e-6, 0.0, 40):  # coasting back, idle: 0.9 um per sample ...
        rest(_status(k, "idle", "", r=float(y)))
        k += 1
    assert not rest.done and rest.n < 10  # ... re-anchors every few samples
    rest(_status(k, "openloop", "ol1", r=0.0))  # not idle: the window starts again
    k += 1
    rng = np.random.default_rng(0)
    for _ in range(50):  # idle and still (1 um noise, band 6 um): done at the 50th sample
        assert not rest.done
        rest(_status(k, "idle", "", r=float(rng.normal(0.0, 1e-6))))
        k += 1
    assert rest.done
