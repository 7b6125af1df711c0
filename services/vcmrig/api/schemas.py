"""Request and response models of the operator API. Units are SI and named in every description.

Request models are strict: unknown fields, wrong JSON types (``"0.01"`` for a number), NaN and
infinities are refused with 422 and a message naming the field.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import Query
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from vcmrig.core.bounds import BOUNDS, bound
from vcmrig.validation import bounded, describe

ProfileKind = Literal["cubic", "quintic", "trapezoid", "scurve"]
MoveState = Literal["queued", "running", "done", "aborted", "failed"]
RecordingState = Literal["pending", "recording", "complete", "incomplete", "not_recorded"]


def bounded_query(key: str, default: Any = ..., description: str | None = None) -> Any:
    """A query parameter with ``ge``/``le`` from the physical bound ``key`` (vcmrig.core.bounds)."""
    b = bound(key)
    return Query(default, ge=b.lo, le=b.hi, description=describe(key, description))


class Strict(BaseModel):
    """Base of request bodies."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class Out(BaseModel):
    """Base of responses (non-finite numbers are sent as null)."""

    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------ display
class DisplayUnit(Out):
    unit: str = Field(description="unit label in this system, e.g. mm")
    factor: float = Field(description="shown value = SI value x factor")


class DisplayOut(Out):
    units: Literal["si", "mm"] = Field(
        description="[display] units: the CLI's --units default and the dashboard's first choice"
    )
    systems: list[str] = Field(description="the unit systems")
    table: dict[str, dict[str, DisplayUnit]] = Field(
        description="quantity kind (length, error, time, velocity, ...) -> system -> unit"
    )


# ------------------------------------------------------------------ moves
class MoveCreate(Strict):
    """A point-to-point move. Give ``duration`` *or* the limits (``v_max`` + ``a_max``, plus
    ``j_max`` for ``scurve``); with neither, the configured default duration is used."""

    target: float = bounded(
        "position",
        description="Target position [m]; must lie within ±controller.soft_limit",
        examples=[0.005],
    )
    profile: ProfileKind | None = Field(
        None, description="Profile kind; default: the configured profile.kind.", examples=["cubic"]
    )
    duration: float | None = bounded("duration", None, "Move time [s]")
    v_max: float | None = bounded("v_max", None, "Velocity limit [m/s]")
    a_max: float | None = bounded("a_max", None, "Acceleration limit [m/s²]")
    j_max: float | None = bounded("j_max", None, "Jerk limit [m/s³] (scurve only)")

    @model_validator(mode="after")
    def _duration_or_limits(self) -> MoveCreate:
        limits = [n for n in ("v_max", "a_max", "j_max") if getattr(self, n) is not None]
        if self.duration is not None and limits:
            raise ValueError(
                f"give either duration or the limits, not both (got duration and "
                f"{', '.join(limits)})"
            )
        if limits:
            if self.v_max is None or self.a_max is None:
                raise ValueError("the limits need both v_max [m/s] and a_max [m/s²]")
            if self.profile == "scurve" and self.j_max is None:
                raise ValueError("profile 'scurve' with limits needs j_max [m/s³] as well")
            if self.j_max is not None and self.profile not in (None, "scurve"):
                raise ValueError(
                    f"j_max is only accepted by profile 'scurve', not {self.profile!r}"
                )
        return self


class MoveLinks(Out):
    self_: str = Field(alias="self", description="This move.")
    data_csv: str = Field(description="Recorded samples as CSV.")
    data_rrd: str = Field(description="Recorded samples as a Rerun .rrd file.")
    abort: str = Field(description="POST here to abort the move.")

    model_config = ConfigDict(extra="forbid", populate_by_name=True, serialize_by_alias=True)


class MoveAccepted(Out):
    id: str = Field(description="Move id.")
    state: MoveState
    queued_position: int = Field(description="Moves that run before this one (0 = next).")
    target: float = Field(description="Target position [m].")
    profile: ProfileKind
    start: float = Field(description="Planned start position [m] (end of the previous move).")
    duration: float = Field(description="Planned move time [s].")
    k_queued: int | None = Field(None, description="Sample index when the move was queued.")
    links: MoveLinks


