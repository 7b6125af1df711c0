// Signal picker: any numeric field of any telemetry stream (controller/status rows, rig/state rows,
// estimator/params/<name>, rig/truth) on extra live charts, one chart per quantity (signals of the
// same unit share one). The choice is kept in localStorage; the page subscribes to the WebSocket
// channels the chosen fields travel in (docs/API.md). Strings and ids (state, move_id, fault,
// params_source, health, reason, epoch) are not plotted.
/* global uPlot */
import { Buffer, COLORS, autoSize, decimate, SYNC_KEY } from "./charts.js";
import { $, h } from "./dom.js";
import { toast } from "./feedback.js";
import { ChartTools } from "./tools.js";
import { factor, onChange, siUnit, ticks, unit } from "./units.js";

// [field, WebSocket channel, units kind, what]
const STATUS = [
  ["y", "position", "length", "measured position used"],
  ["r", "reference", "length", "reference position"],
  ["v_ref", "reference", "velocity", "reference velocity"],
  ["a_ref", "reference", "acceleration", "reference acceleration"],
  ["error", "error", "error", "tracking error r − y"],
  ["u", "command", "voltage", "command"],
  ["saturated", "command", "flag", "command clipped"],
  ["u_pid", "pid", "voltage", "PID part"],
  ["u_p", "pid", "voltage", "P part"],
  ["u_i", "pid", "voltage", "I part"],
  ["u_d", "pid", "voltage", "D part"],
  ["u_ff", "feedforward", "voltage", "feedforward"],
  ["u_ff_inertia", "feedforward", "voltage", "feedforward, inertia"],
  ["u_ff_viscous", "feedforward", "voltage", "feedforward, viscous"],
  ["u_ff_coulomb", "feedforward", "voltage", "feedforward, Coulomb"],
  ["K", "model", "gain", "feedforward model gain in use"],
  ["Tm", "model", "time", "feedforward model time constant in use"],
  ["coulomb_volts", "model", "voltage", "Coulomb level in use"],
  ["command_age", "servo", "samples", "k − 1 − ck: lateness of the applied command"],
  ["degraded", "servo", "flag", "feedforward on stale parameters"],
];
const RIG = [
  ["y", "rig", "length", "measured position y(k)"],
  ["u", "rig", "voltage", "command applied over [t_k, t_k+1)"],
  ["flags", "rig", "bits", "hold 1, watchdog 2, estop 4, saturated 8, lockstep 16, waiting 32, end stop 64, hardware 128"],
  ["ck", "rig", "index", "sample index of the command applied"],
  ["tw", "rig", "wall", "wall clock of the tick"],
];
const PARAMS = [
  ["m", "mass", "moving mass"],
  ["b", "damping", "viscous friction"],
  ["K", "gain", "model gain"],
  ["Tm", "time", "time constant"],
  ["coulomb", "force", "Coulomb friction"],
  ["coulomb_volts", "voltage", "Coulomb level as a command"],
  ["valid", "flag", "physical parameters plausible"],
  ["excited", "flag", "excitation monitor"],
  ["sigma_m", "mass", "1σ of m"],
  ["sigma_b", "damping", "1σ of b"],
  ["sigma_K", "gain", "1σ of K"],
  ["sigma_Tm", "time", "1σ of Tm"],
  ["sigma_coulomb", "force", "1σ of the Coulomb level"],
  ["a1", "ratio", "θ: a1"],
  ["a2", "ratio", "θ: a2"],
  ["b1", "plantb", "θ: b1"],
  ["b2", "plantb", "θ: b2"],
  ["Ts", "time", "estimator period"],
  ["updates", "count", "estimator updates"],
  ["apply_k", "index", "sample the controller applies it at"],
  ["idle_k", "index", "first sample at rest (−1: excited)"],
  ...[0, 1, 2, 3, 4].map((i) => [`P${i}`, "ratio", `covariance P[${i},${i}] (estimator units)`]),
].map(([f, kind, what]) => [f, "params", kind, what]);
const TRUTH = [
  ["m", "mass", "moving mass"],
  ["b", "damping", "viscous friction"],
  ["coulomb", "force", "mean Coulomb level"],
  ["coulomb_pos", "force", "Coulomb level, v > 0"],
  ["coulomb_neg", "force", "Coulomb level, v < 0"],
  ["breakaway_pos", "force", "breakaway, + direction"],
  ["breakaway_neg", "force", "breakaway, − direction"],
  ["K", "gain", "model gain"],
  ["Tm", "time", "time constant"],
  ["position", "length", "true position"],
  ["velocity", "velocity", "true velocity"],
  ["disturbance", "force", "disturbance force"],
].map(([f, kind, what]) => [f, "truth", kind, what]);

