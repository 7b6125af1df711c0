"""``vcmrig conformance`` against real rig processes: the emulator and the template backend pass,
a rig that breaks a promise (its watchdog is slower than the one checked) fails, and the tool
refuses to run beside a controller. (Issue 11: rig-adapter kit.)"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from tests.runtime.rtstack import Stack

pytestmark = pytest.mark.integration

CHECKS = ["alive", "stream", "commands", "watchdog", "reset", "estop", "liveliness"]


def _conformance(stack: Stack, env: dict[str, str] | None = None) -> tuple[int, list[Any]]:
    out = subprocess.run(
        [sys.executable, "-m", "vcmrig", "conformance", *stack.args(), "--json"],
        env={**stack.env, **(env or {})}, capture_output=True, text=True, timeout=180,
        check=False,
    )  # fmt: skip
    lines = out.stdout.strip().splitlines()
    assert lines, out.stderr
    return out.returncode, json.loads(lines[-1])


@pytest.mark.parametrize("backend", ["emulator", "vcmrig.runtime.backends.template:IdealAxis"])
def test_the_shipped_backends_are_conformant(stack: Stack, backend: str) -> None:
    stack.start("rig", env={"VCMRIG_RIG__BACKEND": backend})
    rc, checks = _conformance(stack)
    assert [c["check"] for c in checks] == CHECKS, checks
    assert rc == 0 and all(c["ok"] for c in checks), checks


def test_a_broken_promise_fails_and_a_running_controller_is_refused(stack: Stack) -> None:
    stack.start("rig")  # its watchdog: the stack's 250 ms
    rc, checks = _conformance(stack, {"VCMRIG_RUNTIME__WATCHDOG_MS": "20"})  # 20 ms checked
    by = {c["check"]: c for c in checks}
    assert rc == 1 and "watchdog" in by and not by["watchdog"]["ok"], checks
    assert "watchdog 20 samples" in by["watchdog"]["detail"], by["watchdog"]
    assert "reset" not in by  # later checks are skipped after a failure
    stack.start("controller")
    rc, checks = _conformance(stack)
    assert rc == 1 and [c["check"] for c in checks] == ["alive"], checks
    assert "a controller is running" in checks[0]["detail"], checks