class Gap(Out):
    stream: str = Field(description="Stream with missing samples (state, command, status, ...).")
    k_from: int = Field(description="First missing sample index.")
    k_to: int = Field(description="Last missing sample index.")
    n: int = Field(description="Number of missing samples.")


class Recording(Out):
    status: RecordingState = Field(
        description="pending (not started), recording, complete (every sample, no gap), "
        "incomplete (see reason and gaps) or not_recorded (no recorder saw the move)."
    )
    complete: bool
    incomplete_reason: str | None = None
    k_first: int | None = Field(None, description="First recorded sample index (pre-trigger).")
    k_last: int | None = Field(None, description="Last recorded sample index (post-settle).")
    samples: dict[str, int] = Field(default_factory=dict, description="Stored samples per stream.")
    gaps: list[Gap] = Field(default_factory=list)


class MoveMetrics(Out):
    """Tracking metrics (see vcmrig.core.metrics for the definitions)."""

    model_config = ConfigDict(extra="allow")

    rms_error: float | None = Field(None, description="RMS of r - y during the move [m].")
    max_error: float | None = Field(None, description="Max |r - y| during the move [m].")
    settling_time: float | None = Field(
        None, description="Time after the reference stops until |y - target| stays in band [s]."
    )
    settled: bool | None = None
    overshoot: float | None = Field(None, description="Excursion beyond the target [m].")
    overshoot_pct: float | None = Field(None, description="Overshoot / |distance| [%].")
    final_error: float | None = Field(None, description="y[-1] - target at the end [m].")
    band: float | None = Field(None, description="Settling band used [m].")
    rms_u: float | None = Field(None, description="RMS command [V].")
    max_abs_u: float | None = Field(None, description="Max |u| [V].")
    saturated_fraction: float | None = Field(None, description="Fraction of saturated samples.")


class MoveOut(Out):
    id: str
    state: MoveState
    created_at: float = Field(description="Unix time the move was first seen [s].")
    request: dict[str, Any] = Field(description="Target [m], profile, duration [s], limits.")
    k_start: int | None = Field(None, description="Sample index at which the move started.")
    k_end: int | None = Field(None, description="Sample index at which the move ended.")
    period: float | None = Field(None, description="Sample period T [s] (t = k T).")
    reason: str | None = Field(None, description="Why the move was aborted or failed.")
    metrics: MoveMetrics | None = None
    recording: Recording
    links: MoveLinks
    rig_id: str | None = Field(None, description="The rig the move ran on.")
    config_hash: str | None = Field(
        None,
        description="sha256 of the configuration the move ran with, as read back from the "
        "controller and the estimator (null: not known, e.g. recorded before schema 3).",
    )
    config_labels: list[str] = Field(
        default_factory=list, description="Saved versions (name@version) with that hash."
    )
    config: dict[str, Any] | None = Field(
        None, description="The configuration's contents (GET /api/moves/{id} only)."
    )


class MoveList(Out):
    items: list[MoveOut]
    next_cursor: int | None = Field(
        None, description="Pass as ?cursor= for the next (older) page; null on the last page."
    )
    total: int = Field(description="Recorded moves in the database.")


class AbortOut(Out):
    aborted: bool
    reason: str


# ------------------------------------------------------------------ profiles
class ProfileParameter(Out):
    name: str
    unit: str
    required: bool
    mode: str = Field(description="always | duration | limits")
    description: str


class ProfileKindOut(Out):
    kind: ProfileKind
    description: str
    parameters: list[ProfileParameter]


class ProfilePreview(Out):
    kind: ProfileKind
    start: float = Field(description="[m]")
    target: float = Field(description="[m]")
    duration: float = Field(description="[s]")
    period: float = Field(description="Sample period of the preview [s].")
    peak_velocity: float = Field(description="[m/s]")
    peak_acceleration: float = Field(description="[m/s²]")
    peak_jerk: float | None = Field(description="[m/s³]; null when unbounded (steps in a).")
    t: list[float] = Field(description="Sample times [s].")
    p: list[float] = Field(description="Position [m].")
    v: list[float] = Field(description="Velocity [m/s].")
    a: list[float] = Field(description="Acceleration [m/s²].")
    decimated: int = Field(description="Every n-th sample is returned (max_points).")


