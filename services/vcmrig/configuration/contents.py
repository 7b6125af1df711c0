"""The configuration document: what it holds, its validation, canonical JSON, hash and diff.

A configuration is what the operator can change at run time through the request queryables::

    {"schema": 1,
     "gains":        {"kp", "ki", "kd", "d_filter_tau", "kaw" (floats), "anti_windup"},
     "compensation": {"inertia", "viscous", "coulomb", "adaptive", "discrete",
                      "integrator_release" (bools), "source" (estimator name)},
     "profile":      {"kind", "duration" [s]},
     "estimators":   {"<name>": {every field of vcmrig.core.estimators.EstimatorConfig but
                                 ``name`` and ``theta0`` (an initial value, not a setting)}}}

Every field is present (a configuration is complete) and typed: floats are floats (``3000``
becomes ``3000.0``), so two documents that mean the same have the same canonical JSON (keys sorted,
no blanks, shortest round-trip floats) and the same sha256 :func:`content_hash`. The contents read
back from a running controller and estimator (:func:`from_status`) and a saved version use the one
normal form, so a recorded move's hash equals the hash of the saved version it ran with.

Pure: no Zenoh, no files, no clock.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from collections.abc import Mapping
from typing import Any, Final, Literal

from vcmrig.core.bounds import BOUNDS
from vcmrig.core.control import PIDGains
from vcmrig.core.estimators import EstimatorConfig
from vcmrig.core.profiles import PROFILE_KINDS

SCHEMA: Final = 1
Kind = Literal["float", "optfloat", "int", "bool", "str"]

GAINS: Final[dict[str, Kind]] = {
    "kp": "float",
    "ki": "float",
    "kd": "float",
    "d_filter_tau": "float",
    "kaw": "float",
    "anti_windup": "str",
}
COMPENSATION: Final[dict[str, Kind]] = {
    "inertia": "bool",
    "viscous": "bool",
    "coulomb": "bool",
    "adaptive": "bool",
    "discrete": "bool",
    "integrator_release": "bool",
    "source": "str",
}
PROFILE: Final[dict[str, Kind]] = {"kind": "str", "duration": "float"}
#: EstimatorConfig fields that are not part of a configuration
ESTIMATOR_EXCLUDED: Final = frozenset({"name", "theta0"})
ANTI_WINDUP: Final = ("clamp", "backcalc", "none")
NAME_RE: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
#: names that are routes or references, not configurations
RESERVED: Final = frozenset({"current", "diff", "latest", "recorded"})
_ESTIMATOR_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def _estimator_fields() -> dict[str, Kind]:
    out: dict[str, Kind] = {}
    for f in dataclasses.fields(EstimatorConfig):
        if f.name in ESTIMATOR_EXCLUDED:
            continue
        d = f.default
        kind: Kind
        if d is None:
            kind = "optfloat"
        elif isinstance(d, bool):
            kind = "bool"
        elif isinstance(d, int):
            kind = "int"
        elif isinstance(d, float):
            kind = "float"
        else:
            kind = "str"
        out[f.name] = kind
    return out


ESTIMATOR: Final[dict[str, Kind]] = _estimator_fields()
SECTIONS: Final[dict[str, dict[str, Kind]]] = {
    "gains": GAINS,
    "compensation": COMPENSATION,
    "profile": PROFILE,
}


class ConfigError(ValueError):
    """A configuration request that cannot be served; ``status`` is the HTTP status it maps to
    (422 invalid contents, 404 unknown name or version, 409 cannot be applied to this stack,
    503 a process is not answering). The message names the field or the reason."""

    status = 422

    def __init__(self, message: str, status: int | None = None, **extra: Any) -> None:
        super().__init__(message)
        if status is not None:
            self.status = status
        self.extra = extra


def _typed(path: str, kind: Kind, value: Any) -> Any:
    """``value`` in the normal form of ``kind`` (ConfigError naming ``path`` otherwise)."""
    if kind in ("float", "optfloat"):
        if value is None and kind == "optfloat":
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            none = " or null" if kind == "optfloat" else ""
            raise ConfigError(f"{path}: expected a number{none}, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return x
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return int(value)
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if not isinstance(value, str):
        raise ConfigError(f"{path}: expected a string, got {value!r}")
    return value


def _section(path: str, spec: Mapping[str, Kind], value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{path}: expected an object with {', '.join(spec)}")
    unknown = sorted(str(k) for k in value if k not in spec)
    if unknown:
        raise ConfigError(f"{path}: unknown field(s) {', '.join(unknown)}")
    missing = [k for k in spec if k not in value]
    if missing:
        raise ConfigError(f"{path}: missing field(s) {', '.join(missing)}")
    return {k: _typed(f"{path}.{k}", kind, value[k]) for k, kind in spec.items()}


def coerce(doc: Any) -> dict[str, Any]:
    """``doc`` in the normal form (types and structure only; see :func:`normalize`)."""
    if not isinstance(doc, Mapping):
        raise ConfigError("a configuration is an object with schema, " + ", ".join(SECTIONS))
    expected = {"schema", *SECTIONS, "estimators"}
    unknown = sorted(str(k) for k in doc if k not in expected)
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(unknown)}")
    missing = [k for k in ("schema", *SECTIONS, "estimators") if k not in doc]
    if missing:
        raise ConfigError(f"missing section(s) {', '.join(missing)}")
    if doc["schema"] != SCHEMA or isinstance(doc["schema"], bool):
        raise ConfigError(f"schema: this vcmrig reads schema {SCHEMA}, got {doc['schema']!r}")
    out: dict[str, Any] = {"schema": SCHEMA}
    for name, spec in SECTIONS.items():
        out[name] = _section(name, spec, doc[name])
    ests = doc["estimators"]
    if not isinstance(ests, Mapping):
        raise ConfigError("estimators: expected an object {name: settings}")
    out["estimators"] = {}
    for est_name in sorted(ests, key=str):
        if not isinstance(est_name, str) or not _ESTIMATOR_NAME.match(est_name):
            raise ConfigError(
                f"estimators: invalid estimator name {est_name!r} (1-64 letters, digits, _ or -)"
            )
        out["estimators"][est_name] = _section(f"estimators.{est_name}", ESTIMATOR, ests[est_name])
    return out


def validate(doc: Mapping[str, Any], period: float | None = None) -> None:
    """Physical bounds and choices of a coerced document (ConfigError naming the field).

    ``period`` [s]: the controller's sample period, for the back-calculation stability condition
    ``kaw T <= 1``."""
    g = doc["gains"]
    for name in ("kp", "ki", "kd", "d_filter_tau", "kaw"):
        why = BOUNDS[name].reason(f"gains.{name}", g[name])
        if why:
            raise ConfigError(why)
    if g["anti_windup"] not in ANTI_WINDUP:
        raise ConfigError(
            f"gains.anti_windup must be one of {', '.join(ANTI_WINDUP)}, got {g['anti_windup']!r}"
        )
    try:
        PIDGains(**g)
    except ValueError as exc:
        raise ConfigError(f"gains: {exc}") from exc
    if period is not None and g["anti_windup"] == "backcalc" and g["kaw"] * period > 1.0:
        raise ConfigError(
            f"gains.kaw: kaw T must be <= 1 (kaw = {g['kaw']:g} 1/s, T = {period:g} s)"
        )
    p = doc["profile"]
    if p["kind"] not in PROFILE_KINDS:
        raise ConfigError(
            f"profile.kind must be one of {', '.join(PROFILE_KINDS)}, got {p['kind']!r}"
        )
    why = BOUNDS["duration"].reason("profile.duration", p["duration"])
    if why:
        raise ConfigError(why)
    source = doc["compensation"]["source"]
    if source and source not in doc["estimators"]:
        known = ", ".join(doc["estimators"]) or "none"
        raise ConfigError(
            f"compensation.source {source!r} is not one of the configuration's estimators ({known})"
        )
    for est_name, fields in doc["estimators"].items():
        try:
            EstimatorConfig(name=est_name, **fields)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"estimators.{est_name}: {exc}") from exc


def normalize(doc: Any, period: float | None = None) -> dict[str, Any]:
    """``doc`` coerced to the normal form and validated (ConfigError naming the field)."""
    out = coerce(doc)
    validate(out, period)
    return out


def canonical_json(doc: Mapping[str, Any]) -> str:
    """Keys sorted, no blanks, floats in shortest round-trip form, UTF-8 as is."""
    return json.dumps(
        doc, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    )


def content_hash(doc: Mapping[str, Any]) -> str:
    """sha256 (hex) of the canonical JSON of a normal-form document."""
    return hashlib.sha256(canonical_json(doc).encode()).hexdigest()


def from_status(
    controller: Mapping[str, Any], estimator: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The configuration a running stack has, from the controller's and the estimator's status
    replies (``estimator`` None: no estimator answering, ``estimators`` is empty)."""
    gains = controller.get("gains")
    comp = controller.get("compensation")
    prof = controller.get("default_profile")
    if not isinstance(gains, Mapping) or not isinstance(comp, Mapping):
        state = controller.get("state", "unknown")
        raise ConfigError(
            f"the controller reports no gains (state {state!r}): is the rig running?", status=409
        )
    if not isinstance(prof, Mapping):
        raise ConfigError("the controller reports no default profile", status=409)
    ests: dict[str, Any] = {}
    for e in (estimator or {}).get("estimators", []) or []:
        cfg = dict(e.get("config") or {})
        ests[str(e.get("name"))] = {k: v for k, v in cfg.items() if k in ESTIMATOR}
    doc = {
        "schema": SCHEMA,
        "gains": {k: gains.get(k) for k in GAINS},
        "compensation": {k: comp.get(k) for k in COMPENSATION if k != "source"}
        | {"source": str(controller.get("adaptive_source") or "")},
        "profile": {k: prof.get(k) for k in PROFILE},
        "estimators": ests,
    }
    return coerce(doc)


