"""The recording state machine of one rig: samples and events in, move recordings out.

:class:`MoveRecorder` is Zenoh-independent and single-threaded: the process shell
(:mod:`vcmrig.recorder.recorder`) decodes each wire message and calls it from one thread;
tests feed it synthetic streams. Sample indices ``k`` count rig periods ``T`` [s]; the close
and stall deadlines are seconds of the injected monotonic ``clock``.

Move life cycle
    The controller's status stream drives the window: a move starts at the first status sample
    whose ``move_id`` is new and whose state is ``moving``; it ends at the first sample where that
    move is no longer ``moving``/``settling``. Events (``move_started``/``move_done``/
    ``move_aborted``/``fault``/``estop``) add the request, outcome and the controller's metrics.
    Move ids are stored as the controller gave them: its one allocator makes them unique across
    its restarts and across rigs (``<rig>-<boot>-m<n>``), so no id is renamed here.

Gaps and incompleteness (never hidden)
    At close, the dense streams are checked sample by sample over the window (``k`` must step by
    1, the status stream by ``status_decimation``); every hole is stored as a gap
    ``{stream, k_from, k_to, n}`` and the recording is ``complete`` only without gaps. A recording
    that is open when the recorder stops is marked ``incomplete`` on shutdown, or at the next
    start if the recorder was killed. A rig restart (new epoch) or a stalled stream closes the
    recording as ``incomplete``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

from vcmrig.core.lifecycle import LifecycleError, MoveLife, MoveState, advance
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
)
from vcmrig.runtime import messages as m

log = logging.getLogger("vcmrig.recorder")

RUNNING_STATES: Final = frozenset({"moving", "settling"})
DENSE_STREAMS: Final = (STREAM_STATE, STREAM_COMMAND, STREAM_STATUS)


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
    """What one rig's recorder needs (built from the settings by
    :func:`vcmrig.recorder.recorder.recorder_config_from_settings`).

    Parameters
    ----------
    rig_id : str
        The rig whose moves are recorded (every stored row names it).
    T : float
        Rig sample period [s].
    pre_n, post_n : int
        Samples kept before a move starts and after it ends [samples].
    status_step, truth_step, params_step : int
        Expected ``k`` step of the status, truth and parameter streams [samples] (0 = not
        checked for gaps).
    flush_interval : float
        Largest time between two writes to the store [s].
    max_move_samples : int
        A recording longer than this is closed incomplete [samples].
    close_grace : float
        Wall time to wait for stragglers once a window is over [s].
    stall_timeout : float
        Wall time without any dense sample after which open recordings close incomplete [s].
    params_history_every : int
        Keep every N-th parameter sample outside moves (0 = none).
    settle_band : float or None
        Settling band of the metrics [m]; None = the metrics' default.
    """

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
        move_id = raw_id  # the controller's ids are unique (rig, boot, counter): stored as given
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

    def _start(self, move_id: str, k: int, status: Mapping[str, Any]) -> None:
        k_first = max(0, k - self.cfg.pre_n)
        resumed: str | None = None
        row = self.writer.get_move(move_id)
        if row is not None and (row.recording == "complete" or row.rig_id != self.cfg.rig_id):
            # ids are unique (the controller's allocator: rig, boot, counter), so this is no new
            # move; recording it into the stored row would mix two moves' samples
            log.error(
                "move %s of rig %s is already recorded (rig %s, %s): not recorded again",
                move_id,
                self.cfg.rig_id,
                row.rig_id,
                row.recording,
            )
            return
        if row is not None and row.recording == "incomplete" and row.rec_k_first is not None:
            # this recorder restarted during the move: go on recording into the same move; the
            # hole is reported as gaps at close and the reason is kept
            resumed = row.incomplete_reason or "the recorder restarted during the move"
            k_first = row.rec_k_first
            k = row.k_start if row.k_start is not None else k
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
        move_id = raw_id  # unique across controller restarts and rigs: stored as given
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
