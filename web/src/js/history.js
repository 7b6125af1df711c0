// History: every recorded move with its metrics and the configuration it ran with (sortable,
// filterable by configuration); open one for its full-rate traces (from the CSV export); tick two
// to compare (overlaid traces, metric deltas, configuration differences); CSV / .rrd downloads.
import { get } from "./api.js";
import { getToken } from "./auth.js";
import { COLORS, destroyChart, staticChart } from "./charts.js";
import { configLabel, diffTable, shortHash } from "./configs.js";
import { $, h } from "./dom.js";
import { toast } from "./feedback.js";
import { SpectrumChart, describe, errorSpectrum } from "./spectrum.js";
import { ChartTools } from "./tools.js";
import { factor, fmt, num, onChange, siUnit, unit } from "./units.js";

// [key, header, getter(move) -> number|string, units kind (null: text), title]
const COLUMNS = [
  ["id", "Move", (m) => m.id, null, "Move id"],
  ["state", "State", (m) => m.state, null, "Final state"],
  ["created_at", "Time", (m) => m.created_at, null, "When the move was requested"],
  ["target", "Target", (m) => m.request?.target, "length", "Target position"],
  ["profile", "Profile", (m) => m.request?.profile, null, "Profile kind"],
  ["duration", "T", (m) => m.request?.duration, "time", "Move duration"],
  ["rms_error", "RMS e", (m) => m.metrics?.rms_error, "error", "RMS tracking error during the move"],
  ["max_error", "max |e|", (m) => m.metrics?.max_error, "error", "Largest tracking error during the move"],
  ["settling_time", "settle", (m) => m.metrics?.settling_time, "time", "Settling time after the reference stops"],
  ["overshoot_pct", "overshoot", (m) => m.metrics?.overshoot_pct, "percent", "Overshoot in % of the distance"],
  ["final_error", "final e", (m) => m.metrics?.final_error, "error", "y − target at the end of the record"],
  ["rms_u", "RMS u", (m) => m.metrics?.rms_u, "voltage", "RMS command"],
  ["late", "late cmds", (m) => m.metrics?.controller?.late_samples, null, "Samples of the move after which the rig applied a held command (the controller answered late): metrics of such a move describe the host as much as the servo"],
  ["config", "Config", (m) => configLabel(m), null, "Configuration the move ran with: its saved name@version, else its hash"],
  ["recording", "Rec.", (m) => m.recording?.status, null, "Recording status"],
];
const plain = (col) => (col[3] ? `${col[1]} [${unit(col[3])}]` : col[1]);
const shown = (v, kind) => (typeof v === "number" && Number.isFinite(v) ? num(v * factor(kind), 4) : "–");
const METRIC_KEYS = ["rms_error", "max_error", "settling_time", "overshoot_pct", "final_error", "rms_u"];
// the detail charts: [element id, tools name, units kind, series fields]
const CHARTS = [
  ["hch-position", "history-position", "length"],
  ["hch-error", "history-error", "error"],
  ["hch-effort", "history-effort", "voltage"],
];

export function parseCsv(text) {
  const lines = text.split("\n").filter((l) => l.length);
  const header = lines[0].split(",");
  const cols = Object.fromEntries(header.map((name) => [name, new Array(lines.length - 1)]));
  for (let i = 1; i < lines.length; i++) {
    const cells = lines[i].split(",");
    for (let j = 0; j < header.length; j++) {
      const c = cells[j];
      const v = c === undefined || c === "" ? null : Number(c);
      cols[header[j]][i - 1] = Number.isNaN(v) ? null : v;
    }
  }
  return { header, cols, n: lines.length - 1 };
}

export class HistoryPanel {
  constructor(app) {
    this.app = app;
    this.moves = [];
    this.sortKey = "created_at";
    this.sortDir = -1;
    this.selected = new Set();
    this.openId = null;
    this.charts = [];
    this.tables = [];
    this.cache = new Map();
    this.configFilter = "";
    $("btn-hist-refresh").addEventListener("click", () => this.load(true));
    $("hist-config-filter").addEventListener("change", (ev) => {
      this.configFilter = ev.target.value;
      this.selected.clear();
      this.load();
    });
    $("btn-compare").addEventListener("click", () => this.compare());
    this.sets = null; // the moves on the detail charts: [{label, tr}]
    this.tools = CHARTS.map(([id, name], i) => new ChartTools($(id).closest("figure"), { name, xKind: "time", plot: () => this.charts[i], csv: () => this._csv(i) }));
    this.spectrum = new SpectrumChart($("hch-spectrum"), "history-spectrum");
    this._header();
    onChange(() => {
      this._header();
      this.render();
      if (this._shownMoves) this._metricsTable(this._shownMoves);
      if (this.sets) {
        this._clearCharts();
        this._plot(this.sets);
      }
    });
  }

