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
    box.replaceChildren(
      ...d.rigs.map((r) => {
        const faults = [...r.faults];
        if (r.estop) faults.unshift("e-stop latched");
        const late = r.late_command_rate_10s;
        const lateCls = late === null || late === undefined ? "" : late > 0.01 ? "bad" : late > 0.001 ? "warn" : "ok";
        const servo = r.controller_state ?? "–";
        const servoCls = ["fault", "estop"].includes(servo) ? "bad" : ["moving", "settling"].includes(servo) ? "warn" : "ok";
        return h(
          "article",
          { class: `rig-card${r.rig_id === shown ? " shown" : ""}`, "data-rig": r.rig_id, "data-estop": String(r.estop), "aria-label": `rig ${r.rig_id}` },
          h("h3", {}, r.rig_id, r.default ? h("small", { text: " default" }) : null),
          h("ul", { class: "procs" }, ...ROLES.map((role) => h("li", { class: "proc", "data-role": role, "data-alive": String(!!r.alive[role]), text: role }))),
          h(
            "dl",
            {},
            h("dt", { text: "Rig" }), h("dd", { class: "rc-state", text: r.state ?? "–" }),
            h("dt", { text: "Servo" }), h("dd", { class: `rc-servo v ${servoCls}`, text: servo }),
            h("dt", { text: "Late 10 s" }), h("dd", { class: `rc-late v ${lateCls}`, text: pct(late) }),
            h("dt", { text: "Move" }), h("dd", { class: "rc-move", text: r.current_move ?? "none" }),
            h("dt", { text: "Position" }), h("dd", { class: "rc-pos", text: r.position === null ? "–" : fmt(r.position, "length", 5) }),
            h("dt", { text: "m" }), h("dd", { class: "rc-m", text: est(r.m, r.m_true, "kg") }),
            h("dt", { text: "b" }), h("dd", { class: "rc-b", text: est(r.b, r.b_true, "N s/m") }),
            h("dt", { text: "Faults" }), h("dd", { class: `rc-faults v ${faults.length ? "bad" : "ok"}`, text: faults.join("; ") || "none" }),
          ),
          h(
            "div",
            { class: "rc-actions" },
            h("a", { class: "btn", href: rigUrl(r.rig_id, r.default), text: r.rig_id === shown ? "shown" : "Show" }),
            h("button", { type: "button", class: "rc-estop write", disabled: ro, "aria-label": `E-stop ${r.rig_id}`, onclick: () => this.estop(r.rig_id), text: "E-stop" }),
          ),
        );
      }),
    );
  }
}
