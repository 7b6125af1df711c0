"""The Cycle tests page in Debian's chromium against the real stack: a move sequence run N times
with pass/fail limits, its statistics, histogram and per-step table, the worst move opened in
History, two cycle tests compared, and a bad step list refused with nothing sent."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.api.apistack import TOKEN, Stack
from tests.browser.browserkit import screenshot

pytestmark = pytest.mark.browser

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _open_cycles(page: Any, url: str) -> None:
    page.goto(url, wait_until="domcontentloaded")
    expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=15_000)
    page.get_by_role("tab", name="Cycle tests").click()
    expect(page.locator("#cycle-form")).to_be_visible()


def _sequences(stack: Stack) -> list[dict[str, Any]]:
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        return list(c.get("/api/sequences", params={"moves": "false"}).json()["items"])


def _run(page: Any, steps: str, repeats: int, max_error_um: str) -> str:
    """Fill the form, run, wait for the verdict; the sequence id."""
    page.get_by_label("steps: target [mm], duration [ms], dwell [ms] — one per line").fill(steps)
    page.get_by_label("cycle repeats", exact=True).fill(str(repeats))
    page.get_by_label("limit max |e| [µm]", exact=True).fill(max_error_um)
    page.get_by_label("limit settling [ms]", exact=True).fill("")
    page.get_by_role("button", name="Run cycle test").click()
    job = page.locator("#cycle-job .job")
    expect(job).to_have_attribute("data-state", "done", timeout=90_000)
    expect(page.locator("#cycle-verdict")).to_be_visible()
    return str(job.get_attribute("data-job-id"))


def test_cycle_test_statistics_histogram_worst_move_and_comparison(
    page: Any, operator_url: str, stack: Stack
) -> None:
    stack.wait_operational()
    before = len(_sequences(stack))
    _open_cycles(page, operator_url)
    # a generous limit: every move passes
    sid_a = _run(page, "2, 40, 20\n0, 40, 20", 3, "500")
    expect(page.locator("#cycle-verdict")).to_have_attribute("data-verdict", "true")
    expect(page.locator("#cycle-verdict")).to_have_text("PASS")
    table = page.get_by_role("table", name="Cycle statistics", exact=True)
    row = table.locator('tr[data-metric="max_error"]')
    expect(row.locator('td[data-stat="n"]')).to_have_text("6")
    expect(row.locator("td").last).to_have_text("PASS")
    expect(table.locator("tbody tr")).to_have_count(5)
    # the API agrees with the page: same statistics, 6 moves, each recorded under its id
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        job = c.get(f"/api/sequences/{sid_a}").json()
    res = job["result"]
    assert job["state"] == "done" and res["passed"] is True and len(res["moves"]) == 6
    worst_um = res["statistics"]["overall"]["max_error"]["worst"] * 1e6
    shown = row.locator('td[data-stat="worst"]').inner_text()
    assert float(shown) == pytest.approx(worst_um, abs=0.01), (shown, worst_um)
    # histogram with the limit line (500 µm), per-step table over the 3 repeats
    hist = page.get_by_role("img", name="Histogram of max |e|")
    expect(hist.locator("rect.bar")).to_have_count(10)
    expect(hist.locator("line.limit")).to_have_count(1)
    page.get_by_label("Histogram metric").select_option("settling_time")
    expect(page.get_by_role("img", name="Histogram of settling")).to_be_visible()
    steps = page.get_by_role("table", name="Cycle statistics per step")
    expect(steps.locator("tbody tr")).to_have_count(2)
    expect(steps.locator('tr[data-step="0"] td').nth(1)).to_have_text("2.000")
    screenshot(page, "30-cycle-test")

    # a limit no move can meet: FAIL, with the count of passing moves
    sid_b = _run(page, "2, 40, 20\n0, 40, 20", 2, "0.001")
    expect(page.locator("#cycle-verdict")).to_have_attribute("data-verdict", "false")
    expect(
        page.get_by_role("table", name="Cycle statistics", exact=True)
        .locator('tr[data-metric="max_error"] td')
        .last
    ).to_have_text("FAIL")
    assert len(_sequences(stack)) == before + 2

    # compare the two in History (the list includes both)
    page.get_by_role("tab", name="History").click()
    page.get_by_label("cycle test A", exact=True).select_option(sid_a)
    page.get_by_label("cycle test B", exact=True).select_option(sid_b)
    cmp = page.get_by_role("table", name="Cycle test comparison")
    expect(cmp.locator("tbody tr")).to_have_count(5)
    expect(page.locator("#cycle-compare")).to_contain_text(f"A = {sid_a} (PASS)")
    expect(page.locator("#cycle-compare")).to_contain_text(f"B = {sid_b} (FAIL)")
    expect(cmp.locator('tr[data-metric="max_error"] td').nth(8)).to_have_text("6/6")
    expect(cmp.locator('tr[data-metric="max_error"] td').nth(9)).to_have_text("0/4")
    screenshot(page, "31-cycle-compare")

    # the worst move of the FAIL run opens in History
    page.get_by_role("tab", name="Cycle tests").click()
    btn = page.locator('#cycle-job .cycle-worst button[data-metric="max_error"]')
    mid = btn.inner_text().split(": ")[1]
    btn.click()
    expect(page.get_by_role("tab", name="History")).to_have_attribute("aria-selected", "true")
    expect(page.locator("#hist-detail")).to_contain_text(mid, timeout=20_000)
    assert not page.errors, page.errors  # type: ignore[attr-defined]


def test_bad_steps_are_refused_in_the_page_and_nothing_runs(
    page: Any, operator_url: str, stack: Stack
) -> None:
    stack.wait_operational()
    before = len(_sequences(stack))
    _open_cycles(page, operator_url)
    page.get_by_label("steps: target [mm], duration [ms], dwell [ms] — one per line").fill(
        "2, 40\nfive, 40"
    )
    page.get_by_role("button", name="Run cycle test").click()
    expect(page.locator(".toast.error").last).to_contain_text("line 2")
    page.get_by_label("steps: target [mm], duration [ms], dwell [ms] — one per line").fill("2, 0")
    page.get_by_role("button", name="Run cycle test").click()
    expect(page.locator(".toast.error").last).to_contain_text("duration must be > 0")
    # outside the soft limits: the API's 422 reaches the operator, nothing runs
    page.get_by_label("steps: target [mm], duration [ms], dwell [ms] — one per line").fill(
        "200, 40"
    )
    page.get_by_role("button", name="Run cycle test").click()
    expect(page.locator(".toast.error").last).to_contain_text("422")
    assert len(_sequences(stack)) == before
