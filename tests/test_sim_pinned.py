"""The in-process closed loop's outputs pinned bit for bit (issue 10, speed work).

Each case runs ``vcmrig simulate``'s loop (plant + servo + estimators) on a shipped scenario with
some settings and hashes everything it produces: every sample column, the state and move id of
every sample, the events, the estimators' parameter traces and the per-move metrics. The digests
were computed with the loop as it was before the per-step cost was cut (main at 3efb88a), so any
change of a number, however small, fails here.

A different CPU, libm or numpy build may round ``exp``/``tanh``/``log`` differently and change
the digests; on such a machine, recompute them from a commit before the speed work and compare
(``python tests/test_sim_pinned.py`` prints them).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest
from vcmrig.scenario import load_scenario
from vcmrig.settings import load_settings
from vcmrig.simulate import SimulationRun, run_scenario

ONE = [{"name": "default", "preset": "default"}]
WRONG = {"m": 0.3, "b": 3.0, "coulomb": 0.0}  # nominal model 40 % off: adaptation at work

# (case id, scenario, settings overrides)
CASES: list[tuple[str, str, dict[str, Any]]] = [
    ("default", "default", {}),
    ("default-one-estimator", "default", {"estimators": ONE}),
    (
        "discrete-wrong-model",
        "default",
        {
            "estimators": ONE,
            "model": WRONG,
            "compensation": {"discrete": True, "integrator_release": True},
        },
    ),
    ("payload-step", "payload_step", {}),
    ("coloured-noise-scurve", "coloured_noise", {"profile": {"kind": "scurve"}}),
    ("pid-only", "pid_only", {}),
    # a following-error fault mid-move: the loop runs on in the fault state, moves are refused
    ("fault", "default", {"estimators": ONE, "controller": {"following_error_limit": 3e-6}}),
    # a weak amplifier: saturated commands, back-calculation anti-windup at work
    ("saturating", "default", {"estimators": ONE, "plant": {"u_max": 1.5}}),
]

# Re-pinned 2026-12-20 after the one-allocator change (the schedule runner no longer names moves:
# "m0001" became the servo's "m1", and a request refused after a fault carries no id): every
# sample column, state, parameter trace and metric was checked equal, bit for bit, to the tree
# before it (7fc6099), and the events equal once those ids are mapped.
PINNED = {
    "default": "e106f08ddd490ce846037b5b51d4ab2cd103e9deb5ffb1955a41dd9e5ccd100c",
    "default-one-estimator": "b84541a63034e4c2030e0a8528f3f0ec855a5912ffdef7182bb7187660c9707f",
    "discrete-wrong-model": "146bc8f05e12da1bde0ce3be2e78587a8df93b8057e5922355297071e318147d",
    "payload-step": "6d2aa451c709830ebd28960670421715740384ac8b5ae6b5890dea008a6035b5",
    "coloured-noise-scurve": "097b52cdedf23ae6b2c7a644536812758ec73679848fa039f2815e229ebe11ec",
    "pid-only": "3c0f8b594444a2487172332ca38eb421a348450031304326217dcc6af6c7d9db",
    "fault": "c614eabcb2739b1529e51c184a20ee20e182b4262443f90fa2230b3f5a625e1f",
    "saturating": "b5212da45bf14d6fc3ac68d5e3603e510a09c971263e9340b4f3e88aa3b6f524",
}


def _update(h: Any, tag: str, arr: np.ndarray) -> None:
    a = np.ascontiguousarray(arr)
    h.update(f"{tag}:{a.dtype.str}:{a.shape}".encode())
    h.update(a.tobytes())


def digest(run: SimulationRun) -> str:
    """SHA-256 of everything a run produced (bit-exact floats)."""
    h = hashlib.sha256()
    res = run.result
    h.update(repr(res.T).encode())
    for key, col in res.columns().items():
        _update(h, key, col)
    h.update(repr(res.state).encode())
    h.update(repr(res.move_id).encode())
    h.update(repr(res.events).encode())
    for name in sorted(res.params):
        tr = res.params[name]
        for field in ("k", "K", "Tm", "m", "b", "valid", "theta"):
            _update(h, f"{name}.{field}", getattr(tr, field))
    h.update(repr(run.metrics).encode())
    return h.hexdigest()


def run_case(scenario: str, overrides: dict[str, Any]) -> SimulationRun:
    return run_scenario(load_settings(environ={}, **overrides), load_scenario(scenario))


@pytest.mark.parametrize(("case", "scenario", "overrides"), CASES, ids=[c[0] for c in CASES])
def test_closed_loop_outputs_are_pinned(
    case: str, scenario: str, overrides: dict[str, Any]
) -> None:
    run = run_case(scenario, overrides)
    assert digest(run) == PINNED[case]


def test_cases_exercise_what_they_say() -> None:
    """The fault and saturation cases really fault and saturate (else they pin nothing)."""
    fault = run_case("default", CASES[6][2]).result
    assert any(e["type"] == "fault" for e in fault.events)
    assert "fault" in fault.state
    sat = run_case("default", CASES[7][2]).result
    assert int(np.count_nonzero(np.abs(sat.u_cmd) == 1.5)) > 10  # the servo's command limit


def test_loop_reads_servo_output_fields_by_the_right_index() -> None:
    from vcmrig.core import sim
    from vcmrig.core.servo import ServoOutput

    fields = ServoOutput._fields
    assert (fields[sim._U], fields[sim._R], fields[sim._EVENTS]) == ("u", "r", "events")


if __name__ == "__main__":
    for case, scenario, overrides in CASES:
        print(f'    "{case}": "{digest(run_case(scenario, overrides))}",')
