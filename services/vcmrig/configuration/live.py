"""A running stack's configuration: read it back, and apply a saved one through the request
queryables (``controller/request/{gains,compensation,profile,status}``,
``estimator/request/{config,status}``). Synchronous, over a :class:`~vcmrig.runtime.ops.RigClient`
(the API runs these in a thread, ``vcmrig config`` directly, the recorder in its watcher thread).

Loading is checked before anything is sent (nothing changes on a refusal): no move running or
queued, ``anti_windup`` unchanged (it is not a run-time request), every estimator of the
configuration running, the compensation source among them. Then only the fields that differ are
sent -- gains, default profile, estimators (a changed estimator is rebuilt: its estimate restarts),
compensation -- and the stack is read back. Should a request be refused half-way, the sections
already sent are put back to what the stack had (``rolled_back`` in the error).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from vcmrig.configuration.contents import (
    COMPENSATION,
    GAINS,
    ConfigError,
    content_hash,
    diff,
    from_status,
)
from vcmrig.runtime import messages as m
from vcmrig.runtime.ops import RigClient

BUSY_STATES = ("moving", "settling", "openloop")


def _unavailable(reply: m.Reply) -> bool:
    """A refusal that means 'nobody answered' (503) rather than 'the process said no' (409)."""
    r = reply.reason
    return (
        r.startswith("no reply from")
        or r.endswith("error: Timeout")
        or (r.startswith("no ") and "is running" in r)
    )


def _check(reply: m.Reply, what: str) -> m.Reply:
    if reply.ok:
        return reply
    status = 503 if _unavailable(reply) else 409
    raise ConfigError(f"{what}: {reply.reason}", status=status)


def status_replies(
    client: RigClient, *, require_estimator: bool
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The controller's and the estimator's status data (the estimator's None when it is not
    running and ``require_estimator`` is false)."""
    ctl = _check(client.status("controller"), "controller status").data
    est_reply = client.status("estimator")
    if not est_reply.ok:
        if require_estimator or not _unavailable(est_reply):
            _check(est_reply, "estimator status")
        return dict(ctl), None
    return dict(ctl), dict(est_reply.data)


def capture(client: RigClient, *, require_estimator: bool = True) -> dict[str, Any]:
    """The configuration the stack has now, read back from the controller and the estimator."""
    ctl, est = status_replies(client, require_estimator=require_estimator)
    return from_status(ctl, est)


@dataclass
class LoadResult:
    """What a load sent and what the stack reads back."""

    applied: dict[str, Any] = field(default_factory=dict)  # section -> changed fields
    changes: list[dict[str, Any]] = field(default_factory=list)  # diff(before, target)
    readback: dict[str, Any] = field(default_factory=dict)
    readback_hash: str = ""
    matches: bool = False
    mismatches: list[dict[str, Any]] = field(default_factory=list)
    not_in_configuration: list[str] = field(default_factory=list)  # running, left as they are

    def as_dict(self) -> dict[str, Any]:
        return {
            "applied": self.applied,
            "changes": self.changes,
            "unchanged": not self.changes,
            "readback_hash": self.readback_hash,
            "matches": self.matches,
            "mismatches": self.mismatches,
            "not_in_configuration": self.not_in_configuration,
        }


def _restricted(doc: Mapping[str, Any], names: Any) -> dict[str, Any]:
    """``doc`` with only the estimators in ``names``."""
    return {**doc, "estimators": {n: v for n, v in doc["estimators"].items() if n in names}}


def precheck(
    target: Mapping[str, Any], ctl_status: Mapping[str, Any], before: Mapping[str, Any]
) -> None:
    """Why ``target`` cannot be applied to the stack now (ConfigError 409), before anything is
    sent."""
    state = str(ctl_status.get("state", ""))
    queued = int(ctl_status.get("queue_length") or 0)
    if state in BUSY_STATES or queued:
        raise ConfigError(
            f"the controller is {state} with {queued} move(s) queued: load a configuration "
            "between moves (abort, or wait for the queue to empty)",
            status=409,
        )
    aw_now, aw_new = before["gains"]["anti_windup"], target["gains"]["anti_windup"]
    if aw_now != aw_new:
        raise ConfigError(
            f"gains.anti_windup: the controller runs {aw_now!r}, the configuration has "
            f"{aw_new!r}; it is not a run-time setting (controller.anti_windup in the config "
            "file, then restart the controller)",
            status=409,
        )
    running = set(before["estimators"])
    missing = sorted(set(target["estimators"]) - running)
    if missing:
        raise ConfigError(
            f"estimator(s) {', '.join(missing)} of the configuration are not running "
            f"(running: {', '.join(sorted(running)) or 'none'}); add them to [[estimators]] "
            "and restart the estimator",
            status=409,
        )
    src_now, src_new = before["compensation"]["source"], target["compensation"]["source"]
    if src_new != src_now and src_new not in running:
        raise ConfigError(
            f"compensation.source {src_new!r} is not a running estimator "
            f"({', '.join(sorted(running)) or 'none'})",
            status=409,
        )


