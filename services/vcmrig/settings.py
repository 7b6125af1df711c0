"""Typed settings: ``config/vcmrig.toml`` defaults, a user file, and environment overrides.

Precedence (highest first): explicit keyword overrides, environment variables
``VCMRIG_<SECTION>__<KEY>`` (e.g. ``VCMRIG_PLANT__M=0.8``), the TOML file given by ``--config`` or
``VCMRIG_CONFIG``, then the shipped ``config/vcmrig.toml``.

The shipped file is package data (``vcmrig/config``, a symlink to the checkout's ``config/``; see
:data:`DEFAULT_CONFIG_DIR`) and the one source of defaults: the models below declare types and
bounds only, and the pure core's documented constants are pinned to it by
``tests/test_defaults.py``. The environment layer
is the small parser below (``pydantic-settings`` is not used: it would need custom sources for
the two TOML layers and would change how values parse and the messages ``tests/test_settings.py``
pins).

Bad values fail with :class:`ConfigError` whose message names the offending key, e.g.
``plant.m: Input should be greater than or equal to 0.001`` (physical bounds from
:mod:`vcmrig.core.bounds`).
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from vcmrig.core.bounds import time_constant_reason
from vcmrig.validation import bounded

PACKAGE_DIR = Path(__file__).resolve().parent
#: The shipped configuration (``vcmrig.toml``, ``zenoh/*.json5``, ``scenarios/*.toml``): package
#: data at ``vcmrig/config``. In a checkout (editable install) ``services/vcmrig/config`` is a
#: symlink to the top-level, user-editable ``config/``, so the checkout's files are used; a wheel
#: (``pip install .``, the Docker image) carries a copy of them inside the package.
DEFAULT_CONFIG_DIR = (PACKAGE_DIR / "config").resolve()
DEFAULT_CONFIG_FILE = DEFAULT_CONFIG_DIR / "vcmrig.toml"
#: The checkout root when running from a source tree (``None`` when installed from a wheel).
CHECKOUT_ROOT: Path | None = (
    DEFAULT_CONFIG_DIR.parent if DEFAULT_CONFIG_DIR.parent != PACKAGE_DIR else None
)
ENV_PREFIX = "VCMRIG_"


class ConfigError(ValueError):
    """A configuration file or environment override is invalid; the message names the key."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RigSettings(_Section):
    id: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    rate_hz: float = bounded("rate_hz")
    mode: Literal["realtime", "lockstep"]
    seed: int
    hardware: bool
    # "emulator" or "package.module:Class" (vcmrig.runtime.backend.load_backend)
    backend: str = Field(pattern=r"^(emulator|[A-Za-z_][\w.]*:[A-Za-z_]\w*)$", max_length=200)

    @property
    def T(self) -> float:
        """Sample period [s]."""
        return 1.0 / self.rate_hz


class PlantSettings(_Section):
    m: float = bounded("mass")
    b: float = bounded("viscous")
    ka: float = bounded("amp_gain")
    kf: float = bounded("force_constant")
    kbemf: float = bounded("bemf")
    coulomb_pos: float = bounded("coulomb")
    coulomb_neg: float = bounded("coulomb")
    breakaway: float = bounded("breakaway")
    u_max: float = bounded("u_max")
    travel: float = bounded("travel")
    encoder_resolution: float = bounded("encoder_resolution")
    substeps: int = Field(ge=1, le=1000)

    @model_validator(mode="after")
    def _breakaway_ge_coulomb(self) -> PlantSettings:
        if self.breakaway < max(self.coulomb_pos, self.coulomb_neg):
            raise ValueError("breakaway must be >= coulomb_pos and coulomb_neg")
        why = time_constant_reason(self.m, self.b + self.ka * self.kf * self.kbemf)
        if why:
            raise ValueError(why)
        return self


class ModelSettings(_Section):
    """The controller's nominal model (what the operator believes before identification).

    Drive constants (Ka, Kf, Kbemf) are taken from ``[plant]``; on a hardware rig that section holds
    the datasheet values.
    """

    m: float = bounded("mass")
    b: float = bounded("viscous")
    coulomb: float = bounded("coulomb")


