// vcmrig dashboard entry point: token, tabs, telemetry, and the panels.
import { get } from "./api.js";
import { hasToken, initToken } from "./auth.js";
import { $ } from "./dom.js";
import { ConfigurationsPanel } from "./configs.js";
import { CyclesPanel } from "./cycles.js";
import { ExperimentsPanel } from "./experiments.js";
import { FleetPanel } from "./fleet.js";
import { FrfPanel } from "./frf.js";
import { logActivity, toast } from "./feedback.js";
import { HistoryPanel } from "./history.js";
import { LiveCharts } from "./live.js";
import { MovePanel } from "./move.js";
import { SettingsPanel } from "./settings.js";
import { SignalsPanel } from "./signals.js";
import { LiveSpectrum } from "./spectrum.js";
import { StatusBar } from "./status.js";
import { REGISTRY } from "./tools.js";
import * as units from "./units.js";
import { Telemetry } from "./ws.js";

// what the built-in charts need; the signal picker adds the channels of the fields it plots
// (`moves`: move state changes, so the page learns that a move ended without polling)
const CHANNELS = ["position", "reference", "error", "command", "pid", "feedforward", "params", "truth", "status", "moves"];
const FINAL = new Set(["done", "aborted", "failed"]);

class App {
  constructor() {
    initToken();
    this._units();
    this.latestReference = NaN;
    this.lastStatus = null;
    this.knownMoves = new Map(); // id -> state, to announce transitions
    this.liveMoves = new Map(); // id -> move (GET /api/moves once, then the WebSocket's `moves`)
    this.ownMoves = new Set(); // moves started from this page: their end is a toast
    this.seenRunning = new Set(); // moves the telemetry showed moving/settling
    this.status = new StatusBar(this);
    this.charts = new LiveCharts();
    this.move = new MovePanel(this);
    this.settings = new SettingsPanel(this);
    this.history = new HistoryPanel(this);
    this.configs = new ConfigurationsPanel(this);
    this.experiments = new ExperimentsPanel(this);
    this.cycles = new CyclesPanel(this);
    this.frf = new FrfPanel(this);
    this.fleet = new FleetPanel(this);
    this.telemetry = null;
    this.signals = new SignalsPanel(this);
    this.spectrum = new LiveSpectrum(this.charts);
    this.tools = REGISTRY;
    this.units = units;
    this._tabs();
    this._toolbar();
    this.applyWritable();
    this.telemetry = new Telemetry({
      channels: [...CHANNELS, ...this.signals.channels()],
      rateHz: 30,
      onFrame: (f) => this.onFrame(f),
      onState: (s, why) => this.onWsState(s, why),
    });
    this._statsLoop();
    this.status.start(1000);
    this.fleet.start(1000);
    this.loadMoves();
    this.move.updatePreview();
    this.telemetry.start();
    this._initEstimators(); // recent parameter history is put in front of the live stream
    window.vcmrig = this; // for tests and the console
  }

  // The units toggle (status bar): one choice for the page, kept in localStorage; the server's
  // [display] units when this browser never chose.
  _units() {
    const radios = [...document.querySelectorAll('#units-toggle input[name="units"]')];
    const sync = () => {
      for (const r of radios) r.checked = r.value === units.system();
      document.body.dataset.units = units.system();
    };
    units.onChange((s, before) => {
      units.relabel(document, before);
      sync();
    });
    for (const r of radios) r.addEventListener("change", () => r.checked && units.setSystem(r.value));
    units.relabel(document, "si"); // the page is written in SI
    sync();
    if (!units.userChose()) {
      get("/api/display", { timeoutMs: 3000 })
        .then((d) => {
          if (!units.userChose() && units.SYSTEMS.includes(d.units)) units.setSystem(d.units, { persist: false });
        })
        .catch(() => {
          /* an older API: SI */
        });
    }
  }

  updateChannels() {
    if (this.telemetry) this.telemetry.setChannels([...CHANNELS, ...this.signals.channels()]);
  }

  writable() {
    if (hasToken()) return true;
    toast("warn", "Read-only: open the URL with ?token=… (printed by make run) to do this");
    return false;
  }