export const STREAMS = { status: ["controller/status", STATUS], rig: ["rig/state", RIG], truth: ["rig/truth", TRUTH], params: ["estimator/params", PARAMS] };
const KEY = "vcmrig.signals";

// "status.u_p", "rig.flags", "truth.velocity", "params/default.sigma_m" -> its description
export function parseSignal(id) {
  const m = /^(status|rig|truth|params\/([A-Za-z0-9_.-]+))\.([A-Za-z0-9_]+)$/.exec(id);
  if (!m) return null;
  const stream = m[2] ? "params" : m[1];
  const row = STREAMS[stream][1].find((r) => r[0] === m[3]);
  if (!row) return null;
  const [field, channel, kind, what] = row;
  const title = m[2] ? `estimator/params/${m[2]}` : STREAMS[stream][0];
  return { id, stream, estimator: m[2] ?? null, field, channel, kind, what, label: `${title} ${field}` };
}

// x and y columns of a signal in one telemetry frame
function columns(sig, f) {
  let src;
  if (sig.stream === "status") return [f.t, f[sig.channel]?.[sig.field]];
  if (sig.stream === "params") src = f.params?.[sig.estimator];
  else src = f[sig.stream];
  return src ? [src.t, src[sig.field]] : [null, null];
}

// y range of at least 1e-3 of the values' magnitude (a held estimate is not blown up to noise)
function relativeRange(u, min, max) {
  if (min === null || max === null || !Number.isFinite(min) || !Number.isFinite(max)) return [-1, 1];
  const mid = (min + max) / 2;
  const span = Math.max(max - min, Math.abs(mid) * 1e-3, 1e-12);
  return [mid - span * 0.56, mid + span * 0.56];
}

// [[x, y], ...] -> [x, y1, y2, ...] on the union of the x values (gaps: undefined).
function joinTables(tables) {
  const ok = tables.filter((t) => t[0].length);
  if (!ok.length) return [[], ...tables.map(() => [])];
  const joined = uPlot.join(ok);
  let c = 1;
  return [joined[0], ...tables.map((t) => (t[0].length ? joined[c++] : joined[0].map(() => null)))];
}

// One chart of several signals of the same quantity; each signal keeps its own full-rate buffer
// (streams have their own clocks: dense status and rig rows, sparse params and truth), joined on
// x for drawing (uPlot.join) after min/max decimation.
class SignalChart {
  constructor(el, kind, signals, onZoom) {
    this.el = el;
    this.yKind = kind;
    this.signals = signals;
    this.series = signals.map((s) => ({ label: s.label }));
    this._key = "";
    const width = Math.max(200, el.clientWidth || 400);
    this.plot = new uPlot(
      {
        width,
        height: 150,
        pxAlign: 0,
        legend: { live: true },
        cursor: { sync: { key: SYNC_KEY, setSeries: false }, drag: { x: true, y: false, setScale: false } },
        scales: { x: { time: false }, y: { range: relativeRange } },
        axes: [
          { label: "t [s]", labelSize: 14, size: 30, font: "11px sans-serif", labelFont: "11px sans-serif" },
          { label: unit(kind), labelSize: 14, size: autoSize, values: ticks, font: "11px sans-serif", labelFont: "11px sans-serif" },
        ],
        series: [{ label: "t" }, ...signals.map((s, i) => ({ label: s.label, stroke: COLORS[i % COLORS.length], width: 1.25, spanGaps: true, points: { show: false } }))],
        hooks: {
          setSelect: [
            (u) => {
              if (u.select.width > 2) {
                const x0 = u.posToVal(u.select.left, "x");
                const x1 = u.posToVal(u.select.left + u.select.width, "x");
                u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
                onZoom(x0, x1);
              }
            },
          ],
        },
      },
      [[], ...signals.map(() => [])],
      el,
    );
    this.plot.root.setAttribute("role", "img");
    this.plot.root.setAttribute("aria-label", `Signals in ${siUnit(kind)}`);
    this._ro = new ResizeObserver(() => {
      const w = Math.floor(el.clientWidth);
      if (w > 50 && Math.abs(w - this.plot.width) > 1) {
        this.plot.setSize({ width: w, height: 150 });
        this._key = "";
      }
    });
    this._ro.observe(el);
  }

