// Cycle tests: a move sequence (steps with dwells) run N times on the live stack
// (POST /api/sequences), pass/fail limits per metric, the distribution of each metric over the
// moves (statistics table, histogram with the limit, per step), the worst move opened in History;
// and two cycle tests compared side by side (saved ones included: GET /api/sequences).
import { get, post } from "./api.js";
import { $, field, h, num, selectField, si } from "./dom.js";
import { toast } from "./feedback.js";

const POLL_MS = 500;
// metric -> [label, display scale, unit, digits] (the API speaks SI: m, s)
export const METRICS = {
  max_error: ["max |e|", 1e6, "µm", 2],
  rms_error: ["RMS e", 1e6, "µm", 2],
  settling_time: ["settling", 1e3, "ms", 1],
  overshoot: ["overshoot", 1e6, "µm", 2],
  final_error: ["|final e|", 1e6, "µm", 2],
};
const STAT_COLS = ["n", "mean", "std", "p50", "p95", "worst"];

// "target mm, duration ms, dwell ms" per line -> API steps (SI). Throws naming the bad line.
export function parseSteps(text, profile) {
  const steps = [];
  text.split("\n").forEach((line, i) => {
    const raw = line.split("#")[0].trim();
    if (!raw) return;
    const cells = raw.split(/[,;\s]+/).filter(Boolean).map(Number);
    if (cells.length < 1 || cells.length > 3 || cells.some((x) => !Number.isFinite(x))) {
      throw new Error(`line ${i + 1}: give "target [mm], duration [ms], dwell [ms]" (got ${JSON.stringify(line)})`);
    }
    const [target, duration, dwell] = cells;
    const st = { target: target / 1e3, profile };
    if (duration !== undefined) {
      if (!(duration > 0)) throw new Error(`line ${i + 1}: duration must be > 0 ms`);
      st.duration = duration / 1e3;
    }
    if (dwell !== undefined) {
      if (dwell < 0) throw new Error(`line ${i + 1}: dwell must be >= 0 ms`);
      st.dwell = dwell / 1e3;
    }
    steps.push(st);
  });
  if (!steps.length) throw new Error("give at least one step");
  return steps;
}

