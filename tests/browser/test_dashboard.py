"""The dashboard in a real browser (Debian chromium, headless) against the real stack.

Every wait is an explicit condition with a timeout (Playwright ``expect`` / ``wait_for_function``);
no fixed sleeps. Screenshots go to ``artifacts/screenshots/`` (git-ignored).
"""

from __future__ import annotations

import json
import re
import time
from typing import Any

import httpx
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError
from playwright.sync_api import expect

from tests.api.apistack import TOKEN, Stack
from tests.browser.browserkit import PROCESSES, REPO, screenshot, stack_mode
from tests.support.procs import wait_until

pytestmark = pytest.mark.browser

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _open(page: Any, url: str) -> None:
    page.goto(url, wait_until="domcontentloaded")
    expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=15_000)


def _wait_idle(stack: Stack, timeout: float = 30.0) -> None:
    """Every process alive, no fault (a fault left by an earlier test is reset), servo idle."""
    last: dict[str, Any] = {}
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:

        def idle() -> bool:
            last.update(c.get("/api/rig").json())
            if last["faults"] or last["estop"]:
                c.post("/api/rig/reset", headers=AUTH)
                return False
            alive = all(last["processes"].get(p, {}).get("alive") for p in PROCESSES)
            return alive and last["controller_state"] == "idle"

        try:
            wait_until(idle, timeout, "an idle stack", interval=0.1)
        except AssertionError as exc:
            raise AssertionError(f"{exc}: {json.dumps(last)[:1500]}") from None


def _excite(stack: Stack, targets: tuple[float, ...], duration: float) -> list[str]:
    """Queue moves through the API (they feed the estimators)."""
    ids = []
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        for target in targets:
            r = c.post("/api/moves", json={"target": target, "duration": duration}, headers=AUTH)
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
    return ids


def _move_id_from_toast(page: Any) -> str:
    toast = page.locator(".toast.ok", has_text="accepted").last
    expect(toast).to_be_visible()
    m = re.search(r"Move (\S+) accepted", toast.inner_text())
    assert m, toast.inner_text()
    return m.group(1)


def test_page_loads_with_every_process_alive(page: Any, operator_url: str, stack: Stack) -> None:
    _open(page, operator_url)
    for role in PROCESSES:
        expect(page.locator(f'#procs li[data-role="{role}"]')).to_have_attribute(
            "data-alive", "true", timeout=15_000
        )
    shown = {"realtime": "real-time", "lockstep": "lock-step"}[stack_mode()]
    expect(page.locator("#st-mode")).to_have_text(shown)
    expect(page.locator("#st-rate")).to_have_text("1 kHz")
    # late commands over the last 10 s and since start
    expect(page.locator("#st-late")).to_have_text(re.compile(r"^\S+ % 10 s · \S+ % all$"))
    # the token is kept for the session and taken out of the address bar
    assert "token=" not in page.url
    expect(page.locator("#auth-badge")).to_have_text("operator (token)")
    expect(page.locator("#readonly-banner")).to_be_hidden()
    # the parameter charts name every estimator that publishes (legend)
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        names = sorted(c.get("/api/params").json()["estimators"])
    assert names, "no estimator publishes parameters"
    for name in names:
        expect(page.locator("#ch-m .u-legend")).to_contain_text(name)
    # accessible names on the main controls
    for label in ("Emergency stop", "Reset fault", "Time window"):
        expect(page.get_by_label(label, exact=True)).to_be_visible()
    expect(page.get_by_label("Target [m]", exact=True)).to_be_visible()
    screenshot(page, "01-live-idle")
    assert not page.errors, page.errors


def test_without_token_the_page_is_read_only(page: Any, stack: Stack) -> None:
    page.goto(stack.url + "/", wait_until="domcontentloaded")
    page.evaluate("() => sessionStorage.clear()")
    page.reload(wait_until="domcontentloaded")
    expect(page.locator("#readonly-banner")).to_be_visible()
    expect(page.locator("#readonly-banner")).to_contain_text("Read-only")
    expect(page.locator("#auth-badge")).to_have_text("read-only")
    expect(page.get_by_role("button", name="Start move")).to_be_disabled()
    expect(page.get_by_label("Emergency stop", exact=True)).to_be_disabled()
    # reads still work: the status bar fills in
    expect(page.locator('#procs li[data-role="rig"]')).to_have_attribute("data-alive", "true")
    screenshot(page, "02-read-only")


