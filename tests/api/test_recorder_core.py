"""The recorder state machine on synthetic streams (no processes): windows, gaps, incomplete."""

from __future__ import annotations

from pathlib import Path

from vcmrig.recorder.recorder import MoveRecorder, RecorderConfig, default_metrics
from vcmrig.recorder.store import OUTCOME_UNKNOWN, StoreReader, StoreWriter, encode_sample
from vcmrig.runtime import messages as m


def _ev(kind: str, k: int, move_id: int | str | None = None, **fields: object) -> m.EventBase:
    """The controller's event ``kind`` at sample ``k`` (ids as the strings they are)."""
    if move_id is not None:
        fields["move_id"] = str(move_id)
    if "cleared" in fields:
        fields["cleared"] = [str(c) for c in fields["cleared"]]  # type: ignore[attr-defined]
    return m.make_event(kind, source="controller", k=k, **fields)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _tick(
    rec: MoveRecorder, k: int, move_id: int | str, state: str, skip: set[str] | None = None
) -> None:
    skip = skip or set()
    y = min(k, 60) * 1e-6
    r = min(k, 60) * 1e-6
    samples = {
        "state": {"k": k, "y": y, "u": 0.1, "epoch": 7},
        "command": {"k": k, "u": 0.1, "epoch": 7},
        "status": {
            "k": k,
            "y": y,
            "r": r,
            "u": 0.1,
            "error": r - y,
            "move_id": move_id,
            "state": state,
        },
    }
    for stream, data in samples.items():
        if stream in skip:
            continue
        rec.on_sample(stream, k, encode_sample(data), data)
    if k % 10 == 0:
        p = {"k": k, "name": "default", "m": 0.5}
        rec.on_sample("params/default", k, encode_sample(p), p)


def _run(
    rec: MoveRecorder,
    ks: range,
    plan: dict[int, tuple[int, str]] | dict[int, tuple[str, str]],
    drop: dict[int, set[str]],
) -> None:
    for k in ks:
        mid, st = plan.get(k, (0, "idle"))
        _tick(rec, k, mid, st, drop.get(k))


def _cfg() -> RecorderConfig:
    return RecorderConfig(rig_id="rig1", T=1e-3, pre_n=5, post_n=8)


def test_complete_recording_window_and_counts(tmp_path: Path) -> None:
    w = StoreWriter(tmp_path / "db.sqlite")
    rec = MoveRecorder(w, _cfg(), metrics_fn=default_metrics, clock=FakeClock())
    plan = {k: (1, "moving") for k in range(20, 50)} | {k: (1, "settling") for k in range(50, 60)}
    plan |= {k: (1, "idle") for k in range(60, 100)}
    rec.on_event(_ev("move_started", 20, move_id=1, profile="cubic", target=6e-5))
    _run(rec, range(0, 100), plan, {})
    rec.on_event(_ev("move_done", 60, move_id=1, settled=True, max_abs_error=0.0))
    r = StoreReader(tmp_path / "db.sqlite")
    move = r.get_move("1")
    assert move is not None
    assert move.state == "done" and move.recording == "complete", move
    assert (move.k_start, move.k_end, move.rec_k_first, move.rec_k_last) == (20, 60, 15, 68)
    n = 68 - 15 + 1
    assert move.counts["state"] == move.counts["command"] == move.counts["status"] == n
    assert move.gaps == []
    assert move.request["profile"] == "cubic"
    assert move.metrics is not None and move.metrics["max_error"] == 0.0


def test_gaps_are_reported_and_mark_incomplete(tmp_path: Path) -> None:
    w = StoreWriter(tmp_path / "db.sqlite")
    rec = MoveRecorder(w, _cfg(), clock=FakeClock())
    plan = {k: (3, "moving") for k in range(20, 40)}
    drop = {25: {"command"}, 26: {"command"}, 30: {"state"}}
    _run(rec, range(0, 80), plan, drop)
    rec.on_event(_ev("move_done", 40, move_id=3))
    move = StoreReader(tmp_path / "db.sqlite").get_move("3")
    assert move is not None and move.recording == "incomplete"
    assert {(g["stream"], g["k_from"], g["k_to"], g["n"]) for g in move.gaps} == {
        ("command", 25, 26, 2),
        ("state", 30, 30, 1),
    }
    assert "3 sample(s) missing" in (move.incomplete_reason or "")


