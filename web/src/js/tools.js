// Per-chart tools: export (PNG, SVG, CSV of the visible window) and two cursors A/B with a
// readout of x and y at each, Δx, Δy and 1/Δt.
//
// A chart hands over a handle: { plot() -> uPlot, name, csv() -> {header, rows}, xKind ("clock":
// seconds of rig time, "time": a duration axis in the page's time unit, "frequency": Hz),
// value(i, x) -> y of series i at x as shown (default: nearest point of the drawn data) }.
// Cursors: "Cursors" on, then click in the chart (the first click sets A, the second B, later
// clicks move the nearer one); drag a line to move it. Their x stays put as a live chart scrolls.
import { csvText, download, pngBlob, svgText } from "./export.js";
import { toast } from "./feedback.js";
import { factor, num, unit } from "./units.js";

export const REGISTRY = new Map(); // name -> ChartTools (tests and the console)
const CURSOR_COLORS = { A: "#c62828", B: "#1565c0" };

function nearest(xs, x) {
  let lo = 0;
  let hi = xs.length - 1;
  if (hi < 0) return -1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] < x) lo = mid;
    else hi = mid;
  }
  return Math.abs(xs[lo] - x) <= Math.abs(xs[hi] - x) ? lo : hi;
}

export class ChartTools {
  constructor(figure, handle) {
    this.figure = figure;
    this.handle = handle;
    this.name = handle.name;
    this.cursors = { A: null, B: null };
    this.enabled = false;
    this.plot = null;
    this.lines = {};
    REGISTRY.set(this.name, this);
    const cap = figure.querySelector("figcaption") || figure.insertBefore(document.createElement("figcaption"), figure.firstChild);
    const bar = document.createElement("span");
    bar.className = "chart-tools";
    bar.setAttribute("role", "group");
    bar.setAttribute("aria-label", `Export and cursors: ${this.title()}`);
    const btn = (text, label, fn) => {
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = text;
      b.setAttribute("aria-label", label);
      b.addEventListener("click", fn);
      bar.appendChild(b);
      return b;
    };
    btn("PNG", `Export ${this.name} as PNG`, () => this.exportPng());
    btn("SVG", `Export ${this.name} as SVG`, () => this.exportSvg());
    btn("CSV", `Export the visible data of ${this.name} as CSV`, () => this.exportCsv());
    this.cursorBtn = btn("Cursors", `Cursors on ${this.name}`, () => this.toggle());
    this.cursorBtn.setAttribute("aria-pressed", "false");
    cap.appendChild(bar);
    this.readout = document.createElement("div");
    this.readout.className = "cursor-readout hidden";
    this.readout.setAttribute("aria-live", "polite");
    this.readout.setAttribute("aria-label", `Cursor readout of ${this.name}`);
    figure.appendChild(this.readout);
  }

  title() {
    const cap = this.figure.querySelector("figcaption");
    if (!cap) return this.name;
    const c = cap.cloneNode(true);
    for (const e of c.querySelectorAll(".chart-tools, .muted")) e.remove();
    return c.textContent.replace(/\s+/g, " ").trim() || this.name;
  }

  stamp() {
    const d = new Date();
    const p = (n) => String(n).padStart(2, "0");
    return `${d.getFullYear()}${p(d.getMonth() + 1)}${p(d.getDate())}-${p(d.getHours())}${p(d.getMinutes())}${p(d.getSeconds())}`;
  }

  _cursorList() {
    return ["A", "B"].filter((n) => this.cursors[n] !== null).map((n) => ({ name: n, x: this.cursors[n], color: CURSOR_COLORS[n] }));
  }

  async exportPng() {
    const u = this.handle.plot();
    if (!u) return;
    download(`vcmrig-${this.name}-${this.stamp()}.png`, await pngBlob(u, { title: this.title(), cursors: this._cursorList() }));
  }

  exportSvg() {
    const u = this.handle.plot();
    if (!u) return;
    download(`vcmrig-${this.name}-${this.stamp()}.svg`, new Blob([svgText(u, { title: this.title(), cursors: this._cursorList() })], { type: "image/svg+xml" }));
  }

  exportCsv() {
    const data = this.handle.csv();
    if (!data || !data.rows.length) {
      toast("warn", `${this.title()}: no data in the visible window`);
      return;
    }
    download(`vcmrig-${this.name}-${this.stamp()}.csv`, new Blob([csvText(data.header, data.rows)], { type: "text/csv" }));
    toast("ok", `${this.title()}: ${data.rows.length} rows exported (SI)`, { timeout: 2500 });
  }

  // ---------------------------------------------------------------- cursors
  toggle(on = !this.enabled) {
    this.enabled = on;
    this.cursorBtn.setAttribute("aria-pressed", String(on));
    this.figure.dataset.cursors = String(on);
    if (!on) this.cursors = { A: null, B: null };
    this._place();
  }

