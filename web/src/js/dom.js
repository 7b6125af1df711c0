// Small DOM helpers.
export const $ = (id) => document.getElementById(id);

export function h(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") e.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(e.dataset, v);
    else if (v === true) e.setAttribute(k, "");
    else e.setAttribute(k, String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.appendChild(typeof c === "string" || typeof c === "number" ? document.createTextNode(String(c)) : c);
  }
  return e;
}

// A labelled input field: <div class="field"><label for=id>label</label><input id=id ...></div>
export function field(id, label, attrs = {}, cls = "field") {
  return h("div", { class: cls }, h("label", { for: id, text: label }), h("input", { id, name: id, ...attrs }));
}

export function selectField(id, label, options, value, cls = "field") {
  const sel = h("select", { id, name: id });
  for (const o of options) {
    const [val, text] = Array.isArray(o) ? o : [o, o];
    const opt = h("option", { value: val, text });
    if (String(val) === String(value)) opt.selected = true;
    sel.appendChild(opt);
  }
  return h("div", { class: cls }, h("label", { for: id, text: label }), sel);
}

export function checkbox(id, label, checked) {
  const input = h("input", { type: "checkbox", id, name: id });
  input.checked = !!checked;
  return h("label", { for: id }, input, label);
}

// Number from an input ("" -> null); NaN -> throws with the label's text.
export function num(id) {
  const e = document.getElementById(id);
  const raw = e.value.trim();
  if (raw === "") return null;
  const v = Number(raw);
  if (!Number.isFinite(v)) {
    const lab = document.querySelector(`label[for="${id}"]`);
    throw new Error(`${lab ? lab.textContent : id}: not a number`);
  }
  return v;
}

export function si(v, scale = 1, digits = 3) {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  const x = v * scale;
  const a = Math.abs(x);
  if (a !== 0 && (a >= 1e5 || a < 1e-3)) return x.toExponential(2);
  return x.toFixed(digits);
}

// n significant digits (engineering display of peaks, gains).
export function sig(v, n = 3) {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (a >= 1e6 || a < 1e-3) return v.toExponential(n - 1);
  return String(Number(v.toPrecision(n)));
}
