"""The servo's control laws (being split into one module per concept; see ``pid.py``)."""

from vcmrig.core.control.pid import (
    DEFAULT_GAINS,
    PID,
    AntiWindup,
    Feedforward,
    FeedforwardParams,
    GuardDecision,
    GuardSettings,
    ParameterGuard,
    PIDDesign,
    PIDGains,
    PIDOutput,
    closed_loop_poles,
    design_pid,
    discrete_inverse_coefficients,
    loop_frequency_metrics,
    propose_pid_gains,
)

__all__ = [
    "DEFAULT_GAINS",
    "PID",
    "AntiWindup",
    "Feedforward",
    "FeedforwardParams",
    "GuardDecision",
    "GuardSettings",
    "ParameterGuard",
    "PIDDesign",
    "PIDGains",
    "PIDOutput",
    "closed_loop_poles",
    "design_pid",
    "discrete_inverse_coefficients",
    "loop_frequency_metrics",
    "propose_pid_gains",
]
