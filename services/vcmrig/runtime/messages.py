"""Wire schemas (one msgspec Struct per message, each with a version field ``v``) and the ONE codec.

Codec: MessagePack maps (self-describing: field names travel with the values), declared in every
sample's Zenoh encoding as ``application/msgpack;vcmrig=<type>/v<version>``.  Units are SI
everywhere (m, s, V, N, kg).  docs/PROTOCOL.md documents every field.

A payload that does not decode, has the wrong version or violates a field constraint raises
:class:`MalformedPayloadError` (a ``ValueError``); processes count it and drop the sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar, Final, Literal, TypeVar, get_args

import msgspec

from vcmrig.core.bounds import BOUNDS
from vcmrig.core.lifecycle import MoveState
from vcmrig.core.plant import NoiseKind
from vcmrig.core.profiles import PROFILE_KINDS

ENCODING_PREFIX: Final = "application/msgpack"
SCHEMA_VERSION: Final = 1

# rig/state flags (bit mask)
FLAG_HOLD: Final = 1  # the command for k-1 was not there at tick k: the last one was held
FLAG_WATCHDOG: Final = 2  # watchdog fault latched: output forced to zero until reset
FLAG_ESTOP: Final = 4  # rig e-stop latched: output forced to zero until reset
FLAG_SATURATED: Final = 8  # the applied command was clipped to +-u_max
FLAG_LOCKSTEP: Final = 16  # the rig runs in lock-step mode
FLAG_WAITING: Final = 32  # no controller command received yet (output zero, watchdog not armed)
FLAG_END_STOP: Final = 64  # the mass rests against a hard end stop
FLAG_HARDWARE: Final = 128  # a real rig (not the emulator) publishes this state
FLAG_SAFE: Final = FLAG_WATCHDOG | FLAG_ESTOP

FLAG_NAMES: Final = {
    FLAG_HOLD: "hold",
    FLAG_WATCHDOG: "watchdog",
    FLAG_ESTOP: "estop",
    FLAG_SATURATED: "saturated",
    FLAG_LOCKSTEP: "lockstep",
    FLAG_WAITING: "waiting",
    FLAG_END_STOP: "end_stop",
    FLAG_HARDWARE: "hardware",
}

Scalar = float | int | str | bool | None


class MalformedPayloadError(ValueError):
    """A payload could not be decoded into the expected schema."""


class Msg(msgspec.Struct, kw_only=True):
    """Base of every wire message; ``TYPE`` names it in the Zenoh encoding."""

    TYPE: ClassVar[str] = "msg"
    VERSION: ClassVar[int] = SCHEMA_VERSION
    v: Literal[1] = 1


def _finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")


# ----------------------------------------------------------------------------- telemetry
class RigState(Msg):
    """``rig/state``: one per sample, published at tick k after measuring y(k)."""

    TYPE: ClassVar[str] = "rig-state"
    k: int  # sample index
    t: float  # sample time k*T since the rig started [s]
    y: float  # measured position y(k) [m]
    u: float  # command applied by the amplifier over [t_k, t_k+1) [V]
    flags: int  # FLAG_* bit mask
    ck: int = -1  # sample index k of the controller command applied (-1: none)
    epoch: int = 0  # random id of this rig run; changes when the rig restarts
    tw: float = 0.0  # wall clock (Unix time) of the tick [s]


class Command(Msg):
    """``controller/command``: the answer to rig/state k, applied by the rig at tick k+1."""

    TYPE: ClassVar[str] = "command"
    k: int  # echo of the rig/state sample index this command answers
    u: float  # command [V]
    epoch: int = 0  # echo of the rig epoch

    def __post_init__(self) -> None:
        _finite(u=self.u)
        if self.k < 0:
            raise ValueError("k must be >= 0")


class ControllerStatus(Msg):
    """``controller/status``: reference, error and the parts of the command for sample k."""

    TYPE: ClassVar[str] = "controller-status"
    k: int
    t: float  # [s]
    y: float  # measured position used [m]
    r: float  # reference position r(k) [m]
    v_ref: float  # reference velocity [m/s]
    a_ref: float  # reference acceleration [m/s^2]
    error: float  # tracking error r - y [m]
    u: float  # total command [V]
    u_pid: float  # PID part [V]
    u_p: float
    u_i: float
    u_d: float
    u_ff: float  # feedforward total [V]
    u_ff_inertia: float  # (Tm/K) a_ref [V]
    u_ff_viscous: float  # (1/K) v_ref [V]
    u_ff_coulomb: float  # Coulomb term [V]
    saturated: bool
    move_id: str  # active move id ("" = none)
    state: str  # servo state (idle, moving, settling, fault, ...)
    fault: str = ""  # latched fault reason, "" = none
    degraded: bool = False  # estimator lost or stale: feedforward runs on the last valid params
    K: float = 0.0  # feedforward model gain in use [m/(V s)]
    Tm: float = 0.0  # feedforward model time constant in use [s]
    coulomb_volts: float = 0.0  # Coulomb compensation level in use [V]
    params_source: str = ""  # estimator whose params are in use ("" = nominal)
    command_age: int = 0  # k - 1 - ck of rig/state k: 0 = the command for k-1 was applied on time


class EstimatorParams(Msg):
    """``estimator/params/<name>``: the current estimate of one estimator."""

    TYPE: ClassVar[str] = "estimator-params"
    name: str
    k: int  # last rig sample used
    t: float  # its time [s]
    theta: list[float]  # [a1, a2, b1, b2] at the estimator's own period Ts
    Ts: float  # estimator sample period [s]
    K: float  # model gain [m/(V s)] (nan if invalid)
    Tm: float  # model time constant [s] (nan if invalid)
    m: float  # moving mass [kg] (nan if invalid)
    b: float  # viscous friction [N s/m] (nan if invalid)
    coulomb: float  # Coulomb friction level [N] (nan if not estimated)
    coulomb_volts: float  # the same as a command level Fc/(Ka Kf) [V] (nan if not estimated)
    cov_diag: list[float]  # diagonal of the covariance matrix P (estimator units)
    valid: bool  # the physical parameters are plausible
    reason: str = ""  # why not valid
    health: str = "ok"  # ok | reset | nan | blowup | ...
    updates: int = 0  # estimator updates so far
    apply_k: int = -1  # lock-step: sample index at which the controller applies it (-1: at once)
    # excitation monitor and uncertainty (issue 12)
    excited: bool = True  # False: at rest, the estimate is held at its last excited value
    excitation: str = ""  # why not excited ("at rest: ..."); "" when excited
    idle_k: int = -1  # first sample of the current rest period (-1 when excited)
    sigma_K: float = math.nan  # one sigma [m/(V s)] (P x residual variance: a scale, not a CI)
    sigma_Tm: float = math.nan  # [s]
    sigma_m: float = math.nan  # [kg]
    sigma_b: float = math.nan  # [N s/m]
    sigma_coulomb: float = math.nan  # [N]


class RigTruth(Msg):
    """``rig/truth`` (emulator only): the true parameters for evaluation; never used in the loop."""

    TYPE: ClassVar[str] = "rig-truth"
    k: int
    t: float
    m: float  # [kg]
    b: float  # [N s/m]
    coulomb: float  # mean Coulomb level [N]
    coulomb_pos: float
    coulomb_neg: float
    K: float  # [m/(V s)]
    Tm: float  # [s]
    position: float  # true position [m]
    velocity: float  # true velocity [m/s]
    disturbance: float = 0.0  # [N]
    breakaway_pos: float = math.nan  # static (breakaway) level, positive direction [N]
    breakaway_neg: float = math.nan  # [N]


class RigStatus(Msg):
    """``rig/status``: loop health, late/missing counters and command round trip."""

    TYPE: ClassVar[str] = "rig-status"
    k: int
    t: float
    mode: str  # realtime | lockstep
    rate_hz: float
    hardware: bool
    state: str  # waiting | running | fault
    fault: str  # latched fault reason, "" = none
    epoch: int
    ticks: int  # samples since start
    on_time: int  # commands that were there at their tick
    held: int  # ticks at which the command for k-1 was not there (last command held)
    late: int  # commands that arrived after their tick
    missing: int  # commands never received (held - late)
    stale: int  # commands dropped: wrong epoch or older than the one applied
    overruns: int  # ticks that started more than one period late
    max_lag_us: float  # worst tick start lag since the last status [us]
    rtt_p50_us: float  # command round trip (state published -> command received) [us]
    rtt_p99_us: float
    rtt_p999_us: float
    rtt_max_us: float
    rtt_n: int  # round trips in the window
    controller_alive: bool
    malformed: int  # malformed payloads dropped
    affinity: str = ""  # what was applied at start-up (cores, timer slack, scheduler)
    ticks_10s: int = 0  # ticks over the last 10 s (sliding, refreshed with every status)
    held_10s: int = 0  # held ticks over the last 10 s (late share = held_10s / ticks_10s)
    stalls: int = 0  # stalls > half the watchdog: emulated time paused, clock re-based
    selftest: str = ""  # start-up real-time self-test result ("ok: ..." or "poor: ...")
    realtime_ok: bool = True  # false while the host does not hold the rate (> 1 % late over 10 s)


class RigTrace(Msg):
    """``rig/trace``: the ``rig/state`` samples of the last block, oldest first.

    The loop's own key (``rig/state``, one sample per period) goes only to the controller and to
    whoever else asks for it; consumers that need every sample but not at once (estimator,
    recorder, API, loggers) take these blocks, so the loop CPU sends one message per block to
    them instead of one per sample each. Consecutive blocks carry consecutive ``k``."""

    TYPE: ClassVar[str] = "rig-trace"
    rows: list[RigState]


class ControllerTrace(Msg):
    """``controller/trace``: the controller status of every sample of the last block.

    ``controller/status`` is published every ``runtime.status_decimation`` samples only; this is
    the lossless stream. ``epoch`` is the rig run the rows answer (each row's ``u`` is the command
    sent for its ``k``)."""

    TYPE: ClassVar[str] = "controller-trace"
    epoch: int
    rows: list[ControllerStatus]


def feed_rows(
    cls: type[RigTrace] | type[ControllerTrace],
    fn: Callable[[bytes], None],
    *,
    last_only: bool = False,
    on_malformed: Callable[[], None] | None = None,
) -> Callable[[bytes], None]:
    """Adapt a per-sample payload handler to a trace key: ``fn`` gets each row of a block
    encoded as the per-sample message (``last_only``: just the newest one). A malformed block
    is dropped (and ``on_malformed`` called)."""

    def _feed(payload: bytes) -> None:
        try:
            rows: list[Any] = list(CODEC.decode(payload, cls).rows)
        except MalformedPayloadError:
            if on_malformed is not None:
                on_malformed()
            return
        for row in rows[-1:] if last_only else rows:
            fn(CODEC.encode(row))

    return _feed


EVENT_VERSION: Final = 2  # v2: one struct per kind, fields at the top level (v1: a `data` map)

Severity = Literal["info", "warning", "fault"]


class EventBase(Msg, tag_field="kind", kw_only=True):
    """``events``: one struct per ``kind`` (the tag), decoded as the :data:`Event` union.

    Every event carries the envelope below; the fields of its kind follow at the top level of
    the same map (docs/PROTOCOL.md lists every kind). An unknown ``kind`` or a field of the wrong
    type is malformed (counted and dropped)."""

    TYPE: ClassVar[str] = "event"
    VERSION: ClassVar[int] = EVENT_VERSION
    v: Literal[2] = 2  # type: ignore[assignment]  # events: their own version (EVENT_VERSION)
    source: str  # rig | controller | estimator
    k: int = -1  # sample index (-1: none)
    tw: float = 0.0  # wall clock [s]
    severity: Severity = "info"
    message: str = ""

    @property
    def kind(self) -> str:
        """The event's kind (its tag on the wire)."""
        return str(type(self).__struct_config__.tag)


