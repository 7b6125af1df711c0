// Live charts: reference vs measured position, tracking error, control effort (PID and
// feedforward parts) and parameter convergence (m, b, K, Tm per estimator, truth overlaid).
import { COLORS, StreamChart, SYNC_KEY, TRUTH_COLOR } from "./charts.js";
import { ChartTools } from "./tools.js";
import { factor, onChange, unit } from "./units.js";

// sig: the one-sigma field of estimator-params; kind: its vcmrig units kind; minSpan [SI]; phys:
// the axis limits [SI] when the truth is not known (a real rig), so that one wild estimate
// cannot rescale the chart.
const PARAMS = [
  { key: "m", sig: "sigma_m", el: "ch-m", kind: "mass", digits: 4, minSpan: 0.05, phys: [0, 10] },
  { key: "b", sig: "sigma_b", el: "ch-b", kind: "damping", digits: 3, minSpan: 0.5, phys: [-10, 200] },
  { key: "K", sig: "sigma_K", el: "ch-K", kind: "gain", digits: 5, minSpan: 0.005, phys: [0, 1] },
  { key: "Tm", sig: "sigma_Tm", el: "ch-Tm", kind: "time", digits: 3, minSpan: 0.5e-3, phys: [0, 0.1] },
];

// The chart's figure gets the export / cursor tools; its handle follows re-created plots.
function tools(chart, name, xKind = "clock") {
  const fig = chart.el.closest("figure");
  const t = new ChartTools(fig, { name, xKind, plot: () => t.chart.plot, csv: () => t.chart.csv(), value: (i, x) => t.chart.value(i, x), skip: (i) => t.chart.series[i - 1]?.band });
  t.chart = chart;
  t.bind(chart.plot);
  return t;
}

export class LiveCharts {
  constructor() {
    this.windowS = 5;
    this.paused = false;
    this.view = null; // null: follow the newest sample; {x0, x1}: frozen (paused or zoomed)
    this.estimators = [];
    this.lastParams = {}; // name -> {m, b, K, Tm}
    this.lastTruth = null;
    this.samples = 0;
    this.frames = 0;
    this.lastT = NaN;
    this.renders = 0;
    this._dirty = true;
    const onZoom = (x0, x1) => this.zoom(x0, x1);
    this.position = new StreamChart({
      el: document.getElementById("ch-position"),
      yKind: "length",
      ariaLabel: "Reference and measured position",
      sync: SYNC_KEY,
      onZoom,
      digits: 4,
      minSpan: 1e-5,
      series: [
        { label: "reference r", field: "status.r", stroke: "#d84315", dash: [6, 3], width: 1.5 },
        { label: "measured y", field: "status.y", stroke: "#1f5fbf", width: 1.25 },
      ],
    });
    this.error = new StreamChart({
      el: document.getElementById("ch-error"),
      yKind: "error",
      ariaLabel: "Tracking error",
      sync: SYNC_KEY,
      onZoom,
      digits: 2,
      minSpan: 1e-6,
      series: [{ label: "r − y", field: "status.error", stroke: "#6a1b9a" }],
    });
    this.effort = new StreamChart({
      el: document.getElementById("ch-effort"),
      yKind: "voltage",
      ariaLabel: "Control effort split into PID and feedforward",
      sync: SYNC_KEY,
      onZoom,
      minSpan: 0.2,
      series: [
        { label: "u", field: "status.u", stroke: "#111111", width: 1.5 },
        { label: "PID", field: "status.u_pid", stroke: "#1f5fbf" },
        { label: "ff", field: "status.u_ff", stroke: "#2e7d32" },
        { label: "ff·a", field: "status.u_ff_inertia", stroke: "#00838f", dash: [4, 3], show: false },
        { label: "ff·v", field: "status.u_ff_viscous", stroke: "#ef6c00", dash: [4, 3], show: false },
        { label: "ff·Fc", field: "status.u_ff_coulomb", stroke: "#5d4037", dash: [4, 3], show: false },
      ],
    });
    this.streams = [this.position, this.error, this.effort];
    this.extras = []; // other charts following the live view (signal picker): render(x0, x1), clear()
    this.paramCharts = {};
    this.tools = { position: tools(this.position, "position"), error: tools(this.error, "error"), effort: tools(this.effort, "effort") };
    this._onZoom = onZoom;
    this.setEstimators([]);
    onChange(() => {
      for (const c of this.allCharts()) c.setUnits?.();
      this._dirty = true;
    });
    this._raf = this._raf.bind(this);
    requestAnimationFrame(this._raf);
  }