class NoiseSettings(_Section):
    kind: Literal["none", "white", "ar1"]
    sigma: float = bounded("noise_sigma")
    ar1_pole: float = bounded("ar1_pole")


class ControllerSettings(_Section):
    kp: float = bounded("kp")
    ki: float = bounded("ki")
    kd: float = bounded("kd")
    d_filter_tau: float = bounded("d_filter_tau")
    anti_windup: Literal["clamp", "backcalc", "none"]
    kaw: float = bounded("kaw")
    soft_limit: float = bounded("soft_limit")
    following_error_limit: float = bounded("following_error_limit")
    settle_band: float = bounded("settle_band")
    settle_time: float = bounded("settle_time")
    settle_timeout: float = bounded("settle_timeout")
    max_queue: int = Field(ge=0, le=10000)


class CompensationSettings(_Section):
    inertia: bool
    viscous: bool
    coulomb: bool
    adaptive: bool
    source: str  # which estimator feeds the compensation
    min_updates: int = Field(ge=0)  # estimator steps before its estimates are offered
    discrete: bool  # inertia+viscous from the exact inverse of the ZOH model G(z)
    integrator_release: bool  # zero a stiction-band integrator when a move starts


class ProfileSettings(_Section):
    kind: Literal["cubic", "quintic", "trapezoid", "scurve"]
    duration: float = bounded("duration")


class EstimatorSettings(BaseModel):
    """One estimator: a named preset plus field overrides checked by the core's config."""

    model_config = ConfigDict(extra="allow", frozen=True)
    name: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    preset: str = "default"

    def overrides(self) -> dict[str, Any]:
        """Fields given in addition to ``name`` and ``preset``."""
        return dict(self.model_extra or {})


_POOL = r"(?:app|acc|tx|rx|net)"
_THREADS = r"(?:worker_threads|max_blocking_threads)\s*:\s*[1-9][0-9]{0,2}"
_POOL_PARAM = rf"(?:{_THREADS}|handover\s*:\s*{_POOL})"
_POOL_ENTRY = rf"{_POOL}\s*:\s*\(\s*{_POOL_PARAM}(?:\s*,\s*{_POOL_PARAM})*\s*,?\s*\)"
_ZENOH_RUNTIME_RX = re.compile(rf"\(\s*{_POOL_ENTRY}(?:\s*,\s*{_POOL_ENTRY})*\s*,?\s*\)")


class RuntimeSettings(_Section):
    watchdog_ms: float = bounded("watchdog_ms")
    params_rate_hz: float = bounded("publish_rate_hz")
    status_decimation: int = Field(ge=1)  # controller/status every N samples
    trace_block: int = Field(ge=1, le=1000)  # samples per rig/trace and controller/trace
    pin_cores: bool
    # --- added by the runtime (services/vcmrig/runtime) ---
    loop_cpus: list[int]  # rig+controller CPUs; [] = auto (last CPU)
    aux_cpus: list[int]  # estimator/tap/API CPUs; [] = the others
    timer_slack_ns: int = Field(ge=1)
    # rig clock: spin the whole period, sleep + spin tail, or auto (spin when pinned to a loop CPU)
    wait: Literal["auto", "spin", "sleep"]
    spin_us: float = Field(ge=0, le=100000)  # with wait = "sleep": the spin tail [us]
    realtime_priority: int = Field(ge=0, le=99)
    # with realtime_priority > 0: SCHED_FIFO from the start, or only once the loop is late
    fifo_when: Literal["start", "late"]
    fifo_window_us: float = Field(ge=20, le=500)  # spin under SCHED_FIFO: normal tasks' window
    loop_nice: int = Field(ge=-20, le=19)  # rig + controller threads' nice value (where permitted)
    gil_switch_us: float = Field(ge=10, le=10000)  # loop processes' GIL switch interval
    # ZENOH_RUNTIME for the loop processes (unless set in the environment): one rx worker, so a
    # received sample does not also wake a second, work-stealing thread on the loop CPU
    zenoh_runtime: str = Field(max_length=500)
    truth_rate_hz: float = bounded("publish_rate_hz")
    rig_status_rate_hz: float = bounded("publish_rate_hz")
    lockstep_params_delay: int = Field(ge=0, le=100_000)
    lockstep_max_rate_hz: float = Field(ge=0)
    request_timeout_s: float = Field(gt=0)
    malformed_log_interval_s: float = Field(gt=0)
    # seconds of rig/trace, rig/truth, controller/trace and estimator/params/* each publisher
    # keeps for its <key>/history queryable (0 = none)
    history_s: float = Field(ge=0, le=600)

    @field_validator("zenoh_runtime")
    @classmethod
    def _zenoh_runtime_form(cls, v: str) -> str:
        # Zenoh panics on a malformed ZENOH_RUNTIME: only its documented form gets through
        if v.strip() and not _ZENOH_RUNTIME_RX.fullmatch(v.strip()):
            raise ValueError(
                "expected Zenoh's ZENOH_RUNTIME form, e.g. '(rx: (worker_threads: 1))': pools "
                "app/acc/tx/rx/net with worker_threads or max_blocking_threads 1-999, or handover"
            )
        return v.strip()


