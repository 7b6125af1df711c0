// Settings: PID gains and anti-windup, compensation parts, default profile, estimators
// (method, λ, prefilter, rate), gains proposed from the identified model, emulator controls.
import { get, post, put } from "./api.js";
import { $, checkbox, field, h, num, selectField, si } from "./dom.js";
import { fmt } from "./units.js";
import { toast } from "./feedback.js";

const GAIN_FIELDS = [
  ["kp", "kp [V/m]"],
  ["ki", "ki [V/(m s)]"],
  ["kd", "kd [V s/m]"],
  ["d_filter_tau", "derivative filter τ [s]"],
  ["kaw", "anti-windup gain kaw [1/s]"],
];

function showResult(what, r) {
  toast(r.ok === false ? "error" : "ok", `${what}: ${r.reason || (r.ok === false ? "refused" : "applied")}`);
}

async function action(what, fn) {
  try {
    const r = await fn();
    showResult(what, r);
    return r;
  } catch (err) {
    toast("error", `${what} refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    return null;
  }
}

export class SettingsPanel {
  constructor(app) {
    this.app = app;
    this.controller = null;
    this.estimators = [];
    this.truth = null;
    this._built = false;
    this._buildStatic();
  }

  _buildStatic() {
    // gains
    const gf = $("gains-form");
    for (const [k, label] of GAIN_FIELDS) gf.appendChild(field(`g-${k}`, label, { type: "number", step: "any", min: "0" }));
    gf.appendChild(h("div", { class: "field" }, h("label", { for: "g-anti_windup", text: "anti-windup" }), h("input", { id: "g-anti_windup", type: "text", readonly: true, title: "Set in config (controller.anti_windup); the API does not change the mode at run time" })));
    gf.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", class: "primary write", id: "btn-gains", text: "Apply gains" }), h("button", { type: "button", id: "btn-gains-reload", text: "Reload" })));
    gf.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.applyGains();
    });
    $("btn-gains-reload").addEventListener("click", () => this.load());

    // compensation
    const cf = $("comp-form");
    const parts = [
      ["inertia", "inertia feedforward (Tm/K)·a_ref"],
      ["viscous", "viscous feedforward (1/K)·v_ref"],
      ["coulomb", "Coulomb feedforward Fc·sign(v_ref)"],
      ["adaptive", "adaptive: use the live estimates (through the guard)"],
      ["discrete", "inertia + viscous from the exact inverse of the discrete model G(z)"],
      ["integrator_release", "release a stiction-band integrator when a move starts"],
    ];
    for (const [k, label] of parts) cf.appendChild(checkbox(`c-${k}`, label, false));
    cf.appendChild(selectField("c-source", "feedforward fed by estimator", [], ""));
    cf.appendChild(h("div", { class: "small muted", id: "c-inuse" }));
    cf.addEventListener("change", (ev) => {
      const id = ev.target.id;
      if (!id.startsWith("c-")) return;
      const key = id.slice(2);
      this.applyCompensation({ [key]: ev.target.type === "checkbox" ? ev.target.checked : ev.target.value });
    });

    // default profile
    const pf = $("profile-form");
    pf.appendChild(selectField("p-kind", "kind", [["cubic", "cubic"], ["quintic", "quintic"], ["trapezoid", "trapezoid"], ["scurve", "S-curve"]], "cubic"));
    pf.appendChild(field("p-duration", "duration [ms]", { type: "number", step: "1", min: "1" }));
    pf.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", class: "write", text: "Apply default profile" })));
    pf.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.applyProfile();
    });

    // scenario (emulator)
    const sf = $("scenario-form");
    sf.appendChild(field("s-m", "moving mass m [kg] (payload)", { type: "number", step: "0.01", min: "0" }));
    sf.appendChild(field("s-b", "viscous friction b [N s/m]", { type: "number", step: "0.1", min: "0" }));
    sf.appendChild(field("s-coulomb", "Coulomb level [N]", { type: "number", step: "0.01", min: "0" }));
    sf.appendChild(field("s-disturbance", "external force [N]", { type: "number", step: "0.01" }));
    sf.appendChild(field("s-noise_sigma", "noise σ [µm]", { type: "number", step: "0.1", min: "0" }));
    sf.appendChild(selectField("s-noise_kind", "noise kind", ["(unchanged)", "none", "white", "ar1"], "(unchanged)"));
    sf.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", class: "primary write", id: "btn-scenario", text: "Apply to emulator" }), h("button", { type: "button", id: "btn-scenario-truth", text: "Fill from truth" })));
    sf.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.applyScenario();
    });
    $("btn-scenario-truth").addEventListener("click", () => this.fillScenario(true));

    // gain proposal
    const prf = $("propose-form");
    prf.appendChild(field("pr-bw", "closed-loop pole [Hz]", { type: "number", step: "1", min: "1", value: "30" }));
    prf.appendChild(selectField("pr-est", "model from", [["", "compensation source"], ["__nominal__", "nominal (config)"]], ""));
    prf.appendChild(h("div", { class: "actions full" }, h("button", { type: "submit", id: "btn-propose", text: "Propose gains from the model" })));
    prf.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.propose();
    });
  }

  async load() {
    const [ctl, ests, params] = await Promise.allSettled([get("/api/controller"), get("/api/estimators"), get("/api/params")]);
    if (ctl.status === "fulfilled") {
      this.controller = ctl.value;
      this._fillController();
    } else {
      toast("error", `Controller settings unavailable: ${ctl.reason.message}`);
    }
    if (ests.status === "fulfilled") {
      this.estimators = ests.value.estimators || [];
      this._fillEstimators();
      if (this.controller) this._fillSource();
    } else {
      $("est-list").replaceChildren(h("p", { class: "small muted", text: `Estimators unavailable: ${ests.reason.message}` }));
    }
    if (params.status === "fulfilled") {
      this.truth = params.value.truth;
      if (!this._scenarioFilled) this.fillScenario(false);
    }
    this.app.applyWritable();
  }

  _fillController() {
    const c = this.controller;
    if (c.gains) {
      for (const [k] of GAIN_FIELDS) $(`g-${k}`).value = String(c.gains[k]);
      $("g-anti_windup").value = c.gains.anti_windup;
    }
    if (c.compensation) for (const k of ["inertia", "viscous", "coulomb", "adaptive", "discrete", "integrator_release"]) $(`c-${k}`).checked = !!c.compensation[k];
    this._fillSource();
    const p = c.params_in_use || {};
    $("c-inuse").textContent = `model in use: K ${si(p.K, 1, 4)} m/(V s), Tm ${fmt(p.Tm, "time")}, Coulomb ${si(p.coulomb_volts, 1, 3)} V (${p.source ?? "?"})${c.degraded ? " — degraded" : ""}`;
    if (c.default_profile) {
      $("p-kind").value = c.default_profile.kind;
      $("p-duration").value = String(Math.round(c.default_profile.duration * 1e3 * 1000) / 1000);
    }
  }

  _fillEstimators() {
    const list = $("est-list");
    list.replaceChildren();
    const sel = $("pr-est");
    for (const o of [...sel.options]) if (o.value && o.value !== "__nominal__") o.remove();
    for (const e of this.estimators) {
      sel.appendChild(h("option", { value: e.name, text: e.name }));
      const cfg = e.config || {};
      const id = (k) => `e-${e.name}-${k}`;
      const form = h(
        "form",
        { class: "est-card form-grid", novalidate: true, "aria-label": `Estimator ${e.name}`, "data-estimator": e.name },
        h("div", { class: "title full" }, h("span", { text: e.name }), h("span", { class: "small muted", text: `${e.valid ? "valid" : "invalid"} · ${e.health} · ${e.updates} updates` })),
        h("div", { class: "small full", text: `m = ${si(e.m, 1, 4)} kg · b = ${si(e.b, 1, 3)} N s/m · K = ${si(e.K, 1, 4)} m/(V s) · Tm = ${fmt(e.Tm, "time")}` }),
        selectField(id("method"), "method", [["rive", "RIVE"], ["rls", "RLS"]], cfg.method),
        field(id("lam"), "forgetting λ", { type: "number", step: "any", min: "0", max: "1", value: cfg.lam }),
        field(id("prefilter_tau"), "prefilter τ [ms]", { type: "number", step: "any", min: "0", value: cfg.prefilter_tau ? cfg.prefilter_tau * 1e3 : 0 }),
        field(id("decimation"), "rate ÷N (Ts = N·T)", { type: "number", step: "1", min: "1", value: cfg.decimation }),
        selectField(id("instrument"), "instrument", [["aux", "auxiliary model (u)"], ["reference", "reference-driven"]], cfg.instrument, "field wide"),
        h(
          "div",
          { class: "actions full" },
          h("button", { type: "submit", class: "write", text: `Apply to ${e.name}` }),
          h("button", { type: "button", class: "write", "data-action": "reset", text: `Reset ${e.name}` }),
        ),
      );
      form.addEventListener("submit", (ev) => {
        ev.preventDefault();
        this.applyEstimator(e.name);
      });
      form.querySelector('[data-action="reset"]').addEventListener("click", () =>
        action(`Reset ${e.name}`, () => post(`/api/estimators/${encodeURIComponent(e.name)}/reset`)),
      );
      list.appendChild(form);
    }
    this.app.applyWritable();
  }

  fillScenario(force) {
    const t = this.truth;
    if (!t) {
      if (force) toast("warn", "No emulator truth received (hardware rig, or the rig is not running)");
      return;
    }
    this._scenarioFilled = true;
    $("s-m").value = String(+t.m.toPrecision(6));
    $("s-b").value = String(+t.b.toPrecision(6));
    $("s-coulomb").value = String(+t.coulomb.toPrecision(6));
  }

  async applyGains() {
    if (!this.app.writable()) return;
    const body = {};
    try {
      for (const [k] of GAIN_FIELDS) {
        const v = num(`g-${k}`);
        if (v !== null && (!this.controller?.gains || v !== this.controller.gains[k])) body[k] = v;
      }
    } catch (err) {
      toast("error", `Gains not sent: ${err.message}`);
      return;
    }
    if (!Object.keys(body).length) {
      toast("warn", "Gains unchanged: nothing sent");
      return;
    }
    await action("Gains", () => put("/api/controller/gains", body));
    this.load();
  }

  // The estimator select: every running estimator, the controller's current source selected.
  _fillSource() {
    const sel = $("c-source");
    const names = (this.estimators || []).map((e) => e.name);
    const cur = this.controller?.compensation?.source || "";
    if (cur && !names.includes(cur)) names.unshift(cur);
    if (sel.options.length !== names.length || [...sel.options].some((o, i) => o.value !== names[i])) {
      sel.replaceChildren(...names.map((n) => h("option", { value: n, text: n })));
    }
    sel.value = cur;
  }

  async applyCompensation(change) {
    if (!this.app.writable()) return;
    const what = Object.entries(change).map(([k, v]) => (typeof v === "boolean" ? `${k} ${v ? "on" : "off"}` : `${k} → ${v}`)).join(", ");
    await action(`Compensation ${what}`, () => put("/api/controller/compensation", change));
    this.load();
  }

  async applyProfile() {
    if (!this.app.writable()) return;
    let d;
    try {
      d = num("p-duration");
    } catch (err) {
      toast("error", err.message);
      return;
    }
    const body = { kind: $("p-kind").value };
    if (d !== null) body.duration = d / 1e3;
    await action("Default profile", () => put("/api/controller/profile", body));
    this.load();
  }

  async applyEstimator(name) {
    if (!this.app.writable()) return;
    const e = this.estimators.find((x) => x.name === name);
    const cfg = (e && e.config) || {};
    const id = (k) => `e-${name}-${k}`;
    const body = {};
    try {
      const method = $(id("method")).value;
      if (method !== cfg.method) body.method = method;
      const lam = num(id("lam"));
      if (lam !== null && lam !== cfg.lam) body.lam = lam;
      const tau = num(id("prefilter_tau"));
      if (tau !== null && tau / 1e3 !== (cfg.prefilter_tau ?? 0)) body.prefilter_tau = tau / 1e3;
      const dec = num(id("decimation"));
      if (dec !== null && dec !== cfg.decimation) body.decimation = Math.round(dec);
      const instr = $(id("instrument")).value;
      if (instr !== cfg.instrument) body.instrument = instr;
    } catch (err) {
      toast("error", `Estimator ${name}: ${err.message}`);
      return;
    }
    if (!Object.keys(body).length) {
      toast("warn", `Estimator ${name}: nothing changed`);
      return;
    }
    await action(`Estimator ${name}`, () => put(`/api/estimators/${encodeURIComponent(name)}`, body));
    this.load();
  }

  async applyScenario() {
    if (!this.app.writable()) return;
    const body = {};
    try {
      const t = this.truth || {};
      const pairs = [["m", "s-m", 1], ["b", "s-b", 1], ["coulomb", "s-coulomb", 1], ["disturbance", "s-disturbance", 1], ["noise_sigma", "s-noise_sigma", 1e-6]];
      for (const [k, elId, scale] of pairs) {
        const v = num(elId);
        if (v === null) continue;
        const x = v * scale;
        if (t[k] !== undefined && Math.abs(t[k] - x) <= 1e-12 * Math.max(1, Math.abs(x))) continue;
        body[k] = x;
      }
      const kind = $("s-noise_kind").value;
      if (kind !== "(unchanged)") body.noise_kind = kind;
    } catch (err) {
      toast("error", `Scenario not sent: ${err.message}`);
      return;
    }
    if (!Object.keys(body).length) {
      toast("warn", "Emulator unchanged: the values equal the current truth");
      return;
    }
    const r = await action("Emulator scenario", () => post("/api/rig/scenario", body));
    if (r) this.app.charts?.markEvent?.(`scenario ${Object.keys(body).join(",")}`);
  }

  async propose() {
    let bw;
    try {
      bw = num("pr-bw") ?? 30;
    } catch (err) {
      toast("error", err.message);
      return;
    }
    const src = $("pr-est").value;
    const q = new URLSearchParams({ bandwidth_hz: String(bw) });
    if (src === "__nominal__") q.set("nominal", "true");
    else if (src) q.set("estimator", src);
    const box = $("proposal");
    try {
      const p = await get(`/api/controller/proposed-gains?${q}`);
      this.proposal = p;
      const g = p.gains;
      box.replaceChildren(
        h("div", { text: `From ${p.estimator ?? "the nominal model"}: K ${si(p.K, 1, 4)} m/(V s), Tm ${fmt(p.Tm, "time")}, poles at ${p.bandwidth_hz} Hz` }),
        h("div", { class: "mono", text: `kp ${si(g.kp, 1, 1)}  ki ${si(g.ki, 1, 0)}  kd ${si(g.kd, 1, 4)}  kaw ${si(g.kaw, 1, 2)}` }),
        h("div", { text: `phase margin ${si(p.phase_margin_deg, 1, 1)}°, −3 dB ${si(p.bandwidth_3db_hz, 1, 1)} Hz, crossover ${si(p.crossover_hz, 1, 1)} Hz, |S|max ${si(p.sensitivity_peak, 1, 2)}` }),
        ...(p.warnings || []).map((w) => h("div", { class: "small", style: "color: var(--warn)", text: `⚠ ${w}` })),
        h("div", { class: "actions" }, h("button", { type: "button", class: "primary write", id: "btn-apply-proposal", text: "Apply these gains", onclick: () => this.applyProposal() })),
      );
      box.classList.remove("hidden");
      this.app.applyWritable();
      toast("ok", `Gains proposed for ${p.bandwidth_hz} Hz poles`);
    } catch (err) {
      box.classList.add("hidden");
      toast("error", `No gain proposal: ${err.reason || err.message}`);
    }
  }

  async applyProposal() {
    if (!this.app.writable() || !this.proposal) return;
    const g = this.proposal.gains;
    await action("Proposed gains", () => put("/api/controller/gains", { kp: g.kp, ki: g.ki, kd: g.kd, d_filter_tau: g.d_filter_tau, kaw: g.kaw }));
    this.load();
  }
}