  _header() {
    const tr = h("tr", {}, h("th", { scope: "col", class: "l" }, h("span", { class: "small", text: "Cmp" })));
    for (const [key, label, , kind, title] of COLUMNS) {
      const th = h("th", { scope: "col", "data-key": key, title, class: ["id", "state", "profile", "config", "recording"].includes(key) ? "l" : "" });
      const btn = h("button", { type: "button", title: `Sort by ${title.toLowerCase()}`, onclick: () => this.sortBy(key) });
      if (kind) btn.append(label, h("br"), h("span", { class: "unit", text: unit(kind) }));
      else btn.textContent = label;
      th.appendChild(btn);
      tr.appendChild(th);
    }
    $("hist-table").tHead.replaceChildren(tr);
  }

  sortBy(key) {
    if (this.sortKey === key) this.sortDir = -this.sortDir;
    else {
      this.sortKey = key;
      this.sortDir = key === "created_at" ? -1 : 1;
    }
    this.render();
  }

  visible() {
    return $("tab-history").classList.contains("active");
  }

  load(announce = false) {
    this._latest = this._load(announce);
    return this._latest;
  }

  async _load(announce) {
    clearTimeout(this._timer);
    // loads overlap (tab switch, refresh timer, opening a move): only the newest answer is shown
    // (an older one arriving last would put back a stale list); a superseded caller awaits it
    const seq = (this._loadSeq = (this._loadSeq || 0) + 1);
    try {
      const filter = this.configFilter ? `&config_hash=${this.configFilter}` : "";
      const [r] = await Promise.all([get(`/api/moves?limit=500${filter}`), this._configs()]);
      if (seq !== this._loadSeq) return this._latest;
      this.moves = r.items;
      // refresh while a move or its recording is still open (metrics arrive when it closes)
      const open = r.items.some((m) => !["done", "aborted", "failed"].includes(m.state) || ["pending", "recording"].includes(m.recording?.status));
      if (open && this.visible()) this._timer = setTimeout(() => this.load(), 1000);
      $("hist-count").textContent = `${r.total} recorded${r.items.length > r.total ? `, ${r.items.length - r.total} not (yet) recorded` : ""}`;
      this.render();
      if (announce) toast("ok", `History: ${r.items.length} moves`);
    } catch (err) {
      toast("error", `History unavailable: ${err.message}`);
    }
  }

  render() {
    const col = COLUMNS.find((c) => c[0] === this.sortKey);
    const getter = col ? col[2] : (m) => m.created_at;
    const rows = [...this.moves].sort((a, b) => {
      const va = getter(a);
      const vb = getter(b);
      if (va === vb) return 0;
      if (va === null || va === undefined) return 1;
      if (vb === null || vb === undefined) return -1;
      return (va < vb ? -1 : 1) * this.sortDir;
    });
    for (const th of $("hist-table").tHead.querySelectorAll("th[data-key]")) {
      if (th.dataset.key === this.sortKey) th.setAttribute("aria-sort", this.sortDir > 0 ? "ascending" : "descending");
      else th.removeAttribute("aria-sort");
    }
    const body = $("hist-table").tBodies[0];
    body.replaceChildren();
    if (!rows.length) {
      body.appendChild(h("tr", {}, h("td", { colspan: COLUMNS.length + 1, class: "l muted", text: "No moves yet: start one on the Live tab." })));
    }
    for (const m of rows) {
      const tr = h("tr", { "data-move-id": m.id, class: m.id === this.openId ? "open" : "" });
      const cb = h("input", { type: "checkbox", "aria-label": `Select ${m.id} for comparison` });
      cb.checked = this.selected.has(m.id);
      cb.addEventListener("change", () => {
        if (cb.checked) this.selected.add(m.id);
        else this.selected.delete(m.id);
        while (this.selected.size > 2) this.selected.delete(this.selected.values().next().value);
        this.render();
      });
      tr.appendChild(h("td", { class: "l" }, cb));
      for (const [key, , fn, kind] of COLUMNS) {
        const v = fn(m);
        let text;
        if (key === "created_at") text = v ? new Date(v * 1000).toLocaleTimeString([], { hour12: false }) : "–";
        else if (key === "recording") text = { complete: "✓", incomplete: "partial", pending: "…", recording: "rec", not_recorded: "none" }[v] ?? v ?? "–";
        else if (kind === null) text = v ?? "–";
        else text = shown(v, kind);
        const td = h("td", { class: kind === null ? "l" : "", "data-col": key, "data-value": v ?? "" });
        if (key === "state") td.appendChild(h("span", { class: `state-${v}`, text, title: m.reason || "" }));
        else if (key === "id") td.appendChild(h("button", { type: "button", class: "linkish", text, title: "Open: full-rate traces and metrics", "aria-label": `Open move ${m.id}`, onclick: () => this.open(m.id) }));
        else if (key === "config") {
          td.textContent = text;
          if (m.config_hash) td.title = m.config_hash;
        }
        else td.textContent = text;
        if (key === "late" && v > 0) td.classList.add("late");
        tr.appendChild(td);
      }
      body.appendChild(tr);
    }
    $("btn-compare").disabled = this.selected.size !== 2;
  }

