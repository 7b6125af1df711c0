"""Live view of the rig for the API: Zenoh subscriptions -> ring buffers, latest values, moves.

Zenoh callbacks (their own threads) only decode and append to a lock-protected inbox; the asyncio
side drains the inbox at the WebSocket frame rate into numpy ring buffers. Nothing here ever
blocks or slows a publisher: the API is never in the control loop.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from vcmrig.core.lifecycle import FINAL_STATES, LifecycleError, MoveLife, MoveState, advance
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys
from vcmrig.runtime.messages import CODEC, MalformedPayloadError, event_fields, move_transitions

log = logging.getLogger("vcmrig.api.live")

#: Per-sample columns kept from ``controller/status`` (one row per status sample).
STATUS_FIELDS: Final = (
    "k",
    "t",
    "y",
    "r",
    "v_ref",
    "a_ref",
    "error",
    "u",
    "u_pid",
    "u_p",
    "u_i",
    "u_d",
    "u_ff",
    "u_ff_inertia",
    "u_ff_viscous",
    "u_ff_coulomb",
    "saturated",
    # issue 11 (appended): the feedforward model in use and the loop's health, for the
    # dashboard's signal picker (every numeric field of the status row)
    "K",
    "Tm",
    "coulomb_volts",
    "command_age",
    "degraded",
)
#: Covariance diagonal entries of estimator params sent as ``P0..`` (Coulomb regressor: one more).
N_COV: Final = 5
PARAM_FIELDS: Final = (
    "k", "t", "K", "Tm", "m", "b", "coulomb", "valid",
    # issue 12 (appended): one-sigma uncertainties and the excitation monitor (1 = excited)
    "sigma_K", "sigma_Tm", "sigma_m", "sigma_b", "excited",
    # issue 11 (appended): every other numeric field (theta = [a1 a2 b1 b2], P = diag(cov))
    "coulomb_volts", "sigma_coulomb", "Ts", "updates", "apply_k", "idle_k",
    "a1", "a2", "b1", "b2", *(f"P{i}" for i in range(N_COV)),
)  # fmt: skip
TRUTH_FIELDS: Final = (
    "k", "t", "m", "b", "coulomb", "K", "Tm", "position", "velocity",
    # issue 11 (appended)
    "coulomb_pos", "coulomb_neg", "disturbance", "breakaway_pos", "breakaway_neg",
)  # fmt: skip
#: Per-sample columns kept from ``rig/state`` (the ``rig/trace`` blocks; ``epoch`` is an id).
RIG_FIELDS: Final = ("k", "t", "y", "u", "flags", "ck", "tw")

#: WebSocket channels -> status columns they carry.
CHANNELS: Final[dict[str, tuple[str, ...]]] = {
    "position": ("y",),
    "reference": ("r", "v_ref", "a_ref"),
    "error": ("error",),
    "command": ("u", "saturated"),
    "pid": ("u_pid", "u_p", "u_i", "u_d"),
    "feedforward": ("u_ff", "u_ff_inertia", "u_ff_viscous", "u_ff_coulomb"),
    "model": ("K", "Tm", "coulomb_volts"),
    "servo": ("command_age", "degraded"),
    "params": (),
    "truth": (),
    "status": (),
    "rig": (),  # rig/state rows: their own k, t (RIG_FIELDS)
    "moves": (),  # move state changes (queued, running, done, aborted, failed) since the last frame
}
DEFAULT_CHANNELS: Final = tuple(CHANNELS)


class Ring:
    """Fixed-capacity columnar float64 ring written by one thread (the asyncio loop)."""

    def __init__(self, fields: Iterable[str], capacity: int) -> None:
        self.fields = tuple(fields)
        self.capacity = max(16, int(capacity))
        self.data = np.full((len(self.fields), self.capacity), np.nan)
        self.total = 0  # rows ever written
        self.index = {f: i for i, f in enumerate(self.fields)}

    def extend(self, rows: list[tuple[float, ...]]) -> None:
        n = len(rows)
        if n == 0:
            return
        if n > self.capacity:
            rows = rows[-self.capacity :]
            self.total += n - self.capacity
            n = self.capacity
        block = np.asarray(rows, dtype=np.float64).T
        start = self.total % self.capacity
        end = start + n
        if end <= self.capacity:
            self.data[:, start:end] = block
        else:
            first = self.capacity - start
            self.data[:, start:] = block[:, :first]
            self.data[:, : end - self.capacity] = block[:, first:]
        self.total += n

    def since(self, cursor: int) -> tuple[int, np.ndarray]:
        """Rows written after ``cursor`` (at most the capacity) and the new cursor."""
        lo = max(cursor, self.total - self.capacity, 0)
        n = self.total - lo
        if n <= 0:
            return self.total, self.data[:, :0]
        start = lo % self.capacity
        end = start + n
        if end <= self.capacity:
            return self.total, self.data[:, start:end].copy()
        return self.total, np.concatenate(
            [self.data[:, start:], self.data[:, : end - self.capacity]], axis=1
        )

    def last(self, n: int) -> np.ndarray:
        return self.since(self.total - n)[1]

    def column(self, block: np.ndarray, name: str) -> np.ndarray:
        return block[self.index[name]]


def _finite_values(d: Mapping[str, Any]) -> dict[str, Any]:
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in d.items()}


@dataclass
class LiveMove:
    """What the API knows about a move from replies and events (before the recorder has it)."""

    id: str
    state: str
    created_at: float
    request: dict[str, Any] = field(default_factory=dict)
    k_queued: int | None = None
    k_start: int | None = None
    k_end: int | None = None
    reason: str | None = None
    controller_metrics: dict[str, Any] = field(default_factory=dict)
    queued_position: int | None = None
    t_posted: float | None = None  # monotonic time of the POST (latency benchmark)

    @property
    def life(self) -> MoveLife:
        state: MoveState = self.state  # type: ignore[assignment]
        return MoveLife(self.id, state, self.k_queued, self.k_start, self.k_end, self.reason)

    def snapshot(self) -> dict[str, Any]:
        """JSON-friendly copy (non-finite numbers as None) for the WebSocket ``moves`` channel."""
        return {
            "id": self.id,
            "state": self.state,
            "k_queued": self.k_queued,
            "k_start": self.k_start,
            "k_end": self.k_end,
            "reason": self.reason,
            "queued_position": self.queued_position,
            "request": _finite_values(self.request),
            "controller": _finite_values(self.controller_metrics),
        }

    def enter(self, to: MoveState, k: int | None = None, reason: str | None = None) -> bool:
        """Apply a transition through the one move reducer (:func:`vcmrig.core.lifecycle.advance`);
        False (nothing changes, logged) when it is impossible, e.g. a late event for a move that
        has already ended."""
        before = self.state
        try:
            life = advance(self.life, self.id, to, k, reason)
        except LifecycleError as exc:
            log.info("ignored: %s", exc)
            return False
        self.state, self.k_queued, self.k_start = life.state, life.k_queued, life.k_start
        self.k_end, self.reason = life.k_end, life.reason
        return life.state != before


class LiveState:
    """All live state, fed by Zenoh callbacks; read by REST handlers and the WebSocket hub."""

    def __init__(self, keys: Keys, rate_hz: float, buffer_s: float) -> None:
        self.keys = keys
        self.rate_hz = rate_hz
        n = int(rate_hz * buffer_s)
        self.status_ring = Ring(STATUS_FIELDS, n)
        self.params_rings: dict[str, Ring] = {}
        self.truth_ring = Ring(TRUTH_FIELDS, max(64, int(buffer_s * 200)))
        self.rig_ring = Ring(RIG_FIELDS, n)
        self.params_capacity = max(64, int(buffer_s * 500))
        self._lock = threading.Lock()
        self._inbox_status: list[tuple[float, ...]] = []
        self._inbox_params: list[tuple[str, tuple[float, ...]]] = []
        self._inbox_truth: list[tuple[float, ...]] = []
        self._inbox_rig: list[tuple[float, ...]] = []
        self.latest_status: m.ControllerStatus | None = None
        self.latest_state: m.RigState | None = None
        self.latest_rig_status: m.RigStatus | None = None
        self.latest_truth: m.RigTruth | None = None
        self.latest_params: dict[str, m.EstimatorParams] = {}
        self.latest_wall: dict[str, float] = {}
        self.alive: dict[str, bool] = {}
        self.alive_changed: dict[str, float] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=500)
        self.moves: dict[str, LiveMove] = {}
        self.move_order: deque[str] = deque(maxlen=1000)
        self.malformed = 0
        self.samples = 0
        self.first_status_wall: dict[str, float] = {}  # move id -> wall time of its 1st sample
        self.move_listeners: list[Callable[[str, str], None]] = []
        # every change of a move (its snapshot), numbered: the WebSocket's ``moves`` channel
        self.move_seq = 0
        self.move_updates: deque[tuple[int, dict[str, Any]]] = deque(maxlen=2000)
        self.status_listeners: list[Callable[[m.ControllerStatus], None]] = []
        self.state_listeners: list[Callable[[m.RigState], None]] = []  # rig/state, every sample

    # ------------------------------------------------------------------ zenoh side
    def count_malformed(self) -> None:
        self.malformed += 1

    def on_status(self, payload: bytes) -> None:
        try:
            st = CODEC.decode(payload, m.ControllerStatus)
        except MalformedPayloadError:
            self.malformed += 1
            return
        row = (
            st.k,
            st.t,
            st.y,
            st.r,
            st.v_ref,
            st.a_ref,
            st.error,
            st.u,
            st.u_pid,
            st.u_p,
            st.u_i,
            st.u_d,
            st.u_ff,
            st.u_ff_inertia,
            st.u_ff_viscous,
            st.u_ff_coulomb,
            1.0 if st.saturated else 0.0,
            st.K,
            st.Tm,
            st.coulomb_volts,
            st.command_age,
            1.0 if st.degraded else 0.0,
        )
        now = time.time()
        with self._lock:
            self._inbox_status.append(row)
            self.latest_status = st
            self.latest_wall["status"] = now
            self.samples += 1
        mid = str(st.move_id) if st.move_id not in (None, 0, "") else None
        if mid is not None and st.state in ("moving", "settling"):
            self._move_running(mid, st.k, now)
        for fn in self.status_listeners:
            fn(st)

    def on_state(self, payload: bytes) -> None:
        try:
            st = CODEC.decode(payload, m.RigState)
        except MalformedPayloadError:
            self.malformed += 1
            return
        self.latest_state = st
        self.latest_wall["state"] = time.time()
        for fn in self.state_listeners:
            fn(st)

    def on_params(self, payload: bytes) -> None:
        try:
            p = CODEC.decode(payload, m.EstimatorParams)
        except MalformedPayloadError:
            self.malformed += 1
            return
        theta = (list(p.theta) + [math.nan] * 4)[:4]
        cov = (list(p.cov_diag) + [math.nan] * N_COV)[:N_COV]
        row = (
            p.k, p.t, p.K, p.Tm, p.m, p.b, p.coulomb, 1.0 if p.valid else 0.0,
            p.sigma_K, p.sigma_Tm, p.sigma_m, p.sigma_b, 1.0 if p.excited else 0.0,
            p.coulomb_volts, p.sigma_coulomb, p.Ts, p.updates, p.apply_k, p.idle_k,
            *theta, *cov,
        )  # fmt: skip
        with self._lock:
            self._inbox_params.append((p.name, row))
            self.latest_params[p.name] = p
            self.latest_wall[f"params/{p.name}"] = time.time()

    def on_truth(self, payload: bytes) -> None:
        try:
            tr = CODEC.decode(payload, m.RigTruth)
        except MalformedPayloadError:
            self.malformed += 1
            return
        row = (
            tr.k, tr.t, tr.m, tr.b, tr.coulomb, tr.K, tr.Tm, tr.position, tr.velocity,
            tr.coulomb_pos, tr.coulomb_neg, tr.disturbance, tr.breakaway_pos, tr.breakaway_neg,
        )  # fmt: skip
        with self._lock:
            self._inbox_truth.append(row)
            self.latest_truth = tr
            self.latest_wall["truth"] = time.time()

    def on_rig_rows(self, rows: list[m.RigState]) -> None:
        """Every ``rig/state`` row of a ``rig/trace`` block (the WebSocket's ``rig`` channel)."""
        block = [(r.k, r.t, r.y, r.u, r.flags, r.ck, r.tw) for r in rows]
        with self._lock:
            self._inbox_rig.extend(block)

    def on_rig_status(self, payload: bytes) -> None:
        try:
            self.latest_rig_status = CODEC.decode(payload, m.RigStatus)
        except MalformedPayloadError:
            self.malformed += 1
            return
        self.latest_wall["rig_status"] = time.time()

    def on_alive(self, key: str, alive: bool) -> None:
        role = Keys.role_of_alive(key)
        self.alive[role] = alive
        self.alive_changed[role] = time.time()

    def on_event(self, payload: bytes) -> None:
        try:
            ev = CODEC.decode_event(payload)
        except MalformedPayloadError as exc:
            self.malformed += 1
            log.debug("malformed event: %s", exc)
            return
        entry = {
            "kind": ev.kind,
            "source": ev.source,
            "k": ev.k,
            "wall": ev.tw,
            "severity": ev.severity,
            "message": ev.message,
            "data": event_fields(ev),
        }
        self.events.append(entry)
        self._move_event(ev)

    # ------------------------------------------------------------------ moves
    def register_move(
        self,
        move_id: str,
        request: Mapping[str, Any],
        k: int | None,
        queued_position: int | None,
        t_posted: float | None = None,
    ) -> LiveMove:
        with self._lock:
            mv = self.moves.get(move_id)
            stale = (
                mv is not None
                and mv.state in ("done", "aborted", "failed")
                and k is not None
                and mv.k_start is not None
                and mv.k_start < k
            )
            if mv is None or stale:
                # (an older final entry with the same id: the controller restarted, reusing ids;
                # a final entry that started after the request is this move, already over)
                mv = self.moves[move_id] = LiveMove(
                    id=move_id, state="queued", created_at=time.time()
                )
                self.move_order.append(move_id)
                self._trim_moves()
            mv.request = {**dict(request), **mv.request}
            mv.k_queued = k
            mv.queued_position = queued_position
            mv.t_posted = t_posted
            self._changed(mv)
        return mv

    def _changed(self, mv: LiveMove) -> None:
        """Note a change of ``mv`` for the ``moves`` channel (call with the lock held)."""
        self.move_seq += 1
        self.move_updates.append((self.move_seq, mv.snapshot()))

    def moves_since(self, cursor: int) -> tuple[int, list[dict[str, Any]]]:
        """The move snapshots changed after ``cursor`` (each move once, its newest state) and
        the new cursor (safe from any thread)."""
        with self._lock:
            newest: dict[str, dict[str, Any]] = {}
            for seq, snap in reversed(self.move_updates):  # newest first: stop at the cursor
                if seq <= cursor:
                    break
                newest.setdefault(snap["id"], snap)
            return self.move_seq, list(reversed(newest.values()))

    def move_ids(self) -> list[str]:
        """A snapshot of the known move ids, oldest first (safe from any thread)."""
        with self._lock:
            return list(self.move_order)

    def _trim_moves(self) -> None:
        while len(self.moves) > 1000:
            old = self.move_order.popleft()
            self.moves.pop(old, None)

    def _get_or_create(self, move_id: str, state: str) -> LiveMove:
        mv = self.moves.get(move_id)
        if mv is None:
            mv = self.moves[move_id] = LiveMove(id=move_id, state=state, created_at=time.time())
            self.move_order.append(move_id)
            self._trim_moves()
        return mv

    def _move_running(self, move_id: str, k: int, now: float) -> None:
        with self._lock:
            mv = self._get_or_create(move_id, "running")
            if mv.state == "queued":
                mv.enter("running", k)
                self.first_status_wall.setdefault(move_id, now)
                self._changed(mv)
                changed = True
            else:
                changed = False
        if changed:
            for fn in self.move_listeners:
                fn(move_id, "running")

    def _move_event(self, ev: m.EventBase) -> None:
        """The move transitions an event carries (:func:`messages.move_transitions`), through
        the reducer; the plan and the controller's metrics kept with the move."""
        changed: list[tuple[str, str]] = []
        with self._lock:
            for move_id, to, reason in move_transitions(ev):
                mv = self.moves.get(move_id)
                if mv is None:  # first seen: its life starts in this state
                    life = advance(None, move_id, to, ev.k, reason)
                    mv = self._get_or_create(move_id, to)
                    mv.k_queued, mv.k_start, mv.k_end = life.k_queued, life.k_start, life.k_end
                    mv.reason = life.reason
                    entered = True
                else:
                    entered = mv.enter(to, ev.k, reason)
                if isinstance(ev, m.MoveQueued):
                    plan = {"target": ev.target, "profile": ev.profile, "start": ev.start,
                            "duration": ev.duration, "v_max": ev.v_max, "a_max": ev.a_max,
                            "j_max": ev.j_max}  # fmt: skip
                    mv.request = {**{k: v for k, v in plan.items() if v is not None}, **mv.request}
                    mv.queued_position = ev.queued_position
                elif isinstance(ev, m.MoveStarted):
                    for key in ("profile", "start", "target", "duration"):
                        mv.request.setdefault(key, getattr(ev, key))
                elif isinstance(ev, m.MoveDone):
                    mv.controller_metrics = {
                        key: v
                        for key, v in event_fields(ev).items()
                        if isinstance(v, int | float | bool) and key != "move_id"
                    }
                if isinstance(ev, m.MoveStarted):
                    mv.k_start = ev.k  # the controller's own start sample (status may lag)
                self._changed(mv)
                if entered and to in FINAL_STATES and move_id == getattr(ev, "move_id", None):
                    changed.append((move_id, to))
        for move_id, state in changed:
            for fn in self.move_listeners:
                fn(move_id, state)

    # ------------------------------------------------------------------ asyncio side
    def drain(self) -> None:
        """Move the inboxes into the rings (call from the asyncio loop only)."""
        with self._lock:
            status, self._inbox_status = self._inbox_status, []
            params, self._inbox_params = self._inbox_params, []
            truth, self._inbox_truth = self._inbox_truth, []
            rig, self._inbox_rig = self._inbox_rig, []
        self.status_ring.extend(status)
        self.truth_ring.extend(truth)
        self.rig_ring.extend(rig)
        if params:
            per: dict[str, list[tuple[float, ...]]] = {}
            for name, row in params:
                per.setdefault(name, []).append(row)
            for name, rows in per.items():
                ring = self.params_rings.get(name)
                if ring is None:
                    ring = self.params_rings[name] = Ring(PARAM_FIELDS, self.params_capacity)
                ring.extend(rows)

    def open_move_verdict(self, move_id: str, state: str) -> tuple[str, str] | None:
        """``(state, reason)`` to show for a move the database still has ``queued``/``running``
        when nobody is left to close it (the recorder reconciles the row itself when it runs):
        the controller is gone (its queue and its move with it), or no recorder runs and the
        controller is busy with something else. ``None``: the row may well be right."""
        if state not in ("queued", "running") or not self.alive:
            return None  # no liveliness seen yet: we know nothing
        if not self.alive.get("controller", False):
            return ("aborted" if state == "queued" else "failed"), "controller lost"
        if self.alive.get("recorder", False) or state != "running":
            return None
        st = self.latest_status
        if st is not None and st.move_id != move_id:
            return "failed", "recorder not running: outcome unknown"
        return None

    def process_alive(self, role: str, stale_after: float = 2.0) -> dict[str, Any]:
        alive = self.alive.get(role, False)
        return {
            "alive": alive,
            "since": self.alive_changed.get(role),
        }


class LiveLink:
    """The API's Zenoh session and subscriptions feeding a :class:`LiveState`."""

    def __init__(self, session: Any, keys: Keys, live: LiveState) -> None:
        import zenoh

        self.session = session
        self.keys = keys
        self.live = live
        self._subs: list[Any] = []

        def sub(key: str, fn: Callable[[bytes], None]) -> None:
            def _cb(sample: zenoh.Sample) -> None:
                fn(sample.payload.to_bytes())

            self._subs.append(session.declare_subscriber(key, _cb))

        sub(keys.controller_trace, m.feed_rows(m.ControllerTrace, live.on_status,
                                               on_malformed=live.count_malformed))  # fmt: skip

        def _state_rows(payload: bytes) -> None:
            """Every rig/state row goes to the ``rig`` ring (WebSocket channel); decoded as a
            message only as 'latest', except while a listener (an FRF capture) wants every
            sample."""
            try:
                rows = CODEC.decode(payload, m.RigTrace).rows
            except MalformedPayloadError:
                live.count_malformed()
                return
            live.on_rig_rows(rows)
            for row in rows if live.state_listeners else rows[-1:]:
                live.on_state(CODEC.encode(row))

        sub(keys.rig_trace, _state_rows)
        sub(keys.params_all, live.on_params)
        sub(keys.truth, live.on_truth)
        sub(keys.rig_status, live.on_rig_status)
        sub(keys.events, live.on_event)

        def _alive(sample: zenoh.Sample) -> None:
            live.on_alive(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(
            session.liveliness().declare_subscriber(keys.alive_all, _alive, history=True)
        )

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError on a closed session
                log.debug("undeclare failed: %s", exc)
        self._subs.clear()
