// Experiments: the friction characterisation with the paper's Fig. 2 (friction force vs velocity
// with the fitted lines) and an A/B comparison (compensation off vs on, or estimator A vs B), run as API jobs.
/* global uPlot */
import { get, post } from "./api.js";
import { destroyChart } from "./charts.js";
import { $, checkbox, field, h, num, selectField, si } from "./dom.js";
import { factor, num as numText, unit } from "./units.js";
import { toast } from "./feedback.js";
import { jobActive, jobHeader, pollJob } from "./jobs.js";


export class ExperimentsPanel {
  constructor(app) {
    this.app = app;
    this.fig2 = null;
    this.jobs = {};
    this._build();
  }

  _build() {
    const ff = $("friction-form");
    ff.appendChild(field("fx-velocities", "sweep speeds [mm/s] (comma-separated; empty = default 8)", { type: "text", placeholder: "10, 20, 40, 60, 80, 100, 150, 200" }, "field full"));
    ff.appendChild(field("fx-distance", "travel per run [mm]", { type: "number", step: "1", min: "1", value: "20" }));
    ff.appendChild(field("fx-accel", "acceleration [m/s²]", { type: "number", step: "0.5", min: "0.1", value: "2" }));
    ff.appendChild(h("div", { class: "checks full" }, checkbox("fx-breakaway", "also measure the breakaway (static) force", true), checkbox("fx-compoff", "compensation off during the runs (restored after)", true)));
    ff.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", class: "primary write", id: "btn-friction", text: "Run friction characterisation" }), h("button", { type: "button", id: "btn-friction-cancel", text: "Cancel", disabled: true })));
    ff.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.runFriction();
    });
    $("btn-friction-cancel").addEventListener("click", () => this.cancel("friction"));

    const af = $("ab-form");
    af.appendChild(field("ab-targets", "targets [mm] (comma-separated)", { type: "text", value: "5, -5" }, "field full"));
    af.appendChild(field("ab-duration", "duration [ms]", { type: "number", step: "5", min: "1", value: "100" }));
    af.appendChild(field("ab-repeats", "repeats", { type: "number", step: "1", min: "1", max: "20", value: "1" }));
    af.appendChild(selectField("ab-compare", "compare", [["compensation", "compensation off (A) vs on (B)"], ["estimator", "estimator A vs estimator B (compensation on)"], ["feedforward", "continuous (A) vs discrete-model inverse (B) feedforward"]], "compensation", "field full"));
    af.appendChild(selectField("ab-est-a", "estimator A", [], ""));
    af.appendChild(selectField("ab-est-b", "estimator B", [], ""));
    af.appendChild(h("p", { class: "small muted full", id: "ab-hint", text: "The same moves run twice; each variant starts from the same position. A sequence that would trip the following-error limit with PID only (predicted on the simulation) is refused before anything moves." }));
    const syncCompare = () => {
      const est = $("ab-compare").value === "estimator";
      $("ab-est-a").disabled = !est;
      $("ab-est-b").disabled = !est;
    };
    $("ab-compare").addEventListener("change", syncCompare);
    syncCompare();
    af.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", class: "primary write", id: "btn-ab", text: "Run A/B comparison" }), h("button", { type: "button", id: "btn-ab-cancel", text: "Cancel", disabled: true })));
    af.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.runAB();
    });
    $("btn-ab-cancel").addEventListener("click", () => this.cancel("ab"));
    this._fig2([], { pos: [[], []], neg: [[], []] });
  }

  // Estimator names for the A/B selects (A: the first, B: the second running estimator).
  async _fillEstimators() {
    try {
      const r = await get("/api/estimators");
      const names = (r.estimators || []).map((e) => e.name);
      for (const [id, pick] of [["ab-est-a", 0], ["ab-est-b", 1]]) {
        const sel = $(id);
        const keep = sel.value;
        sel.replaceChildren(...names.map((n) => h("option", { value: n, text: n })));
        sel.value = names.includes(keep) ? keep : names[Math.min(pick, names.length - 1)] || "";
      }
    } catch (err) {
      toast("error", `Estimators unavailable: ${err.message}`);
    }
  }

  async load() {
    this._fillEstimators();
    try {
      const r = await get("/api/experiments");
      for (const kind of ["friction", "ab"]) {
        const job = r.items.find((j) => j.kind === kind);
        if (job) this._show(job);
        if (job && jobActive(job)) this._poll(job.id, kind);
      }
    } catch (err) {
      toast("error", `Experiments unavailable: ${err.message}`);
    }
  }

  async runFriction() {
    if (!this.app.writable()) return;
    const body = {};
    try {
      const raw = $("fx-velocities").value.trim();
      if (raw) {
        body.velocities = raw.split(/[,\s]+/).filter(Boolean).map((x) => {
          const v = Number(x);
          if (!Number.isFinite(v)) throw new Error(`sweep speed ${JSON.stringify(x)} is not a number`);
          return v / 1e3;
        });
      }
      const d = num("fx-distance");
      if (d !== null) body.distance = d / 1e3;
      const a = num("fx-accel");
      if (a !== null) body.accel = a;
    } catch (err) {
      toast("error", `Friction experiment not sent: ${err.message}`);
      return;
    }
    body.breakaway = $("fx-breakaway").checked;
    body.compensation_off = $("fx-compoff").checked;
    await this._submit("friction", "/api/experiments/friction", body);
  }

  async runAB() {
    if (!this.app.writable()) return;
    let moves;
    let repeats;
    try {
      const dur = num("ab-duration");
      moves = $("ab-targets").value.split(/[,\s]+/).filter(Boolean).map((x) => {
        const v = Number(x);
        if (!Number.isFinite(v)) throw new Error(`target ${JSON.stringify(x)} is not a number`);
        const mv = { target: v / 1e3 };
        if (dur !== null) mv.duration = dur / 1e3;
        return mv;
      });
      if (!moves.length) throw new Error("give at least one target");
      repeats = num("ab-repeats") ?? 1;
    } catch (err) {
      toast("error", `A/B not sent: ${err.message}`);
      return;
    }
    const body = { compare: $("ab-compare").value, moves, repeats: Math.round(repeats) };
    if (body.compare === "estimator") {
      body.estimator_a = $("ab-est-a").value || undefined;
      body.estimator_b = $("ab-est-b").value || undefined;
    }
    await this._submit("ab", "/api/experiments/ab", body);
  }

  async _submit(kind, path, body) {
    try {
      const job = await post(path, body);
      toast("ok", `${kind === "ab" ? "A/B comparison" : "Friction characterisation"} ${job.id} accepted (${job.state})`);
      this._show(job);
      this._poll(job.id, kind);
    } catch (err) {
      toast("error", `${kind === "ab" ? "A/B comparison" : "Friction experiment"} refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    }
  }

  async cancel(kind) {
    const id = this.jobs[kind];
    if (!id) return;
    try {
      const job = await post(`/api/experiments/${encodeURIComponent(id)}/cancel`);
      toast("warn", `Experiment ${id}: ${job.state}`);
      this._show(job);
    } catch (err) {
      toast("error", `Cancel refused: ${err.reason || err.message}`);
    }
  }

  _poll(id, kind) {
    this.jobs[kind] = id;
    this._stopPoll ??= {};
    this._stopPoll[kind]?.();
    this._stopPoll[kind] = pollJob(`/api/experiments/${encodeURIComponent(id)}`, {
      isCurrent: () => this.jobs[kind] === id,
      onUpdate: (job) => this._show(job),
      onEnd: (job) => {
        if (job.state === "done") toast("ok", `${kind === "ab" ? "A/B comparison" : "Friction characterisation"} ${id} finished`);
        else toast("error", `Experiment ${id} ${job.state}: ${job.error || "no reason given"}`);
      },
      onError: (err) => toast("error", `Experiment ${id}: ${err.message}`),
    });
  }

  _show(job) {
    const box = $(job.kind === "ab" ? "ab-job" : "friction-job");
    const running = jobActive(job);
    $(job.kind === "ab" ? "btn-ab-cancel" : "btn-friction-cancel").disabled = !running || document.body.dataset.readonly === "true";
    const parts = jobHeader(job);
    box.replaceChildren(h("div", { class: "job", "data-job-id": job.id, "data-state": job.state }, ...parts));
    if (job.state === "done" && job.result) {
      if (job.kind === "friction") this._friction(job.result, box);
      else this._ab(job.result, box);
    }
  }

  _friction(res, box) {
    const fit = res.fit || {};
    const truth = res.truth;
    const rows = [
      ["Coulomb + [N]", fit.coulomb_pos, truth?.coulomb_pos, 3],
      ["Coulomb − [N]", fit.coulomb_neg, truth?.coulomb_neg, 3],
      ["total damping c [N s/m]", fit.c_total, truth?.c_total, 2],
      ["viscous b = c − Ka Kf Kbemf [N s/m]", fit.b, truth?.b, 2],
    ];
    const ba = res.breakaway;
    if (ba) {
      rows.push([`breakaway + [N] (${ba.method || "ramp"})`, ba.pos?.force, truth?.breakaway_pos, 3]);
      rows.push([`breakaway − [N] (${ba.method || "ramp"})`, ba.neg?.force, truth?.breakaway_neg, 3]);
    }
    box.appendChild(
      h(
        "table",
        { "aria-label": "Friction fit" },
        h("thead", {}, h("tr", {}, h("th", { class: "l", text: "" }), h("th", { text: "fitted" }), h("th", { text: "truth" }))),
        h("tbody", {}, rows.map(([label, v, t, d]) => h("tr", {}, h("td", { class: "l", text: label }), h("td", { text: si(v, 1, d) }), h("td", { text: si(t, 1, d) })))),
      ),
    );
    if (res.disturbed?.length) box.appendChild(h("div", { class: "small warn", text: `${res.disturbed.length} run(s) had rig commands ${res.disturbed[0].max_command_age}+ samples late (host stall): those points may be disturbed` }));
    box.appendChild(h("div", { class: "small muted", text: `R² ${si(fit.r2, 1, 4)}, residual RMS ${si(fit.residual_rms, 1, 4)} N, ${fit.n_points ?? 0} points${res.skipped?.length ? `; skipped: ${res.skipped.map((s) => `${s.speed} m/s (${s.reason})`).join(", ")}` : ""}` }));
    const f2 = res.fig2 || {};
    this._fig2(
      (f2.velocity || []).map((v, i) => [v, f2.force[i]]),
      {
        pos: [f2.line_pos?.velocity || [], f2.line_pos?.force || []],
        neg: [f2.line_neg?.velocity || [], f2.line_neg?.force || []],
      },
    );
  }

  // Fig. 2: measured points (scatter) and the two fitted lines, on one velocity axis.
  _fig2(points, lines) {
    const el = $("ch-friction");
    destroyChart(this.fig2);
    el.replaceChildren();
    const xs = new Set();
    for (const [v] of points) xs.add(v);
    for (const v of lines.pos[0]) xs.add(v);
    for (const v of lines.neg[0]) xs.add(v);
    const x = [...xs].sort((a, b) => a - b);
    const at = (pairs) => {
      const m = new Map(pairs);
      return x.map((v) => (m.has(v) ? m.get(v) : null));
    };
    const data = [
      x,
      at(points),
      at(lines.pos[0].map((v, i) => [v, lines.pos[1][i]])),
      at(lines.neg[0].map((v, i) => [v, lines.neg[1][i]])),
    ];
    const width = Math.max(300, el.clientWidth || 500);
    this.fig2 = new uPlot(
      {
        width,
        height: 300,
        scales: { x: { time: false } },
        axes: [
          { label: "velocity [m/s]", labelSize: 14, size: 32, font: "11px sans-serif" },
          { label: "friction force [N]", labelSize: 14, size: 50, font: "11px sans-serif" },
        ],
        series: [
          { label: "v [m/s]" },
          { label: "measured", stroke: "#1f5fbf", paths: () => null, points: { show: true, size: 7, fill: "#1f5fbf" } },
          { label: "fit v > 0", stroke: "#d84315", width: 1.5, spanGaps: true, points: { show: false } },
          { label: "fit v < 0", stroke: "#2e7d32", width: 1.5, spanGaps: true, points: { show: false } },
        ],
      },
      data,
      el,
    );
    this.fig2.root.setAttribute("role", "img");
    this.fig2.root.setAttribute("aria-label", "Friction force versus velocity with the fitted lines (Fig. 2)");
    const ro = new ResizeObserver(() => {
      const w = Math.floor(el.clientWidth);
      if (w > 50 && this.fig2 && Math.abs(w - this.fig2.width) > 1) this.fig2.setSize({ width: w, height: 300 });
    });
    ro.observe(el);
    this.fig2._ro = ro;
  }

  _ab(res, box) {
    const A = res.variants?.A;
    const B = res.variants?.B;
    if (!A || !B) return;
    const label = (v) => {
      const c = v.compensation || {};
      if (res.compare === "estimator") return `fed by ${c.source}`;
      if (res.compare === "feedforward") return c.discrete ? "discrete inverse" : "continuous";
      return c.inertia ? "comp. on" : "comp. off";
    };
    // [key, label, units kind] (the page's units)
    const keys = [
      ["rms_error", "RMS error", "error"],
      ["max_error", "max error", "error"],
      ["settling_time", "settling", "time"],
      ["overshoot", "overshoot", "error"],
      ["final_error", "|final error|", "error"],
      ["rms_u", "RMS u", "voltage"],
    ];
    const shown = (v, kind) => (Number.isFinite(v) ? numText(v * factor(kind), 4) : "–");
    box.appendChild(
      h(
        "table",
        { "aria-label": "A/B comparison means" },
        h("thead", {}, h("tr", {}, h("th", { class: "l", text: "mean" }), h("th", { text: `A (${label(A)})` }), h("th", { text: `B (${label(B)})` }), h("th", { text: "A / B" }))),
        h(
          "tbody",
          {},
          keys.map(([k, label, kind]) => {
            const a = A.mean?.[k];
            const b = B.mean?.[k];
            const ratio = Number.isFinite(a) && Number.isFinite(b) && b !== 0 ? `${(a / b).toFixed(2)}×` : "–";
            return h("tr", {}, h("td", { class: "l", text: `${label} [${unit(kind)}]` }), h("td", { text: shown(a, kind) }), h("td", { text: shown(b, kind) }), h("td", { text: ratio }));
          }),
        ),
      ),
    );
    const per = h("table", { "aria-label": "A/B per move" }, h("thead", {}, h("tr", {}, h("th", { class: "l", text: "variant" }), h("th", { class: "l", text: "move" }), h("th", { text: `RMS e [${unit("error")}]` }), h("th", { text: `max e [${unit("error")}]` }), h("th", { text: `settle [${unit("time")}]` }))));
    const tb = h("tbody");
    for (const [name, v] of [["A", A], ["B", B]]) {
      for (const r of v.moves || []) {
        tb.appendChild(h("tr", {}, h("td", { class: "l", text: name }), h("td", { class: "l", text: r.move_id }), h("td", { text: shown(r.rms_error, "error") }), h("td", { text: shown(r.max_error, "error") }), h("td", { text: shown(r.settling_time, "time") })));
      }
    }
    per.appendChild(tb);
    if (res.disturbed?.length) box.appendChild(h("div", { class: "small warn", text: `${res.disturbed.length} move(s) had rig commands ${res.disturbed[0].max_command_age}+ samples late (host stall): their metrics may be disturbed` }));
    box.appendChild(h("h3", { text: "Per move" }));
    box.appendChild(per);
  }
}
