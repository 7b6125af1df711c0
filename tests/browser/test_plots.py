"""The dashboard's plot tools in a real browser against the real stack (issue 11, "Plots"):
export (PNG, SVG, CSV of the visible window), A/B cursors, the tracking-error spectrum, the signal
picker and the SI / mm units toggle.

Every wait is a condition with a deadline; the stack is the one of ``conftest.py``.
"""

from __future__ import annotations

import csv
import io
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.api.apistack import TOKEN, Stack
from tests.browser.browserkit import PROCESSES, screenshot
from tests.support.procs import wait_until

pytestmark = pytest.mark.browser

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SVG_NS = "{http://www.w3.org/2000/svg}"


def _wait_idle(stack: Stack, timeout: float = 30.0) -> None:
    """Every process alive, servo idle, no fault (no test of this module faults the rig)."""
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:

        def idle() -> bool:
            r = c.get("/api/rig").json()
            assert not r["faults"] and not r["estop"], r
            alive = all(r["processes"].get(p, {}).get("alive") for p in PROCESSES)
            return alive and r["controller_state"] == "idle"

        wait_until(idle, timeout, "an idle stack", interval=0.1)


def _open(page: Any, url: str, units: str = "si") -> None:
    page.goto(url, wait_until="domcontentloaded")
    expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=15_000)
    _set_units(page, units)
    page.wait_for_function("() => vcmrig.charts.samples > 500", timeout=20_000)


def _set_units(page: Any, units: str) -> None:
    label = {"si": "SI units (m, s)", "mm": "mm/ms units (mm, µm, ms)"}[units]
    page.get_by_label(label, exact=True).check()
    expect(page.locator("body")).to_have_attribute("data-units", units)


def _download(page: Any, button: str) -> tuple[str, bytes]:
    with page.expect_download() as info:
        page.get_by_role("button", name=button, exact=True).click()
    d = info.value
    return d.suggested_filename, Path(d.path()).read_bytes()


def _move(stack: Stack, **body: Any) -> dict[str, Any]:
    """A move through the API, recorded, done (the rig runs in paced lock-step: no stall faults)."""
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        _wait_idle(stack)
        r = c.post("/api/moves", json=body, headers=AUTH)
        assert r.status_code == 202, r.text
        mv = stack.wait_move(c, r.json()["id"], timeout=30.0)
        assert mv["state"] == "done", mv
        return mv


def test_units_toggle_changes_labels_and_values_and_is_kept(
    page: Any, operator_url: str, stack: Stack
) -> None:
    _open(page, operator_url, "si")  # [display] units = "si": the page's first choice
    axis = "(id) => vcmrig.charts[id].plot.axes[1].label"
    assert page.evaluate(axis, "error") == "m"
    assert page.evaluate(axis, "position") == "m"
    assert page.evaluate("() => vcmrig.charts.paramCharts.Tm.plot.axes[1].label") == "Tm [s]"
    expect(page.get_by_label("Target [m]", exact=True)).to_have_value("0.005")
    expect(page.get_by_label("Duration [s]", exact=True)).to_have_value("0.05")
    _set_units(page, "mm")
    assert page.evaluate(axis, "error") == "µm"
    assert page.evaluate(axis, "position") == "mm"
    assert page.evaluate("() => vcmrig.charts.paramCharts.Tm.plot.axes[1].label") == "Tm [ms]"
    expect(page.locator("#ch-error").locator("xpath=..").locator("figcaption")).to_contain_text(
        "[µm]"
    )
    # the move form keeps the same move: values converted with the labels
    expect(page.get_by_label("Target [mm]", exact=True)).to_have_value("5")
    expect(page.get_by_label("Duration [ms]", exact=True)).to_have_value("50")
    expect(page.locator("#preview-info")).to_contain_text("5 mm in 50 ms")
    # the buffers stay SI; only the drawn values scale: the newest drawn y is 1e6 x the sample
    page.wait_for_function(
        """() => { const c = vcmrig.charts.error; const b = c.buf; const d = c.plot.data;
                   const v = b.ys[0][b.len - 1]; const w = d[1][d[1].length - 1];
                   return Number.isFinite(v) && v !== 0
                       && Math.abs(w - v * 1e6) < 1e-6 * Math.abs(w); }""",
        timeout=20_000,
    )
    # kept in this browser
    page.reload(wait_until="domcontentloaded")
    expect(page.locator("body")).to_have_attribute("data-units", "mm")
    expect(page.get_by_label("Target [mm]", exact=True)).to_have_value("5")
    screenshot(page, "20-units-mm")
    _set_units(page, "si")
    expect(page.get_by_label("Target [m]", exact=True)).to_have_value("0.005")
    assert not page.errors, page.errors


