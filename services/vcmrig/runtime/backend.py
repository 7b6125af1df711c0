"""What the rig process needs from the axis it drives: the rig-adapter contract.

The rig process (:mod:`vcmrig.runtime.rig`) owns the sample clock, the protocol (``rig/state``,
commands, watchdog, e-stop, flags: docs/PROTOCOL.md) and the safety latches; the *backend* is the
axis itself. Per sample k the loop calls, in this order:

1. :meth:`RigBackend.measure` -- the position y(k) [m], read at the sample instant;
2. (the command u(k) chosen from what the controller sent, saturated to ``plant.u_max``, or 0 in a
   safe state) -- then :meth:`RigBackend.advance` with it, which applies u(k) [V] over
   [t_k, t_k+1): on a real drive this writes the command (DAC, fieldbus) and returns at once;
3. :attr:`RigBackend.at_end_stop` -- True while the axis sits on a mechanical end stop (reported
   as a flag).

A backend must not block longer than a fraction of a period in any of these, must never raise for
an in-range command, and must hold its output at the last command until told otherwise (the rig
goes safe by commanding 0). The emulator (:class:`vcmrig.core.plant.VoiceCoilPlant`) is one
implementation; :mod:`vcmrig.runtime.backends.template` is a documented, runnable starting point
for a real drive. Select one with ``[rig] backend = "emulator"`` or ``"package.module:Class"``
(constructed as ``Class(settings)``); ``vcmrig conformance`` then checks the running rig against
the protocol's promises.
"""

from __future__ import annotations

import importlib
from typing import Protocol, runtime_checkable

from vcmrig.settings import Settings

EMULATOR = "emulator"


@runtime_checkable
class RigBackend(Protocol):
    """The axis behind a rig process (see the module docstring for the call order)."""

    def measure(self) -> float:
        """Position at this sample instant [m]."""
        ...

    def advance(self, u: float) -> None:
        """Apply ``u`` [V] from now until the next sample (and, when emulated, simulate it)."""
        ...

    @property
    def at_end_stop(self) -> bool:
        """True while the axis rests on a mechanical end stop."""
        ...


class BackendError(ValueError):
    """``rig.backend`` names nothing usable (the message says why)."""


def load_backend(spec: str, settings: Settings) -> RigBackend:
    """The backend ``spec`` = ``"package.module:Class"``, built as ``Class(settings)``.

    (``"emulator"`` is built by the rig itself, with the scenario and seed.)

    Raises
    ------
    BackendError
        Malformed spec, module or class not found, construction failed, or the object lacks
        ``measure``/``advance``/``at_end_stop``.
    """
    module_name, sep, class_name = spec.partition(":")
    if not sep or not module_name or not class_name.isidentifier():
        raise BackendError(
            f"rig.backend must be 'emulator' or 'package.module:Class', got {spec!r}"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendError(f"rig.backend {spec!r}: cannot import {module_name}: {exc}") from exc
    cls = getattr(module, class_name, None)
    if cls is None:
        raise BackendError(f"rig.backend {spec!r}: {module_name} has no {class_name}")
    try:
        backend = cls(settings)
    except (TypeError, ValueError, OSError) as exc:
        raise BackendError(f"rig.backend {spec!r}: construction failed: {exc}") from exc
    if not isinstance(backend, RigBackend):
        raise BackendError(
            f"rig.backend {spec!r}: {class_name} lacks measure(), advance(u) or at_end_stop"
        )
    return backend