  // (Re)attach to the chart's current uPlot (charts rebuilt on new data call this again).
  bind(u) {
    if (this.plot === u) return;
    this.plot = u;
    this.lines = {};
    if (!u) return;
    const over = u.over;
    let down = null;
    over.addEventListener("mousedown", (ev) => (down = [ev.clientX, ev.clientY]));
    over.addEventListener("click", (ev) => {
      if (!this.enabled || !down || Math.hypot(ev.clientX - down[0], ev.clientY - down[1]) > 3) return;
      const x = u.posToVal(ev.clientX - over.getBoundingClientRect().left, "x");
      this.click(x);
    });
    for (const name of ["A", "B"]) {
      const line = document.createElement("div");
      line.className = "cursor-line hidden";
      line.dataset.cursor = name;
      line.style.setProperty("--c", CURSOR_COLORS[name]);
      line.title = `cursor ${name}: drag to move`;
      line.appendChild(Object.assign(document.createElement("span"), { textContent: name }));
      line.addEventListener("pointerdown", (ev) => {
        ev.preventDefault();
        ev.stopPropagation();
        line.setPointerCapture(ev.pointerId);
        const move = (e) => this.set(name, u.posToVal(e.clientX - over.getBoundingClientRect().left, "x"));
        const up = () => {
          line.removeEventListener("pointermove", move);
          line.removeEventListener("pointerup", up);
        };
        line.addEventListener("pointermove", move);
        line.addEventListener("pointerup", up);
      });
      line.addEventListener("mousedown", (ev) => ev.stopPropagation());
      over.appendChild(line);
      this.lines[name] = line;
    }
    u.hooks.draw = [...(u.hooks.draw || []), () => this._place()];
    this._place();
  }

  click(x) {
    if (this.cursors.A === null) this.set("A", x);
    else if (this.cursors.B === null) this.set("B", x);
    else this.set(Math.abs(x - this.cursors.A) <= Math.abs(x - this.cursors.B) ? "A" : "B", x);
  }

  set(name, x) {
    if (!Number.isFinite(x)) return;
    if (!this.enabled) this.toggle(true);
    this.cursors[name] = x;
    this._place();
  }

  // Position the lines (called on every redraw of the chart: nothing to do while off, and no
  // layout reads, so a live chart's frame pays nothing for the tools).
  _place() {
    const u = this.plot;
    if (!this.enabled) {
      if (this._visible !== false) {
        for (const line of Object.values(this.lines)) line.classList.add("hidden");
        this.readout.classList.add("hidden");
        this._visible = false;
      }
      return;
    }
    this._visible = true;
    const width = u ? u.bbox.width / (u.ctx.canvas.width / u.width || 1) : 0;
    for (const name of ["A", "B"]) {
      const line = this.lines[name];
      if (!line) continue;
      const x = this.cursors[name];
      const px = x === null || !u ? NaN : u.valToPos(x, "x");
      const show = Number.isFinite(px) && px >= 0 && px <= width;
      line.classList.toggle("hidden", !show);
      if (show) line.style.left = `${px}px`;
    }
    this._readout();
  }

  // y of series i at x, as shown
  _value(i, x) {
    if (this.handle.value) return this.handle.value(i, x);
    const u = this.plot;
    const j = nearest(u.data[0], x);
    return j < 0 ? null : u.data[i][j];
  }

  _readout() {
    const el = this.readout;
    const { A, B } = this.cursors;
    el.classList.remove("hidden");
    if (!this.plot) return;
    const u = this.plot;
    const xKind = this.handle.xKind || "clock";
    const xUnit = xKind === "time" ? unit("time") : xKind === "frequency" ? "Hz" : "s";
    // Δx in SI seconds (the duration axis shows the page's time unit)
    const toSec = xKind === "time" ? 1 / factor("time") : 1;
    el.dataset.a = A === null ? "" : String(A);
    el.dataset.b = B === null ? "" : String(B);
    const parts = [];
    if (A !== null) parts.push(`A: ${num(A, 7)} ${xUnit}`);
    if (B !== null) parts.push(`B: ${num(B, 7)} ${xUnit}`);
    let rows = [];
    if (A !== null && B !== null) {
      const dx = B - A;
      if (xKind === "frequency") {
        parts.push(`Δf = ${num(dx, 5)} Hz`);
        el.dataset.dt = "";
      } else {
        const dt = dx * toSec;
        el.dataset.dt = String(dt);
        parts.push(`Δt = ${num(dt * factor("time"), 5)} ${unit("time")}`, `1/Δt = ${num(1 / dt, 5)} Hz`);
      }
    } else {
      el.dataset.dt = "";
    }
    if (A === null && B === null) parts.push("click in the chart to set cursor A, then B; drag a line to move it");
    const yUnit = u.axes[1]?.label || "";
    u.series.forEach((s, i) => {
      if (i === 0 || !s.show || this.handle.skip?.(i)) return;
      const ya = A === null ? null : this._value(i, A);
      const yb = B === null ? null : this._value(i, B);
      rows.push([s.label, ya, yb, ya !== null && yb !== null && ya !== undefined && yb !== undefined ? yb - ya : null]);
    });
    const key = JSON.stringify([parts, rows]);
    if (key === this._last) return;
    this._last = key;
    const td = (t, cls) => Object.assign(document.createElement("td"), { textContent: t, className: cls || "" });
    const table = document.createElement("table");
    const head = document.createElement("tr");
    for (const t of ["series", "y(A)", "y(B)", "Δy = y(B) − y(A)"]) head.appendChild(Object.assign(document.createElement("th"), { textContent: t }));
    table.appendChild(head);
    rows = rows.slice(0, 12);
    for (const [label, ya, yb, dy] of rows) {
      const tr = document.createElement("tr");
      tr.append(td(label, "l"), td(num(ya, 6)), td(num(yb, 6)), td(num(dy, 6)));
      tr.dataset.series = label;
      tr.dataset.dy = dy === null ? "" : String(dy);
      table.appendChild(tr);
    }
    el.replaceChildren(Object.assign(document.createElement("div"), { className: "cursor-x", textContent: parts.join(" · ") }), table);
    if (yUnit) table.title = `y in ${yUnit}`;
  }
}