# ------------------------------------------------------------------ controller
class Gains(Out):
    kp: float = Field(description="Proportional gain [V/m].")
    ki: float = Field(description="Integral gain [V/(m s)].")
    kd: float = Field(description="Derivative gain [V s/m].")
    d_filter_tau: float = Field(description="Derivative filter time constant [s].")
    anti_windup: str = Field(description="clamp | backcalc | none")
    kaw: float = Field(description="Back-calculation gain [1/s].")


class GainsUpdate(Strict):
    """Change some PID gains (others keep their value)."""

    kp: float | None = bounded("kp", None, "[V/m]")
    ki: float | None = bounded("ki", None, "[V/(m s)]")
    kd: float | None = bounded("kd", None, "[V s/m]")
    d_filter_tau: float | None = bounded("d_filter_tau", None, "[s]")
    kaw: float | None = bounded("kaw", None, "[1/s]")


class Compensation(Out):
    inertia: bool = Field(description="Inertia feedforward (Tm/K) a_ref.")
    viscous: bool = Field(description="Viscous feedforward (1/K) v_ref.")
    coulomb: bool = Field(description="Coulomb feedforward Fc sign(v_ref)/(Ka Kf).")
    adaptive: bool = Field(description="Use the live estimates (through the guard).")
    source: str = Field(
        "", description="Estimator whose estimates feed the feedforward ('' = none configured)."
    )
    discrete: bool = Field(
        False, description="Inertia + viscous from the exact inverse of the ZOH model G(z)."
    )
    integrator_release: bool = Field(
        False, description="At a move start, zero an integrator inside the stiction band."
    )


class CompensationUpdate(Strict):
    inertia: bool | None = None
    viscous: bool | None = None
    coulomb: bool | None = None
    adaptive: bool | None = None
    discrete: bool | None = None
    integrator_release: bool | None = None
    source: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_\-]+$",
        description="Switch the estimator that feeds the feedforward (a running estimator's name).",
    )


class DefaultProfile(Out):
    kind: ProfileKind
    duration: float = Field(description="[s]")


class DefaultProfileUpdate(Strict):
    kind: ProfileKind | None = None
    duration: float | None = bounded("duration", None, "[s]")


class ControllerOut(Out):
    state: str = Field(description="idle | moving | settling | fault | estop")
    fault: str
    degraded: bool = Field(description="Estimator lost/stale: feedforward on last valid params.")
    gains: Gains | None
    compensation: Compensation | None
    default_profile: DefaultProfile | None
    params_in_use: dict[str, Any] = Field(
        description="Feedforward model in use: K [m/(V s)], Tm [s], coulomb_volts [V], source."
    )
    queue_length: int | None = None
    move_id: str | None = None
    status: dict[str, Any] = Field(description="The controller's full status reply.")


class ProposedGains(Out):
    estimator: str | None = Field(description="Estimator whose K, Tm were used (null: nominal).")
    K: float = Field(description="Model gain [m/(V s)].")
    Tm: float = Field(description="Model time constant [s].")
    bandwidth_hz: float = Field(description="Requested closed-loop pole frequency [Hz].")
    gains: Gains
    phase_margin_deg: float | None = None
    bandwidth_3db_hz: float | None = None
    crossover_hz: float | None = None
    sensitivity_peak: float | None = None
    warnings: list[str] = Field(default_factory=list)


# ------------------------------------------------------------------ estimators and params
class EstimatorUpdate(Strict):
    """Reconfigure (or reset) one estimator; unspecified fields keep their value."""

    preset: str | None = Field(None, description="Start from this core preset.")
    method: Literal["rls", "rive"] | None = None
    lam: float | None = bounded("lam", None, "Forgetting factor λ [-]")
    p0: float | None = bounded("p0", None, "Initial covariance (scaled)")
    prefilter_tau: float | None = Field(
        None,
        ge=0,
        le=BOUNDS["prefilter_tau"].hi,
        description="Prefilter time constant [s]; 0 switches it off, otherwise within "
        f"{BOUNDS['prefilter_tau'].describe()}.",
    )
    decimation: int | None = bounded("decimation", None, "Estimator rate = rate/N")
    instrument: Literal["aux", "reference"] | None = None
    reset: bool = Field(False, description="Reset the estimator state (P, theta).")

    @field_validator("prefilter_tau")
    @classmethod
    def _prefilter_off_or_physical(cls, value: float | None) -> float | None:
        if value:
            BOUNDS["prefilter_tau"].check("prefilter_tau", value)
        return value


