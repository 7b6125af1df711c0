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

PINNED = {
    "default": "ea2a5c30c3cce999130625e7bdf86db5fd55076bf7b7619acc44575e869a8256",
    "default-one-estimator": "3dc2a1f01600761c93762ccc70658128f440b03503b4a43174bdcd4f39950654",
    "discrete-wrong-model": "bac41b8ab249a6f274bb655ae72e83c1841c4683bc9c43945d0db799f69cf13f",
    "payload-step": "7d12b89d827634e52a509375b6af1da77912689f1a21dc7a4d6cd9897c78d309",
    "coloured-noise-scurve": "d8bd32e5e72291cef14860aad1f750d925e97dcd50a4a51d38c7b17c4a0ec7f0",
    "pid-only": "957fcdd18a9171b5c2b3dbff559ff1dbd7ea028c72f531bf5b615f4583e24b81",
    "fault": "efae568bcde8bb367060cbf023d07bf9712ede331becfd403be87c6e3e6e056f",
    "saturating": "5b5de272d2d4b35177065939508bf1d66918fe5e862550e91ded80b31449874e",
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