def test_move_from_the_form_runs_updates_the_chart_and_lands_in_history(
    page: Any, operator_url: str, stack: Stack
) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    # SI by default ([display] units; test_plots.py covers the mm/ms toggle)
    page.get_by_label("Target [m]", exact=True).fill("0.004")
    page.get_by_label("Profile", exact=True).select_option("quintic")
    page.get_by_label("Duration [s]", exact=True).fill("1.2")
    # the preview comes from the API before anything moves
    expect(page.locator("#preview-info")).to_contain_text("quintic")
    expect(page.locator("#preview-info")).to_contain_text("0.004 m in 1.2 s")
    n_before = page.evaluate("() => vcmrig.charts.position.buf.len")
    page.get_by_role("button", name="Start move").click()
    move_id = _move_id_from_toast(page)
    # it appears in the queue list (the WebSocket's moves channel): running, or already as the
    # last finished move when the accepted toast came after its end (a loaded host, 1.2 s move)
    expect(page.locator(f'#queue-list li[data-move-id="{move_id}"]')).to_have_attribute(
        "data-state", re.compile(r"^(running|done)$"), timeout=10_000
    )
    # ... and the servo status line named it while it ran (checked from the page's record of the
    # telemetry: on a slow machine the 1.2 s move may be over before the next assertion runs)
    page.wait_for_function("(id) => vcmrig.seenRunning.has(id)", arg=move_id)
    # the position chart follows the move: new samples, measured y on its way to 4 mm
    page.wait_for_function(
        """([n0]) => {
            const b = vcmrig.charts.position.buf;
            return b.len > n0 + 200 && b.ys[1][b.len - 1] > 0.001;
        }""",
        arg=[n_before],
        timeout=15_000,
    )
    screenshot(page, "03-live-moving")
    # it finishes and lands in history with its metrics
    expect(page.locator(".toast", has_text=f"Move {move_id} done")).to_be_visible(timeout=20_000)
    expect(page.locator(f'#queue-list li.finished[data-move-id="{move_id}"]')).to_have_attribute(
        "data-state", "done"
    )
    page.get_by_role("tab", name="History").click()
    row = page.locator(f'#hist-table tr[data-move-id="{move_id}"]')
    expect(row).to_be_visible(timeout=10_000)
    expect(row.locator('td[data-col="state"]')).to_have_text("done")
    # the table refreshes itself until the recorder has closed the recording ("incomplete" names
    # the gaps, e.g. after a VM stall: the page shows it, the test accepts it)
    expect(row.locator('td[data-col="recording"]')).to_have_attribute(
        "data-value", re.compile(r"^(complete|incomplete)$"), timeout=20_000
    )
    rms = row.locator('td[data-col="rms_error"]')
    expect(rms).to_have_text(re.compile(r"^\d+(\.\d+)?(e-\d+)?$"))  # [m]: 1.234e-6
    assert float(rms.inner_text()) > 0
    # open it: full-rate traces from the CSV export, downloads offered
    row.get_by_role("button", name=f"Open move {move_id}").click()
    expect(page.locator(".toast", has_text=f"Move {move_id}:")).to_contain_text("samples loaded")
    expect(page.get_by_role("link", name=f"CSV {move_id}")).to_have_attribute(
        "href", f"/api/moves/{move_id}/data.csv"
    )
    expect(page.locator("#hch-position .u-legend")).to_contain_text("y")
    screenshot(page, "04-history-open")
    assert not page.errors, page.errors