// A histogram as SVG: bars of counts over [edges], the limit as a red line (if inside the range).
export function histogramSvg(hist, limit, scale, unit, label) {
  const W = 360;
  const H = 150;
  const pad = { l: 34, r: 8, t: 8, b: 30 };
  const svg = document.createElementNS("http://www.w3.org/2000/svg", "svg");
  const el = (tag, attrs, text) => {
    const e = document.createElementNS("http://www.w3.org/2000/svg", tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
    if (text !== undefined) e.textContent = text;
    return e;
  };
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", `Histogram of ${label}`);
  svg.setAttribute("class", "cycle-hist");
  if (!hist || !hist.counts?.length) {
    svg.appendChild(el("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "muted" }, "no finite values"));
    return svg;
  }
  const { edges, counts } = hist;
  let lo = edges[0];
  let hi = edges[edges.length - 1];
  if (Number.isFinite(limit)) {
    lo = Math.min(lo, limit);
    hi = Math.max(hi, limit);
  }
  if (!(hi > lo)) {
    const d = Math.abs(lo) * 0.1 || 1e-12;
    lo -= d;
    hi += d;
  }
  const cmax = Math.max(1, ...counts);
  const x = (v) => pad.l + ((v - lo) / (hi - lo)) * (W - pad.l - pad.r);
  const y = (c) => H - pad.b - (c / cmax) * (H - pad.t - pad.b);
  counts.forEach((c, i) => {
    const x0 = x(edges[i]);
    const x1 = Math.max(x0 + 1, x(edges[i + 1]) - 1);
    const bar = el("rect", { x: x0, y: y(c), width: x1 - x0, height: H - pad.b - y(c), class: "bar" });
    bar.appendChild(el("title", {}, `${si(edges[i], scale, 2)}–${si(edges[i + 1], scale, 2)} ${unit}: ${c}`));
    svg.appendChild(bar);
  });
  svg.appendChild(el("line", { x1: pad.l, x2: W - pad.r, y1: H - pad.b, y2: H - pad.b, class: "axis" }));
  for (const v of [lo, (lo + hi) / 2, hi]) {
    svg.appendChild(el("text", { x: x(v), y: H - pad.b + 12, "text-anchor": "middle", class: "tick" }, si(v, scale, 1)));
  }
  svg.appendChild(el("text", { x: W / 2, y: H - 4, "text-anchor": "middle", class: "tick" }, `${label} [${unit}]`));
  svg.appendChild(el("text", { x: 4, y: pad.t + 8, class: "tick" }, String(cmax)));
  if (Number.isFinite(limit)) {
    svg.appendChild(el("line", { x1: x(limit), x2: x(limit), y1: pad.t, y2: H - pad.b, class: "limit", "data-limit": limit }));
    svg.appendChild(el("text", { x: x(limit) + 3, y: pad.t + 8, class: "tick limit-text" }, "limit"));
  }
  return svg;
}

const verdictText = (v) => (v === true ? "PASS" : v === false ? "FAIL" : "no limits");

export class CyclesPanel {
  constructor(app) {
    this.app = app;
    this.jobId = null;
    this.job = null;
    this.metric = "max_error";
    this.list = [];
    this._build();
  }

  _build() {
    const f = $("cycle-form");
    f.appendChild(
      h(
        "div",
        { class: "field full" },
        h("label", { for: "cy-steps", text: "steps: target [mm], duration [ms], dwell [ms] — one per line" }),
        h("textarea", { id: "cy-steps", name: "cy-steps", rows: "4", spellcheck: "false" }),
      ),
    );
    $("cy-steps").value = "5, 50, 50\n0, 50, 50";
    f.appendChild(selectField("cy-profile", "profile", ["cubic", "quintic", "trapezoid", "scurve"], "cubic"));
    f.appendChild(field("cy-repeats", "cycle repeats", { type: "number", min: "1", max: "1000", step: "1", value: "10" }));
    f.appendChild(h("p", { class: "small muted full", text: "Pass/fail limits (empty: no limit): a move fails when |metric| exceeds its limit; a move that never settles fails a settling limit." }));
    for (const [key, [label, , unit]] of Object.entries(METRICS)) {
      f.appendChild(field(`cy-lim-${key}`, `limit ${label} [${unit}]`, { type: "number", min: "0", step: "any" }));
    }
    $("cy-lim-max_error").value = "50";
    $("cy-lim-settling_time").value = "50";
    f.appendChild(
      h(
        "div",
        { class: "actions full" },
        h("button", { type: "submit", class: "primary write", id: "btn-cycle", text: "Run cycle test" }),
        h("button", { type: "button", id: "btn-cycle-abort", text: "Abort", disabled: true }),
      ),
    );
    f.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.run();
    });
    $("btn-cycle-abort").addEventListener("click", () => this.abort());
    for (const id of ["cy-cmp-a", "cy-cmp-b"]) $(id).addEventListener("change", () => this.compare());
    $("btn-cycle-refresh").addEventListener("click", () => this.load());
  }

  request() {
    const steps = parseSteps($("cy-steps").value, $("cy-profile").value);
    const repeats = num("cy-repeats") ?? 1;
    if (!Number.isInteger(repeats) || repeats < 1) throw new Error("repeats: a whole number >= 1");
    const limits = {};
    for (const [key, [, scale]] of Object.entries(METRICS)) {
      const v = num(`cy-lim-${key}`);
      if (v !== null) {
        if (v < 0) throw new Error(`limit ${METRICS[key][0]}: must be >= 0`);
        limits[key] = v / scale;
      }
    }
    const body = { steps, repeats };
    if (Object.keys(limits).length) body.limits = limits;
    return body;
  }

  async run() {
    if (!this.app.writable()) return;
    let body;
    try {
      body = this.request();
    } catch (err) {
      toast("error", `Cycle test not sent: ${err.message}`);
      return;
    }
    try {
      const job = await post("/api/sequences", body);
      toast("ok", `Cycle test ${job.id} accepted (${body.steps.length} steps × ${body.repeats})`);
      this._show(job);
      this._poll(job.id);
    } catch (err) {
      toast("error", `Cycle test refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    }
  }

  async abort() {
    if (!this.jobId || !this.app.writable()) return;
    try {
      const job = await post(`/api/sequences/${encodeURIComponent(this.jobId)}/abort`);
      toast("warn", `Cycle test ${job.id}: ${job.state}`);
      this._show(job);
    } catch (err) {
      toast("error", `Abort refused: ${err.reason || err.message}`);
    }
  }

  async load() {
    try {
      const r = await get("/api/sequences?moves=false&limit=50");
      this.list = r.items || [];
      this._fillCompare();
      const latest = this.list[0];
      if (latest && !this.jobId) {
        const job = await get(`/api/sequences/${encodeURIComponent(latest.id)}`);
        this._show(job);
        if (job.state === "queued" || job.state === "running") this._poll(job.id);
      }
    } catch (err) {
      toast("error", `Cycle tests unavailable: ${err.message}`);
    }
  }

  _poll(id) {
    this.jobId = id;
    clearTimeout(this._timer);
    const tick = async () => {
      if (this.jobId !== id) return;
      try {
        const job = await get(`/api/sequences/${encodeURIComponent(id)}`);
        this._show(job);
        if (job.state === "queued" || job.state === "running") this._timer = setTimeout(tick, POLL_MS);
        else {
          if (job.state === "done") toast(job.result?.passed === false ? "warn" : "ok", `Cycle test ${id}: ${verdictText(job.result?.passed)}`);
          else toast("error", `Cycle test ${id} ${job.state}: ${job.error || "no reason given"}`);
          this.load();
        }
      } catch (err) {
        toast("error", `Cycle test ${id}: ${err.message}`);
      }
    };
    this._timer = setTimeout(tick, POLL_MS);
  }

  _show(job) {
    this.job = job;
    this.jobId = job.id;
    const box = $("cycle-job");
    const running = job.state === "queued" || job.state === "running";
    $("btn-cycle-abort").disabled = !running || document.body.dataset.readonly === "true";
    const pct = Math.round((job.progress || 0) * 100);
    const res = job.result || {};
    const parts = [
      h("div", {}, h("b", { text: `${job.id} ` }), h("span", { class: `status-${job.state}`, "data-state": job.state, text: job.state }), ` · ${pct} % · ${job.step || ""}`),
      h("progress", { max: "100", value: String(pct), "aria-label": `Progress of ${job.id}`, style: "width: 100%" }),
    ];
    if (job.error) parts.push(h("div", { style: "color: var(--bad)", text: job.error }));
    for (const note of res.notes || []) parts.push(h("div", { class: "small muted", text: note }));
    box.replaceChildren(h("div", { class: "job", "data-job-id": job.id, "data-state": job.state }, ...parts));
    if (res.statistics) this._result(res, box);
    else if (res.moves?.length) box.appendChild(h("div", { class: "small muted", text: `${res.moves.length} move(s) so far` }));
  }

  _result(res, box) {
    const st = res.statistics;
    const verdict = verdictText(res.passed);
    box.appendChild(
      h(
        "div",
        { class: "cycle-summary" },
        h("span", { class: `verdict verdict-${res.passed === true ? "pass" : res.passed === false ? "fail" : "none"}`, id: "cycle-verdict", "data-verdict": String(res.passed), text: verdict }),
        ` ${res.moves?.length ?? 0} moves (${res.steps} steps × ${res.repeats}) in ${si(res.elapsed_s, 1, 1)} s`,
      ),
    );
    box.appendChild(this._statsTable(st, "Cycle statistics"));
    // histogram of one metric, with its limit
    const sel = h("select", { id: "cy-hist-metric", "aria-label": "Histogram metric" }, ...Object.entries(METRICS).map(([k, [label]]) => h("option", { value: k, text: label })));
    sel.value = this.metric;
    const fig = h("figure", { class: "cycle-fig" }, h("figcaption", { class: "small muted" }, "Distribution over the moves: ", sel));
    const draw = () => {
      this.metric = sel.value;
      const [label, scale, unit] = METRICS[this.metric];
      const s = st.overall[this.metric] || {};
      fig.querySelector("svg")?.remove();
      fig.appendChild(histogramSvg(s.hist, s.limit, scale, unit, label));
    };
    sel.addEventListener("change", draw);
    draw();
    box.appendChild(fig);
    // per step (over the repeats)
    const head = h("tr", {}, h("th", { class: "l", text: "step" }), h("th", { text: "target [mm]" }));
    for (const k of ["max_error", "settling_time"]) {
      const [label, , unit] = METRICS[k];
      head.appendChild(h("th", { text: `mean ${label} [${unit}]` }));
      head.appendChild(h("th", { text: `worst ${label} [${unit}]` }));
      head.appendChild(h("th", { text: "pass" }));
    }
    const targets = new Map((res.moves || []).map((m) => [m.step, m.target]));
    const rows = (st.per_step || []).map((ps, i) =>
      h(
        "tr",
        { "data-step": i },
        h("td", { class: "l", text: String(i + 1) }),
        h("td", { text: si(targets.get(i), 1e3, 3) }),
        ...["max_error", "settling_time"].flatMap((k) => {
          const [, scale, , d] = METRICS[k];
          const s = ps[k] || {};
          return [h("td", { text: si(s.mean, scale, d) }), h("td", { text: si(s.worst, scale, d) }), h("td", { text: s.n_pass === null || s.n_pass === undefined ? "–" : `${s.n_pass}/${s.n}` })];
        }),
      ),
    );
    box.appendChild(h("h3", { text: "Per step" }));
    box.appendChild(h("table", { "aria-label": "Cycle statistics per step" }, h("thead", {}, head), h("tbody", {}, rows)));
    // the worst move of each metric: open it in History
    const moves = res.moves || [];
    const worst = h("div", { class: "small cycle-worst" }, "Worst move: ");
    for (const [k, [label]] of Object.entries(METRICS)) {
      let best = null;
      for (const m of moves) {
        const v = Math.abs(m[k]);
        if (Number.isFinite(v) && (best === null || v > Math.abs(best[k]))) best = m;
      }
      if (best) worst.appendChild(h("button", { type: "button", class: "linkish", "data-metric": k, text: `${label}: ${best.move_id}`, title: "Open in History", onclick: () => this._openMove(best.move_id) }));
    }
    if (moves.length) box.appendChild(worst);
  }

  _statsTable(st, aria) {
    const head = h("tr", {}, h("th", { class: "l", text: "metric" }), ...STAT_COLS.map((c) => h("th", { text: c })), h("th", { text: "limit" }), h("th", { text: "pass" }), h("th", { text: "verdict" }));
    const rows = Object.entries(METRICS).map(([k, [label, scale, unit, d]]) => {
      const s = st.overall?.[k] || {};
      const cells = STAT_COLS.map((c) => h("td", { "data-stat": c, text: c === "n" ? String(s.n ?? "–") : si(s[c], scale, d) }));
      const v = s.passed;
      return h(
        "tr",
        { "data-metric": k },
        h("td", { class: "l", text: `${label} [${unit}]` }),
        ...cells,
        h("td", { text: s.limit === null || s.limit === undefined ? "–" : si(s.limit, scale, d) }),
        h("td", { text: s.n_pass === null || s.n_pass === undefined ? "–" : `${s.n_pass}/${s.n}` }),
        h("td", { class: v === false ? "bad" : v === true ? "good" : "", text: v === undefined || v === null ? "–" : verdictText(v) }),
      );
    });
    return h("table", { "aria-label": aria, class: "metrics" }, h("thead", {}, head), h("tbody", {}, rows));
  }

  async _openMove(id) {
    $("tabbtn-history").click();
    await this.app.history.load(); // the move list must hold the move before it can be opened
    await this.app.history.open(id);
  }

  // ------------------------------------------------------------------ compare
  _fillCompare() {
    const done = this.list.filter((j) => j.state === "done" && j.result?.statistics);
    for (const [id, pick] of [["cy-cmp-a", 1], ["cy-cmp-b", 0]]) {
      const sel = $(id);
      const keep = sel.value;
      sel.replaceChildren(
        h("option", { value: "", text: "—" }),
        ...done.map((j) => h("option", { value: j.id, text: `${j.id} · ${new Date(j.created_at * 1000).toLocaleString([], { hour12: false })} · ${j.result.steps}×${j.result.repeats} · ${verdictText(j.result.passed)}` })),
      );
      sel.value = done.some((j) => j.id === keep) ? keep : done[Math.min(pick, done.length - 1)]?.id || "";
    }
    this.compare();
  }

  compare() {
    const box = $("cycle-compare");
    const a = this.list.find((j) => j.id === $("cy-cmp-a").value);
    const b = this.list.find((j) => j.id === $("cy-cmp-b").value);
    if (!a || !b || a.id === b.id) {
      box.replaceChildren(h("p", { class: "small muted", text: "Pick two different finished cycle tests." }));
      return;
    }
    const sa = a.result.statistics.overall;
    const sb = b.result.statistics.overall;
    const head = h("tr", {}, h("th", { class: "l", text: "metric" }), ...["A mean", "B mean", "Δ mean (B − A)", "A p95", "B p95", "A worst", "B worst", "A pass", "B pass"].map((t) => h("th", { text: t })));
    const rows = Object.entries(METRICS).map(([k, [label, scale, unit, d]]) => {
      const x = sa[k] || {};
      const y = sb[k] || {};
      const delta = Number.isFinite(x.mean) && Number.isFinite(y.mean) ? y.mean - x.mean : null;
      const pct = delta !== null && x.mean ? ` (${((100 * delta) / Math.abs(x.mean)).toFixed(0)} %)` : "";
      const pass = (s) => (s.n_pass === null || s.n_pass === undefined ? "–" : `${s.n_pass}/${s.n}`);
      return h(
        "tr",
        { "data-metric": k },
        h("td", { class: "l", text: `${label} [${unit}]` }),
        h("td", { text: si(x.mean, scale, d) }),
        h("td", { text: si(y.mean, scale, d) }),
        h("td", { class: delta === null || delta === 0 ? "" : delta > 0 ? "delta-pos" : "delta-neg", "data-delta": delta ?? "", text: delta === null ? "–" : `${si(delta, scale, d)}${pct}` }),
        h("td", { text: si(x.p95, scale, d) }),
        h("td", { text: si(y.p95, scale, d) }),
        h("td", { text: si(x.worst, scale, d) }),
        h("td", { text: si(y.worst, scale, d) }),
        h("td", { text: pass(x) }),
        h("td", { text: pass(y) }),
      );
    });
    box.replaceChildren(
      h("p", { class: "small" }, `A = ${a.id} (${verdictText(a.result.passed)}), B = ${b.id} (${verdictText(b.result.passed)})`),
      h("table", { "aria-label": "Cycle test comparison", class: "metrics" }, h("thead", {}, head), h("tbody", {}, rows)),
    );
  }
}