#: The identities of a secured deployment (``[zenoh.auth]``): one per process role, plus the
#: operator's tools (``vcmrig move``, ``status``, ``config``), a read-only logger (``tap``) and
#: ``vcmrig conformance`` (it takes the controller's place and queries the rig).
#: What each may do is :mod:`vcmrig.runtime.access`; usernames cannot hold ``:`` (Zenoh's
#: dictionary file is ``user:password`` lines).
Identity = Literal[
    "rig",
    "controller",
    "estimator",
    "recorder",
    "api",
    "rerun-logger",
    "operator",
    "logger",
    "conformance",
]


class ZenohAuthSettings(_Section):
    """``[zenoh.auth]``: Zenoh user/password authentication plus the router's access control."""

    enabled: bool
    user: Identity | Literal[""]  # "" = the process's own identity
    credentials_dir: (
        str  # <user>.password per identity + dictionary.txt; "" = <data_dir>/credentials
    )
    password_file: str  # "" = <credentials_dir>/<user>.password (VCMRIG_ZENOH_PASSWORD first)


class ZenohSettings(_Section):
    mode: Literal["peer", "client"]
    host: str
    port: int = Field(ge=1, le=65535)
    router: str
    # --- added by the runtime (services/vcmrig/runtime) ---
    config_dir: str  # directory of peer/client/router .json5 files; "" = config/zenoh
    connect: list[str]  # extra endpoints every process connects to
    connect_timeout_ms: int = Field(ge=-1)
    lowlatency: bool
    auth: ZenohAuthSettings


class ApiSettings(_Section):
    host: str
    port: int = Field(ge=0, le=65535)
    token: str
    allow_remote: bool
    busy_policy: Literal["queue", "refuse"]
    max_body_bytes: int = Field(ge=1024, le=16 * 1024 * 1024)
    query_timeout: float = Field(gt=0, le=60)
    ws_rate_hz: float = Field(ge=1, le=50)
    ws_max_rate_hz: float = Field(ge=1, le=200)
    ws_queue_frames: int = Field(ge=1, le=1000)
    live_buffer_s: float = Field(gt=0, le=600)
    static_dir: str
    experiments_max: int = Field(ge=1, le=10000)
    # named configurations (SQLite), relative to recorder.data_dir unless absolute
    configurations_db: str = Field(min_length=1)
    # Host header names accepted besides loopback and api.host ("*" = any; DNS-rebinding guard)
    allowed_hosts: list[str]
    # browser origins (scheme://host[:port]) accepted without the token besides loopback ones
    allowed_origins: list[str]


class RecorderSettings(_Section):
    data_dir: str
    pre_trigger: float = Field(ge=0, le=10)
    post_settle: float = Field(ge=0, le=10)
    db_file: str
    flush_interval: float = Field(gt=0, le=10)
    max_move_duration: float = Field(ge=1, le=3600)
    params_history_rate_hz: float = Field(ge=0, le=1000)
    recovery: bool  # ask the publishers' history for the samples a hole lost
    recovery_deadline_s: float = Field(gt=0, le=60)  # give up on a hole this long after seeing it
    recovery_attempts: int = Field(ge=1, le=20)  # history requests per hole at most


class RerunSettings(_Section):
    enabled: bool
    address: str
    rate_hz: float = Field(ge=1, le=100)
    save_path: str
    spawn_server: bool