class ParamsOut(Out):
    name: str
    k: int = Field(description="Last rig sample used.")
    t: float = Field(description="[s]")
    K: float | None = Field(description="Model gain [m/(V s)].")
    Tm: float | None = Field(description="Model time constant [s].")
    m: float | None = Field(description="Moving mass [kg].")
    b: float | None = Field(description="Viscous friction [N s/m].")
    coulomb: float | None = Field(description="Coulomb level [N].")
    theta: list[float | None] = Field(description="[a1, a2, b1, b2] at the estimator period.")
    Ts: float = Field(description="Estimator period [s].")
    valid: bool
    reason: str
    health: str
    updates: int
    age_s: float | None = Field(description="Seconds since it was received.")


class TruthOut(Out):
    k: int
    m: float = Field(description="[kg]")
    b: float = Field(description="[N s/m]")
    coulomb: float = Field(description="[N]")
    coulomb_pos: float = Field(description="[N]")
    coulomb_neg: float = Field(description="[N]")
    K: float = Field(description="[m/(V s)]")
    Tm: float = Field(description="[s]")


class ParamsLatest(Out):
    estimators: dict[str, ParamsOut]
    truth: TruthOut | None = Field(description="Emulator truth (null on a hardware rig).")


class ParamsHistory(Out):
    estimator: str
    source: Literal["live", "recorded"] = Field(
        description="live: the API's in-memory buffer (full rate); recorded: the recorder's "
        "decimated history (recorder.params_history_rate_hz)."
    )
    k: list[int]
    t: list[float | None] = Field(description="[s]")
    K: list[float | None] = Field(description="[m/(V s)]")
    Tm: list[float | None] = Field(description="[s]")
    m: list[float | None] = Field(description="[kg]")
    b: list[float | None] = Field(description="[N s/m]")
    coulomb: list[float | None] = Field(description="[N]")
    valid: list[bool]


class EstimatorsOut(Out):
    estimators: list[dict[str, Any]]
    status: dict[str, Any]


# ------------------------------------------------------------------ rig
class ProcessStatus(Out):
    alive: bool
    since: float | None = Field(None, description="Unix time of the last change [s].")


class RigOut(Out):
    rig_id: str
    hardware: bool
    mode: str | None = Field(description="realtime | lockstep")
    rate_hz: float = Field(description="[Hz]")
    state: str | None = Field(description="Rig state: waiting | running | fault.")
    controller_state: str | None
    faults: list[str] = Field(description="Latched fault reasons (rig and controller).")
    estop: bool
    processes: dict[str, ProcessStatus]
    late_command_rate: float | None = Field(
        None, description="Fraction of ticks whose command was not there in time [-]."
    )
    late_command_rate_10s: float | None = Field(
        None, description="The same over the last 10 s (the rig's sliding window) [-]."
    )
    realtime_ok: bool | None = Field(
        None, description="False while the host does not hold the rate (> 1 % late over 10 s)."
    )
    loop: dict[str, Any] = Field(description="The rig's latest loop-health status (counters).")
    telemetry: dict[str, Any] = Field(
        description="API telemetry: WebSocket clients, frames, drops; ws_clients_detail: per "
        "client id, requested rate_hz, measured fps (last 2 s), starved (fps below half the "
        "requested rate), sent, dropped (queue full), skipped (event loop stalled); ws_starved."
    )


