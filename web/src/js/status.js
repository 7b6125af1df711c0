// Status bar: process liveliness, mode, sample rate, late-command rate, faults; e-stop and reset.
import { post, get } from "./api.js";
import { $, h } from "./dom.js";
import { toast } from "./feedback.js";

const ORDER = ["rig", "controller", "estimator", "recorder", "api", "rerun", "rerun-logger"];
const OPTIONAL = new Set(["rerun", "rerun-logger"]); // optional: shown only when running

export class StatusBar {
  constructor(app) {
    this.app = app;
    this.rig = null;
    this.error = null;
    $("btn-estop").addEventListener("click", () => this.estop());
    $("btn-reset").addEventListener("click", () => this.reset());
  }

  async estop() {
    try {
      const r = await post("/api/rig/estop");
      toast(r.ok ? "ok" : "error", r.ok ? `E-stop: ${r.reason || "rig in the safe state"}` : `E-stop refused: ${r.reason}`);
    } catch (err) {
      toast("error", `E-stop failed: ${err.message}`);
    }
    this.poll();
  }

  async reset() {
    try {
      const r = await post("/api/rig/reset");
      toast(r.ok ? "ok" : "error", r.ok ? `Fault reset: ${r.reason || "done"}` : `Reset refused: ${r.reason}`);
    } catch (err) {
      toast("error", `Reset failed: ${err.message}`);
    }
    this.poll();
  }

  // Poll /api/rig every `periodMs`, one request at a time (a slow API is not flooded).
  start(periodMs = 1000) {
    const loop = async () => {
      await this.poll();
      this._timer = setTimeout(loop, periodMs);
    };
    loop();
  }

  async poll() {
    try {
      this.rig = await get("/api/rig", { timeoutMs: 8000 });
      this.error = null;
    } catch (err) {
      this.error = err.message;
    }
    this.render();
    return this.rig;
  }

  render() {
    const r = this.rig;
    const procs = $("procs");
    const key = JSON.stringify([this.error, r && r.processes]);
    if (key !== this._procsKey) {
      this._procsKey = key;
      procs.replaceChildren();
      if (this.error) {
        // the API does not answer: say so; the other processes are unknown, not "alive"
        procs.appendChild(h("li", { class: "proc", "data-role": "api", "data-alive": "false", title: this.error, "aria-label": "api not answering", text: "api not answering" }));
      }
      if (r) {
        const roles = [...ORDER, ...Object.keys(r.processes).filter((k) => !ORDER.includes(k))];
        for (const role of roles) {
          const p = r.processes[role];
          if (!p || (this.error && role === "api")) continue;
          if (OPTIONAL.has(role) && !p.alive) continue;
          const since = p.since ? new Date(p.since * 1000).toLocaleTimeString([], { hour12: false }) : "never seen";
          const alive = this.error ? "unknown" : String(!!p.alive);
          procs.appendChild(
            h("li", {
              class: "proc",
              "data-role": role,
              "data-alive": alive,
              title: `${role}: ${alive === "true" ? "alive" : alive === "unknown" ? "unknown (the API does not answer)" : "not alive"} (since ${since})`,
              "aria-label": `${role} ${alive === "true" ? "alive" : alive === "unknown" ? "unknown" : "not alive"}`,
              text: role,
            }),
          );
        }
      }
    }
    if (!r) return;
    $("rig-id").textContent = `${r.rig_id}${r.hardware ? " (hardware)" : " (emulator)"}`;
    $("st-mode").textContent = r.mode === "lockstep" ? "lock-step" : r.mode === "realtime" ? "real-time" : (r.mode ?? "–");
    $("st-rate").textContent = r.rate_hz ? `${r.rate_hz >= 1000 ? `${r.rate_hz / 1000} kHz` : `${r.rate_hz} Hz`}` : "–";
    const late = $("st-late");
    const fmtPct = (rate) => {
      const pct = rate * 100;
      return `${pct < 0.01 && pct > 0 ? pct.toExponential(1) : pct.toFixed(2)} %`;
    };
    if (r.late_command_rate === null || r.late_command_rate === undefined) {
      late.textContent = "–";
      late.className = "v";
    } else {
      // the last 10 s decide the colour (what the loop does now); since start is the record
      const recent = r.late_command_rate_10s ?? r.late_command_rate;
      const pct = recent * 100;
      late.textContent = `${fmtPct(recent)} 10 s · ${fmtPct(r.late_command_rate)} all`;
      late.className = `v ${r.realtime_ok === false || pct > 1 ? "bad" : pct > 0.1 ? "warn" : "ok"}`;
      const loop = r.loop || {};
      const host = r.realtime_ok === false ? "this host does not hold the rate now (see README: Real time). " : "";
      late.title = `${host}last 10 s: held ${loop.held_10s ?? "?"} of ${loop.ticks_10s ?? "?"} ticks; since start: held ${loop.held ?? "?"} of ${loop.ticks ?? "?"} (late ${loop.late ?? "?"}, missing ${loop.missing ?? "?"}); rtt p99 ${loop.rtt_p99_us !== undefined ? loop.rtt_p99_us.toFixed(0) : "?"} µs; stalls ${loop.stalls ?? "?"}; self-test ${loop.selftest || "?"}`;
    }
    const servo = $("st-servo");
    servo.textContent = r.controller_state ?? "–";
    servo.className = `v ${["fault", "estop"].includes(r.controller_state) ? "bad" : ["moving", "settling"].includes(r.controller_state) ? "warn" : "ok"}`;
    const faults = [...(r.faults || [])];
    if (r.estop && !faults.some((f) => f.includes("estop") || f.includes("e-stop"))) faults.unshift("e-stop latched");
    const ft = $("fault-text");
    ft.textContent = faults.length ? faults.join("; ") : "none";
    ft.title = ft.textContent;
    ft.className = `v ${faults.length ? "bad" : "ok"}`;
    $("btn-estop").dataset.latched = String(!!r.estop);
    document.body.dataset.estop = String(!!r.estop);
    document.body.dataset.fault = String(faults.length > 0);
  }
}