  setUnits() {
    this.plot.axes[1].label = unit(this.yKind);
    this._key = "";
  }

  clear() {
    for (const s of this.signals) s.buf.clear();
  }

  render(x0, x1) {
    const key = `${x0}|${x1}|${this.plot.width}|${this.signals.map((s) => s.buf.version).join(",")}`;
    if (key === this._key) return false;
    this._key = key;
    if (!Number.isFinite(x0) || !Number.isFinite(x1)) return false;
    const k = factor(this.yKind);
    const tables = this.signals.map((s) => {
      const b = s.buf;
      const i0 = Math.max(0, b.indexOf(x0) - 1);
      const i1 = Math.min(b.len, b.indexOf(x1 + 1e-9) + 1);
      return decimate(b, i0, i1, Math.max(100, this.plot.width), [k]);
    });
    const data = joinTables(tables);
    this.plot.batch(() => {
      this.plot.setData(data, false);
      this.plot.setScale("x", { min: x0, max: x1 });
    });
    return true;
  }

  csv() {
    const { min, max } = this.plot.scales.x;
    const tables = this.signals.map((s) => {
      const b = s.buf;
      const i0 = b.indexOf(min);
      const i1 = b.indexOf(max + 1e-9);
      return [Array.from(b.x.subarray(i0, i1)), Array.from(b.ys[0].subarray(i0, i1), (v) => (Number.isNaN(v) ? null : v))];
    });
    const [xs, ...cols] = joinTables(tables);
    const header = ["t [s]", ...this.signals.map((s) => `${s.stream === "params" ? `params/${s.estimator}` : s.stream}.${s.field} [${siUnit(s.kind)}]`)];
    return { header, rows: xs.map((x, i) => [x, ...cols.map((col) => col[i])]) };
  }

  value(i, x) {
    const b = this.signals[i - 1].buf;
    if (!b.len) return null;
    let j = Math.min(b.len - 1, b.indexOf(x));
    if (j > 0 && Math.abs(b.x[j - 1] - x) < Math.abs(b.x[j] - x)) j--;
    const v = b.ys[0][j];
    return Number.isNaN(v) ? null : v * factor(this.yKind);
  }

  destroy() {
    this._ro.disconnect();
    this.plot.destroy();
  }
}

export class SignalsPanel {
  constructor(app) {
    this.app = app;
    this.signals = []; // {id, ..., buf}
    this.charts = []; // SignalChart per kind
    this.tools = new Map(); // kind -> ChartTools (kept across rebuilds)
    this._estimators = "";
    $("sig-stream").addEventListener("change", () => this._fields());
    $("btn-sig-add").addEventListener("click", () => this.add(this._chosen()));
    this._streams();
    let saved = [];
    try {
      saved = JSON.parse(localStorage.getItem(KEY) || "[]");
    } catch {
      saved = [];
    }
    for (const id of Array.isArray(saved) ? saved : []) this.add(id, { save: false, quiet: true });
    onChange(() => {
      for (const c of this.charts) c.setUnits();
      this._list();
    });
  }

  channels() {
    return [...new Set(this.signals.map((s) => s.channel))];
  }

