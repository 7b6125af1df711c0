"""A slow request handler does not hold the process's samples back (README, "Real time"):
zenoh-python runs each callback on a thread of its own, also with the loop processes' one Zenoh
rx worker. The probe runs in its own process because ZENOH_RUNTIME is read once per process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from vcmrig.settings import load_settings

from tests.support.procs import free_port_block

pytestmark = pytest.mark.integration


def test_samples_arrive_while_a_request_handler_is_busy() -> None:
    env = {**os.environ, "ZENOH_RUNTIME": load_settings().runtime.zenoh_runtime}
    probe = Path(__file__).with_name("node_probe.py")
    out = subprocess.run(
        [sys.executable, str(probe), str(free_port_block(1))],
        env=env, capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["reply_ok"] and res["replies"] == 1, res  # answered, not timed out
    assert res["sent"] >= 20, res  # ~0.6 s of puts every 5 ms
    # while the handler slept, the subscriber kept receiving (all but a few in flight)
    assert res["during"] >= 0.8 * res["sent"] - 5, res
