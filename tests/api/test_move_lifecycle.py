"""The API's view of moves the database still has open when nobody is left to close them
(LiveState fed by the same liveliness/status callbacks as in the service; a real SQLite file)."""

from __future__ import annotations

from pathlib import Path

from vcmrig.api.live import LiveState
from vcmrig.api.routes.moves import move_out
from vcmrig.recorder.store import OUTCOME_UNKNOWN, StoreReader, StoreWriter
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