# ------------------------------------------------------------------ flatten, diff, set
_ABSENT: Final = object()


def flatten(doc: Mapping[str, Any]) -> dict[str, Any]:
    """``{"gains.kp": 2577.3, ..., "estimators.rls.lam": 0.999, ...}`` (leaves only)."""
    out: dict[str, Any] = {}
    for section in SECTIONS:
        for k, v in doc[section].items():
            out[f"{section}.{k}"] = v
    for name, fields in doc["estimators"].items():
        for k, v in fields.items():
            out[f"estimators.{name}.{k}"] = v
    return out


def diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every leaf that differs: ``{"path", "a", "b", "side"}`` with ``side`` = ``both`` | ``a``
    | ``b`` (an estimator only one side has; the other side's value is null)."""
    fa, fb = flatten(a), flatten(b)
    out = []
    for path in sorted(fa.keys() | fb.keys(), key=_path_order):
        va, vb = fa.get(path, _ABSENT), fb.get(path, _ABSENT)
        if va == vb and type(va) is type(vb):
            continue
        where = "both" if va is not _ABSENT and vb is not _ABSENT else "a" if vb is _ABSENT else "b"
        out.append(
            {
                "path": path,
                "a": None if va is _ABSENT else va,
                "b": None if vb is _ABSENT else vb,
                "side": where,
            }
        )
    return out


def _path_order(path: str) -> tuple[int, str]:
    section = path.split(".", 1)[0]
    order = [*SECTIONS, "estimators"]
    return (order.index(section) if section in order else len(order), path)


def with_changes(doc: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a normal-form ``doc`` with dotted-path leaves replaced
    (``{"gains.kp": 3000, "estimators.rls.lam": 0.99}``), coerced (not validated)."""
    out = json.loads(json.dumps(doc))
    for path, value in changes.items():
        parts = str(path).split(".")
        if parts[0] in SECTIONS and len(parts) == 2 and parts[1] in SECTIONS[parts[0]]:
            out[parts[0]][parts[1]] = value
        elif (
            parts[0] == "estimators"
            and len(parts) == 3
            and parts[1] in out["estimators"]
            and parts[2] in ESTIMATOR
        ):
            out["estimators"][parts[1]][parts[2]] = value
        else:
            raise ConfigError(f"set: unknown field {path!r} ({_path_help(doc)})")
    return coerce(out)


def _path_help(doc: Mapping[str, Any]) -> str:
    ests = ", ".join(doc["estimators"]) or "none"
    return f"use gains.<{'|'.join(GAINS)}>, compensation.<...>, profile.<kind|duration> or " + (
        f"estimators.<name>.<field> with a name of {ests}"
    )


def check_name(name: str) -> str:
    """A configuration name: 1-64 of letters, digits, ``_ . -``, not a reserved word."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ConfigError(
            f"invalid configuration name {name!r}: 1-64 letters, digits, '_', '.' or '-', "
            "starting with a letter or digit"
        )
    if name.lower() in RESERVED:
        raise ConfigError(f"{name!r} is reserved: choose another configuration name")
    return name