def test_export_png_svg_and_the_visible_window_as_csv(
    page: Any, operator_url: str, stack: Stack
) -> None:
    _open(page, operator_url, "si")
    mv = _move(stack, target=0.003, duration=0.1)
    T = mv["period"]
    x0, x1 = (mv["k_start"] - 10) * T, (mv["k_end"] + 30) * T
    # the live buffer holds the move: zoom every live chart onto it (as a drag does)
    page.wait_for_function(f"() => vcmrig.charts.lastT > {x1}", timeout=20_000)
    page.evaluate(f"() => vcmrig.charts.zoom({x0}, {x1})")
    page.wait_for_function(
        f"() => Math.abs(vcmrig.charts.error.plot.scales.x.min - {x0}) < 1e-9", timeout=10_000
    )
    name, png = _download(page, "Export error as PNG")
    assert name.endswith(".png") and png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert width > 200 and height > 100
    name, svg = _download(page, "Export position as SVG")
    assert name.endswith(".svg")
    root = ET.fromstring(svg)  # a parseable SVG document, drawn from the data (paths, text)
    assert root.tag == f"{SVG_NS}svg"
    paths = {p.get("data-series"): p.get("d") or "" for p in root.iter(f"{SVG_NS}path")}
    assert {"reference r", "measured y"} <= set(paths), paths.keys()
    assert len(re.findall(r"[ML]", paths["measured y"])) > 50
    assert not list(root.iter(f"{SVG_NS}image"))  # no raster inside
    texts = [t.text for t in root.iter(f"{SVG_NS}text")]
    assert "Position: reference vs measured [m]" in texts and "t [s]" in texts
    # CSV of the visible window: header with SI units, rows = the page's full-rate samples ...
    name, raw = _download(page, "Export the visible data of error as CSV")
    rows = list(csv.reader(io.StringIO(raw.decode())))
    assert rows[0] == ["t [s]", "status.error [m]"]
    data = [(float(t), float(e)) for t, e in rows[1:]]
    assert data and x0 - 1e-9 <= data[0][0] and data[-1][0] <= x1 + 1e-9
    page_rows = page.evaluate(
        f"""() => {{ const b = vcmrig.charts.error.buf; const out = [];
                     for (let i = b.indexOf({x0}); i < b.indexOf({x1} + 1e-9); i++)
                       out.push([b.x[i], b.ys[0][i]]);
                     return out; }}"""
    )
    assert [list(r) for r in data] == page_rows
    # ... and the recorder's samples of the same k (exactly: both are the controller's rows)
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        rec = list(csv.DictReader(io.StringIO(c.get(f"/api/moves/{mv['id']}/data.csv").text)))
    by_k = {int(r["k"]): float(r["status.error"]) for r in rec if r["status.error"]}
    inside = [(round(t / T), e) for t, e in data if mv["k_start"] <= round(t / T) <= mv["k_end"]]
    assert len(inside) >= 0.9 * (mv["k_end"] - mv["k_start"] + 1)  # WS frames may drop
    assert all(by_k[k] == e for k, e in inside)
    assert max(abs(e) for _, e in inside) > 0  # a real move, not a flat line
    assert not page.errors, page.errors


def test_cursors_show_delta_t_and_follow_a_drag(page: Any, operator_url: str) -> None:
    _open(page, operator_url, "si")
    page.get_by_role("button", name="Pause").click()
    page.get_by_role("button", name="Cursors on position", exact=True).click()
    readout = page.get_by_label("Cursor readout of position", exact=True)
    expect(readout).to_contain_text("click in the chart")
    box = page.locator("#ch-position .u-over").bounding_box()
    assert box is not None
    y = box["y"] + box["height"] / 2
    page.mouse.click(box["x"] + box["width"] * 0.25, y)
    page.mouse.click(box["x"] + box["width"] * 0.75, y)
    span = page.evaluate(
        "() => { const s = vcmrig.charts.position.plot.scales.x; return s.max - s.min; }"
    )
    expect(readout).to_have_attribute("data-dt", re.compile(r"\d"))
    dt = float(readout.get_attribute("data-dt") or "nan")
    assert dt == pytest.approx(0.5 * span, rel=0.03)
    expect(readout).to_contain_text("Δt =")
    expect(readout).to_contain_text("1/Δt =")
    expect(readout.locator('tr[data-series="measured y"]')).to_have_count(1)
    # no zoom happened: a click is not a drag
    assert page.evaluate(
        "() => { const s = vcmrig.charts.position.plot.scales.x; return s.max - s.min; }"
    ) == pytest.approx(span)
    # drag cursor B from 75 % to 50 %
    line = page.locator('#ch-position .cursor-line[data-cursor="B"]')
    expect(line).to_be_visible()
    lb = line.bounding_box()
    assert lb is not None
    page.mouse.move(lb["x"] + lb["width"] / 2, y)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.5, y, steps=6)
    page.mouse.up()
    wait_until(
        lambda: (
            float(readout.get_attribute("data-dt") or "nan") == pytest.approx(0.25 * span, rel=0.05)
        ),
        10,
        "the readout to follow the dragged cursor",
    )
    screenshot(page, "21-cursors")
    # the cursors are drawn into the exports too
    _, svg = _download(page, "Export position as SVG")
    assert {c.get("data-cursor") for c in ET.fromstring(svg).iter(f"{SVG_NS}line")} >= {"A", "B"}
    page.get_by_role("button", name="Cursors on position", exact=True).click()
    expect(readout).to_be_hidden()
    page.get_by_role("button", name="Live").click()
    assert not page.errors, page.errors