  // The filter's choices: every configuration recorded moves ran with (newest use first).
  async _configs() {
    try {
      const r = await get("/api/configurations/recorded", { timeoutMs: 4000 });
      const keep = this.configFilter;
      const opts = r.items.map((c) => h("option", { value: c.hash, text: `${c.labels.length ? c.labels[c.labels.length - 1] : shortHash(c.hash)} (${c.moves} move${c.moves === 1 ? "" : "s"})` }));
      if (keep && !r.items.some((c) => c.hash === keep)) opts.push(h("option", { value: keep, text: shortHash(keep) }));
      $("hist-config-filter").replaceChildren(h("option", { value: "", text: "every configuration" }), ...opts);
      $("hist-config-filter").value = keep;
    } catch {
      /* the table loads without the filter's choices */
    }
  }

  // The configuration of the open move, or what differs between the two compared.
  async _config(moves) {
    const box = $("hist-config");
    box.replaceChildren();
    box.dataset.state = "";
    const unknown = "not recorded (a move recorded before configurations were kept, or the controller did not answer)";
    if (moves.length === 1) {
      const m = moves[0];
      box.textContent = m.config_hash ? `Configuration: ${configLabel(m)} (${m.config_hash})` : `Configuration: ${unknown}`;
      return;
    }
    const [a, b] = moves;
    if (!a.config_hash || !b.config_hash) {
      box.textContent = `Configuration of ${!a.config_hash ? a.id : b.id}: ${unknown}`;
      return;
    }
    if (a.config_hash === b.config_hash) {
      box.dataset.state = "same";
      box.textContent = `Same configuration: ${configLabel(a)} (${shortHash(a.config_hash)})`;
      return;
    }
    try {
      const d = await get(`/api/configurations/diff?a=hash:${a.config_hash}&b=hash:${b.config_hash}`);
      box.dataset.state = "differ";
      box.append(h("div", { text: `Configurations differ: A = ${configLabel(a)}, B = ${configLabel(b)}` }), diffTable(d, { changedOnly: true, title: "Configuration of A vs B" }));
    } catch (err) {
      box.textContent = `Configurations differ (${shortHash(a.config_hash)} vs ${shortHash(b.config_hash)}); details unavailable: ${err.message}`;
    }
  }

  async traces(m) {
    if (this.cache.has(m.id) && ["done", "aborted", "failed"].includes(m.state) && m.recording?.status !== "recording") return this.cache.get(m.id);
    const token = getToken();
    const res = await fetch(m.links.data_csv, { headers: token ? { Authorization: `Bearer ${token}` } : {} });
    if (!res.ok) {
      let why = `${res.status}`;
      try {
        why = (await res.json()).detail || why;
      } catch {
        /* not json */
      }
      throw new Error(why);
    }
    const csv = parseCsv(await res.text());
    const c = csv.cols;
    const t = c.t || [];
    const period = m.period || (t.length > 1 ? t[1] - t[0] : 1e-3);
    const t0 = m.k_start !== null && m.k_start !== undefined ? m.k_start * period : t[0];
    const pick = (...names) => names.map((n) => c[n]).find((x) => x) || new Array(csv.n).fill(null);
    const tr = {
      n: csv.n,
      t: t.map((x) => (x === null ? null : x - t0)),
      r: pick("status.r"),
      y: pick("status.y", "state.y"),
      e: pick("status.error"),
      u: pick("status.u", "state.u"),
      u_pid: pick("status.u_pid"),
      u_ff: pick("status.u_ff"),
    };
    // keep rows that have the status stream (dense), drop sparse-only rows
    const keep = tr.y.map((v, i) => v !== null && tr.t[i] !== null);
    for (const k of ["t", "r", "y", "e", "u", "u_pid", "u_ff"]) tr[k] = tr[k].filter((_, i) => keep[i]);
    tr.n = tr.t.length;
    this.cache.set(m.id, tr);
    return tr;
  }

