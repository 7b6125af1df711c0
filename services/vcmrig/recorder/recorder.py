"""The recorder process: subscribes at full rate and stores every move losslessly in SQLite.

What is recorded
    For each move, every sample of every stream from ``pre_trigger`` seconds before the move starts
    to ``post_settle`` seconds after it ends (settled, aborted or failed):

    ===================  ==========================================  ============================
    stream               key (under ``vcmrig/<rig>/``)               rate
    ===================  ==========================================  ============================
    ``state``            ``rig/state``                               every sample (dense)
    ``command``          ``controller/command``                      every sample (dense)
    ``status``           ``controller/status``                       every ``status_decimation``
    ``truth``            ``rig/truth`` (emulator only)               ``runtime.truth_rate_hz``
    ``params/<name>``    ``estimator/params/<name>``                 ``runtime.params_rate_hz``
    ===================  ==========================================  ============================

    Samples are stored as received (the wire format is a self-describing MessagePack map), so the
    recording is bit-exact. Move metadata, life-cycle events and metrics go to the ``moves`` and
    ``events`` tables.

Move life cycle
    The controller's status stream drives the window: a move starts at the first status sample
    whose ``move_id`` is new and whose state is ``moving``; it ends at the first sample where that
    move is no longer ``moving``/``settling``. Events (``move_started``/``move_done``/
    ``move_aborted``/``fault``/``estop``) add the request, outcome and the controller's metrics.

Gaps and incompleteness (never hidden)
    At close, the dense streams are checked sample by sample over the window (``k`` must step by
    1, the status stream by ``status_decimation``); every hole is stored as a gap
    ``{stream, k_from, k_to, n}`` and the recording is ``complete`` only without gaps. A recording
    that is open when the recorder stops is marked ``incomplete`` on shutdown, or at the next
    start if the recorder was killed. A rig restart (new epoch) or a stalled stream closes the
    recording as ``incomplete``.

Recovery (``recorder.recovery``)
    Trace blocks, truth and parameters are published with congestion control DROP, so a stalled
    recorder (or host) loses messages. Each stream passes a gate (:mod:`vcmrig.recorder.streams`)
    that sees the hole in ``k``, asks the publisher's history for it on a worker thread
    (:mod:`vcmrig.recorder.fetch`), and holds the samples after the hole until the answer is in
    (bounded by ``recorder.recovery_deadline_s``): the recorder gets every stream in order, and
    only what no cache still held is left to be stored as a gap. ``recorder/request/status``
    reports the recovered and unrecoverable samples per stream.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

from vcmrig.core.lifecycle import LifecycleError, MoveLife, MoveState, advance
from vcmrig.recorder.configwatch import (
    SNAPSHOT_DECODER,
    STREAM_CONFIG,
    STREAM_CONFIG_DIRTY,
    ConfigWatcher,
)
from vcmrig.recorder.recovery import FetchJob, FetchResult, GateStats, Hole
from vcmrig.recorder.store import (
    FINAL_STATES,
    OUTCOME_UNKNOWN,
    Gap,
    StoreWriter,
    find_gaps,
    sanitize_json,
)
from vcmrig.recorder.streams import (
    PARAMS_PREFIX,
    STREAM_COMMAND,
    STREAM_STATE,
    STREAM_STATUS,
    STREAM_TRUTH,
    TRACE_CONTROLLER,
    TRACE_RIG,
    RigStreams,
    gated,
)
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import ANY_RIG, Keys, rig_of
from vcmrig.runtime.messages import CODEC, MalformedPayloadError

log = logging.getLogger("vcmrig.recorder")

RUNNING_STATES: Final = frozenset({"moving", "settling"})
DENSE_STREAMS: Final = (STREAM_STATE, STREAM_COMMAND, STREAM_STATUS)
STREAM_CONTROLLER_ALIVE: Final = "alive/controller"  # inbox item: the controller's liveliness


@dataclass
class Recording:
    """One open move recording."""

    move_id: str
    k_first: int  # first sample index of the window (pre-trigger included)
    k_start: int  # first sample of the move
    wall_open: float
    k_end: int | None = None  # first sample after the move
    close_at: int | None = None  # last sample index of the window
    close_deadline: float | None = None  # monotonic time after which it closes regardless
    outcome: str | None = None  # done | aborted | failed
    reason: str | None = None
    incomplete: str | None = None
    rows: int = 0
    k_ref_end: int | None = None  # first status sample in "settling": the reference is at target
    target: float | None = None
    start: float | None = None
    controller_metrics: dict[str, Any] = field(default_factory=dict)
    config_changed: bool = False  # the configuration may have changed while the move ran


@dataclass
class RecorderConfig:
    rig_id: str
    T: float
    pre_n: int
    post_n: int
    status_step: int = 1
    truth_step: int = 0  # expected k step of rig/truth (0 = do not check)
    params_step: int = 0  # expected k step of estimator/params/* (0 = do not check)
    flush_interval: float = 0.1
    max_move_samples: int = 120_000
    close_grace: float = 1.0  # wall seconds to wait for stragglers once the window is over
    stall_timeout: float = 2.0  # wall seconds without any dense sample -> close incomplete
    params_history_every: int = 0  # keep every N-th params sample outside moves (0 = none)
    settle_band: float | None = None  # [m] for the metrics; None = the metrics' default


def _extra_streams_step(cfg: RecorderConfig, stream: str) -> int:
    if stream == STREAM_STATUS:
        return cfg.status_step
    if stream == STREAM_TRUTH:
        return cfg.truth_step
    if stream.startswith(PARAMS_PREFIX):
        return cfg.params_step
    return 1


MetricsFn = Callable[[dict[str, list[Any]], Recording, RecorderConfig], dict[str, Any]]


class MoveRecorder:
    """Zenoh-independent core: feed it samples and events, it writes recordings.

    Single-threaded: call every method from one thread (the process shell queues Zenoh callbacks).
    """

    def __init__(
        self,
        writer: StoreWriter,
        cfg: RecorderConfig,
        *,
        metrics_fn: MetricsFn | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.writer = writer
        self.cfg = cfg
        self.metrics_fn = metrics_fn
        self.clock = clock
        self.ring: dict[str, deque[tuple[int, bytes]]] = {}
        # generous: the streams arrive with different lags (state runs ahead of status)
        self.ring_len = cfg.pre_n + 4096
        self.active: dict[str, Recording] = {}
        self.pending: list[tuple[str, str, int, bytes]] = []
        self.pending_params: list[tuple[str, int, float, bytes]] = []
        self.last_k: dict[str, int] = {}
        self.last_dense_wall = clock()
        self.last_flush = clock()
        self.epoch: int | None = None
        self.move_info: dict[str, dict[str, Any]] = {}
        self.aliases: dict[str, str] = {}  # controller id -> stored id (ids reused after restart)
        self.status_move: str | None = None
        self.status_state: str | None = None
        self.counters: dict[str, int] = {
            "samples": 0,
            "stored": 0,
            "moves_recorded": 0,
            "moves_incomplete": 0,
            "malformed": 0,
        }
        self._params_seen: dict[str, int] = {}
        # the configuration the controller runs with (configwatch): the newest read-back's hash
        # and generation, the newest generation announced, the moves waiting for a read-back
        self.config_hash: str | None = None
        self.config_gen = 0
        self.config_dirty = 0
        self.awaiting_config: list[str] = []
        self.interrupted = writer.mark_interrupted(
            "the recorder stopped while this move was being recorded (recorder restarted)",
            cfg.rig_id,
        )
        for move_id in self.interrupted:
            self._summarize_interrupted(move_id)
        if self.interrupted:
            log.warning("marked %d interrupted recording(s) incomplete", len(self.interrupted))
        # moves a dead recorder left queued/running: nobody saw how they ended. Terminal now;
        # reopened by reconcile() if the controller still runs/queues them, resumed by _start if
        # their status shows up running
        self.reconciled = writer.close_open_moves(OUTCOME_UNKNOWN, cfg.rig_id)
        if self.reconciled:
            log.warning(
                "closed %d move(s) left open by a previous recorder (%s)",
                len(self.reconciled),
                OUTCOME_UNKNOWN,
            )
        self.controller_alive: bool | None = None
        # True while a stream's samples are held for a recovery: no deadline close meanwhile
        self.held: Callable[[], bool] = lambda: False
        # moves that ended (event) while their status samples were held: outcome for _start
        self.early: dict[str, tuple[str, str | None, dict[str, Any]]] = {}
        # every move's life, from the events (the one reducer; bounded, oldest dropped)
        self.lives: OrderedDict[str, MoveLife] = OrderedDict()

    def touch(self) -> None:
        """A dense stream's message arrived (its samples may be held for a recovery)."""
        self.last_dense_wall = self.clock()

    def shift(self, dt: float) -> None:
        """The recorder itself stalled ``dt`` s (SIGSTOP, host): that is no stream stall, and no
        reason to close a window before the samples queued meanwhile are read."""
        self.last_dense_wall += dt
        for rec in self.active.values():
            if rec.close_deadline is not None:
                rec.close_deadline += dt

    def reconcile(self, active_id: str | None, queued_ids: Sequence[str]) -> list[str]:
        """Reopen the start-up-closed moves the controller reports as running or queued."""
        reopened = []
        for move_id in self.reconciled:
            state = "running" if move_id == active_id else "queued" if move_id in queued_ids else ""
            if state and self.writer.reopen_move(move_id, state):
                reopened.append(move_id)
        return reopened

    def on_controller_alive(self, alive: bool) -> None:
        """The controller's liveliness token appeared or went. When it goes, the move it was
        running fails with reason "controller lost" (its window closes on the samples there are)
        and the moves it had queued are aborted (the queue died with the process)."""
        was, self.controller_alive = self.controller_alive, alive
        if alive or was is False:
            return
        for rec in list(self.active.values()):
            if rec.k_end is None:
                rec.outcome = "failed"
                rec.reason = "controller lost"
                k = max(self.last_k.get(s, rec.k_start) for s in DENSE_STREAMS)
                self._end(rec, k, "lost")
        active = set(self.active)
        with self.writer.transaction():
            for move_id in self.writer.open_move_ids(self.cfg.rig_id):
                if move_id in active:
                    continue
                self.writer.update_move(
                    move_id, state="aborted", reason="controller lost: the move was still queued"
                )
                row = self.writer.get_move(move_id)
                if row is not None and row.recording == "pending":
                    self.writer.update_move(
                        move_id,
                        recording="not_recorded",
                        incomplete_reason="never ran: the controller was lost",
                    )
        log.warning("controller lost: %d open recording(s) closing", len(self.active))

    def _summarize_interrupted(self, move_id: str) -> None:
        """Counts and gaps of a recording cut short by a recorder crash (up to its last sample)."""
        w = self.writer
        row = w.get_move(move_id)
        if row is None or row.rec_k_first is None:
            return
        ks = {s: w.sample_ks(move_id, s) for s in DENSE_STREAMS}
        last = max((v[-1] for v in ks.values() if v), default=row.rec_k_first)
        gaps: list[Gap] = []
        for stream, values in ks.items():
            step = _extra_streams_step(self.cfg, stream)
            gaps.extend(find_gaps(stream, values, row.rec_k_first, last - step + 1, step=step))
        with w.transaction():
            w.update_move(
                move_id,
                counts=w.sample_counts(move_id),
                gaps=[g.as_dict() for g in gaps],
                rec_k_last=last,
            )

    # ------------------------------------------------------------------ samples
    def on_sample(self, stream: str, k: int, blob: bytes, data: Mapping[str, Any]) -> None:
        """Any sample of any stream (``data`` is the decoded map of ``blob``)."""
        self.counters["samples"] += 1
        epoch = data.get("epoch")
        if stream == STREAM_STATE and isinstance(epoch, int) and epoch != self.epoch:
            if self.epoch is not None:
                self._rig_restarted(k)
            self.epoch = epoch
        if stream in DENSE_STREAMS:
            self.last_dense_wall = self.clock()
        prev = self.last_k.get(stream)
        if prev is None or k > prev:
            self.last_k[stream] = k
        ring = self.ring.get(stream)
        if ring is None:
            ring = self.ring[stream] = deque(maxlen=self.ring_len)
        ring.append((k, blob))
        for rec in self.active.values():
            if k >= rec.k_first and (rec.close_at is None or k <= rec.close_at):
                self.pending.append((rec.move_id, stream, k, blob))
                rec.rows += 1
        if stream == STREAM_STATUS:
            self._on_status(k, data)
        elif stream.startswith(PARAMS_PREFIX) and self.cfg.params_history_every > 0:
            name = stream[len(PARAMS_PREFIX) :]
            n = self._params_seen.get(name, 0)
            self._params_seen[name] = n + 1
            if n % self.cfg.params_history_every == 0:
                self.pending_params.append((name, k, time.time(), blob))
        self._check_closing()

    def _on_status(self, k: int, data: Mapping[str, Any]) -> None:
        raw = data.get("move_id")
        state = str(data.get("state", ""))
        raw_id = None if raw in (None, 0, "", "0") else str(raw)
        running = state in RUNNING_STATES
        # a move starts when the status switches to running it (new id, or from not running)
        starts = (
            running
            and raw_id is not None
            and (self.status_move != raw_id or self.status_state not in RUNNING_STATES)
        )
        if starts and raw_id is not None and self.aliases.get(raw_id) not in self.active:
            self.aliases.pop(raw_id, None)
        if starts and raw_id is not None:
            move_id: str | None = self._own_id(raw_id)
        else:
            move_id = None if raw_id is None else self.aliases.get(raw_id, raw_id)
        if state == "settling" and move_id is not None:
            cur = self.active.get(move_id)
            if cur is not None and cur.k_ref_end is None:
                cur.k_ref_end = k
        # end of the current move?
        for rec in list(self.active.values()):
            if rec.k_end is None and (not running or move_id != rec.move_id):
                self._end(rec, k, state)
        if starts and move_id is not None and move_id not in self.active:
            self._start(move_id, k, data)
        self.status_move, self.status_state = raw_id, state

    def _own_id(self, move_id: str) -> str:
        """The stored id of this rig's ``move_id``: its alias, or a new alias ``<id>.<n>`` when
        another rig's move already has that id (one database for a fleet: never mixed)."""
        stored = self.aliases.get(move_id, move_id)
        row = self.writer.get_move(stored)
        if row is None or row.rig_id == self.cfg.rig_id:
            return stored
        n = 2
        while (alias := self.writer.get_move(f"{move_id}.{n}")) is not None:
            mine = alias.rig_id == self.cfg.rig_id
            if mine and alias.state in ("queued", "running") and alias.recording == "pending":
                break  # this rig's move, queued or started but not recorded yet
            n += 1
        self.aliases[move_id] = f"{move_id}.{n}"
        log.info("rig %s: move %s is stored as %s", self.cfg.rig_id, move_id, f"{move_id}.{n}")
        return self.aliases[move_id]

    def _start(self, move_id: str, k: int, status: Mapping[str, Any]) -> None:
        k_first = max(0, k - self.cfg.pre_n)
        resumed: str | None = None
        row = self.writer.get_move(move_id)
        if row is not None and row.recording == "incomplete" and row.rec_k_first is not None:
            # this recorder restarted during the move: go on recording into the same move; the
            # hole is reported as gaps at close and the reason is kept
            resumed = row.incomplete_reason or "the recorder restarted during the move"
            k_first = row.rec_k_first
            k = row.k_start if row.k_start is not None else k
        elif row is not None and row.recording == "complete":
            # the same id again (the controller restarted and reuses ids): a new move
            n = 2
            while self.writer.get_move(f"{move_id}.{n}") is not None:
                n += 1
            self.aliases[move_id] = f"{move_id}.{n}"
            move_id = self.aliases[move_id]
        rec = Recording(move_id=move_id, k_first=k_first, k_start=k, wall_open=time.time())
        rec.incomplete = resumed
        early = self.early.pop(move_id, None)
        if early is not None:
            rec.outcome, rec.reason, rec.controller_metrics = early
        self.active[move_id] = rec
        info = self.move_info.get(move_id, {})
        rec.target = _float_or_none(info.get("target"))
        rec.start = _float_or_none(info.get("start"))
        for stream, ring in self.ring.items():
            for rk, blob in ring:
                if rk >= k_first:
                    self.pending.append((move_id, stream, rk, blob))
                    rec.rows += 1
        w = self.writer
        w.create_move(
            move_id,
            rig_id=self.cfg.rig_id,
            state="running",
            period=self.cfg.T,
            request=self.move_info.get(move_id, {}),
        )
        w.update_move(
            move_id,
            state="running",
            reason=None,  # (re)started: no outcome yet (clears a start-up reconciliation)
            k_start=k,
            rec_k_first=k_first,
            recording="recording",
            period=self.cfg.T,
            tags={
                "dense_streams": list(DENSE_STREAMS),
                "status_step": self.cfg.status_step,
                "pre_trigger_samples": self.cfg.pre_n,
                "post_settle_samples": self.cfg.post_n,
            },
        )
        if resumed is None or row is None or row.config_hash is None:  # a resumed move keeps it
            if self.config_gen >= self.config_dirty and self.config_hash is not None:
                w.update_move(move_id, config_hash=self.config_hash)
            elif self.config_gen < self.config_dirty:
                self.awaiting_config.append(move_id)  # a read-back is on its way
        w.add_event(
            "recording_started", {"k_first": k_first}, move_id=move_id, k=k, rig_id=self.cfg.rig_id
        )
        self._flush(force=True)
        log.info("recording move %s from k=%d (move starts at k=%d)", move_id, k_first, k)

    def _end(self, rec: Recording, k: int, state: str) -> None:
        rec.k_end = k
        rec.close_at = k + self.cfg.post_n
        rec.close_deadline = self.clock() + self.cfg.close_grace + self.cfg.post_n * self.cfg.T
        if rec.outcome is None and state in ("fault", "estop"):
            rec.outcome = "failed" if state == "fault" else "aborted"
            rec.reason = rec.reason or f"controller entered {state}"
        self.writer.update_move(rec.move_id, k_end=k)

    def _rig_restarted(self, k: int) -> None:
        for rec in list(self.active.values()):
            rec.incomplete = "the rig restarted (new epoch) during the recording"
            if rec.k_end is None:
                rec.k_end = rec.close_at = self.last_k.get(STREAM_STATE, k)
            self._close(rec)
        for ring in self.ring.values():
            ring.clear()
        self.last_k.clear()

    # ------------------------------------------------------------------ configuration
    def on_config_dirty(self, gen: int) -> None:
        """The configuration may have changed (generation ``gen``; :mod:`.configwatch`)."""
        self.config_dirty = max(self.config_dirty, gen)
        for rec in self.active.values():
            if rec.k_end is None:
                rec.config_changed = True

    def on_config(self, gen: int, config_hash: str, contents_json: str) -> None:
        """A read-back of generation ``gen``: ``contents_json`` its canonical JSON with sha256
        ``config_hash`` ('' and '': the configuration could not be read)."""
        if gen < self.config_gen:
            return  # an older read-back arriving late
        self.config_gen = gen
        self.config_hash = config_hash or None
        with self.writer.transaction():
            if config_hash:
                self.writer.put_config(config_hash, contents_json, self.cfg.rig_id)
            if gen >= self.config_dirty:
                for move_id in self.awaiting_config:
                    if config_hash:
                        self.writer.update_move(move_id, config_hash=config_hash)
                self.awaiting_config.clear()

    # ------------------------------------------------------------------ events
    def on_event(self, ev: m.EventBase) -> None:
        """A controller/rig event: the move transitions it carries (``move_queued`` creates the
        row with the controller's plan, ``move_started`` completes the request, the ends set
        the outcome, ``cleared`` ids end never run) go through the one move reducer
        (:func:`vcmrig.core.lifecycle.advance`); every event is stored."""
        kind = ev.kind
        k = ev.k
        raw_id = getattr(ev, "move_id", None) or None
        if isinstance(ev, m.MoveQueued) and raw_id is not None:
            self.aliases.pop(raw_id, None)  # a fresh move with that id
        move_id = None if raw_id is None else self._own_id(raw_id)
        data = m.event_fields(ev)
        w = self.writer
        for tid, to, why in m.move_transitions(ev):
            if tid != raw_id:
                continue  # the cleared ids: below
            assert move_id is not None
            if not self._advance(move_id, to, k, why):
                continue
            if to == "queued":
                w.create_move(
                    move_id,
                    rig_id=self.cfg.rig_id,
                    state="queued",
                    period=self.cfg.T,
                    request=_request_of(data),
                    k_queued=k if k >= 0 else None,
                )
            elif to == "running":
                w.create_move(move_id, rig_id=self.cfg.rig_id, state="running", period=self.cfg.T)
                request = _request_of(data)
                row = w.get_move(move_id)
                if row is not None:
                    request = {**row.request, **request}
                w.update_move(move_id, request=request)
                self.move_info[move_id] = request
                active = self.active.get(move_id)
                if active is not None:
                    active.target = _float_or_none(request.get("target"))
                    active.start = _float_or_none(request.get("start"))
            elif isinstance(ev, m.MoveDone | m.MoveAborted):
                self._ended(move_id, to, why, data, ev.message)
            else:  # fault / estop naming the move (after its move_aborted)
                rec = self.active.get(move_id)
                if rec is not None:
                    rec.outcome = to
                    rec.reason = why
        for cleared in getattr(ev, "cleared", ()):
            cid = str(cleared)
            if not self._advance(cid, "aborted", k, f"cleared from the queue by {kind}"):
                continue
            w.create_move(cid, rig_id=self.cfg.rig_id, state="aborted", period=self.cfg.T)
            w.update_move(cid, state="aborted", reason=f"cleared from the queue by {kind}")
            crow = w.get_move(cid)
            if crow is not None and crow.recording == "pending":
                w.update_move(
                    cid,
                    recording="not_recorded",
                    incomplete_reason=f"never ran: cleared from the queue by {kind}",
                )
        w.add_event(
            kind,
            {**sanitize_json(data), **({"message": ev.message} if ev.message else {})},
            move_id=move_id,
            k=k if k >= 0 else None,
            rig_id=self.cfg.rig_id,
        )
        self._check_closing()  # an end event may be what a finished window waited for

    def _advance(self, move_id: str, to: MoveState, k: int, reason: str | None) -> bool:
        """Apply a transition to the move's life; False (logged, nothing stored) when it is
        impossible, e.g. a late ``move_done`` after the move was aborted."""
        try:
            life = advance(self.lives.get(move_id), move_id, to, k if k >= 0 else None, reason)
        except LifecycleError as exc:
            log.warning("event ignored: %s", exc)
            return False
        self.lives[move_id] = life
        self.lives.move_to_end(move_id)
        while len(self.lives) > 4096:
            self.lives.popitem(last=False)
        return True

    def _ended(
        self, move_id: str, outcome: str, why: str | None, data: Mapping[str, Any], message: str
    ) -> None:
        """``move_done`` / ``move_aborted``: the outcome, the reason and the controller's
        metrics, on the open recording or (never seen running) on the row itself."""
        w = self.writer
        rec = self.active.get(move_id)
        controller_metrics = {
            key: value
            for key, value in data.items()
            if isinstance(value, int | float | bool) and key != "move_id"
        }
        if rec is not None:
            rec.outcome = outcome
            if outcome != "done":
                rec.reason = str(data.get("reason") or message or "") or None
            rec.controller_metrics = controller_metrics
            return
        w.create_move(move_id, rig_id=self.cfg.rig_id, state=outcome, period=self.cfg.T)
        fields: dict[str, Any] = {"state": outcome}
        if outcome != "done":
            reason = data.get("reason") or message
            fields["reason"] = str(reason) if reason else f"move_{outcome}: no reason given"
        row = w.get_move(move_id)
        if row is not None and controller_metrics:
            fields["metrics"] = {**(row.metrics or {}), "controller": controller_metrics}
        if row is not None and row.recording == "pending":
            fields["recording"] = "incomplete"
            fields["incomplete_reason"] = "the move was not seen running by the recorder"
        w.update_move(move_id, **fields)
        if self.held():  # its samples may be held for a recovery: the start may follow
            self.early[move_id] = (outcome, fields.get("reason"), controller_metrics)
            while len(self.early) > 64:
                self.early.pop(next(iter(self.early)))

    # ------------------------------------------------------------------ time
    def tick(self) -> None:
        """Periodic work: flush batches, close recordings whose streams stalled or timed out."""
        now = self.clock()
        held = self.held()
        for rec in list(self.active.values()):
            if held:  # a recovery is under way (bounded by its deadline): wait for its samples
                break
            if rec.close_deadline is not None and now >= rec.close_deadline:
                missing = [s for s in DENSE_STREAMS if self.last_k.get(s, -1) < (rec.close_at or 0)]
                if missing and rec.incomplete is None:
                    rec.incomplete = (
                        f"stream(s) {', '.join(missing)} stopped before the end of the window"
                    )
                self._close(rec)
            elif rec.k_end is None and now - self.last_dense_wall > self.cfg.stall_timeout:
                rec.incomplete = (
                    f"no samples for {now - self.last_dense_wall:.1f} s: the rig or controller "
                    "stopped during the move"
                )
                rec.k_end = rec.close_at = max(
                    self.last_k.get(s, rec.k_start) for s in DENSE_STREAMS
                )
                self._close(rec)
            elif rec.k_end is None:
                last = self.last_k.get(STREAM_STATE, rec.k_start)
                if last - rec.k_first > self.cfg.max_move_samples:
                    rec.incomplete = "the move exceeded recorder.max_move_duration"
                    self._end(rec, last, "timeout")
        if now - self.last_flush >= self.cfg.flush_interval:
            self._flush()

    def _check_closing(self) -> None:
        """Close the recordings whose window every stream has reached and whose outcome the
        controller's end event (``move_done`` / ``move_aborted``) gave. Events and samples
        travel on different keys, so the samples after an abort can arrive before its event:
        closing then would store ``done`` for an aborted move. A recording whose end event
        never comes is closed at its deadline (:meth:`tick`)."""
        for rec in list(self.active.values()):
            if rec.close_at is None or rec.outcome is None:
                continue
            if self._streams_reached(rec.close_at):
                self._close(rec)

    def _streams_reached(self, k: int) -> bool:
        """Every dense stream has sample ``k``, and every sparse one seen (truth, params: they
        lag the dense streams, e.g. the estimator answers a trace block after it) its last sample
        due at or before ``k``. A stream that stopped is waited for until the close deadline
        (:meth:`tick`), then reported as a gap."""
        last = self.last_k
        if any(last.get(s, -1) < k for s in DENSE_STREAMS):
            return False
        for stream in self._checked_streams():
            if stream in DENSE_STREAMS:
                continue
            step = _extra_streams_step(self.cfg, stream)
            if last.get(stream, -1) < k - step + 1:
                return False
        return True

    def _flush(self, force: bool = False) -> None:
        if not (self.pending or self.pending_params) and not force:
            self.last_flush = self.clock()
            return
        rows, self.pending = self.pending, []
        params, self.pending_params = self.pending_params, []
        with self.writer.transaction():
            if rows:
                self.counters["stored"] += self.writer.insert_samples(rows)
            if params:
                self.writer.add_params(params, self.cfg.rig_id)
        self.last_flush = self.clock()

    def _close(self, rec: Recording) -> None:
        self.active.pop(rec.move_id, None)
        self.move_info.pop(rec.move_id, None)
        self._flush(force=True)
        w = self.writer
        k_last = rec.close_at if rec.close_at is not None else rec.k_first
        with w.transaction():
            # samples of streams running ahead of the end of the window
            w.delete_samples_after(rec.move_id, k_last)
        counts = w.sample_counts(rec.move_id)
        gaps: list[Gap] = []
        for stream in self._checked_streams():
            step = _extra_streams_step(self.cfg, stream)
            ks = w.sample_ks(rec.move_id, stream)
            gaps.extend(find_gaps(stream, ks, rec.k_first, k_last, step=step))
        metrics: dict[str, Any] | None = None
        if self.metrics_fn is not None:
            try:
                metrics = self.metrics_fn(self._columns(rec.move_id), rec, self.cfg)
            except (ValueError, ArithmeticError, KeyError, TypeError) as exc:
                log.warning("metrics of move %s failed: %s", rec.move_id, exc)
                metrics = {"error": f"{type(exc).__name__}: {exc}"}
        if rec.controller_metrics:
            metrics = {**(metrics or {}), "controller": rec.controller_metrics}
        if gaps:
            total = sum(g.count for g in gaps)
            missing = f"{total} sample(s) missing in {len(gaps)} gap(s)"
            rec.incomplete = f"{rec.incomplete}; {missing}" if rec.incomplete else missing
        state = rec.outcome or "done"
        fields: dict[str, Any] = {
            "state": state if state in FINAL_STATES else "done",
            "rec_k_last": k_last,
            "counts": counts,
            "gaps": [g.as_dict() for g in gaps],
            "recording": "incomplete" if rec.incomplete else "complete",
            "incomplete_reason": rec.incomplete,
        }
        if metrics is not None:
            fields["metrics"] = metrics
        if rec.config_changed:
            row = w.get_move(rec.move_id)
            fields["tags"] = {**(row.tags if row else {}), "config_changed_during_move": True}
        if rec.reason:
            fields["reason"] = rec.reason
        elif fields["state"] != "done":  # every aborted/failed move names why
            fields["reason"] = f"{fields['state']}: the controller gave no reason"
        with w.transaction():
            w.update_move(rec.move_id, **fields)
            w.add_event(
                "recording_closed",
                {"counts": counts, "gaps": len(gaps), "incomplete": rec.incomplete},
                move_id=rec.move_id,
                k=k_last,
                rig_id=self.cfg.rig_id,
            )
        self.counters["moves_recorded"] += 1
        if rec.incomplete:
            self.counters["moves_incomplete"] += 1
        log.info(
            "move %s recorded: %s, k %d..%d, %s",
            rec.move_id,
            fields["recording"],
            rec.k_first,
            k_last,
            counts,
        )

    def _checked_streams(self) -> list[str]:
        """Dense streams always; sparse ones (truth, params) with a known step once seen."""
        out = list(DENSE_STREAMS)
        for stream in sorted(self.last_k):
            if stream in out:
                continue
            if (stream == STREAM_TRUTH and self.cfg.truth_step > 0) or (
                stream.startswith(PARAMS_PREFIX) and self.cfg.params_step > 0
            ):
                out.append(stream)
        return out

    def _columns(self, move_id: str) -> dict[str, list[Any]]:
        """The status stream of a move as columns (k, r, y, error, ...)."""
        cols: dict[str, list[Any]] = {}
        for k, sample in self.writer.iter_samples(move_id, STREAM_STATUS):
            cols.setdefault("k", []).append(k)
            for key, value in sample.items():
                if key != "k" and isinstance(value, int | float | bool | str):
                    cols.setdefault(key, []).append(value)
        return cols

    def shutdown(self, reason: str = "the recorder was stopped during the recording") -> None:
        """Close every open recording as incomplete (clean stop) and flush."""
        for rec in list(self.active.values()):
            rec.incomplete = reason
            if rec.k_end is None:
                last = max((self.last_k.get(s, rec.k_start) for s in DENSE_STREAMS), default=0)
                rec.k_end = rec.close_at = last
            elif rec.close_at is not None:
                rec.close_at = min(rec.close_at, self.last_k.get(STREAM_STATE, rec.close_at))
            self._close(rec)
        self._flush(force=True)


