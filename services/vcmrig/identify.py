"""``vcmrig identify``: offline identification from a recorded CSV (``t,u,y``, optional ``r``)."""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from vcmrig.core.estimators import PRESETS, EstimatorConfig, make_estimator, preset_config
from vcmrig.csvio import CsvFormatError, read_columns, uniform_period

#: ``--method`` names: the default (consistent in closed loop), plain RLS, the paper's RIVE, and
#: every other preset shipped by the core.
METHOD_ALIASES = {"default": "default", "rls": "rls", "rive": "rive_paper"}
MIN_ROWS = 20


def method_names() -> list[str]:
    return sorted(set(METHOD_ALIASES) | set(PRESETS))


def _config(method: str, lam: float | None) -> EstimatorConfig:
    preset = METHOD_ALIASES.get(method, method)
    if preset not in PRESETS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(method_names())}")
    over: dict[str, Any] = {}
    if lam is not None:
        over["lam"] = lam
    return preset_config(preset, name=method, **over)


def _f(x: float) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def identify_file(
    path: str | Path,
    method: str = "default",
    lam: float | None = None,
    Ka: float = 1.0,
    Kf: float = 10.0,
    Kbemf: float = 10.0,
) -> dict[str, Any]:
    """Identify ``theta``, ``K, Tm`` and ``m, b`` from a CSV record.

    Raises
    ------
    CsvFormatError
        Bad file (missing columns, non-numeric or non-finite values, non-uniform ``t``, too short).
    ValueError
        Bad method or parameters.
    """
    for name, v in (("ka", Ka), ("kf", Kf)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name} must be a positive number, got {v}")
    if not (math.isfinite(Kbemf) and Kbemf >= 0):
        raise ValueError(f"--kbemf must be a non-negative number, got {Kbemf}")
    cols = read_columns(path, ("t", "u", "y"), ("r",), min_rows=MIN_ROWS)
    T = uniform_period(cols["t"])
    cfg = _config(method, lam)
    notes: list[str] = []
    r = cols.get("r")
    if cfg.instrument == "reference" and r is None:
        cfg = replace(cfg, instrument="aux")
        notes.append(
            "no 'r' column: reference-driven instruments need the reference; "
            "used the auxiliary-model instrument instead"
        )
    est = make_estimator(cfg, T)
    n_steps = est.update_many(cols["y"], cols["u"], r)
    theta = np.asarray(est.theta, dtype=float)
    model = est.estimate(Ka, Kf, Kbemf)
    h = est.health
    out: dict[str, Any] = {
        "a1": _f(theta[0]),
        "a2": _f(theta[1]),
        "b1": _f(theta[2]),
        "b2": _f(theta[3]),
        "K": _f(model.K),
        "Tm": _f(model.Tm),
        "m": _f(model.m),
        "b": _f(model.b),
        "valid": bool(model.valid),
        "reason": model.reason,
        "method": method,
        "config": {
            k: v for k, v in cfg.__dict__.items() if not k.startswith("ref_") or r is not None
        },
        "file": str(path),
        "samples": int(cols["t"].shape[0]),
        "regression_steps": int(n_steps),
        "T": T,
        "Ts": est.Ts,
        "Ka": Ka,
        "Kf": Kf,
        "Kbemf": Kbemf,
        "coulomb_volts": _f(est.coulomb_volts) if cfg.coulomb else None,
        "coulomb_force": _f(est.coulomb_volts * Ka * Kf) if cfg.coulomb else None,
        "covariance_diag": [_f(v) for v in np.asarray(est.covariance_diag).tolist()],
        "model_mismatch": _f(model.mismatch),
        "health": asdict(h),
        "notes": notes,
    }
    return out


__all__ = ["CsvFormatError", "identify_file", "method_names"]