  _clearCharts() {
    for (const c of this.charts) destroyChart(c);
    this.charts = [];
    this.tables = [];
    for (const [id] of CHARTS) $(id).replaceChildren();
    this.spectrum.show([]);
    $("hsp-info").textContent = "";
  }

  _downloads(moves) {
    const box = $("hist-downloads");
    box.replaceChildren();
    for (const m of moves) {
      box.appendChild(h("a", { href: m.links.data_csv, download: `move-${m.id}.csv`, class: "button", text: `CSV ${m.id}` }));
      box.appendChild(h("a", { href: m.links.data_rrd, download: `move-${m.id}.rrd`, class: "button", text: `.rrd ${m.id}` }));
    }
  }

  _metricsTable(moves) {
    this._shownMoves = moves;
    const box = $("hist-metrics");
    const head = h("tr", {}, h("th", { class: "l", text: "metric" }), ...moves.map((m) => h("th", { text: m.id })));
    if (moves.length === 2) head.appendChild(h("th", { text: "Δ (B − A)" }));
    const rows = METRIC_KEYS.map((key) => {
      const col = COLUMNS.find((c) => c[0] === key);
      const vals = moves.map((m) => col[2](m));
      const tr = h("tr", {}, h("td", { class: "l", text: plain(col) }), ...vals.map((v) => h("td", { text: shown(v, col[3]) })));
      if (moves.length === 2) {
        const [a, b] = vals;
        const d = Number.isFinite(a) && Number.isFinite(b) ? b - a : null;
        const pct = d !== null && a ? ` (${((100 * d) / Math.abs(a)).toFixed(0)} %)` : "";
        const cls = d === null || d === 0 ? "" : (key === "final_error" ? Math.abs(b) - Math.abs(a) : d) > 0 ? "delta-pos" : "delta-neg";
        tr.appendChild(h("td", { class: cls, text: d === null ? "–" : `${shown(d, col[3])}${pct}` }));
      }
      return tr;
    });
    box.replaceChildren(h("table", { "aria-label": "Move metrics", class: "metrics" }, h("thead", {}, head), h("tbody", {}, rows)));
  }

  // sets: [{label, tr}], one move or two (aligned on their own start). Each chart keeps its SI
  // table (for the CSV export) and shows it in the page's units.
  _plot(sets) {
    this.sets = sets;
    const single = sets.length === 1;
    const col = { "status.r": "r", "status.y": "y", "status.error": "e", "status.u": "u", "status.u_pid": "u_pid", "status.u_ff": "u_ff" };
    const specs = [
      single ? [["r", "status.r", "#d84315", [6, 3]], ["y", "status.y", "#1f5fbf"]] : [["y", "status.y", "#1f5fbf"]],
      [["r − y", "status.error", "#6a1b9a"]],
      single ? [["u", "status.u", "#111"], ["PID", "status.u_pid", COLORS[0]], ["feedforward", "status.u_ff", COLORS[2]]] : [["u", "status.u", "#111"]],
    ];
    const xs = single ? sets[0].tr.t : [...new Set([...sets[0].tr.t, ...sets[1].tr.t])].sort((p, q) => p - q);
    const at = sets.map(({ tr }) => (single ? null : new Map(tr.t.map((v, i) => [v, i]))));
    const ft = factor("time");
    CHARTS.forEach(([id, , kind], i) => {
      const series = [];
      const cols = [];
      const header = ["t - t_start [s]"];
      sets.forEach((set, j) => {
        for (const [label, field, stroke, dash] of specs[i]) {
          const src = set.tr[col[field]];
          cols.push(single ? src : xs.map((x) => (at[j].has(x) ? src[at[j].get(x)] : null)));
          series.push({ label: single ? label : `${set.label} ${label}`, stroke, dash: j === 1 ? [6, 3] : dash, spanGaps: !single });
          header.push(`${single ? "" : `${set.label}.`}${field} [${siUnit(kind)}]`);
        }
      });
      this.tables[i] = { header, x: xs, cols };
      const f = factor(kind);
      const data = [xs.map((x) => x * ft), ...cols.map((c) => c.map((v) => (v === null ? null : v * f)))];
      const hooks = i === 1 ? { setScale: [(u, key) => key === "x" && this._spectrumSoon()] } : undefined;
      const chart = staticChart($(id), { xLabel: `t − t_start [${unit("time")}]`, yLabel: unit(kind), height: 170, series, data, hooks });
      this.charts[i] = chart;
      this.tools[i].bind(chart);
    });
    this._spectrumNow();
  }

