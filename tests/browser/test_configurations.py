"""The Configurations page and the History's configuration column, filter and comparison, in
Debian's chromium against the real stack. Waits are explicit conditions with timeouts."""

from __future__ import annotations

import json
import re
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.api.apistack import TOKEN, Stack
from tests.browser.browserkit import screenshot
from tests.support.procs import wait_until

pytestmark = pytest.mark.browser

AUTH = {"Authorization": f"Bearer {TOKEN}"}
HASH = re.compile(r"^[0-9a-f]{64}$")


def _open_configs(page: Any, url: str) -> None:
    page.goto(url, wait_until="domcontentloaded")
    expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=15_000)
    page.get_by_role("tab", name="Configurations").click()
    expect(page.locator("#cfg-current")).to_have_attribute("data-hash", HASH, timeout=15_000)


def _kp(c: httpx.Client) -> float:
    """The controller's kp (a loaded host can make one status query answer 503: asked again)."""

    def read() -> float | None:
        r = c.get("/api/controller")
        return r.json()["gains"]["kp"] if r.status_code == 200 and r.json()["gains"] else None

    return float(wait_until(read, 30, "the controller's gains", interval=0.2))


def _recorded_move(stack: Stack, c: httpx.Client, target: float) -> dict[str, Any]:
    mid = stack.move(c, target=target, duration=0.05)["id"]
    stack.wait_move(c, mid)
    return dict(
        wait_until(
            lambda: (m := c.get(f"/api/moves/{mid}").json())["config_hash"] and m,
            20,
            f"move {mid} to carry its configuration",
            interval=0.05,
        )
    )


def test_save_compare_and_load_from_the_configurations_page(
    page: Any, operator_url: str, stack: Stack
) -> None:
    stack.wait_operational()
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        kp0 = _kp(c)
    _open_configs(page, operator_url)
    # save the live configuration
    page.locator("#cfg-name").fill("bench-a")
    page.locator("#cfg-note").fill("as started")
    page.get_by_role("button", name="Save current").click()
    expect(page.locator(".toast.ok", has_text="Saved bench-a@1")).to_be_visible()
    expect(page.locator('#cfg-table tr[data-name="bench-a"]')).to_contain_text("as started")
    expect(page.locator("#cfg-current")).to_contain_text("saved as bench-a@1")
    # change a gain elsewhere (the Settings route), save that as bench-b
    kp1 = round(kp0 * 1.05, 3)
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        assert c.put("/api/controller/gains", json={"kp": kp1}, headers=AUTH).status_code == 200
    page.locator("#btn-cfg-refresh").click()
    expect(page.locator("#cfg-current")).to_contain_text("not saved")
    page.locator("#cfg-name").fill("bench-b")
    page.locator("#cfg-note").fill("")
    page.get_by_role("button", name="Save current").click()
    expect(page.locator(".toast.ok", has_text="Saved bench-b@1")).to_be_visible()
    # side by side, the changed field highlighted
    page.locator("#cfg-a").select_option("bench-a@1")
    page.locator("#cfg-b").select_option("bench-b@1")
    page.locator("#btn-cfg-compare").click()
    table = page.get_by_role("table", name="Configuration comparison")
    kp_row = table.locator('tr[data-path="gains.kp"]')
    expect(kp_row).to_have_class("changed")
    expect(kp_row).to_contain_text(str(kp0))
    expect(kp_row).to_contain_text(str(kp1))
    expect(table.locator('tr[data-path="gains.ki"]')).not_to_have_class("changed")
    expect(page.locator('#cfg-diff [data-summary="differ"]')).to_contain_text("1 field(s) differ")
    assert table.locator("tbody tr").count() > 20  # every field, side by side
    page.locator("#cfg-changed-only").check()
    expect(table.locator("tbody tr")).to_have_count(1)
    screenshot(page, "20-configurations-compare")
    # load bench-a back onto the controller: read back through the API
    page.get_by_label("Version of bench-a").select_option("1")
    page.get_by_role("button", name="Load bench-a").click()
    loaded = page.locator(".toast.ok", has_text="Loaded bench-a@1")
    expect(loaded).to_contain_text("read back matches")
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        assert _kp(c) == kp0
    expect(page.locator("#cfg-current")).to_contain_text("bench-a@1")
    # a configuration the stack cannot take: refused with the reason, nothing changed
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        doc = c.get("/api/configurations/bench-a/1").json()["contents"]
        ghost = json.loads(json.dumps(doc))
        ghost["estimators"]["ghost"] = ghost["estimators"]["rls"]
        ghost["gains"]["kp"] = kp1
        r = c.post("/api/configurations", json={"name": "ghost", "contents": ghost}, headers=AUTH)
        assert r.status_code == 201, r.text
    page.locator("#btn-cfg-refresh").click()
    page.get_by_role("button", name="Load ghost").click()
    expect(page.locator(".toast.error", has_text="Load refused (409)")).to_contain_text("ghost")
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        assert _kp(c) == kp0
    # the browser logs the refused request itself; anything else is a page error
    unexpected = [e for e in page.errors if "status of 409 (Conflict)" not in e]
    assert not unexpected, page.errors