class MoveQueued(EventBase, tag="move_queued"):
    """The controller accepted a move (``k``: the sample the request arrived at): its plan."""

    move_id: str
    # the controller gives every field; None/"" only in events of other publishers
    target: float | None = None  # [m]
    profile: str = ""  # cubic | quintic | trapezoid | scurve | excitation
    start: float | None = None  # planned start position: the end of the queue ahead [m]
    duration: float | None = None  # planned duration of the profile [s]
    queued_position: int = 0  # moves that run before it (0: starts next)
    v_max: float | None = None  # [m/s] as requested
    a_max: float | None = None  # [m/s^2]
    j_max: float | None = None  # [m/s^3]


class MoveStarted(EventBase, tag="move_started"):
    """The move became active at sample ``k`` (the controller gives every field)."""

    move_id: str
    profile: str = ""
    start: float | None = None  # [m]
    target: float | None = None  # [m]
    duration: float | None = None  # [s]
    latency: int = 0  # samples from the request to the start


class MoveDone(EventBase, tag="move_done"):
    move_id: str
    # the controller gives every field; None only in events of other publishers
    settled: bool = True  # False: the settling timeout ended it
    settle_time: float | None = None  # [s] (None: not settled)
    profile_duration: float | None = None  # [s]
    max_abs_error: float | None = None  # [m]
    rms_error_moving: float | None = None  # [m]
    saturated_samples: int = 0
    target: float | None = None  # [m]
    # how well the loop was served during the move
    loop_samples: int = 0  # samples of the move
    late_samples: int = 0  # samples after which the rig applied a held command
    max_command_age: int = 0  # oldest command applied [samples]; 0 = every one on time