def _float_or_none(value: Any) -> float | None:
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def _request_of(data: Mapping[str, Any]) -> dict[str, Any]:
    """The move's request and plan from its ``move_queued`` / ``move_started`` fields."""
    keys = ("target", "profile", "start", "duration", "v_max", "a_max", "j_max")
    return {k: data[k] for k in keys if data.get(k) not in (None, "")}


def default_metrics(
    cols: dict[str, list[Any]], rec: Recording, cfg: RecorderConfig
) -> dict[str, Any]:
    """Move metrics (:func:`vcmrig.core.metrics.compute_move_metrics`) from the status stream.

    The record runs from the move start to the end of the post-settle window, or to the start of
    the next move if that comes first; the reference reaches the target at the first
    ``settling`` status sample (else at the move end).
    """
    import numpy as np

    from vcmrig.core.metrics import compute_move_metrics

    if not cols.get("k"):
        return {}
    k = np.asarray(cols["k"], dtype=np.int64)
    sel = k >= rec.k_start
    states = cols.get("state")
    if rec.k_end is not None and states is not None and len(states) == len(k):
        # the post-settle window ends early when the next (queued) move starts: its samples
        # are not this move's (final error, settling would be measured on the next move)
        k_next = next(
            (kk for kk, st in zip(k.tolist(), states, strict=True)
             if kk >= rec.k_end and st in RUNNING_STATES),
            None,
        )  # fmt: skip
        if k_next is not None:
            sel &= k < k_next
    if not sel.any():
        return {}

    def col(name: str) -> Any:
        values = cols.get(name)
        if values is None or len(values) != len(k):
            return None
        return np.asarray(values, dtype=np.float64)[sel]

    r, y, u = col("r"), col("y"), col("u")
    if r is None or y is None or u is None:
        return {}
    k_sel = k[sel]
    k_ref_end = rec.k_ref_end if rec.k_ref_end is not None else (rec.k_end or int(k_sel[-1]))
    target = rec.target if rec.target is not None else float(r[-1])
    sat = cols.get("saturated")
    result = compute_move_metrics(
        t=(k_sel - rec.k_start) * cfg.T,
        r=r,
        y=y,
        u=u,
        target=target,
        move_end_time=(k_ref_end - rec.k_start) * cfg.T,
        saturated=None if sat is None or len(sat) != len(k) else np.asarray(sat, dtype=bool)[sel],
        band=cfg.settle_band,
        u_pid=col("u_pid"),
        u_ff=col("u_ff"),
        start=rec.start,
    )
    return result.to_dict()


