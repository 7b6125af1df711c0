r"""Controller copies for reference-driven RIVE instruments (``instrument="reference"``).

The estimator then generates its instruments from the reference ``r`` by simulating its current
model in closed loop with a *copy of the controller*, so that they depend on ``r`` only (the
option, the copy's smoothed model and its friction sign: "Instruments and options" in
:mod:`.config`; why, and how well it did: ``docs/ESTIMATORS.md``).  :class:`InstrumentController`
is what the estimator needs of such a copy; :class:`PIDInstrumentController` is the built-in one.
"""

from __future__ import annotations

import math
from typing import Protocol

from vcmrig.core.control import PID, PIDGains

__all__ = ["InstrumentController", "PIDInstrumentController"]


class InstrumentController(Protocol):
    """Copy of the servo controller used to generate reference-driven instruments.

    ``step(r, y)`` returns the command [V] computed at tick ``k`` from ``r(k)`` and ``y(k)`` [m];
    the estimator applies it one sample later (``u(k+1)``), as the real servo does.
    """

    def reset(self) -> None:
        """Clear the controller state (integrator, derivative, reference history)."""

    def step(self, r: float, y: float) -> float:
        """Command [V] from reference ``r`` and (simulated) position ``y`` [m]."""

    def set_model(self, K: float, Tm: float) -> None:
        """Latest model estimate for the feedforward (may be a no-op)."""


class PIDInstrumentController:
    r"""Built-in controller copy: the servo's PID (:class:`~vcmrig.core.control.PID`) + feedforward.

    The PID is the very class the servo uses (derivative on the error through ``v_ref``,
    back-calculation anti-windup); the feedforward is the model inverse
    :math:`u_{ff} = (T_m/K) a_r + v_r/K` with :math:`v_r, a_r` backward differences of ``r``
    (the servo evaluates the profile analytically with a lead, which the copy cannot know; the
    instruments only need to be correlated with the regressors, not identical).

    Parameters
    ----------
    gains : PIDGains
        Gains of the servo's PID.
    T : float
        Sample period [s].
    u_max : float
        Output saturation [V].
    feedforward : bool
        Add the model feedforward once :meth:`set_model` has been called.
    """

    def __init__(self, gains: PIDGains, T: float, u_max: float, feedforward: bool = True) -> None:
        self.T = T
        self._pid = PID(gains, T, -u_max, u_max)
        self.feedforward = feedforward
        self._kv = 0.0
        self._ka = 0.0
        self._r1: float | None = None
        self._r2: float | None = None

    def reset(self) -> None:
        """Zero the PID states; forget the reference history."""
        self._pid.reset(0.0)
        self._r1 = None
        self._r2 = None

    def set_model(self, K: float, Tm: float) -> None:
        """Feedforward gains :math:`1/K` [V s/m] and :math:`T_m/K` [V s^2/m]."""
        if K > 0.0 and Tm > 0.0 and math.isfinite(K) and math.isfinite(Tm):
            self._kv = 1.0 / K
            self._ka = Tm / K

    def step(self, r: float, y: float) -> float:
        """Command [V] computed from ``r(k)``, ``y(k)`` [m] (applied at ``k+1``)."""
        T = self.T
        if self._r1 is None:
            self._pid.reset(y)
        r1 = r if self._r1 is None else self._r1
        r2 = r1 if self._r2 is None else self._r2
        v_r = (r - r1) / T
        u_ff = 0.0
        if self.feedforward:
            u_ff = self._ka * (r - 2.0 * r1 + r2) / (T * T) + self._kv * v_r
        self._r2, self._r1 = r1, r
        return self._pid.step(r, y, u_ff, v_r)
