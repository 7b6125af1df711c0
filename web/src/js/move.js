// Move panel: target, profile, duration or limits, a preview of the profile (from the API, nothing
// moves), start / abort, and the queue of pending moves.
/* global uPlot */
import { get, post } from "./api.js";
import { autoSize } from "./charts.js";
import { $, h, num } from "./dom.js";
import { toast } from "./feedback.js";
import { factor, fmt, fromShown, onChange, ticks, unit } from "./units.js";

const PREVIEW_H = 120;

export class MovePanel {
  constructor(app) {
    this.app = app;
    this.form = $("move-form");
    this.previewSeq = 0;
    this.previewTimer = null;
    this.queue = [];
    this.preview = this._makePreviewChart();
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.start();
    });
    $("btn-abort").addEventListener("click", () => this.abort());
    this.form.addEventListener("input", () => this.schedulePreview());
    this.form.addEventListener("change", () => {
      this._specUi();
      this.schedulePreview();
    });
    this._specUi();
    onChange(() => {
      const u = this.preview;
      u.series[1].label = `position [${unit("length")}]`;
      u.series[2].label = `velocity [${unit("velocity")}]`;
      this.updatePreview();
    });
  }

  _makePreviewChart() {
    const el = $("preview-chart");
    const width = Math.max(200, el.clientWidth || 270);
    const plot = new uPlot(
      {
        width,
        height: PREVIEW_H,
        legend: { show: false },
        cursor: { drag: { x: false, y: false } },
        scales: { x: { time: false }, v: {} },
        axes: [
          { size: 22, font: "10px sans-serif", values: ticks },
          { scale: "mm", size: autoSize, font: "10px sans-serif", stroke: "#1f5fbf", values: ticks },
          { scale: "v", side: 1, size: autoSize, font: "10px sans-serif", stroke: "#2e7d32", grid: { show: false }, values: ticks },
        ],
        series: [
          { label: "t" },
          { label: `position [${unit("length")}]`, stroke: "#1f5fbf", width: 1.5, scale: "mm" },
          { label: `velocity [${unit("velocity")}]`, stroke: "#2e7d32", width: 1.25, scale: "v" },
        ],
      },
      [[], [], []],
      el,
    );
    plot.root.setAttribute("role", "img");
    plot.root.setAttribute("aria-label", "Preview of the move profile: position and velocity");
    new ResizeObserver(() => {
      const w = Math.floor(el.clientWidth);
      if (w > 50 && Math.abs(w - plot.width) > 1) plot.setSize({ width: w, height: PREVIEW_H });
    }).observe(el);
    return plot;
  }

  spec() {
    return this.form.querySelector('input[name="spec"]:checked').value;
  }

  _specUi() {
    const limits = this.spec() === "limits";
    const kind = $("mv-profile").value;
    for (const e of this.form.querySelectorAll(".spec-duration")) e.classList.toggle("hidden", limits);
    for (const e of this.form.querySelectorAll(".spec-limits")) e.classList.toggle("hidden", !limits);
    for (const e of this.form.querySelectorAll(".spec-jerk")) e.classList.toggle("hidden", !limits || kind !== "scurve");
  }

  // The request body for POST /api/moves (SI units; the form shows the page's units).
  body() {
    const target = num("mv-target");
    if (target === null) throw new Error(`Target [${unit("length")}]: enter a value`);
    const b = { target: fromShown(target, "length"), profile: $("mv-profile").value };
    if (this.spec() === "duration") {
      const d = num("mv-duration");
      if (d !== null) b.duration = fromShown(d, "time");
    } else {
      b.v_max = fromShown(num("mv-vmax"), "velocity");
      b.a_max = fromShown(num("mv-amax"), "acceleration");
      if (b.profile === "scurve") b.j_max = fromShown(num("mv-jmax"), "jerk");
      for (const k of ["v_max", "a_max", "j_max"]) if (b[k] === null) delete b[k];
    }
    return b;
  }

  // Planned start of the next move: the API plans from the controller's current reference.
  plannedStart() {
    const r = this.app.latestReference;
    return Number.isFinite(r) ? r : 0;
  }

  schedulePreview() {
    clearTimeout(this.previewTimer);
    this.previewTimer = setTimeout(() => this.updatePreview(), 150);
  }

  async updatePreview() {
    const seq = ++this.previewSeq;
    const info = $("preview-info");
    let b;
    try {
      b = this.body();
    } catch (err) {
      info.textContent = err.message;
      info.dataset.state = "invalid";
      return;
    }
    info.dataset.state = "pending";
    const q = new URLSearchParams({ target: String(b.target), start: String(this.plannedStart()), max_points: "400" });
    for (const k of ["duration", "v_max", "a_max", "j_max"]) if (b[k] !== undefined) q.set(k, String(b[k]));
    try {
      const p = await get(`/api/profiles/${encodeURIComponent(b.profile)}/preview?${q}`);
      if (seq !== this.previewSeq) return;
      const [ft, fl, fv] = [factor("time"), factor("length"), factor("velocity")];
      this.preview.setData([p.t.map((t) => t * ft), p.p.map((x) => x * fl), p.v.map((v) => v * fv)]);
      const jerk = p.peak_jerk === null ? "unbounded (a steps)" : fmt(p.peak_jerk, "jerk", 3);
      info.textContent = `${p.kind}: ${fmt(p.start, "length")} → ${fmt(p.target, "length")} in ${fmt(p.duration, "time")}; peak v ${fmt(p.peak_velocity, "velocity", 3)}, a ${fmt(p.peak_acceleration, "acceleration", 3)}, jerk ${jerk}`;
      info.dataset.state = "ok";
    } catch (err) {
      if (seq !== this.previewSeq) return;
      this.preview.setData([[], [], []]);
      info.textContent = `Preview: ${err.message}`;
      info.dataset.state = "invalid";
    }
  }

  async start() {
    if (!this.app.writable()) return;
    let b;
    try {
      b = this.body();
    } catch (err) {
      toast("error", `Move not sent: ${err.message}`);
      return;
    }
    const btn = $("btn-move");
    btn.disabled = true;
    try {
      const r = await post("/api/moves", b);
      const where = r.queued_position > 0 ? `queued (${r.queued_position} ahead)` : r.state;
      toast("ok", `Move ${r.id} accepted: ${r.profile} to ${fmt(r.target, "length")} in ${fmt(r.duration, "time")}, ${where}`);
      this.app.onMoveAccepted(r);
    } catch (err) {
      toast("error", `Move refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    } finally {
      btn.disabled = !this.app.writable();
    }
  }

  async abort() {
    if (!this.app.writable()) return;
    try {
      const r = await post("/api/moves/abort");
      toast(r.aborted ? "ok" : "warn", r.aborted ? `Abort: ${r.reason || "decelerating to rest, queue cleared"}` : `Nothing to abort: ${r.reason || "no move running"}`);
    } catch (err) {
      toast("error", `Abort failed: ${err.reason || err.message}`);
    }
  }

  // Moves (newest first; GET /api/moves, then the WebSocket's `moves`): the last finished move
  // (with how it ended: a move shorter than the page's round trip is otherwise never seen), then
  // the running and queued ones.
  setMoves(items) {
    const pending = items.filter((m) => m.state === "queued" || m.state === "running").reverse();
    const last = items.find((m) => m.state === "done" || m.state === "aborted" || m.state === "failed");
    const list = $("queue-list");
    const row = (m, cls) => {
      const req = m.request || {};
      const how = req.duration ? fmt(req.duration, "time") : req.v_max ? `v≤${fmt(req.v_max, "velocity", 3)} a≤${fmt(req.a_max, "acceleration", 3)}` : "";
      return h(
        "li",
        { class: cls, "data-state": m.state, "data-move-id": m.id },
        h("span", { text: `${m.id}  → ${fmt(req.target, "length")} ${req.profile || ""} ${how}` }),
        h("span", { class: "st", text: cls ? `last: ${m.state}` : m.state }),
      );
    };
    list.replaceChildren();
    if (last) list.appendChild(row(last, "finished"));
    if (!pending.length) list.appendChild(h("li", { class: "muted", text: "queue empty" }));
    for (const m of pending) list.appendChild(row(m, ""));
  }

  setActive(status) {
    const el = $("active-move");
    if (!status) {
      el.textContent = "No controller status yet.";
      return;
    }
    const s = status.state;
    el.dataset.state = s;
    el.textContent = status.move_id
      ? `Move ${status.move_id}: ${s}${status.degraded ? " (feedforward degraded)" : ""}`
      : `Servo ${s}${status.fault ? ` — ${status.fault}` : ""}`;
  }
}