def test_refused_move_shows_the_api_reason(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    page.get_by_label("Target [m]", exact=True).fill("0.03")  # soft limit is 24 mm
    page.get_by_role("button", name="Start move").click()
    toast = page.locator(".toast.error", has_text="Move refused")
    expect(toast).to_be_visible()
    expect(toast).to_contain_text("422")
    expect(toast).to_contain_text("outside the travel limits")
    expect(toast).to_have_attribute("role", "alert")
    # the preview says so too, before anything is sent
    expect(page.locator("#preview-info")).to_have_attribute("data-state", "ok")
    screenshot(page, "05-refused-move")


LAST_PARAMS = """() => {
    const ch = vcmrig.charts.paramCharts;
    const names = [...vcmrig.charts.estimators, "truth"];
    const out = {};
    for (const key of ["m", "b", "K", "Tm"]) {
        const b = ch[key].buf;
        out[key] = Object.fromEntries(names.map((n, s) => [n, b.ys[s][b.len - 1]]));
    }
    return out;
}"""
CONVERGED = """() => {
    const ch = vcmrig.charts.paramCharts;
    const names = vcmrig.charts.estimators;
    const i = names.indexOf("default");
    const j = names.indexOf("rls");
    if (i < 0 || j < 0) return false;
    const last = (key, s) => ch[key].buf.ys[s][ch[key].buf.len - 1];
    const truth = (key) => last(key, names.length);
    for (const [key, tol] of [["m", 0.15], ["K", 0.1], ["Tm", 0.15]]) {
        const est = last(key, i);
        if (!Number.isFinite(est) || !Number.isFinite(truth(key))) return false;
        if (Math.abs(est - truth(key)) > tol * Math.abs(truth(key))) return false;
    }
    if (!Number.isFinite(last("b", i))) return false;
    const err = (s) => Math.abs(last("m", s) - truth("m"));
    return !(err(i) >= err(j));
}"""


def test_parameter_charts_converge_to_the_truth(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    # excite the loop: moves back and forth (through the API, the form is tested above), fast
    # enough to be informative (peak acceleration 5-12 m/s², README "Identification"): with
    # 120 ms moves (1.3-2.9 m/s²) the default's m was > 15 % off in 7 of 36 in-process replays of
    # this sequence (seeds x start offsets; one clean-clone failure, m +26 %), with 60 ms in none
    # (worst 4.0 %)
    _excite(stack, (0.003, -0.003, 0.004, -0.002, 0.003, 0.0), duration=0.06)
    # the consistent estimator ("default") lands on the truth line for m, K and Tm (b is ~20x
    # more sensitive, NOTES §1, and only has to be shown), and is closer than the biased RLS
    try:
        page.wait_for_function(CONVERGED, timeout=30_000)
    except PlaywrightTimeoutError:
        screenshot(page, "06-parameters-NOT-converged")
        with httpx.Client(base_url=stack.url, timeout=15.0) as c:
            est = c.get("/api/estimators", headers=AUTH).json().get("status")
        raise AssertionError(
            f"estimates vs truth: {page.evaluate(LAST_PARAMS)}; estimator: {est}"
        ) from None
    legend = page.locator("#ch-m .u-legend")
    expect(legend).to_contain_text("truth")
    expect(legend).to_contain_text("0.5")
    screenshot(page, "06-parameters-converged")
    assert not page.errors, page.errors


BAND = """() => {
    const ch = vcmrig.charts.paramCharts.m;
    const n = vcmrig.charts.estimators.length;
    const i = vcmrig.charts.estimators.indexOf("default");
    const b = ch.buf;
    const at = (s) => b.ys[s][b.len - 1];
    return { est: at(i), hi: at(n + 1 + i), lo: at(2 * n + 1 + i), ymax: ch.plot.scales.y.max };
}"""


def test_estimates_show_a_sigma_band_and_an_at_rest_marker(
    page: Any, operator_url: str, stack: Stack
) -> None:
    """Issue 12: +-1 sigma band around each estimate; at rest the held estimate is marked."""
    _wait_idle(stack)
    _open(page, operator_url)
    _excite(stack, (0.003, -0.003, 0.0), duration=0.1)
    marker = page.locator("#params-rest")
    expect(marker).to_contain_text("at rest", timeout=20_000)
    expect(marker).to_contain_text("default")
    expect(page.locator("#ch-m .u-legend")).to_contain_text("default (at rest)")
    band = page.evaluate(BAND)
    assert band["lo"] < band["est"] < band["hi"], band
    assert band["hi"] - band["lo"] < band["est"], band  # a band, not the whole axis
    assert band["ymax"] < 2.0, band  # the axis stays on physical values (truth 0.5 kg)
    screenshot(page, "06b-parameters-at-rest-with-band")
    assert not page.errors, page.errors


def test_history_sorts_and_compares_two_moves(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        a = stack.move(c, target=0.003, duration=0.05)
        b = stack.move(c, target=0.0, profile="scurve", duration=0.08)
        stack.wait_move(c, b["id"])
    _open(page, operator_url)
    page.get_by_role("tab", name="History").click()
    rows = page.locator("#hist-table tbody tr[data-move-id]")
    expect(rows.first).to_be_visible()
    # sort by RMS error, ascending then descending
    header = page.locator('#hist-table th[data-key="rms_error"]')
    header.get_by_role("button").click()
    expect(header).to_have_attribute("aria-sort", "ascending")
    texts = page.locator('td[data-col="rms_error"]').all_inner_texts()
    values = [float(v) for v in texts if v != "–"]  # moves without metrics sort last
    assert values == sorted(values)
    assert texts[: len(values)] == [t for t in texts if t != "–"]
    header.get_by_role("button").click()
    expect(header).to_have_attribute("aria-sort", "descending")
    # compare the two moves
    for mid in (a["id"], b["id"]):
        page.get_by_label(f"Select {mid} for comparison", exact=True).check()
    page.get_by_role("button", name="Compare selected").click()
    title = f"Compare {a['id']} (A) vs {b['id']} (B)"
    expect(page.locator("#hist-detail-title")).to_have_text(title)
    table = page.get_by_role("table", name="Move metrics")
    expect(table).to_contain_text("Δ (B − A)")
    expect(page.locator(".toast.ok", has_text="Comparing")).to_be_visible()
    expect(page.locator("#hch-position .u-legend")).to_contain_text(f"{b['id']} y")
    screenshot(page, "07-history-compare")
    assert not page.errors, page.errors


def test_chart_pause_zoom_and_window(page: Any, operator_url: str, stack: Stack) -> None:
    _open(page, operator_url)
    page.get_by_label("Time window", exact=True).select_option("2")
    page.wait_for_function(
        """() => { const u = vcmrig.charts.position.plot;
                   return Math.abs(u.scales.x.max - u.scales.x.min - 2) < 1e-6; }"""
    )
    pause = page.get_by_role("button", name="Pause")
    pause.click()
    expect(page.get_by_role("button", name="Resume")).to_have_attribute("aria-pressed", "true")
    frozen = page.evaluate("() => vcmrig.charts.position.plot.scales.x.max")
    n = page.evaluate("() => vcmrig.charts.samples")
    page.wait_for_function(f"() => vcmrig.charts.samples > {n} + 100")  # data keeps coming
    assert page.evaluate("() => vcmrig.charts.position.plot.scales.x.max") == frozen
    # drag to zoom on the position chart: every live chart shows the selected interval
    box = page.locator("#ch-position .u-over").bounding_box()
    assert box is not None
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] * 0.4, y)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.6, y, steps=5)
    page.mouse.up()
    page.wait_for_function(
        """() => { const a = vcmrig.charts.position.plot.scales.x;
                   const b = vcmrig.charts.paramCharts.m.plot.scales.x;
                   const w = a.max - a.min;
                   return w > 0.2 && w < 0.6 && Math.abs(b.min - a.min) < 1e-9; }"""
    )
    page.get_by_role("button", name="Live").click()
    expect(page.get_by_role("button", name="Pause")).to_have_attribute("aria-pressed", "false")
    page.wait_for_function(
        f"() => vcmrig.charts.position.plot.scales.x.max > {frozen}", timeout=10_000
    )


