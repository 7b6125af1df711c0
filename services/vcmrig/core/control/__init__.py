"""The servo's control laws, one concept per module; the public names are re-exported here.

============================  =============================================================
module                        what it holds
============================  =============================================================
:mod:`.pid`                   :class:`PID` (derivative on measurement, clamp /
                              back-calculation anti-windup), :class:`PIDGains`,
                              :data:`DEFAULT_GAINS`
:mod:`.feedforward`           :class:`Feedforward` (model inverse + Coulomb term),
                              :class:`FeedforwardParams`, :func:`discrete_inverse_coefficients`
:mod:`.guard`                 :class:`ParameterGuard`: on-line estimates checked before the
                              feedforward uses them
:mod:`.design`                :func:`design_pid` (discrete triple-pole placement with ZOH and
                              delay), :func:`closed_loop_poles`, :func:`loop_frequency_metrics`
============================  =============================================================

Everything here is pure: plain floats in the per-sample paths (:meth:`PID.step`,
:meth:`Feedforward.compute`), numpy only in the off-line design helpers. Units are SI: positions
[m], commands [V], time [s].
"""

from vcmrig.core.control.design import (
    PIDDesign,
    closed_loop_poles,
    design_pid,
    loop_frequency_metrics,
    propose_pid_gains,
)
from vcmrig.core.control.feedforward import (
    Feedforward,
    FeedforwardParams,
    discrete_inverse_coefficients,
)
from vcmrig.core.control.guard import GuardDecision, GuardSettings, ParameterGuard
from vcmrig.core.control.pid import DEFAULT_GAINS, PID, AntiWindup, PIDGains, PIDOutput

__all__ = [
    "DEFAULT_GAINS",
    "PID",
    "AntiWindup",
    "Feedforward",
    "FeedforwardParams",
    "GuardDecision",
    "GuardSettings",
    "PIDDesign",
    "PIDGains",
    "PIDOutput",
    "ParameterGuard",
    "closed_loop_poles",
    "design_pid",
    "discrete_inverse_coefficients",
    "loop_frequency_metrics",
    "propose_pid_gains",
]