class MoveAborted(EventBase, tag="move_aborted"):
    move_id: str | None = None  # the active move (None: only the queue was cleared)
    cleared: list[str] = msgspec.field(default_factory=list)  # queued moves dropped with it
    reason: str = ""
    # how well the loop was served during the move
    loop_samples: int = 0  # samples of the move
    late_samples: int = 0  # samples after which the rig applied a held command
    max_command_age: int = 0  # oldest command applied [samples]; 0 = every one on time


class OpenloopStarted(EventBase, tag="openloop_started"):
    move_id: str
    direction: int
    rate: float  # [V/s]
    u_max: float  # [V]
    travel: float  # [m]
    latency: int = 0  # [samples]


class OpenloopDone(EventBase, tag="openloop_done"):
    move_id: str
    moved: bool
    reason: str
    u_end: float  # [V]
    y0: float  # [m]
    y_end: float  # [m]
    samples: int = 0


class Fault(EventBase, tag="fault"):
    """Controller: following error, travel, non-finite measurement (the move it ended, the
    queue it cleared); rig: controller lost."""

    reason: str
    move_id: str | None = None
    cleared: list[str] = msgspec.field(default_factory=list)


class Estop(EventBase, tag="estop"):
    reason: str
    move_id: str | None = None
    cleared: list[str] = msgspec.field(default_factory=list)