  setEstimators(names) {
    const list = [...new Set(names)].sort();
    const same = list.length === this.estimators.length && list.every((n) => this.estimators.includes(n));
    if (same && Object.keys(this.paramCharts).length) return;
    this.estimators = list;
    for (const p of PARAMS) {
      const old = this.paramCharts[p.key];
      if (old) old.destroy();
      const el = document.getElementById(p.el);
      el.replaceChildren();
      this.paramCharts[p.key] = new StreamChart({
        el,
        yKind: p.kind,
        yLabel: () => `${p.key} [${unit(p.kind)}]`,
        ariaLabel: `Estimated ${p.key} per estimator with the emulator's truth`,
        sync: SYNC_KEY,
        onZoom: this._onZoom,
        height: p.key === "m" ? 140 : 118,
        minSpan: p.minSpan,
        clip: () => {
          const f = factor(p.kind);
          const t = this.lastTruth ? this.lastTruth[p.key] : null;
          if (!Number.isFinite(t) || t === 0) return [p.phys[0] * f, p.phys[1] * f];
          const a = Math.abs(t) * f;
          return [Math.min(0, t * f) - a, Math.max(0, t * f) + 2 * a];
        },
        digits: p.digits,
        points: false,
        // estimators, truth, then the +sigma and -sigma edges of each estimator's band (appended
        // so that the estimator and truth columns keep their indices)
        series: [
          ...list.map((n, i) => ({ label: n, field: `params/${n}.${p.key}`, stroke: COLORS[i % COLORS.length], width: 1.5 })),
          { label: "truth", field: `truth.${p.key}`, stroke: TRUTH_COLOR, dash: [5, 4], width: 1.5 },
          ...["+σ", "−σ"].flatMap((sgn) =>
            list.map((n, i) => ({ label: `${n} ${sgn}`, field: `params/${n}.${p.key}${sgn === "+σ" ? "+" : "-"}sigma_${p.key}`, stroke: `${COLORS[i % COLORS.length]}55`, width: 0.5, band: true })),
          ),
        ],
        bands: list.map((_, i) => ({ series: [list.length + 2 + i, 2 * list.length + 2 + i], fill: `${COLORS[i % COLORS.length]}22` })),
      });
      if (this.tools[p.key]) {
        this.tools[p.key].chart = this.paramCharts[p.key];
        this.tools[p.key].bind(this.paramCharts[p.key].plot);
      } else {
        this.tools[p.key] = tools(this.paramCharts[p.key], p.key);
      }
    }
    this._rest = "";
    this._dirty = true;
  }

  // "at rest" marker: estimators whose excitation monitor holds the last excited estimate.
  _markRest() {
    const rest = this.estimators.filter((n) => this.lastParams[n] && this.lastParams[n].excited === 0);
    const key = rest.join(",");
    if (key === this._rest) return;
    this._rest = key;
    const el = document.getElementById("params-rest");
    if (el) {
      el.dataset.rest = key;
      el.textContent = rest.length ? `at rest (last excited estimate held): ${rest.join(", ")}` : "";
    }
    for (const p of PARAMS) {
      const rows = this.paramCharts[p.key].plot.root.querySelectorAll(".u-legend .u-series .u-label");
      this.estimators.forEach((n, i) => {
        const lab = rows[i + 1];
        if (lab) lab.textContent = rest.includes(n) ? `${n} (at rest)` : n;
      });
    }
  }

  allCharts() {
    return [...this.streams, ...Object.values(this.paramCharts), ...this.extras];
  }

  // The x window shown: [x0, x1] (follows the newest sample unless paused or zoomed).
  window() {
    return this.view ? [this.view.x0, this.view.x1] : [this.lastT - this.windowS, this.lastT];
  }

  clear() {
    for (const c of this.allCharts()) c.clear ? c.clear() : c.buf.clear();
    this._dirty = true;
  }

  setWindow(s) {
    this.windowS = s;
    if (this.view) this.view = { x0: this.view.x1 - s, x1: this.view.x1 };
    this._dirty = true;
  }

  _setPausedUi(on) {
    const btn = document.getElementById("btn-pause");
    btn.setAttribute("aria-pressed", String(on));
    btn.textContent = on ? "Resume" : "Pause";
    document.getElementById("charts-panel").dataset.paused = String(on);
  }

  pause(on) {
    this.paused = on;
    this.view = on ? { x0: this.lastT - this.windowS, x1: this.lastT } : null;
    this._setPausedUi(on);
    this._dirty = true;
  }

  zoom(x0, x1) {
    if (!(x1 > x0)) return;
    this.paused = true;
    this.view = { x0, x1 };
    this._setPausedUi(true);
    this._dirty = true;
  }

  live() {
    this.pause(false);
  }

