"""``vcmrig router``: a Zenoh router (zenoh-python in router mode) for multi-host set-ups.

Services started with ``--mode client --connect tcp/<router-host>:<port>`` (or ``[zenoh] mode =
"client"``) talk through it exactly as they do peer-to-peer. docker-compose.yml uses the official
``eclipse/zenoh`` image instead, with the same client-mode service commands.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Sequence

from vcmrig.runtime.node import ready_line, setup_logging
from vcmrig.runtime.session import open_session, router_plan
from vcmrig.settings import Settings

log = logging.getLogger("vcmrig.runtime.router")


def main(settings: Settings, *, listen: Sequence[str] = ()) -> int:
    """Run the router until SIGINT/SIGTERM."""
    setup_logging("router")
    from vcmrig.runtime.timing import setup_process

    # aux CPUs (never the loop CPU), nice -20 where permitted: in client mode every sample and
    # command of the loop passes through here
    report = setup_process("router", settings.runtime, realtime=False)
    log.info("timing: %s", report.describe())
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    plan = router_plan(settings, listen)
    with open_session(settings, plan) as session:
        report.repin()  # Zenoh's runtime threads, started with the session
        log.info("router %s: %s", session.zid(), plan.describe())
        ready_line("router", listen=",".join(plan.listen), pid=os.getpid())
        while not stop.wait(0.5):
            pass
    log.info("router stopped")
    return 0
