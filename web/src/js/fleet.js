// Fleet overview: a card per rig (GET /api/rigs) with its state, late-command share, current
// move and position; e-stop per rig and for every rig; "Show" opens the pages of that rig
// (?rig=<id> in the URL).
import { currentRig, get, post } from "./api.js";
import { $, h } from "./dom.js";
import { fmt } from "./units.js";
import { toast } from "./feedback.js";

const ROLES = ["rig", "controller", "estimator", "recorder"];

function pct(rate) {
  if (rate === null || rate === undefined) return "–";
  const p = rate * 100;
  return `${p < 0.01 && p > 0 ? p.toExponential(1) : p.toFixed(2)} %`;
}

// An estimate with the emulator's truth beside it (none on hardware).
function est(value, truth, unit) {
  const v = value === null || value === undefined ? "–" : value.toPrecision(3);
  return truth === null || truth === undefined ? `${v} ${unit}` : `${v} ${unit} (true ${truth.toPrecision(3)})`;
}

export function rigUrl(id, isDefault) {
  const url = new URL(window.location.href);
  if (isDefault) url.searchParams.delete("rig");
  else url.searchParams.set("rig", id);
  url.hash = "";
  return url.pathname + url.search;
}

export class FleetPanel {
  constructor(app) {
    this.app = app;
    this.data = null;
    $("btn-estop-all").addEventListener("click", () => this.estopAll());
  }

  start(periodMs = 1000) {
    const loop = async () => {
      await this.poll();
      this._timer = setTimeout(loop, periodMs);
    };
    loop();
  }

  async poll() {
    try {
      this.data = await get("/api/rigs", { timeoutMs: 8000 });
      this.error = null;
    } catch (err) {
      this.error = err.message;
    }
    this.render();
  }

  async estop(id) {
    if (!this.app.writable()) return;
    try {
      const r = await post(`/api/rigs/${encodeURIComponent(id)}/estop`);
      toast(r.ok ? "ok" : "error", r.ok ? `E-stop ${id}: ${r.reason || "safe state"}` : `E-stop ${id} refused: ${r.reason}`);
    } catch (err) {
      toast("error", `E-stop ${id} failed: ${err.message}`);
    }
    this.poll();
  }

  async estopAll() {
    if (!this.app.writable()) return;
    try {
      const r = await post("/api/rigs/estop");
      const bad = Object.entries(r.results).filter(([, x]) => !x.ok);
      if (bad.length) toast("error", `E-stop refused on ${bad.map(([id, x]) => `${id} (${x.reason})`).join(", ")}`);
      else toast("ok", `E-stop: every rig (${Object.keys(r.results).join(", ")})`);
    } catch (err) {
      toast("error", `E-stop all failed: ${err.message}`);
    }
    this.poll();
  }

  render() {
    const box = $("fleet-cards");
    const note = $("fleet-note");
    if (this.error) {
      note.textContent = `The API does not answer: ${this.error}`;
      return;
    }
    const d = this.data;
    if (!d) return;
    const shown = currentRig() || d.default_rig;
    note.textContent = `${d.rigs.length} rig${d.rigs.length === 1 ? "" : "s"}; the other pages show ${shown}.`;
    const ro = document.body.dataset.readonly === "true";
    // cards are updated in place (one per rig, kept across polls): a re-render must never
    // replace the E-stop button an operator is about to click
    this.cards = this.cards || new Map();
    const ids = d.rigs.map((r) => r.rig_id);
    for (const [id, card] of this.cards) {
      if (!ids.includes(id)) {
        card.remove();
        this.cards.delete(id);
      }
    }
    d.rigs.forEach((r, i) => {
      let card = this.cards.get(r.rig_id);
      if (!card) {
        card = this._card(r.rig_id);
        this.cards.set(r.rig_id, card);
      }
      if (box.children[i] !== card) box.insertBefore(card, box.children[i] || null);
      this._update(card, r, shown, ro);
    });
  }

  _card(id) {
    const dd = (cls) => h("dd", { class: cls });
    return h(
      "article",
      { class: "rig-card", "data-rig": id, "aria-label": `rig ${id}` },
      h("h3", {}, id, h("small", { class: "rc-default" })),
      h("ul", { class: "procs" }, ...ROLES.map((role) => h("li", { class: "proc", "data-role": role, text: role }))),
      h(
        "dl",
        {},
        h("dt", { text: "Rig" }), dd("rc-state"),
        h("dt", { text: "Servo" }), dd("rc-servo v"),
        h("dt", { text: "Late 10 s" }), dd("rc-late v"),
        h("dt", { text: "Move" }), dd("rc-move"),
        h("dt", { text: "Position" }), dd("rc-pos"),
        h("dt", { text: "m" }), dd("rc-m"),
        h("dt", { text: "b" }), dd("rc-b"),
        h("dt", { text: "Faults" }), dd("rc-faults v"),
      ),
      h(
        "div",
        { class: "rc-actions" },
        h("a", { class: "btn rc-show" }),
        h("button", { type: "button", class: "rc-estop write", "aria-label": `E-stop ${id}`, onclick: () => this.estop(id), text: "E-stop" }),
      ),
    );
  }

  _update(card, r, shown, ro) {
    const set = (sel, text, cls) => {
      const e = card.querySelector(sel);
      if (e.textContent !== text) e.textContent = text;
      if (cls !== undefined) {
        const base = e.className.split(" ").filter((c) => !["ok", "warn", "bad"].includes(c));
        const next = [...base, cls].filter(Boolean).join(" ");
        if (e.className !== next) e.className = next;
      }
    };
    const faults = [...r.faults];
    if (r.estop) faults.unshift("e-stop latched");
    const late = r.late_command_rate_10s;
    const lateCls = late === null || late === undefined ? "" : late > 0.01 ? "bad" : late > 0.001 ? "warn" : "ok";
    const servo = r.controller_state ?? "–";
    const servoCls = ["fault", "estop"].includes(servo) ? "bad" : ["moving", "settling"].includes(servo) ? "warn" : "ok";
    card.className = `rig-card${r.rig_id === shown ? " shown" : ""}`;
    card.dataset.estop = String(r.estop);
    set(".rc-default", r.default ? " default" : "");
    for (const li of card.querySelectorAll(".proc")) li.dataset.alive = String(!!r.alive[li.dataset.role]);
    set(".rc-state", r.state ?? "–");
    set(".rc-servo", servo, servoCls);
    set(".rc-late", pct(late), lateCls);
    set(".rc-move", r.current_move ?? "none");
    set(".rc-pos", r.position === null ? "–" : fmt(r.position, "length", 5));
    set(".rc-m", est(r.m, r.m_true, "kg"));
    set(".rc-b", est(r.b, r.b_true, "N s/m"));
    set(".rc-faults", faults.join("; ") || "none", faults.length ? "bad" : "ok");
    const link = card.querySelector(".rc-show");
    const href = rigUrl(r.rig_id, r.default);
    if (link.getAttribute("href") !== href) link.setAttribute("href", href);
    set(".rc-show", r.rig_id === shown ? "shown" : "Show");
    const btn = card.querySelector(".rc-estop");
    if (btn.disabled !== ro) btn.disabled = ro;
  }
}