SINE_HZ = 40.0


def test_error_spectrum_of_a_known_sine_peaks_at_its_frequency(
    page: Any, operator_url: str, stack: Stack
) -> None:
    """A 40 Hz sine added to the reference (the FRF job's excitation move, one multisine line)
    puts a 40 Hz sine in the tracking error: the live spectrum over the move's window and the
    History spectrum of the recorded move both peak there."""
    _open(page, operator_url, "mm")
    body = {
        "excitation": {"kind": "multisine", "amplitude": 20e-6, "f_lo": SINE_HZ - 0.5,
                       "f_hi": SINE_HZ + 0.5, "lines": 1, "period_samples": 1000, "periods": 2,
                       "settle_periods": 1}
    }  # fmt: skip
    with httpx.Client(base_url=stack.url, timeout=15.0) as c:
        _wait_idle(stack)
        r = c.post("/api/experiments/frf", json=body, headers=AUTH)
        assert r.status_code == 202, r.text
        url = f"/api/experiments/{r.json()['id']}"
        job = wait_until(
            lambda: (j := c.get(url).json())["state"] in ("done", "failed") and j,
            90,
            "the excitation job",
            interval=0.2,
        )
        assert job["state"] == "done", job["error"]
        mv = stack.wait_move(c, job["result"]["move_id"], timeout=30.0)
    T = mv["period"]
    x0, x1 = mv["k_start"] * T, mv["k_end"] * T
    page.wait_for_function(f"() => vcmrig.charts.lastT > {x1}", timeout=20_000)
    page.evaluate(f"() => vcmrig.charts.zoom({x0}, {x1})")
    page.get_by_label("Spectrum over", exact=True).select_option("view")
    page.get_by_role("button", name="Compute", exact=True).click()
    info = page.locator("#sp-info")
    expect(info).to_have_attribute("data-state", "ok")
    peak = float(info.get_attribute("data-peak-hz") or "nan")
    n = int(info.get_attribute("data-n") or "0")
    assert n >= 200  # the longest gap-free stretch of the window (a dropped frame cuts it)
    assert abs(peak - SINE_HZ) <= 1.0 / (n * T) + 1e-9, (peak, n)
    expect(info).to_contain_text("µm")  # the page's units
    assert page.evaluate("() => vcmrig.spectrum.chart.plot.axes[1].label") == "µm"
    screenshot(page, "22-spectrum-live")
    # the recorded move in History: its spectrum over the whole record
    page.get_by_role("tab", name="History").click()
    page.get_by_role("button", name=f"Open move {mv['id']}", exact=True).click()
    hinfo = page.locator("#hsp-info")
    expect(hinfo).to_have_attribute("data-state", "ok", timeout=20_000)
    hpeak = float(hinfo.get_attribute("data-peak-hz") or "nan")
    hn = int(hinfo.get_attribute("data-n") or "0")
    assert abs(hpeak - SINE_HZ) <= 1.0 / (hn * T) + 1e-9, (hpeak, hn)
    _, raw = _download(page, "Export the visible data of history-spectrum as CSV")
    rows = list(csv.reader(io.StringIO(raw.decode())))
    assert rows[0] == ["f [Hz]", "amplitude r − y [m]"]
    best = max(rows[1:], key=lambda r: float(r[1]))
    assert float(best[0]) == pytest.approx(hpeak)
    page.locator("#hch-spectrum").scroll_into_view_if_needed()
    screenshot(page, "23-spectrum-history")
    assert not page.errors, page.errors


# A spectrum whose drawn range was [lo/2, 2 hi] = [9.565e-10, 7.32e-7] m: caught by pausing the
# blocked page through CDP (uPlot's logAxisSplits stuck at split 0 with 23 million splits; see
# web/src/js/logscale.js). Any minimum with a mantissa in [9.5, 10) did it (~2 % of the live
# spectrum's fits every second, and the refit of a units change).
SPECTRUM_LO, SPECTRUM_HI = 2 * 9.565226892998298e-10, 7.321187901591168e-7 / 2


