"""The conformance tool's saturation burst (``runtime/conformance._Burst``) against simulated
rigs: a prompt one, and one on a stalled host whose answers arrive in bunches of which it applies
only the newest (the case where a fixed 3 + 3 sample burst was never applied and the check
failed with "the burst never showed the saturated flag")."""

from __future__ import annotations

import pytest
from vcmrig.runtime import messages as m
from vcmrig.runtime.conformance import _Burst

U = 10.0


def _run(burst: _Burst, delay: int, bunch: int, n: int = 200) -> list[tuple[int, float]]:
    """Ticks of a rig whose answers arrive ``delay`` samples late, ``bunch`` at a time; it
    applies the newest answer that has arrived (holds it otherwise). Returns (ck, u) per tick."""
    answers: dict[int, float] = {}
    out = []
    ck = -1
    for k in range(n):
        arrived = [j for j in answers if j <= k - delay and (k - delay) % bunch == 0]
        if arrived:
            ck = max(arrived)
        u = max(-U, min(U, answers[ck])) if ck >= 0 else 0.0
        st = m.RigState(k=k, t=k * 1e-3, y=0.0, u=u, flags=0, ck=ck)
        burst.observe(st)
        answers[k] = burst(k)
        out.append((ck, u))
    return out


@pytest.mark.parametrize(("delay", "bunch"), [(1, 1), (2, 1), (5, 7), (12, 25)])
def test_the_burst_is_applied_and_balanced_however_late_the_answers(delay: int, bunch: int) -> None:
    burst = _Burst(U)
    ticks = _run(burst, delay, bunch)
    plus = sum(1 for _, u in ticks if u == U)
    minus = sum(1 for _, u in ticks if u == -U)
    assert plus >= 3 and minus >= 3, (plus, minus)
    assert burst.phase == 2
    # balanced up to the answers in flight at the switch (one bunch of held samples)
    assert abs(plus - minus) <= bunch + delay, (plus, minus)
    assert ticks[-1][1] == 0.0  # and it ends at zero


def test_a_rig_that_never_applies_ends_the_burst() -> None:
    burst = _Burst(U, max_answers=20)
    for k in range(100):
        burst.observe(m.RigState(k=k, t=0.0, y=0.0, u=0.0, flags=0, ck=-1))
        burst(k)
    assert burst.phase == 2 and len(burst.answered[0]) == 20 and not burst.answered[1]
