"""Shared helpers of the browser tests (imported by conftest.py and the tests)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOTS = REPO / "artifacts" / "screenshots"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 800}
#: Processes the page must show alive (the ones the stack fixture starts).
PROCESSES = ("rig", "controller", "estimator", "recorder", "api")


def stack_mode() -> str:
    """Rig mode of the browser-test stack: ``lockstep`` held to 1 kHz (default, see
    tests/api/apistack.py) or ``realtime`` (what ``make run`` gives)."""
    mode = os.environ.get("VCMRIG_BROWSER_MODE", "lockstep")
    if mode not in ("lockstep", "realtime"):
        raise ValueError(f"VCMRIG_BROWSER_MODE must be lockstep or realtime, got {mode!r}")
    return mode


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


def screenshot(page: Any, name: str, *, full_page: bool = False) -> Path:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=full_page)
    return path
