"""The life of one move: a pure reducer from transitions to move states.

States::

    queued ──▶ running ──▶ done | aborted | failed
       └──────────┴──────▶ (a move may end while queued: cleared, or its start event lost)

A transition names the state a move enters (``queued``, ``running``, ``done``, ``aborted``,
``failed``) at sample ``k``, with a reason for the ends other than ``done``. :func:`advance` is
the only rule, used by the recorder and by the API's live state (the runtime maps its typed
events to transitions):

* a move first seen in any state is taken as it is (a late joiner misses the earlier events);
* the same state again is no change (a status sample and an event both say ``running``);
* states only move forward: queued → running → an end;
* an end is final, with one refinement: ``aborted`` → ``failed`` at the same sample, since a
  fault ends the move it interrupts with ``move_aborted`` and then names it in ``fault``;
* anything else is impossible and raises :class:`LifecycleError` (the state is unchanged).

:class:`MoveIds` is the one allocator of move ids (the servo's, shared by a controller process).

Pure Python (no I/O, no clock): the sample indices are the caller's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final, Literal, get_args

MoveState = Literal["queued", "running", "done", "aborted", "failed"]
MOVE_STATES: Final[tuple[str, ...]] = get_args(MoveState)
FINAL_STATES: Final = frozenset({"done", "aborted", "failed"})
OPEN_STATES: Final = frozenset({"queued", "running"})
_RANK: Final = {"queued": 0, "running": 1, "done": 2, "aborted": 2, "failed": 2}


class LifecycleError(ValueError):
    """A transition that no move can make (e.g. ``done`` → ``running``)."""


@dataclass(frozen=True, slots=True)
class MoveLife:
    """Where a move is in its life.

    Attributes
    ----------
    move_id : str
        The move.
    state : {'queued', 'running', 'done', 'aborted', 'failed'}
        Its state.
    k_queued, k_start, k_end : int or None
        Sample index at which it was queued, started, ended (None: not seen).
    reason : str or None
        Why it was aborted or failed (None for ``done`` and the open states).
    """

    move_id: str
    state: MoveState
    k_queued: int | None = None
    k_start: int | None = None
    k_end: int | None = None
    reason: str | None = None

    @property
    def final(self) -> bool:
        """True once the move has ended (done, aborted or failed)."""
        return self.state in FINAL_STATES


def allowed(state: MoveState | None, to: MoveState, *, same_k: bool = False) -> bool:
    """Whether a move in ``state`` (None: not seen yet) may enter ``to``; ``same_k``: the
    transition comes at the sample the move ended (``aborted`` → ``failed``)."""
    if state is None or state == to:
        return True
    if state in FINAL_STATES:
        return state == "aborted" and to == "failed" and same_k
    return _RANK[to] > _RANK[state]


def advance(
    life: MoveLife | None,
    move_id: str,
    to: MoveState,
    k: int | None = None,
    reason: str | None = None,
) -> MoveLife:
    """The move's life after it entered ``to`` at sample ``k`` (``life`` None: first seen).

    Raises
    ------
    LifecycleError
        The transition is impossible (see the module docstring); nothing changes.
    ValueError
        ``to`` is not a move state, or ``life`` belongs to another move.
    """
    if to not in _RANK:
        raise ValueError(f"unknown move state {to!r}; use one of {', '.join(MOVE_STATES)}")
    if life is not None and life.move_id != move_id:
        raise ValueError(f"life of move {life.move_id!r} given for move {move_id!r}")
    if life is None:
        life = MoveLife(move_id, to)
        return _stamp(life, to, k, reason)
    same_k = k is not None and life.k_end is not None and k == life.k_end
    if not allowed(life.state, to, same_k=same_k):
        raise LifecycleError(f"move {move_id}: {life.state} -> {to} is impossible")
    if life.state == to:
        if to in ("aborted", "failed") and life.reason is None and reason:
            return replace(life, reason=reason)
        return life
    return _stamp(replace(life, state=to), to, k, reason)


def _stamp(life: MoveLife, to: MoveState, k: int | None, reason: str | None) -> MoveLife:
    if to == "queued":
        return replace(life, k_queued=k if life.k_queued is None else life.k_queued)
    if to == "running":
        return replace(life, k_start=k if life.k_start is None else life.k_start)
    end = life.k_end if life.k_end is not None else k
    return replace(life, k_end=end, reason=None if to == "done" else (reason or life.reason))


class MoveIds:
    """The one allocator of move (and ramp) ids: ``<prefix><kind><n>``, ``n`` counting up.

    One instance per controller *process*, shared by every servo it builds for a rig run (the
    counter and the ids in use outlive a rig restart). The controller's prefix names the rig and
    the controller's boot (``<rig>-<boot>-``), so the ids of a restarted controller or of another
    rig never meet the ones already stored: nobody downstream has to rename one. The in-process
    loop (``vcmrig simulate``) uses no prefix (``m1``, ``ol2``, ...).

    Parameters
    ----------
    prefix : str
        Put in front of every generated id.
    """

    __slots__ = ("_n", "_used", "prefix")

    def __init__(self, prefix: str = "") -> None:
        self.prefix = prefix
        self._n = 0
        self._used: set[str] = set()

    def new(self, kind: str = "m") -> str:
        """A fresh id ``<prefix><kind><n>`` (never one in use), marked used."""
        while True:
            self._n += 1
            mid = f"{self.prefix}{kind}{self._n}"
            if mid not in self._used:
                self._used.add(mid)
                return mid

    def claim(self, move_id: str) -> bool:
        """Mark a caller's id used; False (nothing changes) when it already is."""
        if move_id in self._used:
            return False
        self._used.add(move_id)
        return True

    def used(self, move_id: str) -> bool:
        """Whether ``move_id`` was handed out or claimed."""
        return move_id in self._used

    @property
    def count(self) -> int:
        """Ids in use."""
        return len(self._used)