class ScenarioUpdate(Strict):
    """Emulator-only scenario controls (refused with 409 on a hardware rig)."""

    m: float | None = bounded("mass", None, "Moving mass (payload change) [kg]")
    b: float | None = bounded("viscous", None, "Viscous friction [N s/m]")
    coulomb: float | None = bounded(
        "coulomb", None, "Coulomb level [N] (both directions unless coulomb_neg)"
    )
    coulomb_neg: float | None = bounded("coulomb", None, "Coulomb level in - [N]")
    noise_sigma: float | None = bounded("noise_sigma", None, "Noise std [m]")
    noise_kind: Literal["none", "white", "ar1"] | None = None
    disturbance: float | None = bounded("disturbance", None, "External force [N]")

    @model_validator(mode="after")
    def _something(self) -> ScenarioUpdate:
        if all(getattr(self, n) is None for n in type(self).model_fields):
            raise ValueError("give at least one scenario field")
        return self


class ActionOut(Out):
    ok: bool
    reason: str
    data: dict[str, Any] = Field(default_factory=dict)


# ------------------------------------------------------------------ experiments
class FrictionExperimentCreate(Strict):
    """The paper's friction characterisation: breakaway both ways + constant-velocity sweep."""

    velocities: list[Annotated[float, bounded("v_max", ...)]] | None = Field(
        None,
        min_length=2,
        max_length=40,
        description="Sweep speeds [m/s] (positive; each is run both ways). Default 8 speeds.",
    )
    distance: float = Field(
        0.02, gt=0, le=0.048, description="Travel of each constant-velocity run [m]."
    )
    accel: float = Field(2.0, gt=0, le=1000, description="Acceleration of the sweep runs [m/s²].")
    breakaway: bool = Field(True, description="Also run the open-loop breakaway ramps.")
    ramp_rate: float = bounded("ramp_rate", 0.5, "Breakaway command ramp rate [V/s]")
    ramp_u_max: float = Field(
        1.0, gt=0, le=100, description="Largest breakaway ramp command [V] (at most the u limit)."
    )
    compensation_off: bool = Field(
        True, description="Switch the compensation off during the runs (restored afterwards)."
    )


class MoveSpec(Strict):
    target: float = bounded("position", description="[m]")
    profile: ProfileKind | None = None
    duration: float | None = bounded("duration", None, "[s]")


class ABExperimentCreate(Strict):
    """The same move sequence twice: compensation off vs on, or estimator A vs B."""

    compare: Literal["compensation", "estimator", "feedforward"] = Field(
        "compensation",
        description="compensation: variant A without, B with feedforward compensation; "
        "estimator: the compensation fed by estimator A, then by estimator B; "
        "feedforward: A the continuous inverse, B the exact discrete-model inverse with the "
        "integrator release at move start.",
    )
    estimator_a: str | None = Field(None, description="Estimator of variant A (compare=estimator).")
    estimator_b: str | None = Field(None, description="Estimator of variant B (compare=estimator).")
    moves: list[MoveSpec] = Field(min_length=1, max_length=50)
    repeats: int = Field(1, ge=1, le=20, description="Run the sequence this many times each.")
    return_to_start: bool = Field(True, description="Move back to the start before each variant.")


class ExcitationIn(Strict):
    """Excitation signal (vcmrig.core.excitation; amplitudes in m for reference, V for command
    injection). The servo's soft limits and u_max bound it; bad combinations are 422."""

    kind: Literal["multisine", "sweep", "prbs"] = "multisine"
    injection: Literal["reference", "command"] = "reference"
    amplitude: float = Field(20e-6, gt=0, le=10.0, description="[m] or [V]")
    f_lo: float = Field(2.0, gt=0, description="[Hz]")
    f_hi: float = Field(400.0, gt=0, description="[Hz] (at most Nyquist)")
    period_samples: int = Field(1000, ge=16, le=65536)
    periods: int = Field(6, ge=1, le=100)
    settle_periods: int = Field(2, ge=1, le=20)
    lines: int = Field(60, ge=0, le=32768, description="multisine lines (0 = every bin)")
    phases: Literal["schroeder", "random"] = "schroeder"
    seed: int = Field(0, ge=0, le=2**31 - 1)
    crest_iterations: int = Field(0, ge=0, le=1000)
    prbs_order: int = Field(10, ge=5, le=16)
    prbs_hold: int = Field(1, ge=1, le=64)


