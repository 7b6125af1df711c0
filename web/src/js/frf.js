// Frequency response: a multisine / sweep / PRBS excitation added to the reference or the command
// (POST /api/experiments/frf), Bode plots of the measured plant P, sensitivity S, complementary
// sensitivity T and loop L (points, coherent ones filled) over the identified model's lines, and the
// predicted vs measured margins and bandwidth.
/* global uPlot */
import { get, post } from "./api.js";
import { destroyChart } from "./charts.js";
import { $, checkbox, field, h, num, selectField, si } from "./dom.js";
import { toast } from "./feedback.js";
import { jobActive, jobHeader, pollJob } from "./jobs.js";
import { logSplits } from "./logscale.js";

const RESPONSES = [
  ["P", "plant P (command → position) [dB m/V]"],
  ["S", "sensitivity S = 1/(1+L)"],
  ["T", "complementary sensitivity T = L/(1+L)"],
  ["L", "loop L = z⁻¹ C G"],
];

export class FrfPanel {
  constructor(app) {
    this.app = app;
    this.result = null;
    this.jobId = null;
    this.mag = null;
    this.phase = null;
    this._build();
  }

  _build() {
    const f = $("frf-form");
    f.appendChild(selectField("frf-source", "run on", [["live", "the live stack (one excitation move)"], ["simulation", "the in-process simulation"]], "live", "field full"));
    f.appendChild(selectField("frf-kind", "signal", [["multisine", "multisine (Schroeder phases)"], ["sweep", "log sine sweep"], ["prbs", "PRBS"]], "multisine"));
    f.appendChild(selectField("frf-injection", "added to", [["reference", "the reference (amplitude in µm)"], ["command", "the command (amplitude in mV)"]], "reference"));
    f.appendChild(field("frf-amplitude", "amplitude per line [µm or mV]", { type: "number", step: "1", min: "0", value: "40" }));
    f.appendChild(field("frf-flo", "from [Hz]", { type: "number", step: "1", min: "1", value: "2" }));
    f.appendChild(field("frf-fhi", "to [Hz]", { type: "number", step: "10", min: "2", value: "400" }));
    f.appendChild(field("frf-periods", "measured periods (1 s each)", { type: "number", step: "1", min: "1", max: "50", value: "6" }));
    f.appendChild(h("div", { class: "checks full" }, checkbox("frf-comp", "keep the feedforward compensation on (T and S then include it)", false)));
    f.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", class: "primary write", id: "btn-frf", text: "Measure frequency response" }), h("button", { type: "button", id: "btn-frf-cancel", text: "Cancel", disabled: true })));
    f.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.run();
    });
    $("btn-frf-cancel").addEventListener("click", () => this.cancel());
    const sel = $("frf-response");
    sel.replaceChildren(...RESPONSES.map(([v, t]) => h("option", { value: v, text: t })));
    sel.addEventListener("change", () => this._plot());
  }

  async load() {
    try {
      const r = await get("/api/experiments");
      const job = r.items.find((j) => j.kind === "frf");
      if (job) this._show(job);
      if (job && jobActive(job)) this._poll(job.id);
    } catch (err) {
      toast("error", `Experiments unavailable: ${err.message}`);
    }
  }

  async run() {
    if (!this.app.writable()) return;
    const ex = { kind: $("frf-kind").value, injection: $("frf-injection").value };
    try {
      const a = num("frf-amplitude");
      if (a !== null) ex.amplitude = a * 1e-6 * (ex.injection === "command" ? 1e3 : 1);
      const lo = num("frf-flo");
      if (lo !== null) ex.f_lo = lo;
      const hi = num("frf-fhi");
      if (hi !== null) ex.f_hi = hi;
      const p = num("frf-periods");
      if (p !== null) ex.periods = Math.round(p);
    } catch (err) {
      toast("error", `Frequency response not sent: ${err.message}`);
      return;
    }
    const body = { source: $("frf-source").value, excitation: ex, compensation: $("frf-comp").checked };
    try {
      const job = await post("/api/experiments/frf", body);
      toast("ok", `Frequency response ${job.id} accepted (${job.state})`);
      this._show(job);
      this._poll(job.id);
    } catch (err) {
      toast("error", `Frequency response refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    }
  }

  async cancel() {
    if (!this.jobId) return;
    try {
      const job = await post(`/api/experiments/${encodeURIComponent(this.jobId)}/cancel`);
      toast("warn", `Experiment ${this.jobId}: ${job.state}`);
      this._show(job);
    } catch (err) {
      toast("error", `Cancel refused: ${err.reason || err.message}`);
    }
  }

  _poll(id) {
    this.jobId = id;
    this._stopPoll?.();
    this._stopPoll = pollJob(`/api/experiments/${encodeURIComponent(id)}`, {
      isCurrent: () => this.jobId === id,
      onUpdate: (job) => this._show(job),
      onEnd: (job) => {
        if (job.state === "done") toast("ok", `Frequency response ${id} finished`);
        else toast("error", `Experiment ${id} ${job.state}: ${job.error || "no reason given"}`);
      },
      onError: (err) => toast("error", `Experiment ${id}: ${err.message}`),
    });
  }

  _show(job) {
    const box = $("frf-job");
    const running = jobActive(job);
    $("btn-frf-cancel").disabled = !running || document.body.dataset.readonly === "true";
    const parts = jobHeader(job);
    box.replaceChildren(h("div", { class: "job", "data-job-id": job.id, "data-state": job.state }, ...parts));
    if (job.state === "done" && job.result) {
      this.result = job.result;
      this._metrics(job.result, box);
      this._plot();
    }
  }

  _metrics(res, box) {
    const p = res.predicted_metrics || {};
    const m = res.measured_metrics || {};
    const rows = [
      ["bandwidth −3 dB [Hz]", "bandwidth_hz", 1],
      ["gain crossover [Hz]", "gain_crossover_hz", 1],
      ["phase margin [°]", "phase_margin_deg", 1],
      ["gain margin [dB]", "gain_margin_db", 2],
      ["phase crossover [Hz]", "phase_crossover_hz", 1],
    ];
    box.appendChild(
      h(
        "table",
        { "aria-label": "Margins and bandwidth" },
        h("thead", {}, h("tr", {}, h("th", { class: "l", text: "" }), h("th", { text: `predicted (${res.model?.source || "model"})` }), h("th", { text: "measured" }))),
        h("tbody", {}, rows.map(([label, k, d]) => h("tr", {}, h("td", { class: "l", text: label }), h("td", { text: si(p[k], 1, d) }), h("td", { text: si(m[k], 1, d) })))),
      ),
    );
    const tr = res.truth;
    const ex = res.excitation || {};
    const notes = [`${ex.kind} added to the ${ex.injection}, ${ex.f_lo}–${ex.f_hi} Hz, ${res.measured?.n_avg ?? "?"} periods averaged, coherence threshold ${res.min_coherence}`];
    if (tr && tr.max_error_db !== null && tr.max_error_db !== undefined) {
      notes.push(`plant vs the emulator's true G(z) where coherent: ${si(tr.max_error_db, 1, 2)} dB / ${si(tr.max_error_deg, 1, 1)}° (${tr.coherent_points}/${tr.points} points)`);
    }
    for (const n of notes) box.appendChild(h("div", { class: "small muted", text: n }));
  }

  // Bode of the selected response: measured points (coherent filled, others hollow) over the model.
  _plot() {
    const res = this.result;
    if (!res) return;
    const key = $("frf-response").value || "P";
    const meas = res.measured;
    const mdl = res.model;
    const fm = meas.f;
    const fd = mdl.f;
    const x = [...new Set([...fm, ...fd])].sort((a, b) => a - b);
    const at = (xs, ys) => {
      const mp = new Map(xs.map((v, i) => [v, ys[i]]));
      return x.map((v) => (mp.has(v) ? mp.get(v) : null));
    };
    const coh = meas[key].coherence;
    const good = (ys) => ys.map((v, i) => (coh[i] >= res.min_coherence ? v : null));
    const bad = (ys) => ys.map((v, i) => (coh[i] < res.min_coherence ? v : null));
    const build = (el, field, label, old) => {
      destroyChart(old);
      el.replaceChildren();
      const data = [x, at(fd, mdl[key][field]), at(fm, good(meas[key][field])), at(fm, bad(meas[key][field]))];
      const width = Math.max(300, el.clientWidth || 600);
      const u = new uPlot(
        {
          width,
          height: 240,
          scales: { x: { time: false, distr: 3, log: 10 } },
          axes: [
            { label: "frequency [Hz]", labelSize: 14, size: 32, font: "11px sans-serif", splits: logSplits }, // a drag-zoom sets any min
            { label, labelSize: 14, size: 56, font: "11px sans-serif" },
          ],
          series: [
            { label: "f [Hz]" },
            { label: `model (${mdl.source})`, stroke: "#222", width: 1.5, spanGaps: true, points: { show: false } },
            { label: "measured", stroke: "#1f5fbf", paths: () => null, points: { show: true, size: 6, fill: "#1f5fbf" } },
            { label: "low coherence", stroke: "#999", paths: () => null, points: { show: true, size: 6, fill: "#fff" } },
          ],
        },
        data,
        el,
      );
      u.root.setAttribute("role", "img");
      u.root.setAttribute("aria-label", `Bode ${field === "mag_db" ? "magnitude" : "phase"} of ${key}`);
      return u;
    };
    this.mag = build($("ch-frf-mag"), "mag_db", "magnitude [dB]", this.mag);
    this.phase = build($("ch-frf-phase"), "phase_deg", "phase [°]", this.phase);
  }
}