  applyWritable() {
    const ok = hasToken();
    $("readonly-banner").classList.toggle("hidden", ok);
    const badge = $("auth-badge");
    badge.textContent = ok ? "operator (token)" : "read-only";
    badge.classList.toggle("ro", !ok);
    document.body.dataset.readonly = String(!ok);
    for (const e of document.querySelectorAll(".write, #btn-estop, #btn-reset")) {
      e.disabled = !ok;
      if (!ok) e.title = "Read-only: the page was opened without the token";
      else if (e.title.startsWith("Read-only")) e.title = "";
    }
  }

  async _initEstimators() {
    try {
      const p = await get("/api/params", { timeoutMs: 3000 });
      const names = Object.keys(p.estimators);
      if (!names.length) return;
      this.charts.setEstimators(names);
      this.settings.truth = p.truth;
      const hist = await Promise.all(
        names.map((n) => get(`/api/params/history?estimator=${encodeURIComponent(n)}&source=live&limit=5000`, { timeoutMs: 3000 }).catch(() => null)),
      );
      const rows = this.charts.prefill(Object.fromEntries(names.map((n, i) => [n, hist[i]])));
      if (rows) logActivity("ok", `parameter charts: ${rows} recent estimates loaded`);
    } catch {
      /* the telemetry frames name the estimators as they arrive */
    }
  }

  _tabs() {
    const tabs = [...document.querySelectorAll('[role="tab"]')];
    const show = (tab) => {
      for (const t of tabs) {
        const on = t === tab;
        t.setAttribute("aria-selected", String(on));
        t.tabIndex = on ? 0 : -1;
        $(t.getAttribute("aria-controls")).classList.toggle("active", on);
      }
      const id = tab.id.replace("tabbtn-", "");
      if (id === "settings") this.settings.load();
      if (id === "history") {
        this.history.load();
        this.cycles.load();
      }
      if (id === "configs") this.configs.load();
      if (id === "experiments") this.experiments.load();
      if (id === "frf") this.frf.load();
      if (id === "cycles") this.cycles.load();
      if (id === "live") for (const c of this.charts.allCharts()) c._drawnKey = "";
      window.location.hash = id === "live" ? "" : id;
    };
    for (const t of tabs) {
      t.addEventListener("click", () => show(t));
      t.addEventListener("keydown", (ev) => {
        const i = tabs.indexOf(t);
        let j = null;
        if (ev.key === "ArrowRight") j = (i + 1) % tabs.length;
        if (ev.key === "ArrowLeft") j = (i - 1 + tabs.length) % tabs.length;
        if (j !== null) {
          tabs[j].focus();
          show(tabs[j]);
        }
      });
    }
    const initial = window.location.hash.replace("#", "");
    const tab = tabs.find((t) => t.id === `tabbtn-${initial}`);
    if (tab) show(tab);
  }

  _toolbar() {
    $("btn-pause").addEventListener("click", () => this.charts.pause(!this.charts.paused));
    $("btn-live").addEventListener("click", () => this.charts.live());
    $("btn-clear").addEventListener("click", () => this.charts.clear());
    $("sel-window").addEventListener("change", (ev) => this.charts.setWindow(Number(ev.target.value)));
  }

  onWsState(state, why) {
    if (state === "open") {
      logActivity("ok", "telemetry connected");
      if (this.wsState && this.wsState !== "open") this.loadMoves(); // changes missed meanwhile
    }
    if (state === "closed") logActivity("warn", `telemetry closed (${why}); reconnecting`);
    this.wsState = state;
  }

  onFrame(f) {
    if (f.type === "error") {
      toast("error", `Telemetry: ${f.detail}`);
      return;
    }
    if (f.type !== "telemetry") return;
    this.charts.ingest(f);
    this.signals.ingest(f);
    const r = f.reference?.r;
    if (r && r.length && r[r.length - 1] !== null) this.latestReference = r[r.length - 1];
    if (f.status) {
      this.lastStatus = f.status;
      if (f.status.move_id) this.seenRunning.add(f.status.move_id);
      this.move.setActive(f.status);
    }
    if (f.moves && f.moves.length) this.onMoves(f.moves);
  }

  onMoveAccepted(r) {
    this.ownMoves.add(r.id);
    const seen = this.liveMoves.get(r.id);
    if (seen && FINAL.has(seen.state)) {
      this._announce(seen); // over before the reply came back: its end arrived first
      return;
    }
    this.knownMoves.set(r.id, seen ? seen.state : r.state);
    const req = { target: r.target, profile: r.profile, start: r.start, duration: r.duration };
    if (!seen) this.onMoves([{ id: r.id, state: r.state, queued_position: r.queued_position, request: req }]);
  }