# ---------------------------------------------------------------------- process shell
class _Inbox:
    """Zenoh callback threads put, the recorder thread gets (unbounded: lossless); the history
    fetcher's workers put their results."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue[tuple[str, str, bytes | FetchResult]] = queue.SimpleQueue()

    def put(self, rig: str, stream: str, payload: bytes | FetchResult) -> None:
        self.q.put((rig, stream, payload))


def history_job(rig: str, stream: str, hole: Hole) -> FetchJob:
    """The history request of a hole in ``stream`` (a gate's name) of ``rig``."""
    k = Keys(rig)
    if stream == TRACE_RIG:
        key = k.rig_trace
    elif stream == TRACE_CONTROLLER:
        key = k.controller_trace
    elif stream == STREAM_TRUTH:
        key = k.truth
    else:
        key = k.params(stream[len(PARAMS_PREFIX) :])
    return FetchJob(rig, stream, k.history(key), hole.id, hole.epoch, hole.k_from, hole.k_to)


def recorder_config_from_settings(settings: Any, rig_id: str | None = None) -> RecorderConfig:
    T = settings.rig.T
    rs = settings.recorder
    params_every = 0
    if rs.params_history_rate_hz > 0:
        params_every = max(1, round(settings.runtime.params_rate_hz / rs.params_history_rate_hz))
    return RecorderConfig(
        rig_id=rig_id or settings.rig.id,
        T=T,
        pre_n=round(rs.pre_trigger / T),
        post_n=round(rs.post_settle / T),
        status_step=1,  # controller/trace carries every sample
        truth_step=max(1, round(settings.rig.rate_hz / settings.runtime.truth_rate_hz)),
        params_step=max(1, round(settings.rig.rate_hz / settings.runtime.params_rate_hz)),
        flush_interval=rs.flush_interval,
        max_move_samples=round(rs.max_move_duration / T),
        params_history_every=params_every,
        settle_band=settings.controller.settle_band,
    )


OWN_STALL_S: Final = 0.5  # the recorder thread did not run this long: it stalled itself


class FleetRecorder:
    """One :class:`MoveRecorder` per rig id, created when the rig is first seen; all write
    through one :class:`StoreWriter` from the recorder thread (so moves of different rigs are
    recorded side by side and never mixed: every row names its rig). Each rig's trace, truth
    and parameter messages pass its :class:`RigStreams` (in-order, holes recovered through
    ``ask``: None or ``recorder.recovery = false`` only counts them)."""

    def __init__(
        self,
        writer: StoreWriter,
        settings: Any,
        *,
        on_new: Callable[[MoveRecorder], None] | None = None,
        ask: Callable[[str, str, Hole], None] | None = None,
    ) -> None:
        self.writer = writer
        self.settings = settings
        self.on_new = on_new
        self.rigs: dict[str, MoveRecorder] = {}
        self.streams: dict[str, RigStreams] = {}
        self.status: dict[str, dict[str, Any]] = {}  # per rig, refreshed every tick
        rs = settings.recorder
        self.ask = ask if rs.recovery else None
        # the fetcher answers within its deadline; this is the gates' backstop
        self.gate_deadline = rs.recovery_deadline_s + settings.runtime.request_timeout_s + 1.0
        self._last_tick = time.monotonic()

    def get(self, rig: str) -> MoveRecorder:
        rec = self.rigs.get(rig)
        if rec is None:
            cfg = recorder_config_from_settings(self.settings, rig)
            rec = self.rigs[rig] = MoveRecorder(self.writer, cfg, metrics_fn=default_metrics)
            self.streams[rig] = self._streams(rig, rec)
            log.info("recording rig %s", rig)
            if self.on_new is not None:
                self.on_new(rec)
        return rec

    def _streams(self, rig: str, rec: MoveRecorder) -> RigStreams:
        ask = self.ask
        streams = RigStreams(
            lambda stream, payload: _handle(rec, stream, payload),
            None if ask is None else (lambda stream, hole: ask(rig, stream, hole)),
            truth_step=rec.cfg.truth_step,
            params_step=rec.cfg.params_step,
            deadline_s=self.gate_deadline,
            clock=time.monotonic,
            epoch=lambda: rec.epoch,
            touch=rec.touch,
        )
        rec.held = lambda: streams.pending
        return streams

    def dispatch(self, rig: str, stream: str, payload: bytes | FetchResult) -> None:
        """One inbox item, on the recorder thread."""
        rec = self.get(rig)
        if isinstance(payload, FetchResult):
            self._recovered(rig, payload)
        elif gated(stream):
            try:
                self.streams[rig].offer(stream, payload)
            except MalformedPayloadError as exc:
                rec.counters["malformed"] += 1
                log.debug("malformed %s block: %s", stream, exc)
        else:
            _handle(rec, stream, payload)

    def _recovered(self, rig: str, result: FetchResult) -> None:
        job = result.job
        gate = self.streams[rig].gates.get(job.stream)
        if gate is None:
            return
        before = gate.stats.recovered, gate.stats.unrecoverable
        self.streams[rig].recovered(job.stream, job.hole_id, result.items)
        got = gate.stats.recovered - before[0]
        lost = gate.stats.unrecoverable - before[1]
        if got or lost:
            log.info(
                "rig %s %s: hole k %d..%d: %d sample(s) recovered, %d unrecoverable "
                "(%d request(s)%s)",
                rig, job.stream, job.k_from, job.k_to, got, lost, result.attempts,
                f"; {result.note}" if result.note else "",
            )  # fmt: skip

    def tick(self) -> None:
        now = time.monotonic()
        stalled = now - self._last_tick
        self._last_tick = now
        for rig, rec in self.rigs.items():
            if stalled > OWN_STALL_S:
                rec.shift(stalled)
            self.streams[rig].expire()
            rec.tick()
            self.status[rig] = self._status(rig, rec)

    def _status(self, rig: str, rec: MoveRecorder) -> dict[str, Any]:
        """``recorder/request/status`` data (built on the recorder thread, read by the
        queryable's thread as one reference)."""
        per = self.streams[rig].stats()
        total = GateStats()
        for st in per.values():
            total.holes += st.holes
            total.recovered += st.recovered
            total.unrecoverable += st.unrecoverable
            total.pending += st.pending
        return {
            "rig_id": rig,
            "recovery": self.ask is not None,
            "recording": sorted(rec.active),
            "counters": dict(rec.counters),
            "holes": total.holes,
            "samples_recovered": total.recovered,
            "samples_unrecoverable": total.unrecoverable,
            "samples_pending": total.pending,
            "streams": {name: st.as_dict() for name, st in sorted(per.items())},
        }

    def shutdown(self) -> None:
        for rig, rec in self.rigs.items():
            self.streams[rig].give_up()  # what is held goes in; pending holes become gaps
            rec.shutdown()


def run_recorder(
    settings: Any, *, db_path: Any = None, ready: Callable[[], None] | None = None
) -> int:
    """Run the recorder until SIGINT/SIGTERM: every rig it sees (``vcmrig/*/...``), each move
    under its own rig. Returns the exit code."""
    import zenoh

    from vcmrig.recorder.fetch import HistoryFetcher
    from vcmrig.recorder.store import default_db_path
    from vcmrig.runtime import messages as m
    from vcmrig.runtime.node import Node, ready_line
    from vcmrig.runtime.session import open_session, plan_session
    from vcmrig.runtime.timing import setup_process

    report = setup_process("recorder", settings.runtime, realtime=False)  # aux CPUs
    log.info("timing: %s", report.describe())
    keys = Keys(settings.rig.id)
    every = Keys(ANY_RIG)  # every rig's keys
    path = db_path or default_db_path(settings.data_dir(), settings.recorder.db_file)
    writer = StoreWriter(path)
    plan = plan_session(settings, "tap", identity="recorder")
    session = open_session(settings, plan)
    timeout = settings.runtime.request_timeout_s

    tokens: list[Any] = []
    inbox = _Inbox()
    watcher = ConfigWatcher(session, inbox.put, timeout)

    def _reconcile(rec: MoveRecorder) -> None:
        rig = rec.cfg.rig_id
        watcher.dirty(rig)  # a rig first seen: read its configuration
        if rig != settings.rig.id:  # the default rig's token is the node's (announce)
            tokens.append(session.liveliness().declare_token(Keys(rig).alive("recorder")))

        def _status(_req: m.Empty) -> m.Reply:
            return m.ok("status", **fleet.status.get(rig, {"rig_id": rig}))

        node.serve(Keys(rig).request("recorder", "status"), m.Empty, _status)
        if rec.reconciled:
            _reconcile_from_controller(rec, session, Keys(rig), timeout)

    rs = settings.recorder
    fetcher = HistoryFetcher(
        session,
        lambda result: inbox.put(result.job.rig, "history", result),
        attempts=rs.recovery_attempts,
        deadline_s=rs.recovery_deadline_s,
        timeout_s=timeout,
    )
    fleet = FleetRecorder(
        writer,
        settings,
        on_new=_reconcile,
        ask=lambda rig, stream, hole: fetcher.submit(history_job(rig, stream, hole)),
    )
    node = Node(session, keys, "recorder", settings.runtime.malformed_log_interval_s)
    node.install_signal_handlers()
    subs: list[Any] = []

    def sub(key: str, stream: str | None) -> None:
        def _cb(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            rig = rig_of(key)
            if rig is None:
                return
            name = stream
            if name is None:  # params/<estimator>: the last key chunk
                name = PARAMS_PREFIX + key.rsplit("/", 1)[-1]
            inbox.put(rig, name, sample.payload.to_bytes())

        subs.append(session.declare_subscriber(key, _cb))

    def sub_traces() -> None:
        """Every sample arrives in rig/trace and controller/trace blocks: the blocks go to the
        recorder thread as they are (decoded there, in k order, holes recovered)."""
        sub(every.rig_trace, TRACE_RIG)
        sub(every.controller_trace, TRACE_CONTROLLER)

    sub_traces()
    sub(every.truth, STREAM_TRUTH)
    sub(every.params_all, None)

    def _event(sample: zenoh.Sample) -> None:
        rig = rig_of(str(sample.key_expr))
        if rig is None:
            return
        payload = sample.payload.to_bytes()
        inbox.put(rig, "events", payload)
        try:
            ev = m.CODEC.decode_event(payload)
        except m.MalformedPayloadError:
            return  # counted as malformed by the recorder thread
        if isinstance(ev, m.ConfigChanged):  # gains, compensation, profile or an estimator
            watcher.dirty(rig)

    subs.append(session.declare_subscriber(every.events, _event))

    def _alive(sample: zenoh.Sample) -> None:
        rig = rig_of(str(sample.key_expr))
        if rig is not None:
            put = sample.kind == zenoh.SampleKind.PUT
            inbox.put(rig, STREAM_CONTROLLER_ALIVE, b"1" if put else b"0")
            watcher.dirty(rig)  # a (re)started controller runs its configured defaults

    def _estimator_alive(sample: zenoh.Sample) -> None:
        rig = rig_of(str(sample.key_expr))
        if rig is not None:
            watcher.dirty(rig)

    subs.append(
        session.liveliness().declare_subscriber(every.alive("controller"), _alive, history=True)
    )
    subs.append(
        session.liveliness().declare_subscriber(
            every.alive("estimator"), _estimator_alive, history=True
        )
    )
    watcher.start()
    # the default rig: its open moves are settled before READY (samples arriving meanwhile wait
    # in the inbox: the subscriptions are declared)
    fleet.get(settings.rig.id)
    node.announce()
    ready_line("recorder", db=str(path), zenoh=plan.describe())
    if ready is not None:
        ready()
    try:
        _loop(fleet, inbox, node.stop)
    finally:
        watcher.stop()
        fetcher.close()
        fleet.shutdown()
        for s in [*subs, *tokens]:
            s.undeclare()
        node.close()
        session.close()
        writer.close()
    return 0


def _reconcile_from_controller(rec: MoveRecorder, session: Any, keys: Any, timeout: float) -> None:
    """Ask the controller which move it runs and queues; reopen those (before the loop runs)."""
    import zenoh

    from vcmrig.runtime.messages import CODEC, MalformedPayloadError, Reply

    try:
        replies = list(session.get(keys.request("controller", "status"), timeout=timeout))
    except zenoh.ZError as exc:
        log.warning("cannot ask the controller for its moves: %s", exc)
        return
    for r in replies:
        if r.ok is None:
            continue
        try:
            reply = CODEC.decode(r.ok.payload.to_bytes(), Reply)
        except MalformedPayloadError:
            continue
        active = reply.data.get("move_id") or None
        queued = [str(x) for x in reply.data.get("queued_ids", []) or []]
        reopened = rec.reconcile(str(active) if active else None, queued)
        if reopened:
            log.info("reopened %s: the controller still has them", ", ".join(reopened))
        return


def _loop(fleet: FleetRecorder, inbox: _Inbox, stop: threading.Event) -> None:
    q = inbox.q
    tick_every = min(0.05, fleet.settings.recorder.flush_interval)
    next_tick = time.monotonic() + tick_every
    dispatch = fleet.dispatch
    while not stop.is_set():
        timeout = max(0.0, next_tick - time.monotonic())
        try:
            rig, stream, payload = q.get(timeout=timeout)
        except queue.Empty:
            pass
        else:
            dispatch(rig, stream, payload)
            # drain what is there without re-checking the clock each time
            for _ in range(10_000):
                try:
                    rig, stream, payload = q.get_nowait()
                except queue.Empty:
                    break
                dispatch(rig, stream, payload)
        if time.monotonic() >= next_tick:
            fleet.tick()
            next_tick = time.monotonic() + tick_every
    # drain the rest before shutting down
    while True:
        try:
            rig, stream, payload = q.get_nowait()
        except queue.Empty:
            break
        dispatch(rig, stream, payload)


#: The wire schema of each recorded stream (the shared structs of :mod:`vcmrig.runtime.messages`).
_Sample = m.RigState | m.Command | m.ControllerStatus | m.RigTruth | m.EstimatorParams
_SAMPLE_TYPES: Final[dict[str, type[_Sample]]] = {
    STREAM_STATE: m.RigState,
    STREAM_COMMAND: m.Command,
    STREAM_STATUS: m.ControllerStatus,
    STREAM_TRUTH: m.RigTruth,
}


def _handle(rec: MoveRecorder, stream: str, payload: bytes) -> None:
    if stream == STREAM_CONTROLLER_ALIVE:
        rec.on_controller_alive(payload == b"1")
        return
    if stream == STREAM_CONFIG_DIRTY:
        rec.on_config_dirty(int(payload))
        return
    if stream == STREAM_CONFIG:
        snap = SNAPSHOT_DECODER.decode(payload)
        rec.on_config(snap.gen, snap.hash, snap.contents)
        return
    if stream == "events":
        try:
            ev = CODEC.decode_event(payload)
        except MalformedPayloadError as exc:  # not msgpack, unknown kind, wrong field types
            rec.counters["malformed"] += 1
            log.debug("malformed event payload: %s", exc)
            return
        rec.on_event(ev)
        return
    # samples: decoded through the shared schema (k, epoch, move_id, state are used); the
    # payload is stored as received
    cls: type[_Sample] | None = _SAMPLE_TYPES.get(stream) or (
        m.EstimatorParams if stream.startswith(PARAMS_PREFIX) else None
    )
    if cls is None:
        rec.counters["malformed"] += 1
        log.debug("sample of an unknown stream %s dropped", stream)
        return
    try:
        msg: _Sample = CODEC.decode(payload, cls)
    except MalformedPayloadError as exc:
        rec.counters["malformed"] += 1
        log.debug("malformed %s payload: %s", stream, exc)
        return
    fields: dict[str, Any] = {}
    if isinstance(msg, m.RigState):
        fields["epoch"] = msg.epoch
    elif isinstance(msg, m.ControllerStatus):
        fields["move_id"] = msg.move_id
        fields["state"] = msg.state
    rec.on_sample(stream, int(msg.k), payload, fields)
