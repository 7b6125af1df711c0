"""The configuration each rig runs with, for the recorder.

Read back from the controller's and the estimator's status (:func:`vcmrig.configuration.live.
capture`) whenever it may have changed -- a ``config`` event (gains, compensation, profile or an
estimator changed), the controller or the estimator appearing or going, a rig first seen -- and
handed to the recorder thread through its inbox, so the moves it records carry the configuration
the controller actually had, not the one last loaded.

Ordering: every trigger bumps the rig's *generation* and puts a ``config/dirty`` marker with it
into the inbox (under one lock, so markers are in generation order); a read-back started after
generation g is put in as ``config/snapshot`` with g. The recorder thread knows the configuration
of a move starting now only when its newest snapshot's generation has caught up with the newest
marker; until then the move waits for the next snapshot (:meth:`MoveRecorder.on_config`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Final

import msgspec

from vcmrig.configuration.contents import ConfigError, canonical_json, content_hash

log = logging.getLogger("vcmrig.recorder")

STREAM_CONFIG_DIRTY: Final = "config/dirty"
STREAM_CONFIG: Final = "config/snapshot"
RETRY_S: Final = 1.0
RETRIES: Final = 30

Put = Callable[[str, str, bytes], None]
_encoder = msgspec.json.Encoder()


class Snapshot(msgspec.Struct):
    """Inbox payload of ``config/snapshot``: ``contents`` is canonical JSON ('' if unknown)."""

    gen: int
    hash: str = ""
    contents: str = ""
    error: str = ""


SNAPSHOT_DECODER: Final = msgspec.json.Decoder(Snapshot)


class ConfigWatcher:
    """One thread reading back the configuration of every rig marked dirty."""

    def __init__(self, session: Any, put: Put, timeout: float) -> None:
        self.session = session
        self.put = put
        self.timeout = timeout
        self._lock = threading.Lock()
        self._gen: dict[str, int] = {}
        self._done: dict[str, int] = {}
        self._retry: dict[str, tuple[float, int]] = {}  # rig -> (when, attempts so far)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="config-watch", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop reading back (a read-back in progress is abandoned: the thread is a daemon)."""
        self._stop.set()
        self._wake.set()
        self._thread.join(0.5)

    def dirty(self, rig: str) -> None:
        """The configuration of ``rig`` may have changed (any thread)."""
        with self._lock:
            g = self._gen[rig] = self._gen.get(rig, 0) + 1
            self.put(rig, STREAM_CONFIG_DIRTY, str(g).encode())
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.25)
            self._wake.clear()
            now = time.monotonic()
            for rig, (when, _n) in list(self._retry.items()):
                if now >= when:
                    self.dirty(rig)
            with self._lock:
                todo = [(r, g) for r, g in self._gen.items() if g > self._done.get(r, 0)]
            for rig, g in todo:
                if self._stop.is_set():
                    return
                self._done[rig] = g
                self.put(rig, STREAM_CONFIG, _encoder.encode(self._snapshot(rig, g)))

    def _snapshot(self, rig: str, gen: int) -> Snapshot:
        import zenoh  # Zenoh: only in the process shell

        from vcmrig.configuration.live import capture
        from vcmrig.runtime.ops import RigClient

        client = RigClient(self.session, rig, timeout=self.timeout)
        try:
            doc = capture(client, require_estimator=False)
        except zenoh.ZError as exc:  # the session is closing (recorder shutdown)
            return Snapshot(gen=gen, error=f"zenoh: {exc}")
        except ConfigError as exc:
            attempts = self._retry.get(rig, (0.0, 0))[1] + 1
            if attempts <= RETRIES:
                self._retry[rig] = (time.monotonic() + RETRY_S, attempts)
            else:
                self._retry.pop(rig, None)
            log.info("rig %s: configuration unknown (%s)", rig, exc)
            return Snapshot(gen=gen, error=str(exc))
        finally:
            client.close()
        self._retry.pop(rig, None)
        return Snapshot(gen=gen, hash=content_hash(doc), contents=canonical_json(doc))