  // Move state changes from the WebSocket (the controller's events, newest state per move).
  onMoves(changes) {
    let finished = false;
    for (const m of changes) {
      const before = this.knownMoves.get(m.id);
      this.liveMoves.delete(m.id); // re-inserted: newest last
      this.liveMoves.set(m.id, m);
      if (before !== m.state && FINAL.has(m.state) && (before !== undefined || this.ownMoves.has(m.id))) {
        this._announce(m);
        finished = true;
      }
      this.knownMoves.set(m.id, m.state);
    }
    while (this.liveMoves.size > 200) this.liveMoves.delete(this.liveMoves.keys().next().value);
    this._showMoves();
    if (finished && $("tab-history").classList.contains("active")) this.history.load();
  }

  _announce(m) {
    if (this.announced?.has(m.id)) return;
    (this.announced ??= new Set()).add(m.id);
    const e = m.metrics?.rms_error ?? m.controller?.rms_error_moving;
    const kind = m.state === "done" ? "ok" : "error";
    const text = `Move ${m.id} ${m.state}${m.reason ? `: ${m.reason}` : ""}${Number.isFinite(e) ? ` — RMS error ${units.fmt(e, "error")}` : ""}`;
    if (this.ownMoves.has(m.id)) toast(kind, text);
    else logActivity(kind, text);
    this.knownMoves.set(m.id, m.state);
  }

  _showMoves() {
    this.move.setMoves([...this.liveMoves.values()].reverse()); // newest first, as the API lists
  }

  // The recent moves once (page load, telemetry reconnected); from then on the WebSocket's
  // `moves` channel says when a move is queued, runs and ends: no polling.
  async loadMoves() {
    try {
      const res = await get("/api/moves?limit=30", { timeoutMs: 4000 });
      for (const m of [...res.items].reverse()) {
        const known = this.liveMoves.get(m.id);
        if (known && FINAL.has(known.state) && !FINAL.has(m.state)) continue; // WS is newer
        this.liveMoves.delete(m.id);
        this.liveMoves.set(m.id, m);
        if (!this.knownMoves.has(m.id)) this.knownMoves.set(m.id, m.state);
      }
      this._showMoves();
    } catch {
      setTimeout(() => this.loadMoves(), 3000); // the API is not up yet: try again
    }
  }

  _statsLoop() {
    let last = performance.now();
    let frames = 0;
    let samples = 0;
    let renders = 0;
    let starvedFor = 0;
    let wasStarved = false;
    setInterval(() => {
      const now = performance.now();
      const dt = (now - last) / 1000;
      last = now;
      const df = this.charts.frames - frames;
      const ds = this.charts.samples - samples;
      const dr = this.charts.renders - renders;
      frames = this.charts.frames;
      samples = this.charts.samples;
      renders = this.charts.renders;
      const ws = this.wsState === "open" ? "live" : this.wsState || "connecting";
      const fps = df / dt;
      // starved: an open socket delivering under half the requested frame rate for 2 s in a row
      // (the API's event loop is stalled, or frames are dropped for this client)
      const slow = this.wsState === "open" && fps < 0.5 * this.telemetry.rateHz;
      starvedFor = slow ? starvedFor + 1 : 0;
      const starved = starvedFor >= 2;
      const info = $("telemetry-info");
      const base = `${ws} · ${fps.toFixed(0)} frames/s · ${(ds / dt).toFixed(0)} samples/s · ${(dr / dt).toFixed(0)} redraws/s · dropped ${this.telemetry.dropped} · skipped ${this.telemetry.skipped}`;
      info.textContent = starved ? `TELEMETRY STARVED: ${fps.toFixed(1)} of ${this.telemetry.rateHz} frames/s · ${base}` : base;
      info.classList.toggle("starved", starved);
      info.dataset.starved = String(starved);
      if (starved && !wasStarved) logActivity("warn", `telemetry starved: ${fps.toFixed(1)} of ${this.telemetry.rateHz} frames/s (charts lag)`);
      if (!starved && wasStarved) logActivity("ok", "telemetry rate back to normal");
      wasStarved = starved;
    }, 1000);
  }
}

window.addEventListener("DOMContentLoaded", () => {
  try {
    new App();
  } catch (err) {
    document.body.prepend(Object.assign(document.createElement("pre"), { textContent: `dashboard failed to start: ${err.stack || err}`, role: "alert" }));
    throw err;
  }
});
