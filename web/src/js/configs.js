// Configurations: named, versioned gains / compensation / default profile / estimator settings.
// Save the live configuration, load a version onto the stack (read back from the controller and
// the estimator), compare two side by side with the changed fields highlighted
// (/api/configurations, docs/API.md "Configurations").
import { get, post } from "./api.js";
import { $, h } from "./dom.js";
import { toast } from "./feedback.js";

const SECTIONS = ["gains", "compensation", "profile"];

export const shortHash = (hash) => (hash ? hash.slice(0, 10) : "–");

// The saved name@version a move's configuration is known as, else its short hash.
export function configLabel(m) {
  if (m.config_labels?.length) return m.config_labels[m.config_labels.length - 1];
  return m.config_hash ? shortHash(m.config_hash) : null;
}

// [path, value] of every leaf, in document order (as the API's diff orders them).
export function flatten(doc) {
  const out = [];
  if (!doc) return out;
  for (const s of SECTIONS) for (const [k, v] of Object.entries(doc[s] || {})) out.push([`${s}.${k}`, v]);
  for (const name of Object.keys(doc.estimators || {}).sort()) {
    for (const [k, v] of Object.entries(doc.estimators[name])) out.push([`estimators.${name}.${k}`, v]);
  }
  return out;
}

const fmt = (v, present = true) => (!present ? "(absent)" : v === null || v === undefined ? "null" : String(v));

// Side-by-side table of a /api/configurations/diff answer: every field, the changed ones
// highlighted (class "changed"); changedOnly hides the others.
export function diffTable(d, { changedOnly = false, title = "Configuration comparison" } = {}) {
  const changed = new Set(d.changes.map((c) => c.path));
  const fa = new Map(flatten(d.a.contents));
  const fb = new Map(flatten(d.b.contents));
  const paths = [...fa.keys(), ...[...fb.keys()].filter((p) => !fa.has(p))];
  const name = (side) => `${side.labels?.length ? side.labels[side.labels.length - 1] : side.ref} (${shortHash(side.hash)})`;
  const head = h("tr", {}, h("th", { class: "l", scope: "col", text: "field" }), h("th", { class: "l", scope: "col", text: `A: ${name(d.a)}` }), h("th", { class: "l", scope: "col", text: `B: ${name(d.b)}` }));
  const rows = paths
    .filter((p) => !changedOnly || changed.has(p))
    .map((p) => h("tr", { "data-path": p, class: changed.has(p) ? "changed" : "" }, h("td", { class: "l mono", text: p }), h("td", { class: "l", text: fmt(fa.get(p), fa.has(p)) }), h("td", { class: "l", text: fmt(fb.get(p), fb.has(p)) })));
  const summary = d.equal ? "identical" : `${d.changes.length} field(s) differ`;
  return h(
    "div",
    { class: "cfg-diff" },
    h("p", { class: "small", "data-summary": d.equal ? "equal" : "differ", text: `${summary} · A ${shortHash(d.a.hash)} · B ${shortHash(d.b.hash)}` }),
    h("div", { class: "table-wrap" }, h("table", { "aria-label": title, class: "cfg-table" }, h("thead", {}, head), h("tbody", {}, rows))),
  );
}

