// Display units: SI (m, s, m/s) or mm/ms (mm, µm errors, ms, mm/s), one choice for the whole page.
// The table mirrors services/vcmrig/units.py (tests/test_web_js.py compares them); the API, the
// telemetry and every export stay SI. The choice is kept in localStorage; without one the page
// starts in SI and then takes [display] units from GET /api/display.

// kind -> system -> [unit, factor from SI] (shown = SI value * factor)
export const SYSTEMS = ["si", "mm"];
export const QUANTITIES = {
  length: { si: ["m", 1], mm: ["mm", 1e3] },
  error: { si: ["m", 1], mm: ["µm", 1e6] },
  time: { si: ["s", 1], mm: ["ms", 1e3] },
  velocity: { si: ["m/s", 1], mm: ["mm/s", 1e3] },
  acceleration: { si: ["m/s²", 1], mm: ["mm/s²", 1e3] },
  jerk: { si: ["m/s³", 1], mm: ["mm/s³", 1e3] },
};
// Quantities shown the same in both systems (their SI unit).
export const FIXED = {
  clock: "s", // the live charts' time axis (rig time k·T)
  wall: "s", // wall clock (Unix time)
  voltage: "V",
  mass: "kg",
  force: "N",
  damping: "N s/m",
  gain: "m/(V s)",
  plantb: "m/V",
  frequency: "Hz",
  flag: "0/1",
  bits: "bit mask",
  samples: "samples",
  index: "k",
  count: "–",
  ratio: "–",
  percent: "%",
};
export const LABELS = { si: "SI (m, s)", mm: "mm, µm, ms" };

const KEY = "vcmrig.units";
let current = null;
let chosen = false; // the user (this browser) chose; else the server's default applies
const listeners = new Set();

function stored() {
  try {
    const v = localStorage.getItem(KEY);
    return SYSTEMS.includes(v) ? v : null;
  } catch {
    return null;
  }
}

export function system() {
  if (current === null) {
    const s = stored();
    current = s ?? "si";
    chosen = s !== null;
  }
  return current;
}

export function userChose() {
  system();
  return chosen;
}

// Switch the page's units; `persist`: the user's choice (kept in localStorage).
export function setSystem(s, { persist = true } = {}) {
  if (!SYSTEMS.includes(s)) throw new Error(`units must be one of ${SYSTEMS.join(", ")}`);
  const before = system();
  if (persist) {
    chosen = true;
    try {
      localStorage.setItem(KEY, s);
    } catch {
      /* private mode: the choice lasts for the page */
    }
  }
  current = s;
  if (before !== s) for (const fn of listeners) fn(s, before);
}

export function onChange(fn) {
  listeners.add(fn);
  return () => listeners.delete(fn);
}

// Unit label of a kind in the current (or given) system.
export function unit(kind, sys = system()) {
  if (QUANTITIES[kind]) return QUANTITIES[kind][sys][0];
  if (kind in FIXED) return FIXED[kind];
  throw new Error(`unknown quantity kind ${kind}`);
}

export function siUnit(kind) {
  return unit(kind, "si");
}

export function factor(kind, sys = system()) {
  return QUANTITIES[kind] ? QUANTITIES[kind][sys][1] : 1;
}

// SI value -> number shown / number typed -> SI value
export const toShown = (v, kind) => (v === null || v === undefined ? v : v * factor(kind));
export const fromShown = (v, kind) => (v === null || v === undefined ? v : v / factor(kind));

// A value [SI] as text with its unit, `digits` significant digits.
export function fmt(v, kind, digits = 4) {
  const u = unit(kind);
  if (v === null || v === undefined || !Number.isFinite(v)) return `– ${u}`;
  return `${num(v * factor(kind), digits)} ${u}`;
}

// A number with `digits` significant digits, exponent form outside [1e-3, 1e6).
export function num(x, digits = 4) {
  if (x === null || x === undefined || !Number.isFinite(x)) return "–";
  if (x === 0) return "0";
  const a = Math.abs(x);
  if (a >= 1e6 || a < 1e-3) return x.toExponential(digits - 1);
  return String(Number(x.toPrecision(digits)));
}

// Axis tick labels: decimals from the tick step, exponent form for tiny or huge values (SI
// errors are ~1e-6 m). uPlot `values` callback: (u, splits, axisIdx, space, incr).
export function ticks(u, splits, axisIdx, space, incr) {
  const big = splits.reduce((m, v) => (v === null ? m : Math.max(m, Math.abs(v))), 0);
  if (big !== 0 && (big < 1e-3 || big >= 1e6)) {
    return splits.map((v) => (v === null ? "" : v === 0 ? "0" : Number(v.toPrecision(6)).toExponential()));
  }
  if (big === 0) return splits.map((v) => (v === null ? "" : "0"));
  const step = Number((incr || 1).toPrecision(6)).toString();
  const decimals = step.includes("e-") ? Number(step.split("e-")[1]) : step.includes(".") ? step.split(".")[1].length : 0;
  return splits.map((v) => (v === null ? "" : v.toFixed(Math.min(20, decimals))));
}

// Log axis tick labels: the decades only (1e-7, 1e-6, ...).
export function logTicks(u, splits) {
  return splits.map((v) => {
    if (!(v > 0)) return "";
    const e = Math.log10(v);
    if (Math.abs(e - Math.round(e)) > 1e-6) return "";
    const n = Math.round(e);
    return n >= -2 && n <= 3 ? String(10 ** n >= 1 ? 10 ** n : Number((10 ** n).toPrecision(1))) : `1e${n}`;
  });
}

// Convert the value of every <input data-unit-kind> from one system to the other and relabel
// every element with data-unit (its text is the unit of that kind).
export function relabel(root = document, before = null) {
  for (const el of root.querySelectorAll("[data-unit]")) el.textContent = unit(el.dataset.unit);
  if (!before) return;
  for (const el of root.querySelectorAll("input[data-unit-kind]")) {
    const raw = el.value.trim();
    if (raw === "" || !Number.isFinite(Number(raw))) continue;
    const kind = el.dataset.unitKind;
    const si = Number(raw) / factor(kind, before);
    el.value = String(Number((si * factor(kind)).toPrecision(12)));
  }
}