class DisplaySettings(_Section):
    # display units of the CLI's human output and the dashboard's default (vcmrig.units);
    # the API, the wire and the exports stay SI
    units: Literal["si", "mm"]


class Settings(_Section):
    """All of vcmrig's settings.

    Types and physical bounds only: every default is in the shipped ``config/vcmrig.toml`` (the
    one source of defaults, :func:`load_settings` always reads it first), so a field has no
    default here and a key missing from the shipped file is an error naming it.
    """

    rig: RigSettings
    plant: PlantSettings
    model: ModelSettings
    noise: NoiseSettings
    controller: ControllerSettings
    compensation: CompensationSettings
    profile: ProfileSettings
    estimators: list[EstimatorSettings]
    runtime: RuntimeSettings
    zenoh: ZenohSettings
    api: ApiSettings
    recorder: RecorderSettings
    rerun: RerunSettings
    display: DisplaySettings

    @model_validator(mode="after")
    def _unique_estimators(self) -> Settings:
        names = [e.name for e in self.estimators]
        if len(set(names)) != len(names):
            raise ValueError(f"estimator names must be unique, got {names}")
        if self.controller.soft_limit > self.plant.travel:
            raise ValueError("controller.soft_limit must not exceed plant.travel")
        return self

    def compensation_source(self) -> str | None:
        """Name of the estimator whose estimates feed the compensation (None: none configured)."""
        names = [e.name for e in self.estimators]
        if self.compensation.source in names:
            return self.compensation.source
        return names[0] if names else None

    def data_dir(self) -> Path:
        """Recorder data directory, relative paths resolved against the working directory."""
        return Path(self.recorder.data_dir).expanduser().resolve()


def with_overrides(settings: Settings, **sections: Any) -> Settings:
    """A copy of ``settings`` with whole sections updated, validated like a file.

    ``with_overrides(s, noise={"kind": "ar1"}, estimators=[...])``: dictionaries are merged into the
    section, anything else (lists) replaces it.
    """
    data = _deep_merge(settings.model_dump(), sections)
    try:
        return Settings.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc, "overrides")) from exc


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _parse_env_value(raw: str) -> Any:
    """Interpret an environment value as a TOML scalar (number, bool, string)."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _env_overrides(environ: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, raw in environ.items():
        if not key.startswith(ENV_PREFIX) or "__" not in key:
            continue
        path = key[len(ENV_PREFIX) :].lower().split("__")
        if not all(path):
            raise ConfigError(f"environment variable {key}: empty key component")
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"environment variable {key} conflicts with another override")
        node[path[-1]] = _parse_env_value(raw)
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"config file not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc


def _format_error(exc: ValidationError, source: str) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        lines.append(f"{loc}: {err['msg']}")
    return f"invalid configuration ({source}):\n  " + "\n  ".join(lines)


def load_settings(
    path: str | Path | None = None,
    environ: dict[str, str] | None = None,
    **overrides: Any,
) -> Settings:
    """Load settings from the default file, an optional user file, the environment and overrides.

    Parameters
    ----------
    path
        A TOML file layered over the shipped defaults. ``None`` uses ``$VCMRIG_CONFIG`` if set.
    environ
        Environment mapping (default :data:`os.environ`).
    **overrides
        Section dictionaries, e.g. ``plant={"m": 0.8}``, applied last.

    Raises
    ------
    ConfigError
        With a message naming the offending key.
    """
    env = dict(os.environ if environ is None else environ)
    data = _read_toml(DEFAULT_CONFIG_FILE)
    sources = [str(DEFAULT_CONFIG_FILE)]
    user = path if path is not None else env.get("VCMRIG_CONFIG") or None
    if user is not None:
        user_data = _read_toml(Path(user))
        if "estimators" in user_data:
            data.pop("estimators", None)
        data = _deep_merge(data, user_data)
        sources.append(str(user))
    env_over = _env_overrides(env)
    if env_over:
        data = _deep_merge(data, env_over)
        sources.append("environment")
    if overrides:
        data = _deep_merge(data, overrides)
        sources.append("overrides")
    try:
        return Settings.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc, " + ".join(sources))) from exc