def test_recorder_stopped_mid_move_is_incomplete_then_restart_marks_it(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    rec = MoveRecorder(w, _cfg(), clock=FakeClock())
    _run(rec, range(0, 30), {k: (4, "moving") for k in range(20, 100)}, {})
    rec._flush(force=True)
    # simulate a crash: the process dies without shutdown(); a new recorder starts on the file
    w.close()
    w2 = StoreWriter(db)
    rec2 = MoveRecorder(w2, _cfg(), clock=FakeClock())
    assert rec2.interrupted == ["4"]
    move = StoreReader(db).get_move("4")
    assert move is not None and move.recording == "incomplete"
    assert "restarted" in (move.incomplete_reason or "")
    assert move.counts["state"] == 15  # the samples stored before the crash are kept
    assert move.gaps == []


def test_clean_shutdown_closes_open_recording(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    _run(rec, range(0, 30), {k: (5, "moving") for k in range(20, 100)}, {})
    rec.shutdown()
    move = StoreReader(db).get_move("5")
    assert move is not None and move.recording == "incomplete"
    assert move.counts["state"] == 30 - 15


def test_stalled_streams_close_by_deadline(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    clock = FakeClock()
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=clock)
    plan = {k: (6, "moving") for k in range(20, 30)}
    _run(rec, range(0, 32), plan, {})  # ends at 30, window to 38, but streams stop at 31
    clock.t += 10.0
    rec.tick()
    move = StoreReader(db).get_move("6")
    assert move is not None and move.recording == "incomplete"
    assert "stopped before the end" in (move.incomplete_reason or "")
    assert {g["stream"] for g in move.gaps} == {"state", "command", "status"}


def test_rig_restart_closes_recording(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    _run(rec, range(0, 25), {k: (8, "moving") for k in range(20, 100)}, {})
    data = {"k": 0, "y": 0.0, "u": 0.0, "epoch": 99}
    rec.on_sample("state", 0, encode_sample(data), data)
    move = StoreReader(db).get_move("8")
    assert move is not None and move.recording == "incomplete"
    assert "epoch" in (move.incomplete_reason or "")


def test_restarted_recorder_resumes_the_running_move_and_reports_the_hole(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    rec = MoveRecorder(w, _cfg(), clock=FakeClock())
    plan = {k: (9, "moving") for k in range(20, 60)}
    _run(rec, range(0, 30), plan, {})
    rec._flush(force=True)
    w.close()  # crash at k=29
    rec2 = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    _run(rec2, range(40, 100), plan, {})  # back at k=40: 30..39 lost
    rec2.on_event(_ev("move_done", 60, move_id=9))
    move = StoreReader(db).get_move("9")
    assert move is not None and move.recording == "incomplete"
    reason = move.incomplete_reason or ""
    assert "restarted" in reason and "missing" in reason
    assert {(g["stream"], g["k_from"], g["k_to"]) for g in move.gaps} == {
        (s, 30, 39) for s in ("state", "command", "status")
    }
    assert move.rec_k_first == 15 and move.rec_k_last == 68


def test_a_restarted_controller_s_moves_are_new_rows_and_a_recorded_id_is_never_reopened(
    tmp_path: Path,
) -> None:
    """The controller names its moves ``<rig>-<boot>-m<n>``: after a restart its counter starts
    again under another boot, so the recorder stores every id as given (no ``<id>.<n>``
    renaming). A recorded id seen starting again is not recorded into the stored move."""
    db = tmp_path / "db.sqlite"
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    first, second = "rig1-00aa11bb22-m1", "rig1-33cc44dd55-m1"  # the same counter, two boots
    plan = {k: (first, "moving") for k in range(20, 30)}
    plan |= {k: (second, "moving") for k in range(60, 70)}
    _run(rec, range(0, 50), plan, {})
    rec.on_event(_ev("move_done", 30, move_id=first))
    _run(rec, range(50, 100), plan, {})
    rec.on_event(_ev("move_done", 70, move_id=second))
    r = StoreReader(db)
    a, b = r.get_move(first), r.get_move(second)
    assert a is not None and b is not None
    assert (a.k_start, b.k_start) == (20, 60)
    assert a.recording == b.recording == "complete"
    assert [mv.id for mv in r.list_moves()] == [second, first]
    # the first id running again (a replay, a foreign publisher): its row is left as it was
    _run(rec, range(100, 150), {k: (first, "moving") for k in range(110, 120)}, {})
    rec._flush(force=True)
    again = r.get_move(first)
    assert again is not None and again.as_dict() == a.as_dict()
    assert not rec.active and r.count_moves() == 2


def test_sparse_stream_gaps_are_detected(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    cfg = _cfg()
    cfg.params_step = 10
    rec = MoveRecorder(StoreWriter(db), cfg, clock=FakeClock())
    plan = {k: (2, "moving") for k in range(20, 60)} | {k: (3, "moving") for k in range(120, 160)}
    for k in range(0, 200):
        mid, st = plan.get(k, (0, "idle"))
        _tick(rec, k, mid, st)
        if k == 140:  # the params sample of k=140 is lost: undo it
            rec.pending = [r for r in rec.pending if not (r[1] == "params/default" and r[2] == 140)]
        if k in (60, 160):
            rec.on_event(_ev("move_done", k, move_id=2 if k == 60 else 3))
    r = StoreReader(db)
    ok, bad = r.get_move("2"), r.get_move("3")
    assert ok is not None and ok.recording == "complete"  # every 10th sample: no gap
    assert ok.counts["params/default"] == 5  # k = 20, 30, ..., 60 within 15..68
    assert bad is not None and bad.recording == "incomplete"
    assert [(g["stream"], g["k_from"], g["n"]) for g in bad.gaps] == [("params/default", 140, 1)]


def test_wire_messages_through_the_process_handler(tmp_path: Path) -> None:
    """The recorder's payload handler on real wire messages (the runtime's schemas and codec)."""
    from vcmrig.recorder.recorder import _handle
    from vcmrig.runtime.messages import CODEC

    db = tmp_path / "db.sqlite"
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    zeros = dict.fromkeys(
        ("y", "r", "v_ref", "a_ref", "error", "u", "u_pid", "u_p", "u_i", "u_d", "u_ff"), 0.0
    )
    parts = dict.fromkeys(("u_ff_inertia", "u_ff_viscous", "u_ff_coulomb"), 0.0)
    for k in range(60):
        mid, st = ("m1", "moving") if 20 <= k < 30 else ("", "idle")
        if k == 20:
            ev = m.MoveStarted(source="controller", k=k, move_id="m1")
            _handle(rec, "events", CODEC.encode(ev))
        _handle(rec, "state", CODEC.encode(m.RigState(k=k, t=k * 1e-3, y=0.0, u=0.0, flags=0)))
        _handle(rec, "command", CODEC.encode(m.Command(k=k, u=0.0)))
        status = m.ControllerStatus(
            k=k, t=k * 1e-3, **zeros, **parts, saturated=False, move_id=mid, state=st
        )
        _handle(rec, "status", CODEC.encode(status))
        if k == 30:
            _handle(rec, "events", CODEC.encode(m.MoveDone(source="controller", k=k, move_id="m1")))
    _handle(rec, "state", b"\xc1garbage")
    assert rec.counters["malformed"] == 1
    r = StoreReader(db)
    move = r.get_move("m1")
    assert move is not None and move.recording == "complete"
    assert move.counts["state"] == 38 - 15 + 1
    k0, first = next(r.iter_samples("m1", "status"))
    assert k0 == 15 and first["state"] == "idle" and first["v"] == 1  # stored as received


def test_metrics_of_a_move_stop_where_the_next_queued_move_starts(tmp_path: Path) -> None:
    """Back-to-back moves: the post-settle window of the first must not measure the second."""
    w = StoreWriter(tmp_path / "db.sqlite")
    rec = MoveRecorder(w, _cfg(), metrics_fn=default_metrics, clock=FakeClock())
    target = 1e-4
    for k in range(0, 90):
        if k < 20:
            mid, st, y = 0, "idle", 0.0
        elif k < 40:
            mid, st, y = 1, "moving", target * (k - 20) / 20
        elif k < 45:
            mid, st, y = 1, "settling", target
        else:  # move 2 starts at once and goes back to 0
            mid, st, y = 2, "moving" if k < 70 else "idle", max(0.0, target * (70 - k) / 25)
        data = {"k": k, "y": y, "r": y, "u": 0.1, "error": 0.0, "move_id": mid, "state": st}
        for stream in ("state", "command", "status"):
            rec.on_sample(stream, k, encode_sample(data), data)
        if k == 20:
            rec.on_event(_ev("move_started", 20, move_id=1, profile="cubic", target=target))
        if k == 45:
            rec.on_event(_ev("move_done", 45, move_id=1, settled=True))
    rec.shutdown()
    m1 = StoreReader(tmp_path / "db.sqlite").get_move("1")
    assert m1 is not None and m1.metrics is not None
    assert m1.rec_k_last >= 45 + 5  # the window itself still reaches into move 2 (lossless)
    assert abs(m1.metrics["final_error"]) < 1e-12, m1.metrics  # but not the metrics


# ------------------------------------------------------------------ every move ends (issue 14)
def test_move_finished_while_the_recorder_was_down_gets_a_terminal_state(tmp_path: Path) -> None:
    """Left `running` by a dead recorder and over before the next one starts: failed, with the
    reason, not `running` for good."""
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    rec = MoveRecorder(w, _cfg(), clock=FakeClock())
    rec.on_event(_ev("move_queued", 10, move_id=9, target=1e-3))
    _run(rec, range(0, 30), {k: (8, "moving") for k in range(20, 100)}, {})
    rec._flush(force=True)
    w.close()  # crash: no shutdown()
    rec2 = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    assert sorted(rec2.reconciled) == ["8", "9"]
    r = StoreReader(db)
    running, queued = r.get_move("8"), r.get_move("9")
    assert running is not None and queued is not None
    assert running.state == "failed" and running.reason == OUTCOME_UNKNOWN
    assert running.recording == "incomplete"
    assert queued.state == "failed" and queued.recording == "not_recorded"
    assert r.count_moves("running") == r.count_moves("queued") == 0


def test_start_up_reconciliation_follows_the_controller(tmp_path: Path) -> None:
    """The controller still queues one move and runs another: both reopen; the running one
    resumes and ends `done` without the start-up reason."""
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    rec = MoveRecorder(w, _cfg(), clock=FakeClock())
    rec.on_event(_ev("move_queued", 10, move_id=2, target=1e-3))
    _run(rec, range(0, 30), {k: (1, "moving") for k in range(20, 100)}, {})
    rec._flush(force=True)
    w.close()
    rec2 = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    assert sorted(rec2.reconcile("1", ["2"])) == ["1", "2"]
    r = StoreReader(db)
    assert (r.get_move("2").state, r.get_move("2").recording) == ("queued", "pending")  # type: ignore[union-attr]
    plan = {k: (1, "moving") for k in range(40, 60)} | {k: (2, "moving") for k in range(60, 80)}
    _run(rec2, range(40, 100), plan, {})
    rec2.on_event(_ev("move_done", 60, move_id=1))
    rec2.on_event(_ev("move_done", 80, move_id=2))
    one, two = r.get_move("1"), r.get_move("2")
    assert one is not None and one.state == "done" and one.reason is None
    assert one.recording == "incomplete"  # the hole while no recorder ran
    assert two is not None and two.state == "done" and two.recording == "complete"


def test_queue_cleared_moves_get_a_terminal_recording_status(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    for mid in (3, 4):
        rec.on_event(_ev("move_queued", 10, move_id=mid, target=1e-3))
    rec.on_event(_ev("move_aborted", 12, move_id=1, cleared=[3, 4]))
    rec._flush(force=True)
    for mid in ("3", "4"):
        move = StoreReader(db).get_move(mid)
        assert move is not None and move.state == "aborted"
        assert move.recording == "not_recorded" and "cleared" in (move.incomplete_reason or "")


def test_controller_lost_mid_move_closes_it_with_the_reason(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    clock = FakeClock()
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=clock)
    rec.on_controller_alive(True)
    rec.on_event(_ev("move_queued", 5, move_id=7, target=1e-3))
    _run(rec, range(0, 40), {k: (6, "moving") for k in range(20, 100)}, {})
    rec.on_controller_alive(False)  # liveliness token gone: the controller process died
    # the rig keeps publishing rig/state; command and status have stopped
    for k in range(40, 60):
        data = {"k": k, "y": 0.0, "u": 0.0, "epoch": 7}
        rec.on_sample("state", k, encode_sample(data), data)
    clock.t += 5.0
    rec.tick()
    r = StoreReader(db)
    lost, queued = r.get_move("6"), r.get_move("7")
    assert lost is not None and lost.state == "failed" and lost.reason == "controller lost"
    assert lost.recording == "incomplete" and lost.k_end == 39
    assert lost.counts["status"] == 39 - 15 + 1  # every sample up to the loss is kept
    assert (
        queued is not None
        and queued.state == "aborted"
        and "controller lost" in (queued.reason or "")
    )
    assert queued.recording == "not_recorded"
    assert not rec.active


def test_an_aborted_move_always_names_a_reason(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=FakeClock())
    plan = {k: (11, "moving") for k in range(20, 40)}
    _run(rec, range(0, 30), plan, {})
    rec.on_event(_ev("move_aborted", 30, move_id=11))  # no reason in the event
    _run(rec, range(30, 80), {}, {})
    rec.on_event(_ev("move_aborted", 80, move_id=12))  # never seen running
    rec._flush(force=True)
    r = StoreReader(db)
    for mid in ("11", "12"):
        move = r.get_move(mid)
        assert move is not None and move.state == "aborted" and move.reason, move


def test_start_up_reconciliation_leaves_other_rigs_moves_alone(tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    w = StoreWriter(db)
    w.create_move("x1", rig_id="rig2", state="running")
    w.create_move("x2", rig_id="rig1", state="running")
    w._conn.commit()
    rec = MoveRecorder(w, _cfg(), clock=FakeClock())  # cfg: rig1
    assert rec.reconciled == ["x2"]
    assert StoreReader(db).get_move("x1").state == "running"  # type: ignore[union-attr]


def test_an_abort_event_after_the_window_still_ends_the_move_aborted(tmp_path: Path) -> None:
    """Events and samples travel on different keys: the samples past an aborted move's window
    can all arrive before its ``move_aborted``. The recording waits for the end event, so the
    row is never stored ``done`` (the API's busy-rig test once read that ``done`` and stopped
    waiting); without an end event it closes at its deadline."""
    db = tmp_path / "db.sqlite"
    clock = FakeClock()
    rec = MoveRecorder(StoreWriter(db), _cfg(), clock=clock)
    plan = {k: (13, "moving") for k in range(20, 40)}
    _run(rec, range(0, 90), plan, {})  # ends at 40 (status idle), window to 48, samples to 89
    r = StoreReader(db)
    move = r.get_move("13")
    assert move is not None and move.state == "running", move  # no outcome yet: still open
    rec.on_event(_ev("move_aborted", 40, move_id=13, reason="abort"))
    move = r.get_move("13")
    assert move is not None and move.state == "aborted" and move.reason == "abort", move
    assert move.recording == "complete" and move.rec_k_last == 48, move
    # a move whose end event is lost closes at its deadline, from what the status showed
    plan = {k: (14, "moving") for k in range(100, 120)}
    _run(rec, range(90, 160), plan, {})
    assert (r.get_move("14") or move).state == "running"
    clock.t += 10.0
    rec.tick()
    move = r.get_move("14")
    assert move is not None and move.state == "done" and move.recording == "complete", move
