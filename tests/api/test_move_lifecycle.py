"""The API's view of moves the database still has open when nobody is left to close them
(LiveState fed by the same liveliness/status callbacks as in the service; a real SQLite file)."""

from __future__ import annotations

from pathlib import Path

import pytest
from vcmrig.api.live import LiveMove, LiveState
from vcmrig.api.routes.moves import merged_state, move_out
from vcmrig.recorder.store import OUTCOME_UNKNOWN, MoveRow, StoreReader, StoreWriter
from vcmrig.runtime import messages as m
from vcmrig.runtime.keys import Keys

KEYS = Keys("rig1")


def _status(move_id: str, state: str) -> bytes:
    z = 0.0
    st = m.ControllerStatus(
        k=100, t=0.1, y=z, r=z, v_ref=z, a_ref=z, error=z, u=z, u_pid=z, u_p=z, u_i=z, u_d=z,
        u_ff=z, u_ff_inertia=z, u_ff_viscous=z, u_ff_coulomb=z, saturated=False,
        move_id=move_id, state=state,
    )  # fmt: skip
    return m.CODEC.encode(st)


def _rows(tmp: Path) -> StoreReader:
    w = StoreWriter(tmp / "db.sqlite")
    w.create_move("m1", rig_id="rig1", state="running")
    w.update_move("m1", recording="recording")
    w.create_move("m2", rig_id="rig1", state="queued")
    w.create_move("m3", rig_id="rig1", state="done")
    w._conn.commit()
    w.close()
    return StoreReader(tmp / "db.sqlite")


def test_running_row_without_recorder_and_idle_controller_is_shown_failed(tmp_path: Path) -> None:
    """The recorder died and the move ended meanwhile: after an API restart the row said
    `running` for good; now it is `failed` with the reason, the recording `incomplete`."""
    reader = _rows(tmp_path)
    live = LiveState(KEYS, 1000.0, 1.0)
    row = reader.get_move("m1")
    assert row is not None
    assert live.open_move_verdict("m1", "running") is None  # nothing known yet
    live.on_alive(KEYS.alive("controller"), True)
    live.on_alive(KEYS.alive("recorder"), True)
    live.on_status(_status("", "idle"))
    assert live.open_move_verdict("m1", "running") is None  # a recorder runs: it reconciles
    live.on_alive(KEYS.alive("recorder"), False)
    live.on_status(_status("m1", "moving"))
    assert live.open_move_verdict("m1", "running") is None  # still moving: the row is right
    live.on_status(_status("", "idle"))
    out = move_out(row, None, live.open_move_verdict("m1", "running"))
    assert out.state == "failed" and out.reason == "recorder not running: outcome unknown"
    assert out.recording.status == "incomplete"
    assert out.recording.incomplete_reason == "recorder not running: outcome unknown"
    done = reader.get_move("m3")
    assert done is not None and live.open_move_verdict("m3", done.state) is None


def test_controller_lost_closes_running_and_queued_rows(tmp_path: Path) -> None:
    reader = _rows(tmp_path)
    live = LiveState(KEYS, 1000.0, 1.0)
    live.on_alive(KEYS.alive("controller"), True)
    live.on_alive(KEYS.alive("recorder"), True)
    live.on_alive(KEYS.alive("controller"), False)
    running, queued = reader.get_move("m1"), reader.get_move("m2")
    assert running is not None and queued is not None
    a = move_out(running, None, live.open_move_verdict("m1", running.state))
    b = move_out(queued, None, live.open_move_verdict("m2", queued.state))
    assert (a.state, a.reason) == ("failed", "controller lost")
    assert (b.state, b.reason, b.recording.status) == ("aborted", "controller lost", "not_recorded")


def test_outcome_unknown_to_the_recorder_is_taken_from_the_api_events(tmp_path: Path) -> None:
    """The move ended while no recorder ran; the restarted recorder closed it as failed
    (outcome unknown), but the API saw move_done: it shows done."""
    w = StoreWriter(tmp_path / "db.sqlite")
    w.create_move("m5", rig_id="rig1", state="running")
    w._conn.commit()
    assert w.close_open_moves(OUTCOME_UNKNOWN) == ["m5"]
    w.close()
    row = StoreReader(tmp_path / "db.sqlite").get_move("m5")
    assert row is not None and row.state == "failed"
    live = LiveState(KEYS, 1000.0, 1.0)
    assert move_out(row, None).state == "failed"
    done = m.MoveDone(source="controller", k=50, move_id="m5")
    live.on_event(m.CODEC.encode(done))
    out = move_out(row, live.moves["m5"])
    assert out.state == "done" and out.reason is None