  _csv(i) {
    const tab = this.tables?.[i];
    const u = this.charts[i];
    if (!tab || !u) return null;
    const ft = factor("time");
    const lo = u.scales.x.min / ft - 1e-12;
    const hi = u.scales.x.max / ft + 1e-12;
    const rows = [];
    tab.x.forEach((x, r) => {
      if (x >= lo && x <= hi) rows.push([x, ...tab.cols.map((c) => c[r])]);
    });
    return { header: tab.header, rows };
  }

  _spectrumSoon() {
    cancelAnimationFrame(this._spRaf);
    this._spRaf = requestAnimationFrame(() => this._spectrumNow());
  }

  // The error spectrum of each shown move over the error chart's visible window.
  _spectrumNow() {
    const u = this.charts[1];
    if (!u || !this.sets) return;
    const ft = factor("time");
    const lo = u.scales.x.min / ft - 1e-12;
    const hi = u.scales.x.max / ft + 1e-12;
    const info = $("hsp-info");
    try {
      const out = this.sets.map(({ label, tr }) => {
        let i0 = 0;
        while (i0 < tr.t.length && tr.t[i0] < lo) i0++;
        let i1 = i0;
        while (i1 < tr.t.length && tr.t[i1] <= hi) i1++;
        return { label: this.sets.length === 1 ? "r − y" : `${label} r − y`, res: errorSpectrum(tr.t, tr.e, i0, i1) };
      });
      this.spectrum.show(out);
      info.textContent = out.map((o) => `${o.label}: ${describe(o.res)}`).join(" · ");
      Object.assign(info.dataset, { peakHz: String(out[0].res.peak.f), n: String(out[0].res.n), state: "ok" });
    } catch (err) {
      this.spectrum.show([]);
      info.textContent = `No spectrum: ${err.message}`;
      info.dataset.state = "none";
    }
  }

  async open(id) {
    const m = this.moves.find((x) => x.id === id);
    if (!m) return;
    this.openId = id;
    this.render();
    $("hist-detail-title").textContent = `Move ${m.id} — ${m.state}`;
    const req = m.request || {};
    $("hist-detail-hint").textContent = `${req.profile ?? ""} to ${fmt(req.target, "length")}${req.duration ? ` in ${fmt(req.duration, "time")}` : ""}; recording ${m.recording?.status}${m.recording?.gaps?.length ? ` (${m.recording.gaps.length} gaps)` : ""}${m.reason ? `; ${m.reason}` : ""}`;
    this._downloads([m]);
    this._metricsTable([m]);
    this._config([m]);
    this._clearCharts();
    this.sets = null;
    try {
      const tr = await this.traces(m);
      if (this.openId !== id) return;
      this._plot([{ label: m.id, tr }]);
      toast("ok", `Move ${m.id}: ${tr.n} samples loaded`, { timeout: 2500 });
    } catch (err) {
      toast("error", `Traces of ${m.id} unavailable: ${err.message}`);
    }
  }

  async compare() {
    const ids = [...this.selected];
    if (ids.length !== 2) return;
    const moves = ids.map((id) => this.moves.find((x) => x.id === id)).filter(Boolean);
    this.openId = null;
    $("hist-detail-title").textContent = `Compare ${ids[0]} (A) vs ${ids[1]} (B)`;
    $("hist-detail-hint").textContent = "Solid: A, dashed: B; both aligned on their own start. Δ is B − A (red: B worse).";
    this._downloads(moves);
    this._metricsTable(moves);
    this._config(moves);
    this._clearCharts();
    this.sets = null;
    try {
      const trs = await Promise.all(moves.map((m) => this.traces(m)));
      this._plot(moves.map((m, i) => ({ label: m.id, tr: trs[i] })));
      toast("ok", `Comparing ${ids[0]} and ${ids[1]}`, { timeout: 2500 });
    } catch (err) {
      toast("error", `Comparison failed: ${err.message}`);
    }
    this.render();
  }
}