class Watchdog(EventBase, tag="watchdog"):
    """Rig: no command for ``runtime.watchdog_ms``."""

    reason: str


class Reset(EventBase, tag="reset"):
    """A fault cleared: ``previous`` names it (the controller's state ``fault``/``estop``, the
    rig's latched reason)."""

    previous: str = ""
    position: float | None = None  # controller: the position held from now on [m]


class ConfigChanged(EventBase, tag="config"):
    """Gains, compensation, default profile (controller), scenario (rig) or estimator changes."""

    changes: dict[str, Scalar | list[str]] = msgspec.field(default_factory=dict)


class Degraded(EventBase, tag="degraded"):
    """The feedforward runs on the last valid parameters (estimator lost or stale)."""


class Recovered(EventBase, tag="recovered"):
    """The estimator is back."""


class RigRestart(EventBase, tag="rig_restart"):
    """The controller saw a new rig run (epoch): its state was reset."""


class RigLost(EventBase, tag="rig_lost"):
    """The controller lost the rig's liveliness (it e-stops)."""


class Realtime(EventBase, tag="realtime"):
    """The rig's host does not hold the rate (warning), or holds it again (info); or, with
    ``runtime.fifo_when = "late"``, the rig or the controller switched to ``SCHED_FIFO`` (or was
    not permitted to), the message giving the late share that decided it."""

    late_pct: float | None = None  # share of held ticks over 10 s [%]


class Stall(EventBase, tag="stall"):
    """The rig loop stalled longer than half the watchdog: emulated time paused."""

    lag_ms: float  # [ms]


#: Every event, decoded by its ``kind`` (``CODEC.decode(payload, Event)``).
Event = (
    MoveQueued
    | MoveStarted
    | MoveDone
    | MoveAborted
    | OpenloopStarted
    | OpenloopDone
    | Fault
    | Estop
    | Watchdog
    | Reset
    | ConfigChanged
    | Degraded
    | Recovered
    | RigRestart
    | RigLost
    | Realtime
    | Stall
)
EVENT_TYPES: Final[tuple[type[EventBase], ...]] = get_args(Event)
EVENT_KINDS: Final[dict[str, type[EventBase]]] = {
    str(cls.__struct_config__.tag): cls for cls in EVENT_TYPES
}
_ENVELOPE: Final = frozenset({"v", "source", "k", "tw", "severity", "message"})


def make_event(kind: str, **fields: Any) -> EventBase:
    """Build the event of ``kind`` from keyword fields (numpy values converted); an unknown kind
    or a wrong field raises :class:`MalformedPayloadError` naming it."""
    cls = EVENT_KINDS.get(kind)
    if cls is None:
        raise MalformedPayloadError(
            f"event: unknown kind {kind!r} (one of {', '.join(sorted(EVENT_KINDS))})"
        )
    try:
        ev: EventBase = msgspec.convert(
            msgspec.to_builtins(fields, enc_hook=_enc_hook), cls, strict=False
        )
    except msgspec.ValidationError as exc:
        raise MalformedPayloadError(f"event {kind}: {exc}") from exc
    return ev


def event_fields(ev: EventBase) -> dict[str, Any]:
    """The fields of the event's kind (no envelope), as JSON-friendly builtins."""
    out: dict[str, Any] = msgspec.to_builtins(ev)
    return {k: v for k, v in out.items() if k not in _ENVELOPE and k != "kind"}


#: The events that end a move or a ramp.
MOVE_END_EVENTS: Final = (MoveDone, MoveAborted, OpenloopDone)