def test_history_shows_filters_and_compares_by_configuration(
    page: Any, operator_url: str, stack: Stack
) -> None:
    stack.wait_operational()
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        kp = _kp(c)
        # both unlike any configuration saved before (a duration), and unlike each other (kp)
        a = {"profile.duration": 0.055}
        for name, changes in (("hist-a", a), ("hist-b", {**a, "gains.kp": round(kp * 1.04, 3)})):
            body = {"name": name, "changes": changes}
            assert c.post("/api/configurations", json=body, headers=AUTH).status_code == 201
        for name in ("hist-a", "hist-b"):
            r = c.post(f"/api/configurations/{name}/load", headers=AUTH)
            assert r.status_code == 200 and r.json()["matches"], r.text
        m_b = _recorded_move(stack, c, 0.002)
        assert c.post("/api/configurations/hist-a/load", headers=AUTH).status_code == 200
        m_a = _recorded_move(stack, c, 0.0)
    assert m_a["config_labels"] == ["hist-a@1"] and m_b["config_labels"] == ["hist-b@1"]
    page.goto(operator_url, wait_until="domcontentloaded")
    page.get_by_role("tab", name="History").click()
    cell = page.locator(f'#hist-table tr[data-move-id="{m_b["id"]}"] td[data-col="config"]')
    expect(cell).to_have_text("hist-b@1")
    expect(cell).to_have_attribute("title", m_b["config_hash"])
    cell_a = page.locator(f'#hist-table tr[data-move-id="{m_a["id"]}"] td[data-col="config"]')
    expect(cell_a).to_have_text("hist-a@1")
    # filter: only the moves that ran with hist-b
    flt = page.get_by_label("Filter by configuration")
    expect(flt.locator(f'option[value="{m_b["config_hash"]}"]')).to_have_count(1)
    flt.select_option(m_b["config_hash"])
    rows = page.locator("#hist-table tbody tr[data-move-id]")
    expect(rows).to_have_count(1)
    expect(rows.first).to_have_attribute("data-move-id", m_b["id"])
    flt.select_option("")
    expect(page.locator(f'#hist-table tr[data-move-id="{m_a["id"]}"]')).to_be_visible()
    # compare across configurations: what differs is shown under the metrics
    for mid in (m_a["id"], m_b["id"]):
        page.get_by_label(f"Select {mid} for comparison", exact=True).check()
    page.get_by_role("button", name="Compare selected").click()
    box = page.locator("#hist-config")
    expect(box).to_have_attribute("data-state", "differ")
    diff = page.get_by_role("table", name="Configuration of A vs B")
    expect(diff.locator("tbody tr")).to_have_count(1)
    expect(diff.locator('tr[data-path="gains.kp"]')).to_have_class("changed")
    screenshot(page, "21-history-by-configuration")
    # one move: its configuration is named in the detail
    page.get_by_role("button", name=f"Open move {m_a['id']}").click()
    expect(box).to_contain_text(f"hist-a@1 ({m_a['config_hash']})")
    assert not page.errors, page.errors


def test_read_only_page_cannot_save_or_load(page: Any, stack: Stack) -> None:
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        if c.get("/api/configurations/ro-check/latest").status_code != 200:
            body = {"name": "ro-check"}
            assert c.post("/api/configurations", json=body, headers=AUTH).status_code == 201
    _open_configs(page, stack.url + "/")
    expect(page.get_by_role("button", name="Save current")).to_be_disabled()
    expect(page.get_by_role("button", name="Load ro-check")).to_be_disabled()
    assert not page.errors, page.errors
