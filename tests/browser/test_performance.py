"""Frame rate and CPU cost of the dashboard with live telemetry (1 kHz status, 30 frames/s).

Measured in the page: a requestAnimationFrame counter; from chromium: CDP ``Performance.getMetrics``
(``TaskDuration`` = main-thread busy time, so busy/wall = the renderer main thread's CPU share).
The figures are written to ``artifacts/browser-perf.json`` and printed; the assertions are loose
(a shared 2-core VM), they catch a page that stops rendering or pins a core.
"""

from __future__ import annotations

import json
import time
from typing import Any

import httpx
import pytest
from apistack import Stack
from browserkit import REPO, screenshot
from playwright.sync_api import expect

pytestmark = pytest.mark.browser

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


def _metrics(cdp: Any) -> dict[str, float]:
    return {m["name"]: float(m["value"]) for m in cdp.send("Performance.getMetrics")["metrics"]}


def test_frame_rate_and_cpu_with_live_telemetry(page: Any, operator_url: str, stack: Stack) -> None:
    stack.wait_operational(timeout=30.0)
    page.goto(operator_url)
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
    screenshot(page, "11-live-performance")
    assert result["raf_fps"] > 10, result
    assert result["chart_redraws_per_s"] > 5, result
    assert result["main_thread_busy_pct"] < 90, result