def move_transitions(ev: EventBase) -> list[tuple[str, MoveState, str | None]]:
    """The move transitions an event carries, as ``(move_id, state, reason)`` at ``ev.k``, for
    the one reducer (:func:`vcmrig.core.lifecycle.advance`): ``move_queued`` → queued,
    ``move_started`` → running, ``move_done`` → done, ``move_aborted`` → aborted (its move),
    ``fault`` → failed and ``estop`` → aborted (the move they name); every id in ``cleared`` →
    aborted. Open-loop ramps and the other kinds carry none."""
    out: list[tuple[str, MoveState, str | None]] = []
    if isinstance(ev, MoveQueued):
        out.append((ev.move_id, "queued", None))
    elif isinstance(ev, MoveStarted):
        out.append((ev.move_id, "running", None))
    elif isinstance(ev, MoveDone):
        out.append((ev.move_id, "done", None))
    elif isinstance(ev, MoveAborted | Fault | Estop):
        if ev.move_id:
            to: MoveState = "failed" if isinstance(ev, Fault) else "aborted"
            out.append((ev.move_id, to, ev.reason or ev.message or ev.kind))
        why = f"cleared from the queue by {ev.kind}"
        out.extend((cid, "aborted", why) for cid in ev.cleared)
    return out


# ----------------------------------------------------------------------------- requests
class Empty(Msg):
    """Request without arguments (abort, estop, reset, status)."""

    TYPE: ClassVar[str] = "empty"


class Request(Msg, forbid_unknown_fields=True):
    """Base of request payloads: unknown fields are refused (a typo must not read as 'applied'),
    every number is checked against its physical bound (:mod:`vcmrig.core.bounds`), and a request
    that would change nothing is refused.  :func:`validate_request` gives the reason."""

    def __post_init__(self) -> None:
        why = validate_request(self)
        if why:
            raise ValueError(why)


class ExcitationParams(msgspec.Struct, kw_only=True):
    """Excitation of a ``profile="excitation"`` move (vcmrig.core.excitation.ExcitationSpec)."""

    kind: str = "multisine"  # multisine | sweep | prbs
    injection: str = "reference"  # reference (added to r, [m]) | command (added to u, [V])
    amplitude: float = 20e-6  # per line (multisine), sine amplitude (sweep), level (prbs)
    f_lo: float = 2.0  # [Hz]
    f_hi: float = 400.0  # [Hz]
    period_samples: int = 1000  # samples per period (multisine, sweep)
    periods: int = 6  # measured periods
    settle_periods: int = 2  # periods before the measured ones (the first faded in)
    lines: int = 60  # multisine lines, log-spaced (0 = every DFT bin in the band)
    phases: str = "schroeder"  # schroeder | random
    seed: int = 0  # random phases
    crest_iterations: int = 0  # crest-factor reduction rounds
    prbs_order: int = 10  # PRBS register length 5..16
    prbs_hold: int = 1  # samples per PRBS bit


MOVE_REQUEST_VERSION: Final = 2  # v2: v_max/a_max/j_max (v1: vmax/amax/jmax), no move_id


class MoveRequest(Request, kw_only=True):
    """A move for the controller to plan and queue (the reply's ``data`` is its
    :class:`MovePlan`, whose ``move_id`` the controller chose: callers give none, so ids are
    unique across controller restarts and rigs with no list kept elsewhere). The limits are
    spelled as everywhere else (profiles, the REST API, the scenario files): ``v_max``,
    ``a_max``, ``j_max``."""

    TYPE: ClassVar[str] = "move-request"
    VERSION: ClassVar[int] = MOVE_REQUEST_VERSION
    v: Literal[2] = 2  # type: ignore[assignment]  # move requests: their own version
    target: float  # [m]
    profile: str | None = None  # cubic | quintic | trapezoid | scurve; None = configured default
    duration: float | None = None  # [s]
    v_max: float | None = None  # [m/s]
    a_max: float | None = None  # [m/s^2]
    j_max: float | None = None  # [m/s^3] (scurve)
    excitation: ExcitationParams | None = None  # profile "excitation" only: hold target, inject

    def __post_init__(self) -> None:
        _finite(target=self.target)
        if (self.excitation is not None) != (self.profile == "excitation"):
            raise ValueError("excitation parameters go with profile 'excitation' (and only there)")
        if self.excitation is not None and any(
            x is not None for x in (self.duration, self.v_max, self.a_max, self.j_max)
        ):
            raise ValueError("an excitation takes no duration or limits (its length is its own)")
        super().__post_init__()


class GainsRequest(Request):
    TYPE: ClassVar[str] = "gains-request"
    kp: float | None = None
    ki: float | None = None
    kd: float | None = None
    d_filter_tau: float | None = None
    kaw: float | None = None