class FrfExperimentCreate(Strict):
    """Frequency response: one excitation about the current position, Bode data of P, S, T."""

    source: Literal["live", "simulation"] = Field(
        "live", description="live: on the running stack; simulation: the in-process loop."
    )
    excitation: ExcitationIn = Field(default_factory=ExcitationIn)
    compensation: bool = Field(False, description="Keep the feedforward on during the run.")
    min_coherence: float = Field(0.9, gt=0, lt=1, description="Coherence for 'measured'.")


class SequenceStep(Strict):
    target: float = Field(description="[m]")
    profile: ProfileKind | None = None
    duration: float | None = Field(None, gt=0, le=60, description="[s] (or v_max + a_max)")
    v_max: float | None = Field(None, gt=0, le=10, description="[m/s]")
    a_max: float | None = Field(None, gt=0, le=1e4, description="[m/s²]")
    dwell: float = Field(0.0, ge=0, le=60, description="Rest after the move is done [s].")


class CycleLimits(Strict):
    """Pass/fail limits of a cycle test: the largest acceptable |metric| of every move."""

    rms_error: float | None = Field(None, ge=0, le=1.0, allow_inf_nan=False, description="[m]")
    max_error: float | None = Field(None, ge=0, le=1.0, allow_inf_nan=False, description="[m]")
    settling_time: float | None = Field(
        None, ge=0, le=60.0, allow_inf_nan=False, description="[s]; a move that never settles fails"
    )
    overshoot: float | None = Field(None, ge=0, le=1.0, allow_inf_nan=False, description="[m]")
    final_error: float | None = Field(None, ge=0, le=1.0, allow_inf_nan=False, description="[m]")


class SequenceCreate(Strict):
    """A live move sequence: ``steps`` (or a shipped ``scenario``'s moves), ``repeats`` times."""

    steps: list[SequenceStep] | None = Field(None, min_length=1, max_length=200)
    scenario: str | None = Field(
        None,
        min_length=1,
        max_length=64,
        pattern=r"^[A-Za-z0-9_\-]+$",
        description="Name of a scenario in config/scenarios (its moves, dwells and repeat).",
    )
    repeats: int | None = Field(
        None, ge=1, le=1000, description="Default: 1 (steps) or the scenario's repeat."
    )
    limits: CycleLimits | None = Field(
        None,
        description="Pass/fail limits: the result's statistics say, per metric, how many moves "
        "were within them, and `passed`.",
    )


class ExperimentOut(Out):
    id: str
    kind: Literal["friction", "ab", "frf", "sequence"]
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float = Field(description="0..1")
    step: str = Field(description="What is running now.")
    created_at: float = Field(description="Unix time [s].")
    finished_at: float | None = None
    error: str | None = None
    request: dict[str, Any]
    result: dict[str, Any] | None = None


class ExperimentList(Out):
    items: list[ExperimentOut]


# ---------------------------------------------------------------- fleet (issue 9)
class RigSummary(Out):
    """One rig of the fleet, from live telemetry (``GET /api/rigs``)."""

    rig_id: str
    default: bool = Field(description="The rig of the paths without /rigs/{rig} (rig.id).")
    alive: dict[str, bool] = Field(description="Liveliness per role (rig, controller, ...).")
    state: str | None = Field(description="Rig state: waiting | running | fault.")
    controller_state: str | None = Field(description="idle | moving | settling | fault | estop")
    estop: bool
    faults: list[str]
    late_command_rate_10s: float | None = Field(
        description="Ticks without a fresh command over the last 10 s (0..1; x100 for %)."
    )
    current_move: str | None = Field(description="Id of the move running now.")
    position: float | None = Field(description="Last measured position y [m].")
    links: dict[str, str]
    params_source: str | None = Field(None, description="Estimator feeding the compensation.")
    m: float | None = Field(None, description="Its last valid moving-mass estimate [kg].")
    b: float | None = Field(None, description="Its last valid viscous-friction estimate [N s/m].")
    m_true: float | None = Field(None, description="Emulator truth of m [kg] (null on hardware).")
    b_true: float | None = Field(None, description="Emulator truth of b [N s/m].")


class FleetOut(Out):
    rigs: list[RigSummary]
    default_rig: str


class FleetEstopOut(Out):
    results: dict[str, ActionOut] = Field(description="Per rig: the e-stop reply.")
