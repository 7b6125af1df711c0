r"""On-line identification of the voice-coil model: RLS and RIVE (paper eqs. 6-12).

One concept per module; the public names are re-exported here. The design notes behind the
options and the figures measured on simulated experiments (bias and scatter of each option, the
default's accuracy) are in ``docs/ESTIMATORS.md``; the module docstrings say what is computed,
with which equations and units.

============================  =============================================================
module                        what it holds
============================  =============================================================
:mod:`.regression`            the sampled plant as the regression
                              :math:`y(k) = \phi^T(k)\,\theta + v(k)`, the recursion (standard
                              form), the dual-rate regression; :func:`regression_step`,
                              :func:`lifted_theta`
:mod:`.config`                :class:`EstimatorConfig` (every option, its units and
                              equations), :data:`PRESETS`, :data:`DEFAULT_ESTIMATOR`,
                              :data:`EXCITATION_VELOCITY`, :func:`preset_config`
:mod:`.instruments`           :class:`InstrumentController`, :class:`PIDInstrumentController`:
                              the controller copy of reference-driven instruments
:mod:`.recursive`             :class:`RecursiveEstimator` (scaling, health, the reference
                              implementation of every option), :class:`EstimatorHealth`,
                              :func:`make_estimator`
:mod:`.kernels`               the scalar fast path: ``KernelParams``, ``STATE_FIELDS``, the
                              general and the default preset's kernel, ``select_kernel``,
                              ``run_kernel4``
:mod:`.batch`                 ``BatchEstimator``: ``n`` estimators updated together with numpy
============================  =============================================================

Units are SI at the interface: positions [m], commands [V], time [s] (inside the estimator
positions are scaled, see :mod:`.recursive`).
"""

from vcmrig.core.estimators.config import (
    DEFAULT_ESTIMATOR,
    EXCITATION_VELOCITY,
    PRESETS,
    EstimatorConfig,
    preset_config,
)
from vcmrig.core.estimators.instruments import InstrumentController, PIDInstrumentController
from vcmrig.core.estimators.recursive import EstimatorHealth, RecursiveEstimator, make_estimator
from vcmrig.core.estimators.regression import lifted_theta, regression_step

__all__ = [
    "DEFAULT_ESTIMATOR",
    "EXCITATION_VELOCITY",
    "PRESETS",
    "EstimatorConfig",
    "EstimatorHealth",
    "InstrumentController",
    "PIDInstrumentController",
    "RecursiveEstimator",
    "lifted_theta",
    "make_estimator",
    "preset_config",
    "regression_step",
]
