"""Fixtures for the browser tests: the real stack (rig, controller, estimator, recorder, API as
separate processes on 127.0.0.1, see ``tests/api/apistack.py``) and Debian's chromium driven by
Playwright (sync API) with a fresh profile.

Chromium missing: the tests skip with the reason on a developer machine, but fail in CI
(``CI=true``), where ``make browser`` must have installed it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.api.apistack import TOKEN, Stack
from tests.browser.browserkit import CHROMIUM, CHROMIUM_ARGS, REPO, VIEWPORT, in_ci, stack_mode


def pytest_configure(config: pytest.Config) -> None:
    from playwright.sync_api import expect

    # generous: on a loaded 2-core VM the API can take seconds to answer
    expect.set_options(timeout=15_000)


def _require_chromium() -> None:
    if CHROMIUM.exists():
        return
    reason = f"{CHROMIUM} is missing: `make browser` (apt-get install -y chromium) installs it"
    if in_ci():
        pytest.fail(reason, pytrace=False)
    pytest.skip(reason)


def _require_dashboard() -> Path:
    """web/dist must be built (``make web``); build it here if npm already installed uPlot."""
    dist = REPO / "web" / "dist"
    if not (dist / "index.html").is_file() or not (dist / "vendor" / "uPlot.iife.min.js").is_file():
        if (REPO / "web" / "node_modules" / "uplot").is_dir() and shutil.which("node"):
            subprocess.run(["node", "build.mjs"], cwd=REPO / "web", check=True)
        else:
            pytest.fail("web/dist is not built: run `make web` (npm ci + npm run build in web/)")
    return dist


@pytest.fixture(scope="session")
def dashboard_dir() -> Path:
    return _require_dashboard()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, dashboard_dir: Path) -> Iterator[Stack]:
    _require_chromium()
    # adaptive compensation on, as `make run` gives; the rig in lock-step held to 1 kHz (moves
    # take their real time, a stalled host delays samples instead of holding commands; see
    # tests/api/apistack.py); VCMRIG_BROWSER_MODE=realtime runs the real-time rig of `make run`.
    # Module scope: the stack is gone before later test directories (runtime timing) run.
    s = Stack(
        tmp_path_factory.mktemp("browser-stack"),
        mode=stack_mode(),
        extra_env={
            "VCMRIG_API__STATIC_DIR": str(dashboard_dir),
            "VCMRIG_COMPENSATION__ADAPTIVE": "true",
        },
    )
    try:
        s.start()
        yield s
    finally:
        s.stop()


BROWSER_NICE = 10


@contextlib.contextmanager
def _niced(increment: int) -> Iterator[None]:
    """Start children (the Playwright driver and chromium inherit it) with a lower priority.

    The rig and the controller keep the CPU when they wake for a sample; chromium still gets
    every idle cycle of both cores. Root (CI) can restore the test process's priority after.
    """
    before = os.getpriority(os.PRIO_PROCESS, 0)
    os.setpriority(os.PRIO_PROCESS, 0, min(19, before + increment))
    try:
        yield
    finally:
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, before)


@pytest.fixture(scope="module")
def browser_context(tmp_path_factory: pytest.TempPathFactory, stack: Stack) -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with _niced(BROWSER_NICE):  # the driver starts now; chromium is its child
        pw = sync_playwright().start()
    try:
        ctx = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport=VIEWPORT,
        )
        ctx.set_default_timeout(15_000)
        ctx.set_default_navigation_timeout(45_000)
        try:
            yield ctx
        finally:
            ctx.close()
    finally:
        pw.stop()


class PageErrors(list[str]):
    """Uncaught page errors and console errors collected during a test."""


@pytest.fixture
def page(browser_context: Any, stack: Stack) -> Iterator[Any]:
    pg = browser_context.new_page()
    errors = PageErrors()
    pg.on("pageerror", lambda exc: errors.append(f"pageerror: {exc}"))
    pg.on(
        "console",
        lambda msg: (
            errors.append(f"console.{msg.type}: {msg.text}") if msg.type == "error" else None
        ),
    )
    pg.errors = errors  # type: ignore[attr-defined]
    try:
        yield pg
    finally:
        pg.close()


@pytest.fixture
def operator_url(stack: Stack) -> str:
    """The URL printed at start-up (with the token)."""
    return f"{stack.url}/?token={TOKEN}"
