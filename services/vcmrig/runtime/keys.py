"""The one module that builds Zenoh key expressions (see docs/PROTOCOL.md for the full table).

Everything lives under ``vcmrig/<rig_id>/``::

    vcmrig/<rig>/rig/state                 rig -> all          every sample
    vcmrig/<rig>/rig/status                rig -> all          runtime.rig_status_rate_hz
    vcmrig/<rig>/rig/truth                 rig -> evaluation   runtime.truth_rate_hz (emulator only)
    vcmrig/<rig>/controller/command        controller -> rig   every sample (echoes k)
    vcmrig/<rig>/controller/status         controller -> all   every status_decimation samples
    vcmrig/<rig>/estimator/params/<name>   estimator -> all    runtime.params_rate_hz, per estimator
    vcmrig/<rig>/events                    all -> all          on change
    vcmrig/<rig>/<stream key>/history      queryables: the publisher's last messages of a stream
                                           (rig/trace, rig/truth, controller/trace,
                                           estimator/params/<name>) by k range
    vcmrig/<rig>/<role>/request/<op>       queryables (operator requests)
    vcmrig/<rig>/alive/<role>              liveliness tokens

The access-control policy of a secured deployment (:mod:`vcmrig.runtime.access`) is written in
these keys too: ``Keys(ANY_RIG)`` gives the patterns over every rig, :data:`EVERYTHING` the whole
tree.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final, Literal

ROOT: Final = "vcmrig"
ROLES: Final = ("rig", "controller", "estimator", "api", "recorder", "rerun-logger")
Role = Literal["rig", "controller", "estimator", "api", "recorder", "rerun-logger"]

CONTROLLER_OPS: Final = (
    "move",
    "openloop",
    "abort",
    "estop",
    "reset",
    "gains",
    "compensation",
    "profile",
    "status",
)
RIG_OPS: Final = ("scenario", "estop", "reset", "status", "stats")
ESTIMATOR_OPS: Final = ("config", "status")
RECORDER_OPS: Final = ("status",)
HISTORY: Final = "history"  # last chunk of a stream's history queryable

_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
ANY_RIG: Final = "*"  # Keys(ANY_RIG): subscriptions to every rig of a fleet (never for requests)
EVERYTHING: Final = f"{ROOT}/**"  # every vcmrig key of every rig (access-control rules)


def check_id(value: str, what: str = "rig id") -> str:
    """Return ``value`` if it is a valid key chunk (letters, digits, ``_``, ``-``), else raise."""
    if not _ID.match(value):
        raise ValueError(f"invalid {what} {value!r}: use 1-64 letters, digits, '_' or '-'")
    return value


def _op(role: str, op: str) -> str:
    ops = {
        "controller": CONTROLLER_OPS,
        "rig": RIG_OPS,
        "estimator": ESTIMATOR_OPS,
        "recorder": RECORDER_OPS,
    }.get(role)
    if ops is not None and op not in ops:
        raise ValueError(f"unknown {role} request {op!r}; known: {', '.join(ops)}")
    return check_id(op, "request")


@dataclass(frozen=True, slots=True)
class Keys:
    """All key expressions of one rig."""

    rig_id: str

    def __post_init__(self) -> None:
        if self.rig_id != ANY_RIG:
            check_id(self.rig_id)

    @property
    def base(self) -> str:
        return f"{ROOT}/{self.rig_id}"

    @property
    def all(self) -> str:
        """Every data key of this rig (what ``vcmrig tap`` subscribes to by default)."""
        return f"{self.base}/**"

    # -- telemetry -----------------------------------------------------------------------
    @property
    def state(self) -> str:
        return f"{self.base}/rig/state"

    @property
    def rig_status(self) -> str:
        return f"{self.base}/rig/status"

    @property
    def truth(self) -> str:
        return f"{self.base}/rig/truth"

    @property
    def command(self) -> str:
        return f"{self.base}/controller/command"

    @property
    def controller_status(self) -> str:
        return f"{self.base}/controller/status"

    @property
    def rig_trace(self) -> str:
        """Every rig/state sample again, in blocks (for loggers, estimator, recorder, API)."""
        return f"{self.base}/rig/trace"

    @property
    def controller_trace(self) -> str:
        """Every sample's controller status, in blocks (``controller/status`` is decimated)."""
        return f"{self.base}/controller/trace"

    def params(self, estimator: str) -> str:
        return f"{self.base}/estimator/params/{check_id(estimator, 'estimator name')}"

    @property
    def params_all(self) -> str:
        return f"{self.base}/estimator/params/*"

    @property
    def events(self) -> str:
        return f"{self.base}/events"

    # -- requests (queryables) -------------------------------------------------------------
    def request(self, role: Role, op: str) -> str:
        if self.rig_id == ANY_RIG:
            raise ValueError("a request goes to one rig: Keys(ANY_RIG) is for subscriptions")
        return f"{self.base}/{role}/request/{_op(role, op)}"

    def requests(self, role: Role, op: str = "*") -> str:
        """The key pattern of ``role``'s requests (every op, or one), also over ``ANY_RIG``:
        what an access-control rule names (a query itself goes to one rig: :meth:`request`)."""
        return f"{self.base}/{role}/request/{op if op == '*' else _op(role, op)}"

    # -- history queryables (docs/PROTOCOL.md, section 6) ---------------------------------
    def history(self, stream_key: str) -> str:
        """The queryable of ``stream_key``'s publisher-side cache: ``<stream key>/history``.

        Only the streams a publisher caches have one: ``rig/trace``, ``rig/truth``,
        ``controller/trace`` and ``estimator/params/<name>`` of this rig."""
        if self.rig_id == ANY_RIG:
            raise ValueError(
                "a history request goes to one rig: Keys(ANY_RIG) is for subscriptions"
            )
        cached = (self.rig_trace, self.truth, self.controller_trace)
        prefix = f"{self.base}/estimator/params/"
        if stream_key not in cached and not (
            stream_key.startswith(prefix) and _ID.match(stream_key[len(prefix) :])
        ):
            raise ValueError(f"no history is kept for {stream_key!r}")
        return f"{stream_key}/{HISTORY}"

    def histories(self, role: Role) -> tuple[str, ...]:
        """The history queryables ``role`` serves, as patterns (also over ``ANY_RIG``; every
        estimator's): what an access-control rule names."""
        streams = {
            "rig": (self.rig_trace, self.truth),
            "controller": (self.controller_trace,),
            "estimator": (self.params_all,),
        }.get(role, ())
        return tuple(f"{key}/{HISTORY}" for key in streams)

    # -- liveliness ----------------------------------------------------------------------
    def alive(self, role: Role) -> str:
        return f"{self.base}/alive/{role}"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/alive/*"

    @staticmethod
    def role_of_alive(key: str) -> str:
        """The role named by a liveliness key (its last chunk)."""
        return key.rsplit("/", 1)[-1]


def rig_of(key: str) -> str | None:
    """The rig id of a key ``vcmrig/<rig>/...`` (None for any other key)."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT or not _ID.match(parts[1]):
        return None
    return parts[1]
