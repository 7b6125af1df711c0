"""The recorder's history requests: a hole's samples asked from the publisher's cache on worker
threads (never on a Zenoh callback, never on the recorder thread), with bounded retries and a
deadline. The result goes back to the recorder thread through its inbox."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from vcmrig.recorder.recovery import FetchJob, FetchResult
from vcmrig.runtime.messages import (
    CODEC,
    HISTORY_MAX_SPAN,
    HistoryReply,
    HistoryRequest,
    MalformedPayloadError,
)
from vcmrig.runtime.node import encoding_of

log = logging.getLogger("vcmrig.recorder.fetch")
BACKOFF_S = 0.05  # first pause between two attempts (doubles)


class HistoryFetcher:
    """Runs :class:`FetchJob` s on a small pool; ``done`` gets every result exactly once."""

    def __init__(
        self,
        session: zenoh.Session,
        done: Callable[[FetchResult], None],
        *,
        attempts: int,
        deadline_s: float,
        timeout_s: float,
        workers: int = 4,
    ) -> None:
        self.session = session
        self.done = done
        self.attempts = attempts
        self.deadline_s = deadline_s
        self.timeout_s = timeout_s
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="history")
        self._enc = encoding_of(HistoryRequest)

    def submit(self, job: FetchJob) -> None:
        self._pool.submit(self._run, job)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _run(self, job: FetchJob) -> None:
        result = FetchResult(job)
        try:
            self._fetch(job, result)
        except zenoh.ZError as exc:  # the session is closing
            result.note = f"history request failed: {exc}"
        self.done(result)

    def _fetch(self, job: FetchJob, result: FetchResult) -> None:
        """Newest chunk first: its answer says which samples the cache holds for the run, so
        only those are asked for (a hole far older than the cache costs one request)."""
        deadline = time.monotonic() + self.deadline_s
        notes: list[str] = []
        top, bottom = job.k_to, job.k_from
        first = True
        while top >= bottom:
            lo = max(bottom, top - HISTORY_MAX_SPAN + 1)
            reply, tries = self._ask(
                job.key, HistoryRequest(epoch=job.epoch, k_from=lo, k_to=top), deadline
            )
            result.attempts += tries
            if reply is None:
                notes.append(f"no answer for k {lo}..{top} in {tries} attempt(s)")
                break  # the deadline is gone: what is left stays a gap
            if reply.reason:
                notes.append(reply.reason)
            if not reply.ok:
                break
            result.items.extend(reply.items)
            if first:
                first = False
                if reply.oldest_k < 0:  # nothing held for this run
                    break
                bottom = max(bottom, reply.oldest_k)
                lo = min(lo, reply.newest_k + 1)
            top = lo - 1
        result.note = "; ".join(dict.fromkeys(notes))

    def _ask(
        self, key: str, req: HistoryRequest, deadline: float
    ) -> tuple[HistoryReply | None, int]:
        """One chunk: retried (with back-off) until an answer, ``attempts`` or the deadline."""
        payload = CODEC.encode(req)
        pause = BACKOFF_S
        for attempt in range(1, self.attempts + 1):
            left = deadline - time.monotonic()
            if left <= 0:
                return None, attempt - 1
            replies: list[Any] = list(
                self.session.get(
                    key, payload=payload, encoding=self._enc, timeout=min(left, self.timeout_s)
                )
            )
            for r in replies:
                if r.ok is None:
                    continue
                try:
                    reply = CODEC.decode(r.ok.payload.to_bytes(), HistoryReply)
                except MalformedPayloadError as exc:
                    log.warning("malformed history reply on %s: %s", key, exc)
                    continue
                if not reply.ok:  # refused: asking again would be refused again
                    log.warning("history request refused on %s: %s", key, reply.reason)
                return reply, attempt
            time.sleep(min(pause, max(0.0, deadline - time.monotonic())))
            pause *= 2
        return None, self.attempts