class OpenLoopRequest(Request):
    """An open-loop command ramp from rest (breakaway test): ``u = direction * min(u_start +
    rate t, u_max)`` until the axis has moved ``travel`` (or ``timeout``); then closed-loop hold
    where it stopped. The reply's ``move_id`` tags its controller/status samples."""

    TYPE: ClassVar[str] = "openloop-request"
    direction: int  # +1 | -1
    rate: float  # [V/s]
    u_max: float  # [V]
    travel: float  # [m]
    u_start: float = 0.0  # [V]
    timeout: float | None = None  # [s]; None = (u_max - u_start)/rate + 0.5 s

    def __post_init__(self) -> None:
        _finite(rate=self.rate, u_max=self.u_max, travel=self.travel, u_start=self.u_start)
        if self.direction not in (1, -1):
            raise ValueError("direction must be +1 or -1")
        super().__post_init__()


class AbortRequest(Request):
    """Abort the active move or ramp (decelerate and hold) and clear the queue. With
    ``move_id``: only while that move is still active or queued, else refused and nothing
    changes (an abort meant for a move that has just ended must not stop the next one)."""

    TYPE: ClassVar[str] = "abort-request"
    move_id: str | None = None


class CompensationRequest(Request):
    """Feedforward parts on/off, adaptation on/off, and ``source``: the estimator whose
    parameters feed the feedforward (through the guard); None leaves a field unchanged."""

    TYPE: ClassVar[str] = "compensation-request"
    inertia: bool | None = None
    viscous: bool | None = None
    coulomb: bool | None = None
    adaptive: bool | None = None
    source: str | None = None
    discrete: bool | None = None  # inertia+viscous from the exact inverse of the ZOH model G(z)
    integrator_release: bool | None = None  # zero a stiction-band integrator at a move start


class ProfileRequest(Request):
    TYPE: ClassVar[str] = "profile-request"
    kind: str | None = None
    duration: float | None = None


class EstimatorConfigRequest(Request):
    """Reconfigure (or reset) an estimator: ``fields`` override its EstimatorConfig."""

    TYPE: ClassVar[str] = "estimator-config-request"
    name: str = ""  # "" = every estimator
    reset: bool = False
    preset: str | None = None
    fields: dict[str, Scalar] = msgspec.field(default_factory=dict)
    remove: bool = False


class ScenarioRequest(Request):
    """Emulator scenario controls (refused when rig.hardware is true)."""

    TYPE: ClassVar[str] = "scenario-request"
    m: float | None = None  # moving mass [kg]
    b: float | None = None  # viscous friction [N s/m]
    coulomb: float | None = None  # Coulomb level [N] (both directions unless coulomb_neg)
    coulomb_neg: float | None = None
    noise_sigma: float | None = None  # measurement noise std [m]
    noise_kind: str | None = None  # none | white | ar1
    disturbance: float | None = None  # constant external force [N]


# request field -> physical bound (vcmrig.core.bounds); the one table every layer uses
REQUEST_BOUNDS: Final[dict[str, dict[str, str]]] = {
    "move-request": {
        "target": "position",
        "duration": "duration",
        "v_max": "v_max",
        "a_max": "a_max",
        "j_max": "j_max",
    },
    "openloop-request": {
        "rate": "ramp_rate",
        "u_max": "u_max",
        "travel": "ramp_travel",
        "timeout": "ramp_timeout",
    },
    "gains-request": {k: k for k in ("kp", "ki", "kd", "d_filter_tau", "kaw")},
    "profile-request": {"duration": "duration"},
    "scenario-request": {
        "m": "mass",
        "b": "viscous",
        "coulomb": "coulomb",
        "coulomb_neg": "coulomb",
        "noise_sigma": "noise_sigma",
        "disturbance": "disturbance",
    },
    # EstimatorConfigRequest.fields entries
    "estimator-config-request": {
        "lam": "lam",
        "p0": "p0",
        "prefilter_tau": "prefilter_tau",
        "decimation": "decimation",
        "scale": "estimator_scale",
    },
}

# requests whose fields are all optional changes: all None (or only unknown fields) = nothing to do
_CHANGE_REQUESTS: Final = (
    "gains-request",
    "compensation-request",
    "profile-request",
    "scenario-request",
)


_CHOICES: Final[dict[str, dict[str, tuple[str, ...]]]] = {
    "move-request": {"profile": (*PROFILE_KINDS, "excitation")},
    "profile-request": {"kind": PROFILE_KINDS},
    "scenario-request": {"noise_kind": get_args(NoiseKind)},
}