  // Fill the parameter charts with the API's live buffer (GET /api/params/history, last
  // api.live_buffer_s) so a freshly opened page shows the recent convergence.  The truth is only
  // known from the live stream, so the prefilled part has no truth line.
  prefill(histories) {
    const names = this.estimators;
    const events = [];
    for (const [name, h] of Object.entries(histories)) {
      const i = names.indexOf(name);
      if (i < 0 || !h || !h.t) continue;
      for (let j = 0; j < h.t.length; j++) if (h.t[j] !== null) events.push([h.t[j], i, j, h]);
    }
    if (!events.length) return 0;
    events.sort((a, b) => a[0] - b[0]);
    const held = names.map(() => ({}));
    const xs = [];
    const cols = Object.fromEntries(PARAMS.map((p) => [p.key, names.map(() => [])]));
    for (const [t, i, j, h] of events) {
      for (const p of PARAMS) held[i][p.key] = h[p.key][j];
      if (xs.length && t <= xs[xs.length - 1]) xs.pop(); // same time: keep the last
      else for (const p of PARAMS) for (const c of cols[p.key]) c.push(null);
      xs.push(t);
      const n = xs.length - 1;
      for (const p of PARAMS) names.forEach((_, s) => (cols[p.key][s][n] = held[s][p.key] ?? null));
    }
    for (const p of PARAMS) {
      const truth = xs.map(() => null); // the truth is only known from the live stream
      this.paramCharts[p.key].buf.prependColumns(xs, [...cols[p.key], truth]);
    }
    if (!Object.keys(this.lastParams).length) this.lastParams = Object.fromEntries(names.map((n, s) => [n, held[s]]));
    this._dirty = true;
    return xs.length;
  }

  // One telemetry frame (see api/hub.py for the format).
  ingest(frame) {
    this.frames++;
    const t = frame.t || [];
    const n = t.length;
    if (n) {
      this.samples += n;
      this.lastT = t[n - 1];
      const pos = frame.position || {};
      const ref = frame.reference || {};
      const err = frame.error || {};
      const cmd = frame.command || {};
      const pid = frame.pid || {};
      const ff = frame.feedforward || {};
      this.position.buf.pushColumns(t, [ref.r, pos.y]);
      this.error.buf.pushColumns(t, [err.error]);
      this.effort.buf.pushColumns(t, [cmd.u, pid.u_pid, ff.u_ff, ff.u_ff_inertia, ff.u_ff_viscous, ff.u_ff_coulomb]);
    }
    // parameters: sample-and-hold of each estimator's newest value on the frame's clock
    const params = frame.params || {};
    let newNames = false;
    for (const [name, cols] of Object.entries(params)) {
      if (!this.estimators.includes(name)) newNames = true;
      const len = (cols.t || cols.k || []).length;
      if (!len) continue;
      const last = {};
      for (const p of PARAMS) {
        last[p.key] = (cols[p.key] || [])[len - 1];
        last[p.sig] = (cols[p.sig] || [])[len - 1];
      }
      last.excited = (cols.excited || [])[len - 1];
      this.lastParams[name] = last;
      if (Number.isNaN(this.lastT) && cols.t) this.lastT = cols.t[len - 1];
    }
    if (newNames) this.setEstimators([...this.estimators, ...Object.keys(params).filter((nm) => !this.estimators.includes(nm))]);
    if (Object.keys(params).length) this._markRest();
    const truth = frame.truth;
    if (truth && (truth.t || []).length) {
      const i = truth.t.length - 1;
      this.lastTruth = { m: truth.m[i], b: truth.b[i], K: truth.K[i], Tm: truth.Tm[i] };
      if (Number.isNaN(this.lastT)) this.lastT = truth.t[i];
    }
    const tp = n ? t[n - 1] : this.lastT;
    if (!Number.isNaN(tp) && (Object.keys(params).length || truth)) {
      for (const p of PARAMS) {
        const row = this.estimators.map((nm) => {
          const v = this.lastParams[nm] ? this.lastParams[nm][p.key] : null;
          return v ?? null;
        });
        row.push(this.lastTruth ? this.lastTruth[p.key] ?? null : null);
        for (const sgn of [1, -1]) {
          for (const nm of this.estimators) {
            const lp = this.lastParams[nm];
            const v = lp ? lp[p.key] : null;
            const sd = lp ? lp[p.sig] : null;
            row.push(Number.isFinite(v) && Number.isFinite(sd) ? v + sgn * sd : null);
          }
        }
        const buf = this.paramCharts[p.key].buf;
        if (!buf.len || tp > buf.lastX()) buf.pushRow(tp, row);
      }
    }
  }

  _raf() {
    requestAnimationFrame(this._raf);
    if (document.hidden) return;
    if (this.paused && !this._dirty) return;
    const [x0, x1] = this.window();
    let drew = false;
    for (const c of this.allCharts()) drew = c.render(x0, x1) || drew;
    this._dirty = false;
    if (drew) this.renders++;
  }
}
