"""``vcmrig identify``: offline identification from a recorded CSV (``t,u,y``, optional ``r``).

The default method is ``clriv`` (:mod:`vcmrig.core.offline`): closed-loop refined instrumental
variables with instruments from ``r`` through an estimated copy of the loop -- the most accurate
offline method on the generated family of ``bench/bench_ident.py``.  The on-line estimators stay
selectable (``online`` = the on-line default, ``rls``, ``rive`` = the paper's RIVE, and every core
preset).  The API's own CSV export (``state.u``, ``state.y``, ``status.r``) is read as is;
``columns`` maps other tools' column names.
"""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from vcmrig.core.estimators import PRESETS, EstimatorConfig, make_estimator, preset_config
from vcmrig.core.offline import identify_batch
from vcmrig.csvio import (
    API_EXPORT_COLUMNS,
    CsvFormatError,
    parse_mapping,
    read_columns,
    read_header,
    uniform_period,
)

#: The offline default.
OFFLINE = "clriv"
#: Coulomb feedforward [V] in the record's controller above which ``default`` uses the on-line
#: default instead of ``clriv`` (``--method clriv`` never switches); PID-only records fit ~0 V,
#: feedforward ones 0.015-0.03 V.
FF_DETECT_V = 2e-3
#: ``--method`` names: the offline default, the on-line default (``online``), plain RLS, the
#: paper's RIVE, and every other preset shipped by the core.
METHOD_ALIASES = {"default": OFFLINE, "online": "default", "rls": "rls", "rive": "rive_paper"}
MIN_ROWS = 20
_KEYS = ("t", "u", "y", "r")


def method_names() -> list[str]:
    return sorted(set(METHOD_ALIASES) | set(PRESETS) | {OFFLINE})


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


def resolve_columns(path: str | Path, columns: str | None) -> tuple[dict[str, str], list[str]]:
    """Column mapping for ``path``: explicit ``columns``, else plain names, else the API export.

    Returns the mapping (identification name -> file column) and notes on what was assumed.

    Raises
    ------
    CsvFormatError
        Bad mapping text or unknown names in it.
    """
    notes: list[str] = []
    mapping: dict[str, str] = {}
    if columns:
        mapping = parse_mapping(columns)
        bad = sorted(set(mapping) - set(_KEYS))
        if bad:
            raise CsvFormatError(
                f"column mapping: unknown name(s) {', '.join(bad)}; use {', '.join(_KEYS)}"
            )
    header = read_header(path)
    if not all(mapping.get(c, c) in header for c in ("u", "y")):
        api = {k: v for k, v in API_EXPORT_COLUMNS.items() if k not in mapping}
        if all(api.get(c, mapping.get(c)) in header for c in ("u", "y")):
            mapping = {**api, **mapping}
            notes.append(
                "read the API's CSV export: "
                + ", ".join(f"{k} = {v}" for k, v in mapping.items() if v in header)
            )
    return mapping, notes