def validate_request(req: Msg) -> str:
    """Why ``req`` must be refused (``""``: acceptable): a number outside its physical bound, or a
    request that changes nothing.  Every request struct calls it on construction and decoding,
    so a payload that fails it never reaches a handler (it is refused as malformed and counted);
    handlers may call it again on structs built in-process."""
    table = REQUEST_BOUNDS.get(req.TYPE, {})
    if req.TYPE == "estimator-config-request":
        assert isinstance(req, EstimatorConfigRequest)
        for name, value in req.fields.items():
            key = table.get(name)
            if (
                key is not None
                and value is not None
                and not (name == "prefilter_tau" and value == 0)
            ):
                why = BOUNDS[key].reason(f"fields.{name}", value)
                if why:
                    return why
        if not (req.reset or req.remove or req.preset is not None or req.fields):
            return (
                "estimator config request changes nothing: give fields, a preset, reset or remove"
            )
        return ""
    for name, key in table.items():
        value = getattr(req, name)
        if value is not None:
            why = BOUNDS[key].reason(name, value)
            if why:
                return why
    for name, allowed in _CHOICES.get(req.TYPE, {}).items():
        value = getattr(req, name)
        if value is not None and value not in allowed:
            return f"{name} must be one of {', '.join(allowed)}, got {value!r}"
    if req.TYPE in _CHANGE_REQUESTS:
        fields = [f for f in req.__struct_fields__ if f != "v"]
        if all(getattr(req, f) is None for f in fields):
            return f"{req.TYPE} changes nothing: give at least one of {', '.join(fields)}"
    return ""


#: Why a request was refused, for programs (``reason`` is for people): ``invalid`` -- the
#: request itself (a bound, a soft limit, an unknown profile; sending it again will not help);
#: ``state`` -- the rig's state (fault, e-stop, busy, queue full; may work later); ``unknown`` --
#: it names something that does not exist (an estimator, a move no longer running);
#: ``unavailable`` -- nobody answered (process not running, no reply in time).
RefusalCode = Literal["invalid", "state", "unknown", "unavailable"]
REFUSAL_CODES: Final[tuple[str, ...]] = ("invalid", "state", "unknown", "unavailable")


class Reply(Msg):
    """Every queryable answers with a Reply (``ok`` false: ``reason`` says why, ``code`` one of
    :data:`REFUSAL_CODES`; ``""`` when ok)."""

    TYPE: ClassVar[str] = "reply"
    ok: bool
    op: str = ""
    reason: str = ""
    data: dict[str, Any] = msgspec.field(default_factory=dict)
    code: str = ""


class MovePlan(msgspec.Struct, kw_only=True):
    """``data`` of an accepted ``controller/request/move`` reply: the controller's plan (the
    same fields as its ``move_queued`` event). The servo starts a queued move from the end of
    the queue ahead of it, so only the controller knows ``start`` and ``duration``."""

    move_id: str
    k: int  # sample at which the request arrived
    target: float  # [m]
    profile: str  # the profile kind used (the controller's default when none was asked)
    start: float  # planned start position [m]
    duration: float  # planned duration [s]
    queued_position: int  # moves that run before it (0: starts next)

    @classmethod
    def of(cls, data: dict[str, Any]) -> MovePlan:
        """The plan in a move reply's ``data`` (:class:`MalformedPayloadError` if it is not)."""
        try:
            return msgspec.convert(data, cls)
        except msgspec.ValidationError as exc:
            raise MalformedPayloadError(f"move reply: {exc}") from exc


# ----------------------------------------------------------------------------- history
HISTORY_MAX_SPAN: Final = 1000  # samples per history request (a longer hole takes several)


class HistoryRequest(Msg, forbid_unknown_fields=True):
    """A query to ``<stream key>/history``: the messages of that stream, as published, that
    carry samples ``k_from..k_to`` of rig run ``epoch``. Strict like every request: an unknown
    field, a negative or reversed range or one wider than :data:`HISTORY_MAX_SPAN` is refused
    as malformed."""

    TYPE: ClassVar[str] = "history-request"
    epoch: int  # the rig run (rig/state.epoch) the samples belong to
    k_from: int  # first sample wanted
    k_to: int  # last sample wanted (inclusive)

    def __post_init__(self) -> None:
        if self.epoch < 0:
            raise ValueError(f"epoch must be >= 0, got {self.epoch}")
        if self.k_from < 0:
            raise ValueError(f"k_from must be >= 0, got {self.k_from}")
        if self.k_to < self.k_from:
            raise ValueError(f"k_to ({self.k_to}) must be >= k_from ({self.k_from})")
        span = self.k_to - self.k_from + 1
        if span > HISTORY_MAX_SPAN:
            raise ValueError(f"k_from..k_to spans {span} samples > {HISTORY_MAX_SPAN} per request")


