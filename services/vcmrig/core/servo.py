r"""Servo controller: move queue + PID + feedforward + parameter guard + safety.

A pure state machine, used identically by the in-process simulation and by the real-time
controller process. Time enters only as the sample index ``k`` (period ``T``).

Timing (docs/CONTRACTS.md)
--------------------------
``step(k, y)`` receives :math:`y(k)` and returns the command that the amplifier applies over
:math:`[t_{k+1}, t_{k+2})` (one sample of computational delay). A move activated at step
:math:`k_0` therefore has profile time :math:`\tau(k) = (k - k_0 - 1)T` for the position
reference :math:`r(k) = p(\tau(k))` — the reference starts to move one sample after activation,
exactly when the first command computed for the move reaches the plant — while the feedforward
is evaluated at :math:`\tau(k) + L T` with lead :math:`L` = ``ff_lead_samples`` (default 1.5 =
one sample of delay plus half a sample for the zero-order hold, i.e. the mid-point of the
interval the command will be applied in). ``v_ref``/``a_ref`` in :class:`ServoOutput` are
:math:`\dot p(\tau(k))`, :math:`\ddot p(\tau(k))`, aligned with ``r``.

Control law
-----------
:math:`u = \operatorname{sat}(u_{pid} + u_{ff})` with the PID of :mod:`vcmrig.core.control`;
the servo passes :math:`(r(k) - r(k-1))/T` as the D term's reference velocity, so the derivative
acts on the velocity *error* (no kick: references are continuous profiles), and the limits and
anti-windup see the total command.

Per-sample cost
---------------
Profiles are sampled once, vectorised, when a move is accepted; ``step`` only indexes Python
lists and does float arithmetic (no numpy): ~1.5–2 µs per step on an idle core.

States
------
``'idle'`` (holding the last target), ``'moving'`` (a profile or an abort stop ramp is running),
``'settling'`` (profile ended; waiting for ``|e| <= settle_band`` for ``settle_hold_time``, or
``settle_timeout``), ``'fault'`` (following error, travel, non-finite measurement) and
``'estop'``. In ``'fault'``/``'estop'`` the command is 0, the PID is reset, the queue is
cleared and moves are refused until :meth:`ServoController.reset_fault`.

Queued moves start when the previous move is done (settled or timed out), from the previous
target.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Literal, NamedTuple

import numpy as np

from vcmrig.core.bounds import BOUNDS
from vcmrig.core.control import (
    DEFAULT_GAINS,
    PID,
    Feedforward,
    FeedforwardParams,
    GuardSettings,
    ParameterGuard,
    PIDGains,
    discrete_inverse_coefficients,
)
from vcmrig.core.excitation import ExcitationSpec, excitation_signal
from vcmrig.core.lifecycle import MoveIds
from vcmrig.core.openloop import OpenLoopRamp, ramp_command, validate_ramp
from vcmrig.core.profiles import make_profile

IDLE = "idle"
MOVING = "moving"
SETTLING = "settling"
FAULT = "fault"
ESTOP = "estop"
OPENLOOP = "openloop"

#: Why a motion request was refused (see MoveDecision); the protocol maps it to Reply.code.
RefusalKind = Literal["invalid", "state"]
STATES = (IDLE, MOVING, SETTLING, FAULT, ESTOP, OPENLOOP)

Event = dict[str, Any]

#: Nominal feedforward parameters of the default plant (Fc = 0.3 N → 0.03 V); ``DEFAULT_GAINS``
#: (from :mod:`vcmrig.core.control`) and these are pinned to the shipped TOML by a test.
DEFAULT_FF_PARAMS = FeedforwardParams.from_physical(0.5, 5.0, 1.0, 10.0, 10.0, Fc=0.3)


@dataclass(frozen=True, slots=True)
class ServoConfig:
    """Configuration of :class:`ServoController`.

    Parameters
    ----------
    gains : PIDGains
        PID gains.
    u_max : float
        Command limit [V]; the total command is saturated to ``[-u_max, u_max]``.
    soft_limits : tuple of float
        Allowed target range ``(lo, hi)`` [m].
    following_error_limit : float
        Trip level [m] of ``|r - y|``; 0 disables the check.
    travel_trip_margin : float or None
        Fault when ``y`` leaves ``[lo - margin, hi + margin]`` [m]; None disables.
    ff_inertia, ff_viscous, ff_coulomb : bool
        Feedforward terms enabled.
    adaptive : bool
        Use the guard-accepted on-line parameters (else the nominal ones).
    nominal : FeedforwardParams
        Nominal model parameters (K [m/s/V], Tm [s], Coulomb command [V]).
    coulomb_velocity_eps : float
        Smooth-sign velocity scale [m/s] of the Coulomb term (0 = hard sign).
    ff_lead_samples : float
        Feedforward lead over the position reference [samples] (module docstring).
    guard : GuardSettings
        Plausibility limits for on-line parameters.
    settle_band : float
        ``|e|`` band [m] for "settled".
    settle_hold_time : float
        Time [s] the error must stay in the band.
    settle_timeout : float
        Time [s] after the profile end after which the move is done with ``settled=False``.
    max_queue : int
        Largest number of waiting moves (the active one not counted).
    abort_decel : float
        Deceleration [m/s²] of the stop ramp on :meth:`ServoController.abort`
        (``inf`` = hold the current reference at once).
    max_move_duration : float
        Longest accepted move [s] (bounds the precomputed reference).
    ff_discrete : bool
        Inertia + viscous feedforward from the exact ZOH model :math:`G(z)` of the parameters in
        use (adaptive like the continuous one), inverted exactly: a stable recursion with the
        plant zero as its pole and two samples of reference preview
        (:func:`vcmrig.core.control.discrete_inverse_coefficients`), instead of the continuous
        :math:`(T_m/K)a + v/K` at the lead. The Coulomb term is the same in both. Models whose
        zero lies at radius >= ``ff_discrete_max_zero`` are not inverted (continuous is used).
    integrator_release : bool
        When a move starts from rest with the Coulomb compensation on and the PID integrator
        holds less than twice the Coulomb command in use, reset the integrator to 0: at rest
        the axis sticks and the integrator hunts inside the static-friction band (its value is
        then noise, not a load); once moving, the feedforward's Coulomb term does that job and
        the stale value would act as a step disturbance. A larger value (a real load, e.g.
        gravity) is kept.
    """

    gains: PIDGains = DEFAULT_GAINS
    u_max: float = 10.0
    soft_limits: tuple[float, float] = (-0.024, 0.024)
    following_error_limit: float = 1e-3
    travel_trip_margin: float | None = 2e-3
    ff_inertia: bool = True
    ff_viscous: bool = True
    ff_coulomb: bool = True
    adaptive: bool = False
    nominal: FeedforwardParams = DEFAULT_FF_PARAMS
    coulomb_velocity_eps: float = 1e-3
    ff_lead_samples: float = 1.5
    guard: GuardSettings = field(default_factory=GuardSettings)
    settle_band: float = 10e-6
    settle_hold_time: float = 5e-3
    settle_timeout: float = 0.25
    max_queue: int = 16
    abort_decel: float = 50.0
    max_move_duration: float = 60.0
    ff_discrete: bool = False
    integrator_release: bool = False
    ff_discrete_max_zero: float = 0.98

    def __post_init__(self) -> None:
        lo, hi = self.soft_limits
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"soft_limits must be finite with lo < hi, got {self.soft_limits}")
        checks: tuple[tuple[str, float, bool], ...] = (
            ("u_max", self.u_max, self.u_max > 0.0),
            ("following_error_limit", self.following_error_limit, self.following_error_limit >= 0),
            ("coulomb_velocity_eps", self.coulomb_velocity_eps, self.coulomb_velocity_eps >= 0),
            ("ff_lead_samples", self.ff_lead_samples, self.ff_lead_samples >= 0.0),
            ("settle_band", self.settle_band, self.settle_band > 0.0),
            ("settle_hold_time", self.settle_hold_time, self.settle_hold_time >= 0.0),
            ("settle_timeout", self.settle_timeout, self.settle_timeout > 0.0),
            ("max_move_duration", self.max_move_duration, self.max_move_duration > 0.0),
            (
                "ff_discrete_max_zero",
                self.ff_discrete_max_zero,
                0.0 < self.ff_discrete_max_zero <= 1.0,
            ),
        )
        for name, value, ok in checks:
            if not (math.isfinite(value) and ok):
                raise ValueError(f"invalid {name}: {value!r}")
        for name, key in (  # physical bounds (vcmrig.core.bounds)
            ("u_max", "u_max"),
            ("following_error_limit", "following_error_limit"),
            ("settle_band", "settle_band"),
            ("settle_hold_time", "settle_time"),
            ("settle_timeout", "settle_timeout"),
        ):
            BOUNDS[key].check(name, getattr(self, name))
        for x in self.soft_limits:
            BOUNDS["position"].check("soft_limits", x)
        if self.travel_trip_margin is not None and not (
            math.isfinite(self.travel_trip_margin) and self.travel_trip_margin >= 0.0
        ):
            raise ValueError(f"invalid travel_trip_margin: {self.travel_trip_margin!r}")
        if not (self.abort_decel > 0.0):
            raise ValueError(f"abort_decel must be > 0, got {self.abort_decel!r}")
        if self.max_queue < 0:
            raise ValueError(f"max_queue must be >= 0, got {self.max_queue}")


@dataclass(frozen=True, slots=True)
class MoveRequest:
    """A point-to-point move request (see :func:`vcmrig.core.profiles.make_profile`).

    Parameters
    ----------
    target : float
        End position [m].
    kind : str
        Profile kind: 'cubic', 'quintic', 'trapezoid' or 'scurve'.
    duration : float, optional
        Move time [s] (or give the limits).
    v_max, a_max, j_max : float, optional
        Limits [m/s], [m/s²], [m/s³].
    move_id : str, optional
        An in-process caller's id, refused when already used by the servo's allocator
        (:class:`~vcmrig.core.lifecycle.MoveIds`); generated (``'<prefix>m1'``, ...) when None.
        The controller process passes none: its moves are named by the allocator only.
    excitation : ExcitationSpec, optional
        For ``kind='excitation'`` only: the signal (:mod:`vcmrig.core.excitation`) added to the
        reference or to the command while the axis holds ``target`` (which must be where the
        move starts); duration and limits are not given.
    """

    target: float
    kind: str = "cubic"
    duration: float | None = None
    v_max: float | None = None
    a_max: float | None = None
    j_max: float | None = None
    move_id: str | None = None
    excitation: ExcitationSpec | None = None


class PlannedMove(NamedTuple):
    """A validated move with its sampled trajectory, not yet queued (see
    :meth:`ServoController.plan_move`); ``plan`` is None for an excitation."""

    request: MoveRequest
    start: float
    plan: tuple[_Trajectory, float] | None


class MoveDecision(NamedTuple):
    """Answer to :meth:`ServoController.request_move`.

    Attributes
    ----------
    accepted : bool
        True if the move was queued.
    reason : str
        "accepted" / "queued" or why it was refused.
    move_id : str or None
        Id of the move (generated if the request had none).
    queued_position : int
        Number of moves that run before this one (0 = starts next); -1 when refused.
    code : {"invalid", "state"} or None
        Why refused: the request itself (``invalid``) or the servo's state (``state``: e-stop,
        fault, busy, queue full); None when accepted.
    start : float
        Planned start position [m]: the end of the queue ahead of the move (nan when refused).
    duration : float
        Planned duration of its profile [s] (nan when refused).
    """

    accepted: bool
    reason: str
    move_id: str | None
    queued_position: int
    code: RefusalKind | None = None
    start: float = math.nan
    duration: float = math.nan


class ServoOutput(NamedTuple):
    """Result of one :meth:`ServoController.step` (CONTRACTS.md).

    Attributes
    ----------
    u : float
        Command [V] (applied over :math:`[t_{k+1}, t_{k+2})`).
    r, v_ref, a_ref : float
        Reference position [m], velocity [m/s], acceleration [m/s²] at :math:`t_k`.
    error : float
        :math:`r - y` [m].
    u_pid, u_p, u_i, u_d : float
        PID total and parts [V].
    u_ff_inertia, u_ff_viscous, u_ff_coulomb : float
        Feedforward parts [V].
    saturated : bool
        Command limit active.
    move_id : str or None
        Active move.
    state : str
        Controller state after this step.
    events : tuple of dict
        Events of this step (each has ``'type'`` and ``'k'``).
    u_exc : float
        Excitation added to the command [V] (an ``excitation`` move with command injection).
    """

    u: float
    r: float
    v_ref: float
    a_ref: float
    error: float
    u_pid: float
    u_p: float
    u_i: float
    u_d: float
    u_ff_inertia: float
    u_ff_viscous: float
    u_ff_coulomb: float
    saturated: bool
    move_id: str | None
    state: str
    events: tuple[Event, ...]
    u_exc: float = 0.0  # excitation added to the command [V] (command-injection FRF)


_NO_EVENTS: tuple[Event, ...] = ()
_new_output = tuple.__new__  # ServoOutput from a tuple of all its fields (hot path)


class _Trajectory:
    """Precomputed reference rows ``(p, v, a, v_ff, a_ff)`` indexed by ``k - k0``.

    Row ``i`` holds the position reference at profile time ``(i - 1) T`` (``i`` counted from
    activation; for a stop ramp from the abort) and the feedforward inputs ``ff_lead`` later.
    """

    __slots__ = ("n", "rows", "target", "u_add")

    def __init__(
        self,
        rows: list[tuple[float, float, float, float, float]],
        target: float,
        u_add: list[float] | None = None,
    ) -> None:
        self.rows = rows
        self.n = len(rows)
        self.target = target
        self.u_add = u_add  # command excitation per row [V] (None: none)


def _rows(
    p: np.ndarray, v: np.ndarray, a: np.ndarray, vff: np.ndarray, aff: np.ndarray
) -> list[tuple[float, float, float, float, float]]:
    return list(zip(p.tolist(), v.tolist(), a.tolist(), vff.tolist(), aff.tolist(), strict=True))


class _Move:
    __slots__ = ("duration", "k_requested", "kind", "move_id", "start", "target", "traj")

    def __init__(
        self,
        move_id: str,
        kind: str,
        start: float,
        target: float,
        *,
        duration: float,
        traj: _Trajectory,
        k_requested: int,
    ) -> None:
        self.move_id = move_id
        self.kind = kind
        self.start = start
        self.target = target
        self.duration = duration
        self.traj = traj
        self.k_requested = k_requested


class _OpenLoop:
    __slots__ = ("k0", "k_requested", "n", "ramp", "ramp_id", "u_last", "y0")

    def __init__(self, ramp: OpenLoopRamp, ramp_id: str, *, k_requested: int) -> None:
        self.ramp = ramp
        self.ramp_id = ramp_id
        self.k_requested = k_requested
        self.k0 = -1  # set at the first step
        self.y0 = math.nan
        self.u_last = 0.0
        self.n = 0


class ServoController:
    """Servo state machine: queue of moves, PID + feedforward, guard, following-error safety.

    Parameters
    ----------
    cfg : ServoConfig
        Configuration.
    T : float
        Sample period [s].
    initial_position : float
        Initial reference [m] (normally the first measured position).
    ids : MoveIds, optional
        The move-id allocator (ids of moves ``m<n>``, ramps ``ol<n>``, excitations ``x<n>``
        with its prefix); a controller process shares one across the servos of its rig runs.
        Default: a fresh one without prefix.
    """

    def __init__(
        self,
        cfg: ServoConfig,
        T: float,
        initial_position: float = 0.0,
        *,
        ids: MoveIds | None = None,
    ) -> None:
        if not (math.isfinite(T) and T > 0.0):
            raise ValueError(f"T must be > 0, got {T!r}")
        self.cfg = cfg
        self.T = float(T)
        self._inv_T = 1.0 / self.T
        self._pid = PID(cfg.gains, self.T, -cfg.u_max, cfg.u_max)
        self._guard = ParameterGuard(cfg.nominal, cfg.guard)
        self._ff = Feedforward(
            cfg.nominal, cfg.ff_inertia, cfg.ff_viscous, cfg.ff_coulomb, cfg.coulomb_velocity_eps
        )
        self._adaptive = bool(cfg.adaptive)
        self._discrete = bool(cfg.ff_discrete)
        self._release = bool(cfg.integrator_release)
        self._zp_params: FeedforwardParams | None = None
        self._zp = (0.0, 0.0, 0.0, 0.0)
        self._zx_v = self._zx_i = 0.0  # inverse filter states (last viscous / inertia parts)
        self._lo, self._hi = cfg.soft_limits
        m = cfg.travel_trip_margin
        self._trip_lo = -math.inf if m is None else self._lo - m
        self._trip_hi = math.inf if m is None else self._hi + m
        self._ferr = cfg.following_error_limit
        self._band = cfg.settle_band
        self._hold_n = max(1, math.ceil(cfg.settle_hold_time / self.T - 1e-9))
        self._timeout_n = max(1, math.ceil(cfg.settle_timeout / self.T - 1e-9))
        self._state = IDLE
        self._queue: deque[_Move] = deque()
        self._move: _Move | None = None
        self._traj: _Trajectory | None = None
        self._k0 = 0
        self._k_end = 0
        self._in_band = 0
        self._r_hold = float(initial_position)
        self._r = self._r_hold
        self._v_ref = 0.0
        self._y_last = float(initial_position)
        self._pid.reset(self._y_last)
        self._pending: list[Event] = []
        self._last_k = -1
        self._fault_reason = ""
        self._ids = MoveIds() if ids is None else ids
        self._ol: _OpenLoop | None = None
        self._err_max = 0.0
        self._err_sq = 0.0
        self._err_n = 0
        self._sat_move = 0
        self._steps = 0
        self._counters: dict[str, int] = {
            "moves_accepted": 0,
            "moves_refused": 0,
            "moves_started": 0,
            "moves_done": 0,
            "moves_settled": 0,
            "moves_aborted": 0,
            "faults": 0,
            "estops": 0,
            "saturated_samples": 0,
        }

    # ---------------------------------------------------------------------------------------
    # properties
    # ---------------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """Current state."""
        return self._state

    @property
    def reference(self) -> float:
        """Reference position [m] of the last step."""
        return self._r

    @property
    def params_in_use(self) -> FeedforwardParams:
        """Feedforward parameters in use."""
        return self._ff.params

    @property
    def guard(self) -> ParameterGuard:
        """The parameter guard (read its counters; offer through :meth:`offer_params`)."""
        return self._guard

    @property
    def gains(self) -> PIDGains:
        """PID gains in use."""
        return self._pid.gains

    # ---------------------------------------------------------------------------------------
    # commands
    # ---------------------------------------------------------------------------------------
    def _tail_position(self) -> float:
        if self._queue:
            return self._queue[-1].target
        if self._traj is not None:
            return self._traj.target
        return self._r_hold

    def _refuse(self, reason: str, move_id: str | None, code: RefusalKind) -> MoveDecision:
        self._counters["moves_refused"] += 1
        return MoveDecision(False, reason, move_id, -1, code)

    def _refuse_unavailable(self, move_id: str | None) -> MoveDecision | None:
        """The refusal every new motion gets for a reused id or when faulted/e-stopped."""
        if move_id is not None and self._ids.used(move_id):
            return self._refuse(f"move id {move_id!r} already used", move_id, "invalid")
        if self._state == ESTOP:
            return self._refuse("e-stop active: call reset_fault() first", move_id, "state")
        if self._state == FAULT:
            return self._refuse(
                f"faulted ({self._fault_reason}): call reset_fault() first", move_id, "state"
            )
        return None

    def _travel_trip(self, y: float) -> str:
        """Why the measurement ``y`` trips the travel check ('' when inside the trip range)."""
        if not math.isfinite(y):
            return "non-finite measurement"
        lo, hi = self._trip_lo, self._trip_hi
        if lo <= y <= hi:
            return ""
        return f"position {y:.6g} m outside travel [{lo:.6g}, {hi:.6g}] m"

    def request_move(self, req: MoveRequest, k: int) -> MoveDecision:
        """Validate and queue a move.

        The move starts from the end position of the previous queued/active move (or the
        current held reference) and becomes active at the first :meth:`step` after the
        previous move is done.

        Parameters
        ----------
        req : MoveRequest
            The move.
        k : int
            Sample index at which the request arrived (kept for latency bookkeeping).

        Returns
        -------
        MoveDecision
            Refused (with the reason) when faulted/e-stopped, the target is not finite or
            outside the soft limits, the profile parameters are invalid (the profile's
            ``ValueError`` message), the move is longer than ``max_move_duration``, or the
            queue is full.
        """
        planned = self.plan_move(req, k)
        if isinstance(planned, MoveDecision):
            return planned
        return self.commit_move(planned, k)

    def plan_move(self, req: MoveRequest, k: int) -> PlannedMove | MoveDecision:
        r"""Validate ``req`` and sample its profile from the current queue end, without queueing it.

        This is the expensive part of :meth:`request_move` (hundreds of microseconds for the
        profile): a real-time caller does it outside its lock and then :meth:`commit_move`\ s the
        result (which plans again, in place, if the queue end moved meanwhile). Returns the
        refusal instead when the request cannot be queued now.
        """
        mid = req.move_id
        refused = self._refuse_unavailable(mid)
        if refused is not None:
            return refused
        try:
            target = float(req.target)
        except (TypeError, ValueError):
            return self._refuse(f"target is not a number: {req.target!r}", mid, "invalid")
        if not math.isfinite(target):
            return self._refuse(f"target must be finite, got {target!r}", mid, "invalid")
        if target > self._hi:
            return self._refuse(
                f"target {target:.6g} m above the upper soft limit {self._hi:.6g} m", mid, "invalid"
            )
        if target < self._lo:
            return self._refuse(
                f"target {target:.6g} m below the lower soft limit {self._lo:.6g} m", mid, "invalid"
            )
        start = self._tail_position()
        if req.kind == "excitation" or req.excitation is not None:
            return PlannedMove(req, start, None)
        try:
            prof = make_profile(
                req.kind, start, target, req.duration, req.v_max, req.a_max, req.j_max
            )
        except ValueError as exc:
            return self._refuse(f"invalid profile: {exc}", mid, "invalid")
        if prof.duration > self.cfg.max_move_duration:
            return self._refuse(
                f"move takes {prof.duration:.6g} s > max_move_duration "
                f"{self.cfg.max_move_duration:.6g} s",
                mid,
                "invalid",
            )
        T = self.T
        hold = 1
        n = math.ceil(prof.duration / T - 1e-9) + hold
        t_pos = (np.arange(n, dtype=np.float64) - hold) * T
        p, v, a = prof.sample(t_pos)
        _, vff, aff = prof.sample(t_pos + self.cfg.ff_lead_samples * T)
        traj = _Trajectory(_rows(p, v, a, vff, aff), target)
        return PlannedMove(req, start, (traj, prof.duration))

    def commit_move(self, planned: PlannedMove, k: int) -> MoveDecision:
        """Queue a move from :meth:`plan_move` (re-planned here if the queue end has moved)."""
        req = planned.request
        mid = req.move_id
        refused = self._refuse_unavailable(mid)
        if refused is not None:
            return refused
        ahead = len(self._queue) + (1 if self._traj is not None or self._state != IDLE else 0)
        if ahead > self.cfg.max_queue:
            return self._refuse(f"queue full ({self.cfg.max_queue} moves waiting)", mid, "state")
        start = self._tail_position()
        if planned.plan is None:  # an excitation: planned here, it is cheap to check
            return self._request_excitation(req, start, float(req.target), mid, ahead, k)
        if start != planned.start:  # another move was queued or aborted meanwhile
            again = self.plan_move(req, k)
            if isinstance(again, MoveDecision):
                return again
            planned = again
        assert planned.plan is not None
        traj, duration = planned.plan
        mid = self._ids.new("m") if mid is None else mid
        self._ids.claim(mid)
        move = _Move(
            mid, req.kind, start, traj.target, duration=duration, traj=traj, k_requested=int(k)
        )
        self._queue.append(move)
        self._counters["moves_accepted"] += 1
        return MoveDecision(
            True, "queued" if ahead else "accepted", mid, ahead, None, start, duration
        )

    def request_open_loop(self, ramp: OpenLoopRamp, k: int) -> MoveDecision:
        """Start an open-loop command ramp (breakaway test, :mod:`vcmrig.core.openloop`).

        Only from rest: refused when faulted/e-stopped, moving, settling or with moves queued,
        when the ramp is invalid, or when ``travel`` (with a 50 % coasting margin) from the
        current position would leave the soft limits. From the next :meth:`step` the output is
        the ramp (PID and feedforward bypassed, travel trip armed); it ends when the position
        has moved ``travel``, at the timeout, on :meth:`abort` or on a fault/e-stop, and then
        holds the position reached in closed loop. Emits ``openloop_started`` and
        ``openloop_done`` (``moved``, ``u_end``, ``y0``, ``y_end``, ``reason``).
        """
        rid = ramp.ramp_id
        refused = self._refuse_unavailable(rid)
        if refused is not None:
            return refused
        if self._state != IDLE or self._queue or self._traj is not None:
            return self._refuse(
                f"busy ({self._state}): open-loop ramps start from rest", rid, "state"
            )
        why = validate_ramp(ramp, self.cfg.u_max)
        if why:
            return self._refuse(f"invalid ramp: {why}", rid, "invalid")
        y = self._y_last
        reach = y + ramp.direction * 1.5 * ramp.travel
        if not (self._lo <= reach <= self._hi):
            return self._refuse(
                f"ramp travel to {reach:.6g} m would leave the soft limits "
                f"[{self._lo:.6g}, {self._hi:.6g}] m",
                rid,
                "invalid",
            )
        rid = self._ids.new("ol") if rid is None else rid
        self._ids.claim(rid)
        self._ol = _OpenLoop(ramp, rid, k_requested=int(k))
        self._state = OPENLOOP
        self._counters["moves_accepted"] += 1
        return MoveDecision(True, "accepted", rid, 0, None, y, ramp.duration)

    def _end_open_loop(self, k: int | None, y: float, reason: str, moved: bool) -> None:
        ol = self._ol
        if ol is None:
            return
        self._ol = None
        self._pending.append(
            {
                "type": "openloop_done",
                "k": k,
                "move_id": ol.ramp_id,
                "moved": moved,
                "reason": reason,
                "u_end": ol.u_last,
                "y0": ol.y0,
                "y_end": y,
                "samples": ol.n,
            }
        )
        if self._state == OPENLOOP:
            self._state = IDLE
            hold = y if math.isfinite(y) else self._r_hold
            self._r_hold = self._r = hold
            self._v_ref = 0.0
            self._pid.reset(hold)

    def _step_open_loop(self, ol: _OpenLoop, k: int, y: float) -> ServoOutput | None:
        """One open-loop sample; None once the ramp has ended (the caller holds in closed loop)."""
        if ol.k0 < 0:
            ol.k0 = k
            ol.y0 = y
            self._counters["moves_started"] += 1
            self._pending.append(
                {
                    "type": "openloop_started",
                    "k": k,
                    "move_id": ol.ramp_id,
                    "direction": ol.ramp.direction,
                    "rate": ol.ramp.rate,
                    "u_max": ol.ramp.u_max,
                    "travel": ol.ramp.travel,
                    "latency": k - ol.k_requested,
                }
            )
        i = k - ol.k0
        why = self._travel_trip(y)
        if why:
            self._end_open_loop(k, y, why, moved=False)
            self._enter_safe(FAULT, why, k)
            return self._safe_output(ol.y0, 0.0, 0.0, ol.y0 - y, state=FAULT,
                                     events=self._flush_events(k))  # fmt: skip
        if abs(y - ol.y0) >= ol.ramp.travel:
            self._end_open_loop(k, y, "moved", moved=True)
            return None
        if i * self.T >= ol.ramp.duration:
            self._end_open_loop(k, y, "timeout: no motion", moved=False)
            return None
        u = ramp_command(ol.ramp, i, self.T)
        ol.u_last = u
        ol.n += 1
        self._r = ol.y0
        ev = self._flush_events(k) if self._pending else _NO_EVENTS
        return ServoOutput(
            u, ol.y0, 0.0, 0.0, ol.y0 - y, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False,
            ol.ramp_id, OPENLOOP, ev,
        )  # fmt: skip

    def _stop_trajectory(self, traj: _Trajectory, i_last: int) -> _Trajectory:
        r"""Stop ramp replacing ``traj`` after its row ``i_last`` (the last one used).

        Commands already computed still follow the old profile up to frame time
        :math:`t_m = mT`, :math:`m = \lceil L + 1/2 \rceil` (L = ``ff_lead_samples``; frame time 0 =
        row ``i_last``): the reference keeps the old rows until then and decelerates at constant
        deceleration :math:`\le` ``abort_decel`` from the old profile's state at :math:`t_m`, over a
        whole number of samples (raised if needed to stop inside the soft limits; ``inf`` holds
        at once). Row ``i`` of the result is at frame
        time :math:`(i+1)T`, its feedforward inputs at :math:`(i+1+L)T`.
        """
        T = self.T
        L = self.cfg.ff_lead_samples
        m = max(1, math.ceil(L + 0.5 - 1e-9))
        hold = (traj.target, 0.0, 0.0, 0.0, 0.0)

        def old(j: int) -> tuple[float, float, float, float, float]:
            return traj.rows[j] if 0 <= j < traj.n else hold

        pm, vm, _, _, _ = old(i_last + m)
        dec = self.cfg.abort_decel
        s = 1.0 if vm > 0.0 else -1.0
        t_stop = 0.0
        if vm != 0.0 and not math.isinf(dec):
            # Stop on the sample grid (a mid-interval acceleration step cannot be fed forward
            # exactly): round the stop time up, or down when the soft limit is what limits it.
            room = (self._hi - pm) if s > 0.0 else (pm - self._lo)
            if vm * vm / (2.0 * dec) > room:
                n_stop = math.floor(2.0 * max(room, 0.0) / abs(vm) / T + 1e-9)
            else:
                n_stop = math.ceil(abs(vm) / dec / T - 1e-9)
            if n_stop > 0:
                t_stop = n_stop * T
                dec = abs(vm) / t_stop
        target = pm + 0.5 * vm * t_stop
        t_m = m * T

        def decel(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            tc = np.clip(t - t_m, 0.0, t_stop)
            moving = (t - t_m) < t_stop
            pp = pm + vm * tc - 0.5 * s * dec * tc * tc if t_stop > 0.0 else np.full(t.shape, pm)
            vv = np.where(moving, vm - s * dec * tc, 0.0) if t_stop > 0.0 else np.zeros(t.shape)
            aa = np.where(moving, -s * dec, 0.0) if t_stop > 0.0 else np.zeros(t.shape)
            return pp, vv, aa

        n = max(m, m + math.ceil(t_stop / T - 1e-9))
        t_pos = (np.arange(n, dtype=np.float64) + 1.0) * T
        p, v, a = decel(t_pos)
        _, vff, aff = decel(t_pos + L * T)
        rows = _rows(p, v, a, vff, aff)
        for i in range(n):
            po, vo, ao, vfo, afo = old(i_last + 1 + i)
            if i + 1 <= m:  # committed: position reference continues the old profile
                rows[i] = (po, vo, ao, rows[i][3], rows[i][4])
            if (i + 1 + L) * T < t_m - 1e-12 * T:  # feedforward time still before t_m
                rows[i] = (rows[i][0], rows[i][1], rows[i][2], vfo, afo)
        return _Trajectory(rows, target)

    def holds(self, move_id: str) -> bool:
        """True while ``move_id`` is the active move or ramp, or waits in the queue."""
        if self._ol is not None and self._ol.ramp_id == move_id:
            return True
        if self._move is not None and self._move.move_id == move_id:
            return True
        return any(mv.move_id == move_id for mv in self._queue)

    def abort(self, k: int | None = None) -> bool:
        """Stop the active move and clear the queue.

        The reference decelerates to rest at ``cfg.abort_decel`` (constant deceleration,
        increased if needed to stop inside the soft limits, ``inf`` = hold) and then holds; the
        deceleration starts after the samples whose commands are already on their way (two for
        the default feedforward lead, see ``_stop_trajectory``), so the feedforward stays exact.
        A move that is already settling just holds its target. Emits ``move_aborted`` (with the
        cleared queue ids) in the next :meth:`step` output.

        Returns
        -------
        bool
            True if anything was aborted or cleared.
        """
        if self._state in (FAULT, ESTOP):
            return False
        if self._ol is not None:
            ol = self._ol
            self._counters["moves_aborted"] += 1
            self._end_open_loop(k, self._y_last, "abort", moved=False)
            self._pending.append(
                {"type": "move_aborted", "k": k, "move_id": ol.ramp_id, "cleared": [],
                 "reason": "abort"}
            )  # fmt: skip
            return True
        cleared = [m.move_id for m in self._queue]
        self._queue.clear()
        move = self._move
        if move is None and not cleared:
            return False
        if move is not None:
            self._counters["moves_aborted"] += 1
            if self._state == MOVING and self._traj is not None:
                i_last = self._last_k - self._k0
                self._traj = self._stop_trajectory(self._traj, i_last)
                self._k0 = self._last_k + 1
            else:
                self._traj = None
                self._r_hold = move.target
                self._state = IDLE
            self._move = None
        self._pending.append(
            {
                "type": "move_aborted",
                "k": k,
                "move_id": None if move is None else move.move_id,
                "cleared": cleared,
                "reason": "abort",
            }
        )
        return True

    def estop(self, k: int | None = None, reason: str = "e-stop") -> None:
        """Emergency stop: command 0 from the next step, queue cleared, moves refused.

        ``reason`` names the cause in the ``estop`` event and in the active move's
        ``move_aborted`` (e.g. the rig's safe state, the rig lost)."""
        if self._state == ESTOP:
            return
        self._enter_safe(ESTOP, reason, k)

    def take_events(self, k: int) -> tuple[Event, ...]:
        """The events queued since the last :meth:`step` (``k`` where they name none), for a
        shell that must publish them without a step, e.g. after an e-stop because the rig (the
        source of the steps) is gone."""
        return self._flush_events(k) if self._pending else _NO_EVENTS

    def reset_fault(self, k: int | None = None) -> bool:
        """Leave 'fault'/'estop': reference := last measured position, PID reset (bumpless).

        Returns
        -------
        bool
            True if the controller was faulted or e-stopped.
        """
        if self._state not in (FAULT, ESTOP):
            return False
        prev = self._state
        y = self._y_last
        self._r_hold = self._r = y if math.isfinite(y) else self._r_hold
        self._v_ref = 0.0
        self._pid.reset(self._r)
        self._state = IDLE
        self._fault_reason = ""
        self._pending.append({"type": "reset", "k": k, "from": prev, "position": self._r})
        return True

    def offer_params(
        self, K: float, Tm: float, coulomb_volts: float | None = None, k: int | None = None
    ) -> bool:
        """Offer on-line estimates through the guard; used by the feedforward if adaptive.

        Parameters
        ----------
        K : float
            Velocity gain [m/s/V].
        Tm : float
            Time constant [s].
        coulomb_volts : float or None
            Coulomb command [V]; None keeps the current value.
        k : int, optional
            Sample index (unused by the logic; for symmetry with the other commands).

        Returns
        -------
        bool
            True if the guard accepted the set (see ``guard.last_decision`` for the reason).
        """
        d = self._guard.offer(K, Tm, coulomb_volts)
        if d.accepted and self._adaptive:
            self._ff.set_params(self._guard.current)
        return d.accepted

    def set_gains(self, gains: PIDGains) -> None:
        """Replace the PID gains (bumpless for the integrator, see :meth:`PID.set_gains`)."""
        self._pid.set_gains(gains)
        self.cfg = replace(self.cfg, gains=gains)

    def set_compensation(
        self,
        inertia: bool | None = None,
        viscous: bool | None = None,
        coulomb: bool | None = None,
        adaptive: bool | None = None,
        discrete: bool | None = None,
        integrator_release: bool | None = None,
    ) -> None:
        """Switch feedforward terms, adaptation, the discrete-model inverse and the integrator
        release at move start (None = unchanged; see :class:`ServoConfig`)."""
        ff = self._ff
        if discrete is not None:
            self._discrete = bool(discrete)
            self._zx_v = self._zx_i = 0.0
        if integrator_release is not None:
            self._release = bool(integrator_release)
        if inertia is not None:
            ff.enable_inertia = bool(inertia)
        if viscous is not None:
            ff.enable_viscous = bool(viscous)
        if coulomb is not None:
            ff.enable_coulomb = bool(coulomb)
        if adaptive is not None:
            self._adaptive = bool(adaptive)
            ff.set_params(self._guard.current if self._adaptive else self.cfg.nominal)

    # ---------------------------------------------------------------------------------------
    # safety helpers
    # ---------------------------------------------------------------------------------------
    def _enter_safe(self, state: str, reason: str, k: int | None) -> None:
        if self._ol is not None:
            self._end_open_loop(k, self._y_last, reason, moved=False)
        cleared = [m.move_id for m in self._queue]
        self._queue.clear()
        move = self._move
        if move is not None:
            self._counters["moves_aborted"] += 1
        self._move = None
        self._traj = None
        self._r_hold = self._r
        self._v_ref = 0.0
        self._state = state
        self._fault_reason = reason
        self._pid.reset(self._y_last)
        self._counters["faults" if state == FAULT else "estops"] += 1
        if move is not None:
            self._pending.append(
                {
                    "type": "move_aborted",
                    "k": k,
                    "move_id": move.move_id,
                    "cleared": cleared,
                    "reason": reason,
                }
            )
        self._pending.append(
            {
                "type": "fault" if state == FAULT else "estop",
                "k": k,
                "reason": reason,
                "move_id": None if move is None else move.move_id,
                "cleared": cleared,
            }
        )

    @staticmethod
    def _safe_output(
        r: float, v: float, a: float, e: float, *, state: str, events: tuple[Event, ...]
    ) -> ServoOutput:
        """Output in 'fault'/'estop': zero command, all parts zero."""
        return ServoOutput(
            u=0.0,
            r=r,
            v_ref=v,
            a_ref=a,
            error=e,
            u_pid=0.0,
            u_p=0.0,
            u_i=0.0,
            u_d=0.0,
            u_ff_inertia=0.0,
            u_ff_viscous=0.0,
            u_ff_coulomb=0.0,
            saturated=False,
            move_id=None,
            state=state,
            events=events,
        )

    def _flush_events(self, k: int) -> tuple[Event, ...]:
        ev = self._pending
        self._pending = []
        for e in ev:
            if e["k"] is None:
                e["k"] = k
        return tuple(ev)

    # ---------------------------------------------------------------------------------------
    # per-sample
    # ---------------------------------------------------------------------------------------
    def _request_excitation(
        self, req: MoveRequest, start: float, target: float, mid: str | None, ahead: int, k: int
    ) -> MoveDecision:
        """Queue an ``excitation`` move (see :class:`MoveRequest`)."""
        spec = req.excitation
        if req.kind != "excitation" or spec is None:
            return self._refuse(
                "an excitation needs kind 'excitation' and its specification", mid, "invalid"
            )
        if any(x is not None for x in (req.duration, req.v_max, req.a_max, req.j_max)):
            return self._refuse("an excitation takes no duration or limits", mid, "invalid")
        if abs(target - start) > 1e-9:
            return self._refuse(
                f"an excitation holds where it starts ({start:.9g} m), not at {target:.9g} m",
                mid,
                "invalid",
            )
        try:
            sig = excitation_signal(spec, self.T)
        except ValueError as exc:
            return self._refuse(f"invalid excitation: {exc}", mid, "invalid")
        duration = sig.size * self.T
        if duration > self.cfg.max_move_duration:
            return self._refuse(
                f"excitation takes {duration:.6g} s > max_move_duration "
                f"{self.cfg.max_move_duration:.6g} s",
                mid,
                "invalid",
            )
        if spec.injection == "reference":
            if start + float(sig.max()) > self._hi or start + float(sig.min()) < self._lo:
                return self._refuse(
                    f"excitation of ±{float(np.abs(sig).max()):.6g} m about {start:.6g} m leaves "
                    f"the soft limits [{self._lo:.6g}, {self._hi:.6g}] m",
                    mid,
                    "invalid",
                )
        elif float(np.abs(sig).max()) > self.cfg.u_max:
            return self._refuse(
                f"command excitation peak {float(np.abs(sig).max()):.6g} V exceeds u_max "
                f"{self.cfg.u_max:.6g} V",
                mid,
                "invalid",
            )
        mid = self._ids.new("x") if mid is None else mid
        self._ids.claim(mid)
        T = self.T
        x = np.concatenate([[0.0], sig])  # row i holds profile time (i - 1) T
        n = x.size
        zero = np.zeros(n)
        if spec.injection == "reference":
            p = start + x
            v = np.gradient(x, T)
            a = np.gradient(v, T)
            idx = np.arange(n) + self.cfg.ff_lead_samples
            vff = np.interp(idx, np.arange(n), v, right=0.0)
            aff = np.interp(idx, np.arange(n), a, right=0.0)
            traj = _Trajectory(_rows(p, v, a, vff, aff), target)
        else:
            p = np.full(n, start)
            traj = _Trajectory(_rows(p, zero, zero, zero, zero), target, x.tolist())
        move = _Move(
            mid, "excitation", start, target, duration=duration, traj=traj, k_requested=int(k)
        )
        self._queue.append(move)
        self._counters["moves_accepted"] += 1
        return MoveDecision(
            True, "queued" if ahead else "accepted", mid, ahead, None, start, duration
        )

    def step(self, k: int, y: float) -> ServoOutput:
        """One control sample.

        Parameters
        ----------
        k : int
            Sample index of the measurement.
        y : float
            Measured position :math:`y(k)` [m].

        Returns
        -------
        ServoOutput
            Command for :math:`[t_{k+1}, t_{k+2})`, reference, parts, state and events.
        """
        self._last_k = k
        self._y_last = y
        self._steps += 1
        state = self._state
        if state == FAULT or state == ESTOP:  # noqa: PLR1714, SIM109 - no tuple per sample
            ev = self._flush_events(k) if self._pending else _NO_EVENTS
            r = self._r
            return self._safe_output(r, 0.0, 0.0, r - y, state=state, events=ev)
        if state == OPENLOOP and self._ol is not None:
            out = self._step_open_loop(self._ol, k, y)
            if out is not None:
                return out
            state = self._state
        traj = self._traj
        if traj is None and self._queue and state == IDLE:
            move = self._queue.popleft()
            self._move = move
            traj = self._traj = move.traj
            self._k0 = k
            state = self._state = MOVING
            self._err_max = self._err_sq = 0.0
            self._err_n = self._sat_move = 0
            self._counters["moves_started"] += 1
            if self._release and self._ff.enable_coulomb:
                uc = self._ff.params.coulomb_volts
                if abs(self._pid.integrator) < 2.0 * uc:
                    self._pid.set_integrator(0.0)
            self._pending.append(
                {
                    "type": "move_started",
                    "k": k,
                    "move_id": move.move_id,
                    "profile": move.kind,
                    "start": move.start,
                    "target": move.target,
                    "duration": move.duration,
                    "latency": k - move.k_requested,
                }
            )
        ux = 0.0
        if traj is not None:
            i = k - self._k0
            if 0 <= i < traj.n:
                r, v, a, vff, aff = traj.rows[i]
                if traj.u_add is not None:
                    ux = traj.u_add[i]
            else:
                r = traj.target
                v = a = vff = aff = 0.0
                if state == MOVING:
                    if self._move is None:  # end of an abort stop ramp
                        self._traj = None
                        self._r_hold = r
                        state = self._state = IDLE
                    else:
                        state = self._state = SETTLING
                        self._k_end = k
                        self._in_band = 0
        else:
            r = self._r_hold
            v = a = vff = aff = 0.0
        r_prev = self._r
        self._r = r
        self._v_ref = v
        # Feedforward.compute(vff, aff) written out (hot path: no call, no tuple per sample)
        ff = self._ff
        ui = ff._a_gain * aff if ff.enable_inertia else 0.0
        uv = ff._v_gain * vff if ff.enable_viscous else 0.0
        if ff.enable_coulomb and vff != 0.0:
            eps = ff._eps
            if eps > 0.0:  # noqa: SIM108
                uc = ff._uc * math.tanh(vff / eps)
            else:
                uc = ff._uc if vff > 0.0 else -ff._uc
        else:
            uc = 0.0
        if self._discrete:
            if traj is not None:
                ui, uv = self._zpetc(traj, k - self._k0)
            else:
                ui = self._zx_i = -self._zp[0] * self._zx_i
                uv = self._zx_v = -self._zp[0] * self._zx_v
        pid = self._pid
        u = pid.step(r, y, ui + uv + uc + ux, (r - r_prev) * self._inv_T)
        e = r - y
        ae = e if e >= 0.0 else -e
        if not (self._trip_lo <= y <= self._trip_hi) or (0.0 < self._ferr < ae):
            if math.isfinite(y) and 0.0 < self._ferr < ae:
                why = f"following error {e * 1e3:.3f} mm > {self._ferr * 1e3:.3f} mm"
            else:
                why = self._travel_trip(y)
            self._enter_safe(FAULT, why, k)
            return self._safe_output(r, v, a, e, state=FAULT, events=self._flush_events(k))
        sat = pid.saturated
        if sat:
            self._counters["saturated_samples"] += 1
        active = self._move
        if active is not None:
            if ae > self._err_max:  # noqa: PLR1730 - faster than max() in the hot path
                self._err_max = ae
            if state == MOVING:
                self._err_sq += e * e
                self._err_n += 1
                if sat:
                    self._sat_move += 1
            else:  # settling
                if ae <= self._band:
                    self._in_band += 1
                else:
                    self._in_band = 0
                waited = k - self._k_end + 1
                settled = self._in_band >= self._hold_n
                if settled or waited >= self._timeout_n:
                    self._finish(active, k, settled, waited)
                    state = IDLE
        ev = self._flush_events(k) if self._pending else _NO_EVENTS
        up = pid.u_p
        ud = pid.u_d
        uint = pid.u_i
        # built as a plain tuple of all 17 fields: the NamedTuple's generated __new__ costs
        # several times more, once per sample
        return _new_output(
            ServoOutput,
            (
                u,
                r,
                v,
                a,
                e,
                up + uint + ud,
                up,
                uint,
                ud,
                ui,
                uv,
                uc,
                sat,
                None if active is None else active.move_id,
                state,
                ev,
                ux,
            ),
        )

    def _zpetc(self, traj: _Trajectory, i: int) -> tuple[float, float]:
        """(inertia, viscous) parts of the discrete-model inverse for the command computed at
        row ``i`` (applied over the next interval), see :func:`discrete_inverse_coefficients`."""
        ff = self._ff
        p = ff.params
        if p is not self._zp_params:
            self._zp = discrete_inverse_coefficients(p.K, p.Tm, self.T)
            self._zp_params = p
        rho, cv, ca, radius = self._zp
        if radius >= self.cfg.ff_discrete_max_zero:  # too close to the unit circle: not inverted
            self._zx_v = self._zx_i = 0.0
            return ff.compute(traj.rows[i][3] if i < traj.n else 0.0,
                              traj.rows[i][4] if i < traj.n else 0.0)[:2]  # fmt: skip
        rows, n, tgt = traj.rows, traj.n, traj.target
        r0 = rows[i][0] if i < n else tgt
        r1 = rows[i + 1][0] if i + 1 < n else tgt
        r2 = rows[i + 2][0] if i + 2 < n else tgt
        d1 = r2 - r1
        uv = cv * d1 - rho * self._zx_v
        ui = ca * (d1 - r1 + r0) - rho * self._zx_i
        self._zx_v, self._zx_i = uv, ui
        return (ui if ff.enable_inertia else 0.0), (uv if ff.enable_viscous else 0.0)

    def _finish(self, move: _Move, k: int, settled: bool, waited: int) -> None:
        T = self.T
        c = self._counters
        c["moves_done"] += 1
        if settled:
            c["moves_settled"] += 1
        n = self._err_n
        self._pending.append(
            {
                "type": "move_done",
                "k": k,
                "move_id": move.move_id,
                "settled": settled,
                "settle_time": (waited - self._in_band) * T if settled else None,
                "profile_duration": move.duration,
                "max_abs_error": float(self._err_max),
                "rms_error_moving": math.sqrt(float(self._err_sq) / n) if n else 0.0,
                "saturated_samples": self._sat_move,
                "target": move.target,
            }
        )
        self._move = None
        self._traj = None
        self._r_hold = move.target
        self._state = IDLE

    # ---------------------------------------------------------------------------------------
    # status
    # ---------------------------------------------------------------------------------------
    def _active_id(self) -> str | None:
        """Id of the running open-loop ramp or move (None at rest)."""
        if self._ol is not None:
            return self._ol.ramp_id
        return None if self._move is None else self._move.move_id

    def status(self) -> dict[str, Any]:
        """Snapshot for operators and APIs (plain JSON-friendly types)."""
        p = self._ff.params
        g = self._pid.gains
        gd = self._guard
        return {
            "state": self._state,
            "move_id": self._active_id(),
            "stopping": self._state == MOVING and self._move is None,
            "queue_length": len(self._queue),
            "queued_ids": [m.move_id for m in self._queue],
            "reference": self._r,
            "fault_reason": self._fault_reason,
            "params": {"K": p.K, "Tm": p.Tm, "coulomb_volts": p.coulomb_volts},
            "params_source": "adaptive" if self._adaptive else "nominal",
            "compensation": {
                "inertia": self._ff.enable_inertia,
                "viscous": self._ff.enable_viscous,
                "coulomb": self._ff.enable_coulomb,
                "adaptive": self._adaptive,
                "discrete": self._discrete,
                "integrator_release": self._release,
            },
            "guard": {
                "accepted": gd.accepted,
                "rejections": gd.rejections,
                "rejections_by_reason": dict(gd.rejections_by_reason),
                "last_reason": gd.last_decision.reason,
                "current": {
                    "K": gd.current.K,
                    "Tm": gd.current.Tm,
                    "coulomb_volts": gd.current.coulomb_volts,
                },
            },
            "gains": {
                "kp": g.kp,
                "ki": g.ki,
                "kd": g.kd,
                "d_filter_tau": g.d_filter_tau,
                "anti_windup": g.anti_windup,
                "kaw": g.kaw,
            },
            "counters": {"steps": self._steps, **self._counters},
        }