def identify_file(
    path: str | Path,
    method: str = "default",
    lam: float | None = None,
    Ka: float = 1.0,
    Kf: float = 10.0,
    Kbemf: float = 10.0,
    columns: str | None = None,
) -> dict[str, Any]:
    """Identify ``theta``, ``K, Tm`` and ``m, b`` (with one-sigma uncertainties) from a CSV.

    Raises
    ------
    CsvFormatError
        Bad file (missing columns, non-numeric or non-finite values, non-uniform ``t``, too short)
        or bad column mapping.
    ValueError
        Bad method or parameters.
    """
    for name, v in (("ka", Ka), ("kf", Kf)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name} must be a positive number, got {v}")
    if not (math.isfinite(Kbemf) and Kbemf >= 0):
        raise ValueError(f"--kbemf must be a non-negative number, got {Kbemf}")
    offline = METHOD_ALIASES.get(method, method) == OFFLINE
    cfg = None if offline else _config(method, lam)
    if offline and lam is not None:
        raise ValueError("--lambda applies to the on-line methods only (the offline one is batch)")
    mapping, notes = resolve_columns(path, columns)
    cols = read_columns(path, ("t", "u", "y"), ("r",), min_rows=MIN_ROWS, mapping=mapping)
    T = uniform_period(cols["t"])
    r = cols.get("r")
    base: dict[str, Any] = {
        "method": method,
        "file": str(path),
        "samples": int(cols["t"].shape[0]),
        "columns": {k: mapping.get(k, k) for k in cols},
        "T": T,
        "Ka": Ka,
        "Kf": Kf,
        "Kbemf": Kbemf,
    }
    if offline:
        off = _offline(cols, r, T, Ka, Kf, Kbemf, base, notes)
        cff = off.get("coulomb_feedforward")
        if method == "default" and cff is not None and abs(cff) > FF_DETECT_V:
            # measured on the family (bench_ident ff_on, heavy_ff_on): with a Coulomb
            # feedforward in the loop clriv's b is off by up to ~34 %, the on-line default's
            # (friction sign from r) by < 10 %: use that one and say so
            # with feedforward the axis tracks r closely: the reference sign is the right one
            cfg = replace(_config("online", None), sign_source="reference")
            notes = [
                *notes,
                f"the record's controller has a Coulomb feedforward ({cff:.3g} V): used the "
                f"on-line default (clriv gave m = {off['m']:.4g} kg, b = {off['b']:.4g} N s/m, "
                "b biased on such records)",
            ]
            base = {**base, "offline_estimate": {k: off[k] for k in ("K", "Tm", "m", "b")}}
        else:
            return off
    assert cfg is not None
    if cfg.instrument == "reference" and r is None:
        cfg = replace(cfg, instrument="aux")
        notes.append(
            "no 'r' column: reference-driven instruments need the reference; "
            "used the auxiliary-model instrument instead"
        )
    if r is None:
        notes.append("no 'r' column: assumed open loop (u independent of the measurement noise)")
    est = make_estimator(cfg, T)
    n_steps = est.update_many(cols["y"], cols["u"], r)
    theta = np.asarray(est.theta, dtype=float)
    model = est.estimate(Ka, Kf, Kbemf)
    sig = est.sigma(Ka, Kf, Kbemf)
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
        "sigma": {k: _f(v) for k, v in sig.items()},
        "valid": bool(model.valid),
        "reason": model.reason,
        **base,
        "config": {
            k: v for k, v in cfg.__dict__.items() if not k.startswith("ref_") or r is not None
        },
        "regression_steps": int(n_steps),
        "Ts": est.Ts,
        "coulomb_volts": _f(est.coulomb_volts) if cfg.coulomb else None,
        "coulomb_force": _f(est.coulomb_volts * Ka * Kf) if cfg.coulomb else None,
        "covariance_diag": [_f(v) for v in np.asarray(est.covariance_diag).tolist()],
        "model_mismatch": _f(model.mismatch),
        "health": asdict(h),
        "notes": notes,
    }
    return out


def _offline(
    cols: dict[str, np.ndarray],
    r: np.ndarray | None,
    T: float,
    Ka: float,
    Kf: float,
    Kbemf: float,
    base: dict[str, Any],
    notes: list[str],
) -> dict[str, Any]:
    res = identify_batch(cols["y"], cols["u"], r, T, Ka, Kf, Kbemf)
    notes = notes + res.notes
    th = res.theta
    return {
        "a1": _f(th[0]),
        "a2": _f(th[1]),
        "b1": _f(th[2]),
        "b2": _f(th[3]),
        "K": _f(res.K),
        "Tm": _f(res.Tm),
        "m": _f(res.m),
        "b": _f(res.b),
        "sigma": {
            "K": _f(res.sigma_K),
            "Tm": _f(res.sigma_Tm),
            "m": _f(res.sigma_m),
            "b": _f(res.sigma_b),
            "coulomb_force": _f(res.sigma_coulomb_volts * Ka * Kf),
        },
        "valid": bool(res.valid),
        "reason": res.reason,
        **base,
        "config": {"method": OFFLINE, "instruments": res.instruments, "coulomb": True},
        "instruments": res.instruments,
        "controller_fit_r2": _f(res.controller_fit) if r is not None else None,
        "iterations": res.iterations,
        "regression_steps": int(cols["t"].shape[0]) - 2,
        "Ts": T,
        "coulomb_volts": _f(res.coulomb_volts),
        "coulomb_force": _f(res.coulomb_volts * Ka * Kf),
        "coulomb_feedforward": _f(res.coulomb_feedforward),
        "residual_rms": _f(res.residual_rms),
        "notes": notes,
    }


__all__ = ["CsvFormatError", "identify_file", "method_names", "resolve_columns"]