# ------------------------------------------------------------------ the one merge rule
def _row(tmp: Path, move_id: str, state: str, reason: str | None = None) -> MoveRow:
    """A recorder row of ``move_id`` in ``state`` (a database file of its own)."""
    db = tmp / f"{state}-{len(list(tmp.glob('*.sqlite')))}.sqlite"
    w = StoreWriter(db)
    w.create_move(move_id, rig_id="rig1", state="queued")
    w.update_move(move_id, state=state, reason=reason)
    w._conn.commit()
    w.close()
    with StoreReader(db) as r:
        row = r.get_move(move_id)
    assert row is not None
    return row


def _live(move_id: str, *events: m.EventBase) -> LiveMove:
    """The API's live state of a move after the controller's ``events`` (the real reducer)."""
    live = LiveState(KEYS, 1000.0, 1.0)
    for ev in events:
        live.on_event(m.CODEC.encode(ev))
    return live.moves[move_id]


CTL = {"source": "controller"}


def _queued(mid: str) -> m.MoveQueued:
    return m.MoveQueued(**CTL, k=10, move_id=mid, target=0.001)


def _started(mid: str) -> m.MoveStarted:
    return m.MoveStarted(**CTL, k=12, move_id=mid)


def _aborted(mid: str) -> m.MoveAborted:
    return m.MoveAborted(**CTL, k=30, move_id=mid, reason="abort requested")


def test_merge_rule_live_state_wins_over_an_open_row(tmp_path: Path) -> None:
    mid = "rig1-0a0b0c0d0e-m1"
    queued = _row(tmp_path, mid, "queued")
    running = _row(tmp_path, mid, "running")
    # an open row: the live end wins, with its reason
    ended = _live(mid, _queued(mid), _started(mid), _aborted(mid))
    assert merged_state(running, ended) == ("aborted", "abort requested")
    assert move_out(running, ended).state == "aborted"
    # both open: the later one (the reducer never moves a move back)
    assert merged_state(queued, _live(mid, _queued(mid), _started(mid))) == ("running", None)
    assert merged_state(running, _live(mid, _queued(mid))) == ("running", None)
    # one side only
    assert merged_state(queued, None) == ("queued", None)
    assert merged_state(None, ended) == ("aborted", "abort requested")
    with pytest.raises(ValueError, match="nothing known"):
        merged_state(None, None)


def test_merge_rule_a_final_row_wins_over_an_open_live_state(tmp_path: Path) -> None:
    mid = "rig1-0a0b0c0d0e-m2"
    done = _row(tmp_path, mid, "done")
    still_running = _live(mid, _queued(mid), _started(mid))  # the API missed move_done
    assert merged_state(done, still_running) == ("done", None)
    out = move_out(done, still_running)
    assert (out.state, out.reason) == ("done", None)


def test_merge_rule_two_different_finals_the_event_fed_one_wins(tmp_path: Path) -> None:
    """The recorder closed the row ``done`` at its deadline (no end event reached it), the API
    saw ``move_aborted``: the event wins, state and reason. The same final state keeps the row's
    reason, unless the row could not know it."""
    mid = "rig1-0a0b0c0d0e-m3"
    done = _row(tmp_path, mid, "done")
    aborted = _live(mid, _queued(mid), _started(mid), _aborted(mid))
    assert merged_state(done, aborted) == ("aborted", "abort requested")
    out = move_out(done, aborted)
    assert (out.state, out.reason) == ("aborted", "abort requested")
    row_aborted = _row(tmp_path, mid, "aborted", "cleared from the queue by estop")
    assert merged_state(row_aborted, aborted) == ("aborted", "cleared from the queue by estop")
    failed_unknown = _row(tmp_path, mid, "failed", OUTCOME_UNKNOWN)
    fault = m.Fault(**CTL, k=30, severity="fault", reason="following error", move_id=mid)
    failed = _live(mid, _queued(mid), _started(mid), fault)
    assert merged_state(failed_unknown, failed) == ("failed", "following error")
    # aborted then failed at the same sample (a fault names the move it aborted): failed wins
    refined = _live(mid, _queued(mid), _started(mid), _aborted(mid), fault)
    assert refined.state == "failed"
    assert merged_state(row_aborted, refined) == ("failed", refined.reason)