class HistoryReply(Msg):
    """The answer of a history queryable. ``items`` are the payloads exactly as they were
    published on the stream key (``rig-trace``, ``controller-trace``, ``rig-truth`` or
    ``estimator-params``), oldest first, each overlapping ``k_from..k_to``; decode them as the
    stream's own message. ``oldest_k``/``newest_k``: the samples the cache holds for ``epoch``
    (-1: none); a wanted sample below ``oldest_k`` is gone for good."""

    TYPE: ClassVar[str] = "history-reply"
    ok: bool
    reason: str = ""  # why refused ("malformed request: ...") or a note
    epoch: int = -1  # the rig run asked for
    k_from: int = -1
    k_to: int = -1
    oldest_k: int = -1  # first sample the cache still holds for epoch (-1: none)
    newest_k: int = -1  # last sample it holds for epoch (-1: none)
    items: list[bytes] = msgspec.field(default_factory=list)


ALL_MESSAGES: Final[tuple[type[Msg], ...]] = (
    RigState,
    Command,
    ControllerStatus,
    RigTrace,
    ControllerTrace,
    EstimatorParams,
    RigTruth,
    RigStatus,
    *EVENT_TYPES,
    Empty,
    MoveRequest,
    OpenLoopRequest,
    AbortRequest,
    GainsRequest,
    CompensationRequest,
    ProfileRequest,
    EstimatorConfigRequest,
    ScenarioRequest,
    Reply,
    HistoryRequest,
    HistoryReply,
)

M = TypeVar("M", bound=Msg)


def _enc_hook(obj: Any) -> Any:
    """Encode numpy scalars/arrays (``.tolist()``) and anything else as its ``str``."""
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    return str(obj)


class Codec:
    """MessagePack codec: one encoder, one cached decoder per message type."""

    def __init__(self) -> None:
        self._enc = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
        self._dec: dict[type[Msg], msgspec.msgpack.Decoder[Any]] = {}
        self._generic = msgspec.msgpack.Decoder()
        self._event_dec: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(Event)

    @staticmethod
    def encoding(msg_type: type[Msg]) -> str:
        """The Zenoh encoding string declared with every sample of ``msg_type``."""
        return f"{ENCODING_PREFIX};vcmrig={msg_type.TYPE}/v{msg_type.VERSION}"

    def encode(self, msg: Msg) -> bytes:
        return self._enc.encode(msg)

    def decode(self, data: bytes | bytearray | memoryview, cls: type[M]) -> M:
        """Decode ``data`` into ``cls``; raise :class:`MalformedPayloadError` on any problem."""
        dec = self._dec.get(cls)
        if dec is None:
            dec = self._dec[cls] = msgspec.msgpack.Decoder(cls)
        try:
            return dec.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise MalformedPayloadError(f"{getattr(cls, 'TYPE', 'event')}: {exc}") from exc

    def decode_event(self, data: bytes | bytearray | memoryview) -> Event:
        """Decode an ``events`` payload into its kind's struct; an unknown ``kind`` is refused
        with the known ones named (:class:`MalformedPayloadError`)."""
        try:
            ev: Event = self._event_dec.decode(data)
        except msgspec.ValidationError as exc:
            if "`$.kind`" in str(exc):
                raw = self._generic.decode(data)
                kind = raw.get("kind") if isinstance(raw, dict) else None
                raise MalformedPayloadError(
                    f"event: unknown kind {kind!r} (one of {', '.join(sorted(EVENT_KINDS))})"
                ) from exc
            raise MalformedPayloadError(f"event: {exc}") from exc
        except msgspec.DecodeError as exc:
            raise MalformedPayloadError(f"event: {exc}") from exc
        return ev

    def decode_any(self, data: bytes | bytearray | memoryview) -> Any:
        """Schema-less decode (for loggers): MessagePack -> dicts/lists/scalars."""
        try:
            return self._generic.decode(data)
        except msgspec.DecodeError as exc:
            raise MalformedPayloadError(str(exc)) from exc

    def to_builtins(self, msg: Msg) -> dict[str, Any]:
        out: dict[str, Any] = msgspec.to_builtins(msg)
        return out


CODEC: Final = Codec()


def flag_names(flags: int) -> list[str]:
    """Names of the bits set in a rig/state ``flags`` value."""
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


def decode_request(data: bytes | None, cls: type[M]) -> M:
    """Decode a request payload; an empty payload means 'all defaults' where that is valid."""
    if not data:
        try:
            return msgspec.convert({}, cls)
        except msgspec.ValidationError as exc:
            raise MalformedPayloadError(f"{cls.TYPE}: {exc}") from exc
    return CODEC.decode(data, cls)


def ok(op: str, reason: str = "", **data: Any) -> Reply:
    return Reply(ok=True, op=op, reason=reason, data=data)


def refuse(op: str, reason: str, *, code: RefusalCode, **data: Any) -> Reply:
    return Reply(ok=False, op=op, reason=reason, data=data, code=code)
