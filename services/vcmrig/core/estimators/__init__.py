"""On-line identification of the voice-coil model (RLS and RIVE); the public names are
re-exported here.

The package is being split into one module per concept: for now :mod:`.recursive` holds the
former ``core/estimators.py`` and :mod:`.kernels` the former ``core/estimators_fast.py``.
"""

from vcmrig.core.estimators.recursive import (
    DEFAULT_ESTIMATOR,
    EXCITATION_VELOCITY,
    PRESETS,
    EstimatorConfig,
    EstimatorHealth,
    InstrumentController,
    PIDInstrumentController,
    RecursiveEstimator,
    lifted_theta,
    make_estimator,
    preset_config,
    regression_step,
)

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