  _streams() {
    const sel = $("sig-stream");
    const names = this.app.charts.estimators;
    const key = names.join(",");
    if (sel.options.length && key === this._estimators) return;
    this._estimators = key;
    const before = sel.value;
    sel.replaceChildren(
      h("option", { value: "status", text: "controller/status" }),
      h("option", { value: "rig", text: "rig/state" }),
      h("option", { value: "truth", text: "rig/truth (emulator)" }),
      ...names.map((n) => h("option", { value: `params/${n}`, text: `estimator/params/${n}` })),
    );
    if ([...sel.options].some((o) => o.value === before)) sel.value = before;
    this._fields();
  }

  _fields() {
    const stream = $("sig-stream").value.startsWith("params/") ? "params" : $("sig-stream").value;
    const sel = $("sig-field");
    sel.replaceChildren(...STREAMS[stream][1].map(([f, , kind, what]) => h("option", { value: f, text: `${f} [${siUnit(kind)}] — ${what}` })));
  }

  _chosen() {
    return `${$("sig-stream").value}.${$("sig-field").value}`;
  }

  add(id, { save = true, quiet = false } = {}) {
    const sig = parseSignal(id);
    if (!sig) {
      if (!quiet) toast("error", `Unknown signal ${id}`);
      return;
    }
    if (this.signals.some((s) => s.id === id)) {
      if (!quiet) toast("warn", `${sig.label} is already plotted`);
      return;
    }
    sig.buf = new Buffer(1, 4096);
    this.signals.push(sig);
    this._changed(save);
    if (!quiet) toast("ok", `Plotting ${sig.label}`, { timeout: 2000 });
  }

  remove(id) {
    this.signals = this.signals.filter((s) => s.id !== id);
    this._changed(true);
  }

  _changed(save) {
    if (save) {
      try {
        localStorage.setItem(KEY, JSON.stringify(this.signals.map((s) => s.id)));
      } catch {
        /* private mode */
      }
    }
    this._rebuild();
    this._list();
    this.app.updateChannels();
  }

  _list() {
    $("sig-list").replaceChildren(
      ...this.signals.map((s) =>
        h(
          "li",
          { "data-signal": s.id },
          h("span", { text: `${s.label} [${unit(s.kind)}]`, title: s.what }),
          h("button", { type: "button", class: "linkish", text: "✕", "aria-label": `Remove ${s.label}`, onclick: () => this.remove(s.id) }),
        ),
      ),
    );
  }

  _rebuild() {
    const live = this.app.charts;
    for (const c of this.charts) c.destroy();
    live.extras = live.extras.filter((c) => !this.charts.includes(c));
    this.charts = [];
    const box = $("sig-charts");
    const kinds = [...new Set(this.signals.map((s) => s.kind))];
    for (const fig of [...box.children]) if (!kinds.includes(fig.dataset.kind)) fig.remove();
    for (const kind of kinds) {
      let fig = box.querySelector(`figure[data-kind="${kind}"]`);
      if (!fig) {
        fig = h("figure", { "data-kind": kind }, h("figcaption", {}, "Signals [", h("span", { "data-unit": kind, text: unit(kind) }), "]"), h("div", { class: "chart" }));
        box.appendChild(fig);
      }
      const el = fig.querySelector(".chart");
      el.replaceChildren();
      const chart = new SignalChart(el, kind, this.signals.filter((s) => s.kind === kind), (x0, x1) => live.zoom(x0, x1));
      this.charts.push(chart);
      live.extras.push(chart);
      let t = this.tools.get(kind);
      if (!t || !t.figure.isConnected) {
        t = new ChartTools(fig, { name: `signals-${kind}`, plot: () => t.chart.plot, csv: () => t.chart.csv(), value: (i, x) => t.chart.value(i, x) });
        this.tools.set(kind, t);
      }
      t.chart = chart;
      t.bind(chart.plot);
    }
    live._dirty = true;
  }

  ingest(frame) {
    if (this.app.charts.estimators.join(",") !== this._estimators) this._streams();
    for (const s of this.signals) {
      const [xs, ys] = columns(s, frame);
      if (xs && xs.length && ys) s.buf.pushColumns(xs, [ys]);
    }
  }
}