def test_settings_actions_give_feedback(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    page.get_by_role("tab", name="Settings").click()
    coulomb = page.get_by_label("Coulomb feedforward Fc·sign(v_ref)", exact=True)
    expect(coulomb).to_be_checked(timeout=10_000)
    coulomb.uncheck()
    expect(page.locator(".toast.ok", has_text="Compensation coulomb off")).to_be_visible()
    coulomb.check()
    expect(page.locator(".toast.ok", has_text="Compensation coulomb on")).to_be_visible()
    # the estimator feeding the feedforward is switchable (and switched back)
    source = page.get_by_label("feedforward fed by estimator", exact=True)
    expect(source).to_have_value("default")
    source.select_option("rls")
    expect(page.locator(".toast.ok", has_text="Compensation source → rls")).to_be_visible()
    source.select_option("default")
    expect(page.locator(".toast.ok", has_text="Compensation source → default")).to_be_visible()
    expect(source).to_have_value("default")
    # a gain outside the API's bounds is refused with the field named
    page.get_by_label("kp [V/m]", exact=True).fill("-5")
    page.get_by_role("button", name="Apply gains").click()
    refused = page.locator(".toast.error", has_text="Gains refused")
    expect(refused).to_contain_text("kp")
    # model-based proposal
    page.get_by_label("model from", exact=True).select_option("__nominal__")
    page.get_by_role("button", name="Propose gains from the model").click()
    expect(page.locator("#proposal")).to_contain_text("phase margin")
    # emulator: a payload change is accepted (and reverted)
    page.get_by_label("moving mass m [kg] (payload)", exact=True).fill("0.6")
    page.get_by_role("button", name="Apply to emulator").click()
    expect(page.locator(".toast.ok", has_text="Emulator scenario")).to_be_visible()
    screenshot(page, "08-settings")
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        r = c.post("/api/rig/scenario", json={"m": 0.5}, headers=AUTH)
        assert r.status_code == 200, r.text


def test_friction_experiment_shows_fig2(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    page.get_by_role("tab", name="Experiments").click()
    page.get_by_label("sweep speeds [mm/s] (comma-separated; empty = default 8)", exact=True).fill(
        "20, 60, 120"
    )
    page.get_by_label("travel per run [mm]", exact=True).fill("12")
    page.get_by_label("also measure the breakaway (static) force", exact=True).uncheck()
    page.get_by_role("button", name="Run friction characterisation").click()
    expect(page.locator(".toast.ok", has_text="Friction characterisation")).to_be_visible()
    job = page.locator("#friction-job .job")
    expect(job).to_have_attribute("data-state", "done", timeout=90_000)
    fit = page.get_by_role("table", name="Friction fit")
    expect(fit).to_contain_text("Coulomb +")
    expect(page.locator("#ch-friction .u-legend")).to_contain_text("fit v > 0")
    screenshot(page, "09-experiments-friction")
    n_points = page.evaluate(
        "() => vcmrig.experiments.fig2.data[1].filter((v) => v !== null).length"
    )
    job_id = job.get_attribute("data-job-id")
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        result = c.get(f"/api/experiments/{job_id}").json()["result"]
    # every measured (v, F) point is on the plot; speeds that do not fit the travel are skipped
    assert n_points == len(result["points"]) >= 4, result.get("skipped")


def test_ab_comparison_shows_both_variants(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    page.get_by_role("tab", name="Experiments").click()
    # the estimator-vs-estimator variant offers the running estimators
    est_a = page.get_by_label("estimator A", exact=True)
    expect(est_a).to_be_disabled()
    page.get_by_label("compare", exact=True).select_option("estimator")
    expect(est_a).to_be_enabled()
    expect(est_a.locator('option[value="rls"]')).to_have_count(1)
    expect(page.get_by_label("estimator B", exact=True)).not_to_have_value(est_a.input_value())
    page.get_by_label("compare", exact=True).select_option("compensation")
    page.get_by_label("targets [mm] (comma-separated)", exact=True).fill("3, -3")
    page.locator("#ab-form").get_by_label("duration [ms]", exact=True).fill("60")
    page.get_by_role("button", name="Run A/B comparison").click()
    expect(page.locator(".toast.ok", has_text="A/B comparison")).to_be_visible()
    job = page.locator("#ab-job .job")
    expect(job).to_have_attribute("data-state", "done", timeout=90_000)
    means = page.get_by_role("table", name="A/B comparison means")
    expect(means).to_contain_text("A (comp. off)")
    expect(means).to_contain_text("×")  # the A/B ratio of every metric
    per_move = page.get_by_role("table", name="A/B per move")
    expect(per_move.locator("tbody tr")).to_have_count(4)  # 2 moves x 2 variants
    per_move.scroll_into_view_if_needed()
    screenshot(page, "10-experiments-ab")


def test_frequency_response_page_shows_bode_and_margins(
    page: Any, operator_url: str, stack: Stack
) -> None:
    """The in-process simulation source (the live one needs the controller to accept
    profile 'excitation', see tests/api): Bode charts with measured points over the model."""
    _open(page, operator_url)
    page.get_by_role("tab", name="Frequency response").click()
    page.get_by_label("run on", exact=True).select_option("simulation")
    page.get_by_label("measured periods (1 s each)", exact=True).fill("3")
    page.get_by_role("button", name="Measure frequency response").click()
    expect(page.locator(".toast.ok", has_text="Frequency response")).to_be_visible()
    job = page.locator("#frf-job .job")
    expect(job).to_have_attribute("data-state", "done", timeout=60_000)
    table = page.get_by_role("table", name="Margins and bandwidth")
    expect(table).to_contain_text("phase margin")
    expect(page.locator("#ch-frf-mag .u-legend")).to_contain_text("measured")
    n_meas = page.evaluate("() => vcmrig.frf.mag.data[2].filter((v) => v !== null).length")
    assert n_meas >= 40  # 50 multisine lines, the coherent ones
    page.get_by_label("Response", exact=True).select_option("S")
    expect(page.get_by_role("img", name="Bode magnitude of S")).to_be_visible()
    screenshot(page, "11-frequency-response")


def test_estop_button_puts_the_rig_in_the_safe_state(
    page: Any, operator_url: str, stack: Stack
) -> None:
    _wait_idle(stack)
    _open(page, operator_url)
    page.get_by_label("Emergency stop", exact=True).click()
    expect(page.locator(".toast.ok", has_text="E-stop")).to_be_visible()
    expect(page.locator("#st-servo")).to_have_text("estop", timeout=10_000)
    expect(page.locator("body")).to_have_attribute("data-estop", "true")
    expect(page.locator("#fault-text")).not_to_have_text("none")
    # the rig itself reports the safe state
    assert stack.rig()["estop"] is True
    # a move is refused while e-stopped, with the reason
    page.get_by_label("Target [m]", exact=True).fill("0.002")
    page.get_by_role("button", name="Start move").click()
    expect(page.locator(".toast.error", has_text="Move refused")).to_contain_text("estop")
    screenshot(page, "11-estop")
    page.get_by_label("Reset fault", exact=True).click()
    expect(page.locator(".toast.ok", has_text="Fault reset")).to_be_visible()
    _wait_idle(stack)
    expect(page.locator("#st-servo")).to_have_text("idle", timeout=10_000)


# ----------------------------------------------------------------------------- performance
# Frame rate and CPU cost of the page with live telemetry (1 kHz status, 30 frames/s): a
# requestAnimationFrame counter in the page, and CDP Performance.getMetrics (TaskDuration = busy
# time of the renderer main thread, so busy/wall is its CPU share). Figures go to
# artifacts/browser-perf.json; the assertions are loose (shared 2-core VM): they catch a page that
# stops rendering or pins a core.
WINDOW_S = 10.0
COUNTERS = "() => [vcmrig.charts.frames, vcmrig.charts.samples, vcmrig.charts.renders]"

RAF_COUNTER = """() => {
    window.__perf = { frames: 0, t0: performance.now(), worst: 0, last: performance.now() };
    const tick = (now) => {
        const p = window.__perf;
        p.frames++;
        p.worst = Math.max(p.worst, now - p.last);
        p.last = now;
        requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
}"""


def test_starved_telemetry_is_shown_and_clears(page: Any, operator_url: str) -> None:
    """Frames held back between the API and the page (as a stalled API event loop does): the
    status line says the telemetry is starved; when frames flow again it clears."""
    state = {"n": 0, "pass_all": False}

    def handler(route: Any) -> None:
        server = route.connect_to_server()

        def from_server(msg: Any) -> None:
            state["n"] += 1
            if state["pass_all"] or state["n"] <= 2 or state["n"] % 20 == 0:
                route.send(msg)

        server.on_message(from_server)

    page.route_web_socket(re.compile(r"/ws/telemetry"), handler)
    _open(page, operator_url)
    info = page.locator("#telemetry-info")
    expect(info).to_have_attribute("data-starved", "true", timeout=20_000)
    expect(info).to_contain_text("TELEMETRY STARVED")
    state["pass_all"] = True
    expect(info).to_have_attribute("data-starved", "false", timeout=20_000)
    expect(info).not_to_contain_text("STARVED")


def _metrics(cdp: Any) -> dict[str, float]:
    return {m["name"]: float(m["value"]) for m in cdp.send("Performance.getMetrics")["metrics"]}


def test_frame_rate_and_cpu_with_live_telemetry(page: Any, operator_url: str, stack: Stack) -> None:
    _wait_idle(stack)
    page.goto(operator_url, wait_until="domcontentloaded")
    expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=15_000)
    # wait for the stream to fill the 5 s window, so the measurement sees the steady state
    page.wait_for_function("() => vcmrig.charts.samples > 3000", timeout=30_000)
    cdp = page.context.new_cdp_session(page)
    cdp.send("Performance.enable", {"timeDomain": "threadTicks"})
    with httpx.Client(base_url=stack.url, timeout=10.0) as c:
        m0 = _metrics(cdp)
        w0 = time.monotonic()
        page.evaluate(RAF_COUNTER)
        s0 = page.evaluate(COUNTERS)
        # one move during the window, so the charts draw a moving trace too
        stack.move(c, target=0.003, duration=1.0)
        page.wait_for_function(
            f"() => performance.now() - window.__perf.t0 >= {WINDOW_S * 1000}",
            timeout=(WINDOW_S + 20) * 1000,
            polling=250,
        )
        perf = page.evaluate("() => ({...window.__perf, now: performance.now()})")
        s1 = page.evaluate(COUNTERS)
        m1 = _metrics(cdp)
        wall = time.monotonic() - w0
        rig = stack.rig()
    elapsed = (perf["now"] - perf["t0"]) / 1000
    result = {
        "window_s": round(elapsed, 2),
        "viewport": "1280x800, headless chromium --disable-gpu (software compositing)",
        "raf_fps": round(perf["frames"] / elapsed, 1),
        "worst_frame_ms": round(perf["worst"], 1),
        "ws_frames_per_s": round((s1[0] - s0[0]) / elapsed, 1),
        "samples_per_s": round((s1[1] - s0[1]) / elapsed, 0),
        "chart_redraws_per_s": round((s1[2] - s0[2]) / elapsed, 1),
        "main_thread_busy_pct": round(100 * (m1["TaskDuration"] - m0["TaskDuration"]) / wall, 1),
        "script_pct": round(100 * (m1["ScriptDuration"] - m0["ScriptDuration"]) / wall, 1),
        "layout_style_pct": round(
            100
            * (
                m1["LayoutDuration"]
                - m0["LayoutDuration"]
                + m1["RecalcStyleDuration"]
                - m0["RecalcStyleDuration"]
            )
            / wall,
            1,
        ),
        "js_heap_mb": round(m1["JSHeapUsedSize"] / 2**20, 1),
        "rig_late_command_rate": rig.get("late_command_rate"),
    }
    out = REPO / "artifacts" / "browser-perf.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print("dashboard performance:", json.dumps(result))
    screenshot(page, "12-live-performance")
    assert result["raf_fps"] >= 1, result
    assert result["chart_redraws_per_s"] >= 1, result
    assert result["main_thread_busy_pct"] < 95, result