def _changed(a: Mapping[str, Any], b: Mapping[str, Any], keys: Any) -> dict[str, Any]:
    return {k: b[k] for k in keys if a[k] != b[k] or type(a[k]) is not type(b[k])}


Send = Callable[[RigClient, dict[str, Any]], m.Reply]
Step = tuple[str, dict[str, Any], Send]


def _send_gains(c: RigClient, f: dict[str, Any]) -> m.Reply:
    return c.set_gains(**f)


def _send_profile(c: RigClient, f: dict[str, Any]) -> m.Reply:
    return c.set_profile(f.get("kind"), f.get("duration"))


def _send_compensation(c: RigClient, f: dict[str, Any]) -> m.Reply:
    return c.set_compensation(**f)


def _send_estimator(name: str) -> Send:
    def send(c: RigClient, f: dict[str, Any]) -> m.Reply:
        return c.configure_estimator(name, **f)

    return send


def _steps(before: Mapping[str, Any], target: Mapping[str, Any]) -> list[Step]:
    """The requests that take the stack from ``before`` to ``target``: (section, fields, send)."""
    steps: list[Step] = []
    gains = _changed(before["gains"], target["gains"], [k for k in GAINS if k != "anti_windup"])
    if gains:
        steps.append(("gains", gains, _send_gains))
    prof = _changed(before["profile"], target["profile"], ("kind", "duration"))
    if prof:
        steps.append(("profile", prof, _send_profile))
    for name, fields in target["estimators"].items():
        est = _changed(before["estimators"][name], fields, fields.keys())
        if est:
            steps.append((f"estimators.{name}", est, _send_estimator(name)))
    comp = _changed(before["compensation"], target["compensation"], COMPENSATION)
    if comp:
        steps.append(("compensation", comp, _send_compensation))
    return steps


def _undo(client: RigClient, before: Mapping[str, Any], done: list[Step]) -> list[str]:
    """Send the ``before`` values of the sections already applied (newest first); returns the
    sections that could not be put back."""
    failed = []
    for section, fields, send in reversed(done):
        if section.startswith("estimators."):
            old = before["estimators"][section.split(".", 1)[1]]
        else:
            old = before[section]
        reply = send(client, {k: old[k] for k in fields})
        if not reply.ok:
            failed.append(f"{section}: {reply.reason}")
    return failed


def load(client: RigClient, target: Mapping[str, Any]) -> LoadResult:
    """Apply a normal-form configuration to the running stack and read it back."""
    ctl, est = status_replies(client, require_estimator=bool(target["estimators"]))
    before = from_status(ctl, est)
    precheck(target, ctl, before)
    result = LoadResult(
        not_in_configuration=sorted(set(before["estimators"]) - set(target["estimators"]))
    )
    result.changes = diff(_restricted(before, target["estimators"]), target)
    done: list[Step] = []
    for step in _steps(before, target):
        section, fields, send = step
        reply = send(client, fields)
        if not reply.ok:
            failed = _undo(client, before, done)
            status = 503 if _unavailable(reply) else 409
            note = f"; put back {', '.join(s for s, _, _ in done)}" if done and not failed else ""
            if failed:
                note = f"; could NOT put back: {'; '.join(failed)}"
            raise ConfigError(
                f"{section} refused: {reply.reason}{note}",
                status=status,
                rolled_back=[s for s, _, _ in done] if not failed else [],
                not_rolled_back=failed,
            )
        done.append(step)
        result.applied[section] = fields
    ctl2, est2 = status_replies(client, require_estimator=bool(target["estimators"]))
    after = from_status(ctl2, est2)
    result.readback = after
    result.readback_hash = content_hash(after)
    result.mismatches = diff(target, _restricted(after, target["estimators"]))
    result.matches = not result.mismatches
    return result
