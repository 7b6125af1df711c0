"""Open-loop command ramps for the breakaway (Coulomb) test of the paper's Section II.

"The force required to compensate the coulomb friction is determined by injecting an open-loop
constant control signal to the motor until it just starts to move." A ramp slow enough to be
quasi-static is the practical form of that test: the command rises from ``u_start`` at ``rate``
until the position has moved ``travel`` from where the ramp began (or ``u_max``/``timeout``
is reached); :func:`vcmrig.core.friction.detect_breakaway` then finds the command at motion
onset in the recorded trace.

The servo (:class:`vcmrig.core.servo.ServoController`) runs a ramp in its ``openloop`` state:
the PID and the feedforward are bypassed, the travel trip stays armed, and at the end it holds
the position reached in closed loop (bumpless). Pure computation: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vcmrig.core.bounds import BOUNDS

__all__ = ["OpenLoopRamp", "ramp_command", "validate_ramp"]

#: Longest ramp accepted [s] (a guard against a typo in ``rate``).
MAX_RAMP_S = 60.0


@dataclass(frozen=True)
class OpenLoopRamp:
    """An open-loop command ramp.

    Parameters
    ----------
    direction : int
        +1 (positive command, motion towards +y) or -1.
    rate : float
        Ramp rate [V/s] (> 0). Slow enough that the mass is quasi-static at onset: the command
        overshoot while the first ``travel`` builds up is roughly
        ``rate * (6 travel m / (rate Ka Kf))^(1/3)``; :func:`detect_breakaway` removes most of
        it by fitting the onset.
    u_max : float
        Largest command magnitude [V] (> 0, at most the servo's ``u_max``).
    travel : float
        Stop once ``|y - y0| >= travel`` [m] (> 0): motion detected.
    u_start : float
        Command magnitude at the first sample [V] (0 <= u_start < u_max): skips the part of the
        ramp known to be below breakaway.
    timeout : float or None
        Give up after this long [s]; default: the ramp time to ``u_max`` plus 0.5 s.
    ramp_id : str or None
        Caller's id; generated (``'ol1'``, ...) when None.
    """

    direction: int
    rate: float
    u_max: float
    travel: float
    u_start: float = 0.0
    timeout: float | None = None
    ramp_id: str | None = None

    @property
    def duration(self) -> float:
        """Time limit of the ramp [s]."""
        if self.timeout is not None:
            return float(self.timeout)
        return (self.u_max - self.u_start) / self.rate + 0.5


def validate_ramp(ramp: OpenLoopRamp, u_limit: float) -> str:
    """Why ``ramp`` is invalid for a servo with output limit ``u_limit`` [V] ('' if valid)."""
    if ramp.direction not in (1, -1):
        return f"direction must be +1 or -1, got {ramp.direction!r}"
    for name, key in (("rate", "ramp_rate"), ("u_max", "u_max"), ("travel", "ramp_travel")):
        why = BOUNDS[key].reason(name, getattr(ramp, name))  # vcmrig.core.bounds
        if why:
            return why
    if ramp.u_max > u_limit:
        return f"u_max {ramp.u_max:g} V above the servo output limit {u_limit:g} V"
    if not (math.isfinite(ramp.u_start) and 0.0 <= ramp.u_start < ramp.u_max):
        return f"u_start must be in [0, u_max), got {ramp.u_start!r}"
    if ramp.timeout is not None:
        why = BOUNDS["ramp_timeout"].reason("timeout", ramp.timeout)
        if why:
            return why
    if ramp.duration > MAX_RAMP_S:
        return f"the ramp would take {ramp.duration:.3g} s > {MAX_RAMP_S:g} s (raise rate)"
    return ""


def ramp_command(ramp: OpenLoopRamp, i: int, T: float) -> float:
    """Command [V] at sample ``i`` (0 = first sample of the ramp) for sample period ``T`` [s].

    ``u(i) = direction * min(u_start + rate * i * T, u_max)``.
    """
    mag = ramp.u_start + ramp.rate * i * T
    mag = min(mag, ramp.u_max)
    return mag if ramp.direction > 0 else -mag
