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
# Re-pinned 2026-12-25 when the default estimator got motion_gate = 3 (issue 12): the tree with
# the gate forced back to 0 on the default preset gave the previous eight digests unchanged, and
# the new ones are the same with the general kernel forced in place of the written-out one.
PINNED = {
    "default": "ee0fbeb3fc471b5151603b3e75f463b31a4eb62b633c97b5d2ca2e9ec1a17eac",
    "default-one-estimator": "9792af8affa09af8789d541595073000ba0b0435f8a36021c5c9bda35f3ec904",
    "discrete-wrong-model": "3e6fd713218d6e10acca3aa4fe4cd68c84af35f3cc0a6efdd8b59c9a785b688e",
    "payload-step": "cdd412c94333e9895db176e8fbac6c981a3d645d874fa886acd046e6be2ac60f",
    "coloured-noise-scurve": "b311ef479cac27856af1c84d7f6b1b35e9d64e5274e738471bc46825539caa95",
    "pid-only": "3eff705692c2299797bc46dab7d2b75f5e6ae30d6ac9313cf8baba4fbfef995c",
    "fault": "ce5547b59e771873ae15a3002b9fcef37313c965d84117385066fd9e13e520a2",
    "saturating": "8d1759acf24b1e00b6518f6c894fa668a036a3c6a21377bca3d47dfa3fea25a5",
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