def test_spectrum_log_axis_of_a_range_that_blocked_uplot_draws_at_once(
    page: Any, operator_url: str
) -> None:
    _open(page, operator_url, "si")
    show = f"""() => {{
        const n = 64;
        const f = Float64Array.from({{ length: n }}, (_, i) => i);
        const amp = f.map((_, i) => (i === 0 ? 0 : {SPECTRUM_LO} + (i % 7) * 1e-8));
        amp[9] = {SPECTRUM_HI};
        const sp = vcmrig.history.spectrum; // no move open: it keeps these sets across units
        const t0 = performance.now();
        sp.show([{{ label: "r − y", res: {{ f, amp, df: 1 }} }}]);
        const s = sp.plot.scales.y;
        return {{ ms: performance.now() - t0, y: [s.min, s.max], splits: sp.plot.axes[1]._splits }};
    }}"""
    got = page.evaluate(show)
    assert got["ms"] < 2000, got  # blocked for seconds, then "Invalid array length" before
    assert got["y"] == [1e-10, 1e-6]  # exact decades around [lo/2, 2 hi]
    assert got["splits"][0] == 1e-10 and got["splits"][-1] == 1e-6
    assert len(got["splits"]) == 37  # 1..9 per decade, 4 decades, then 1e-6
    # a units change refits the same sets in µm (lo/2 = 9.565e-4): the click returns at once
    _set_units(page, "mm")
    y = page.evaluate(
        "() => { const s = vcmrig.history.spectrum.plot.scales.y; return [s.min, s.max]; }"
    )
    assert y == [1e-4, 1.0]
    assert page.evaluate("() => vcmrig.history.spectrum.plot.axes[1].label") == "µm"
    _set_units(page, "si")
    assert not page.errors, page.errors


def test_signal_picker_adds_a_series_and_keeps_the_choice(
    page: Any, operator_url: str, stack: Stack
) -> None:
    _open(page, operator_url, "si")
    page.evaluate("() => localStorage.removeItem('vcmrig.signals')")
    page.reload(wait_until="domcontentloaded")
    expect(page.locator("#telemetry-info")).to_contain_text("live", timeout=15_000)
    expect(page.locator("#sig-list li")).to_have_count(0)
    page.get_by_label("Signal stream", exact=True).select_option("rig")
    page.get_by_label("Signal field", exact=True).select_option("u")
    page.get_by_role("button", name="Add signal", exact=True).click()
    page.get_by_label("Signal stream", exact=True).select_option("status")
    page.get_by_label("Signal field", exact=True).select_option("u_p")
    page.get_by_role("button", name="Add signal", exact=True).click()
    page.get_by_label("Signal stream", exact=True).select_option("params/default")
    page.get_by_label("Signal field", exact=True).select_option("sigma_m")
    page.get_by_role("button", name="Add signal", exact=True).click()
    expect(page.locator("#sig-list li")).to_have_count(3)
    # the page asks for the rig/state rows now; both volt signals share one chart
    page.wait_for_function("() => vcmrig.telemetry.channels.includes('rig')")
    volts = page.locator('#sig-charts figure[data-kind="voltage"]')
    expect(volts.locator(".u-legend")).to_contain_text("rig/state u")
    expect(volts.locator(".u-legend")).to_contain_text("controller/status u_p")
    expect(page.locator('#sig-charts figure[data-kind="mass"] .u-legend')).to_contain_text(
        "estimator/params/default sigma_m"
    )
    page.wait_for_function(
        "() => vcmrig.signals.signals.every((s) => s.buf.len > 0)", timeout=20_000
    )
    # rig/state u is the applied command: drawn, and it is the controller's u one sample later
    page.wait_for_function(
        """() => { const c = vcmrig.signals.charts.find((x) => x.yKind === 'voltage');
                   return c && c.plot.data[0].length > 100; }""",
        timeout=20_000,
    )
    screenshot(page, "24-signals")
    # kept across a reload; removable
    page.reload(wait_until="domcontentloaded")
    expect(page.locator("#sig-list li")).to_have_count(3)
    assert json.loads(page.evaluate("() => localStorage.getItem('vcmrig.signals')")) == [
        "rig.u",
        "status.u_p",
        "params/default.sigma_m",
    ]
    page.get_by_role("button", name="Remove rig/state u", exact=True).click()
    expect(page.locator("#sig-list li")).to_have_count(2)
    page.wait_for_function("() => !vcmrig.telemetry.channels.includes('rig')")
    page.evaluate("() => localStorage.removeItem('vcmrig.signals')")
    assert not page.errors, page.errors
