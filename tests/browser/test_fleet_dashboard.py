"""The dashboard's fleet overview in chromium against ``vcmrig up --rigs 2 --api`` (a router, two
rigs in client mode, one recorder and API): a card per rig, e-stop of one rig from its card
leaves the other untouched, "Show" puts the rig in the URL and the pages follow it, e-stop all.

Every wait is an explicit condition (Playwright ``expect`` / :func:`wait_until`)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.api.apistack import TOKEN, Stack
from tests.browser.browserkit import CHROMIUM, in_ci, screenshot
from tests.support.procs import wait_until

pytestmark = pytest.mark.browser

AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, dashboard_dir: Path) -> Iterator[Stack]:
    """Overrides the conftest's single-rig stack for this module: a fleet of two."""
    if not CHROMIUM.exists():
        reason = f"{CHROMIUM} is missing: `make browser` (apt-get install -y chromium) installs it"
        if in_ci():
            pytest.fail(reason, pytrace=False)
        pytest.skip(reason)
    s = Stack(
        tmp_path_factory.mktemp("fleet-browser"),
        mode="lockstep",
        extra_env={"VCMRIG_API__STATIC_DIR": str(dashboard_dir)},
    )
    try:
        s.start_fleet(2)
        yield s
    finally:
        s.stop()


def _rigs(stack: Stack) -> dict[str, dict[str, Any]]:
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        return {r["rig_id"]: r for r in c.get("/api/rigs").json()["rigs"]}


def _reset_all(stack: Stack) -> None:
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        for rid in ("rig1", "rig2"):
            c.post(f"/api/rigs/{rid}/reset", headers=AUTH)
    wait_until(lambda: stack.fleet_operational(["rig1", "rig2"]), 60.0, "both rigs idle", 0.2)


def test_fleet_cards_estop_one_and_show_a_rig(page: Any, stack: Stack, operator_url: str) -> None:
    page.goto(f"{operator_url}#fleet", wait_until="domcontentloaded")
    card1 = page.locator('.rig-card[data-rig="rig1"]')
    card2 = page.locator('.rig-card[data-rig="rig2"]')
    expect(card1).to_be_visible()
    expect(card2).to_be_visible()
    expect(card1.locator(".rc-servo")).to_have_text("idle")
    expect(card2.locator('.proc[data-role="controller"]')).to_have_attribute("data-alive", "true")
    expect(card1.locator("h3")).to_contain_text("default")
    expect(card1.locator(".rc-m")).to_have_text("– kg (true 0.500)")  # emulator truth, no estimator
    try:
        card2.get_by_role("button", name="E-stop rig2").click()
        expect(card2).to_have_attribute("data-estop", "true")
        expect(card2.locator(".rc-faults")).to_contain_text("e-stop")
        expect(card1).to_have_attribute("data-estop", "false")
        rigs = _rigs(stack)
        assert rigs["rig2"]["estop"] and not rigs["rig1"]["estop"]
        assert rigs["rig1"]["controller_state"] == "idle"
        screenshot(page, "fleet-estop-one")
        # the pages of rig2: the rig is in the URL, the status bar and telemetry follow it
        card2.get_by_role("link", name="Show").click()
        page.wait_for_url("**/?rig=rig2*")
        expect(page.locator("#rig-id")).to_contain_text("rig2")
        expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=20_000)
        expect(page.locator("#btn-estop")).to_have_attribute("data-latched", "true")
        page.get_by_role("tab", name="Fleet").click()
        expect(page.locator('.rig-card[data-rig="rig2"]')).to_have_class("rig-card shown")
    finally:
        _reset_all(stack)
    assert not page.errors, page.errors  # type: ignore[attr-defined]


def test_fleet_estop_all(page: Any, stack: Stack, operator_url: str) -> None:
    page.goto(f"{operator_url}#fleet", wait_until="domcontentloaded")
    expect(page.locator(".rig-card")).to_have_count(2)
    try:
        page.get_by_role("button", name="E-stop every rig").click()
        for rid in ("rig1", "rig2"):
            expect(page.locator(f'.rig-card[data-rig="{rid}"]')).to_have_attribute(
                "data-estop", "true"
            )
        assert all(r["estop"] for r in _rigs(stack).values())
    finally:
        _reset_all(stack)
    assert not page.errors, page.errors  # type: ignore[attr-defined]