export class ConfigurationsPanel {
  constructor(app) {
    this.app = app;
    this.items = [];
    this.diff = null;
    $("cfg-save-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.save();
    });
    $("btn-cfg-refresh").addEventListener("click", () => this.load(true));
    $("cfg-compare-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.compare($("cfg-a").value, $("cfg-b").value);
    });
    $("cfg-changed-only").addEventListener("change", () => this.renderDiff());
  }

  async load(announce = false) {
    const [list, cur] = await Promise.allSettled([get("/api/configurations"), get("/api/configurations/current", { timeoutMs: 8000 })]);
    if (list.status === "fulfilled") {
      this.items = list.value.items;
      this.renderList();
    } else toast("error", `Configurations unavailable: ${list.reason.message}`);
    const box = $("cfg-current");
    if (cur.status === "fulfilled") {
      const c = cur.value;
      box.dataset.hash = c.hash;
      box.replaceChildren(
        h("span", { class: "mono", title: c.hash, text: shortHash(c.hash) }),
        " ",
        c.saved_as.length ? h("span", { class: "cfg-saved", text: `saved as ${c.saved_as.join(", ")}` }) : h("span", { class: "muted", text: "not saved under any name" }),
      );
    } else {
      box.dataset.hash = "";
      box.textContent = `unknown: ${cur.reason.message}`;
    }
    this.fillRefs();
    if (announce) toast("ok", `Configurations: ${this.items.length} saved`);
  }

  renderList() {
    const body = $("cfg-table").tBodies[0];
    body.replaceChildren();
    if (!this.items.length) body.appendChild(h("tr", {}, h("td", { colspan: 6, class: "l muted", text: "None saved yet: save the current configuration above." })));
    for (const it of this.items) {
      const sel = h("select", { "aria-label": `Version of ${it.name}`, class: "cfg-version" });
      for (let v = it.version; v >= 1; v--) sel.appendChild(h("option", { value: v, text: `v${v}` }));
      const load = h("button", { type: "button", class: "write", text: "Load", "aria-label": `Load ${it.name}`, onclick: () => this.loadVersion(it.name, Number(sel.value)) });
      body.appendChild(
        h(
          "tr",
          { "data-name": it.name },
          h("td", { class: "l", text: it.name }),
          h("td", { class: "l" }, sel),
          h("td", { class: "l mono", title: it.hash, text: shortHash(it.hash) }),
          h("td", { text: new Date(it.created_at * 1000).toLocaleTimeString([], { hour12: false }) }),
          h("td", { class: "l", text: it.note || "" }),
          h("td", { class: "l" }, load),
        ),
      );
    }
    this.app.applyWritable();
  }

  // A / B choices: the live stack and every saved version.
  fillRefs() {
    const refs = [["current", "current (live)"]];
    for (const it of this.items) for (let v = it.version; v >= 1; v--) refs.push([`${it.name}@${v}`, `${it.name}@${v}`]);
    for (const [id, fallback] of [["cfg-a", refs[1]?.[0] ?? "current"], ["cfg-b", "current"]]) {
      const sel = $(id);
      const keep = sel.value;
      sel.replaceChildren(...refs.map(([v, t]) => h("option", { value: v, text: t })));
      sel.value = refs.some(([v]) => v === keep) ? keep : fallback;
    }
  }

  async save() {
    if (!this.app.writable()) return;
    const name = $("cfg-name").value.trim();
    const note = $("cfg-note").value.trim();
    try {
      const v = await post("/api/configurations", { name, note });
      toast("ok", `Saved ${v.name}@${v.version} (${shortHash(v.hash)})${v.same_as.length ? `, same as ${v.same_as.join(", ")}` : ""}`);
      await this.load();
    } catch (err) {
      toast("error", `Save refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    }
  }

  async loadVersion(name, version) {
    if (!this.app.writable()) return;
    try {
      const r = await post(`/api/configurations/${encodeURIComponent(name)}/load?version=${version}`, {}, { timeoutMs: 30000 });
      const what = r.unchanged ? "nothing to change" : `${r.changes.length} field(s) changed`;
      toast(r.matches ? "ok" : "warn", `Loaded ${r.name}@${r.version}: ${what}; read back ${r.matches ? "matches" : "DIFFERS"} (${shortHash(r.readback_hash)})`);
      await this.load();
      if ($("tab-settings").classList.contains("active")) this.app.settings.load();
    } catch (err) {
      toast("error", `Load refused (${err.status || "no answer"}): ${err.reason || err.message}`);
    }
  }

  async compare(a, b) {
    try {
      this.diff = await get(`/api/configurations/diff?a=${encodeURIComponent(a)}&b=${encodeURIComponent(b)}`, { timeoutMs: 8000 });
      this.renderDiff();
    } catch (err) {
      toast("error", `Compare failed (${err.status || "no answer"}): ${err.reason || err.message}`);
    }
  }

  renderDiff() {
    if (!this.diff) return;
    $("cfg-diff").replaceChildren(diffTable(this.diff, { changedOnly: $("cfg-changed-only").checked }));
  }
}
