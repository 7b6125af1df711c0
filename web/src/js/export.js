// Chart export. PNG: the chart's own canvas on white with its title and legend. SVG: drawn from the
// uPlot series data (axes, grid, one path per series, points, cursors; vector, not a raster).
// CSV: rows the chart hands over (SI, header "name [unit]").
import { decades } from "./logscale.js";
import { num, ticks } from "./units.js";

export function download(name, blob) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 30_000);
}

// ------------------------------------------------------------------ CSV
const quote = (s) => (/[",\n]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s);

// header: ["t [s]", ...]; rows: arrays of numbers (null/NaN -> empty cell). Numbers are written
// in JS's shortest round-trip form, so they read back exactly.
export function csvText(header, rows) {
  const cell = (v) => (v === null || v === undefined || (typeof v === "number" && Number.isNaN(v)) ? "" : typeof v === "number" ? String(v) : quote(String(v)));
  return `${[header.map(quote).join(","), ...rows.map((r) => r.map(cell).join(","))].join("\n")}\n`;
}

// ------------------------------------------------------------------ legend
// Series shown in the legend: visible, with a label, legend row not hidden (σ band edges are).
function legendEntries(u) {
  const rows = u.root.querySelectorAll(".u-legend .u-series");
  const out = [];
  u.series.forEach((s, i) => {
    if (i === 0 || !s.show) return;
    if (rows[i] && rows[i].style.display === "none") return;
    const label = rows[i]?.querySelector(".u-label")?.textContent || s.label;
    out.push({ i, label, stroke: strokeOf(u, i), dash: s.dash, width: s.width ?? 1 });
  });
  return out;
}

function strokeOf(u, i) {
  const s = u.series[i];
  const st = typeof s.stroke === "function" ? s.stroke(u, i) : s.stroke;
  return typeof st === "string" ? st : "#000";
}

// A points-only series (uPlot paths: () => null, as in the Fig. 2 and Bode scatter).
const pointsOnly = (s) => typeof s.paths === "function" && s.paths.length === 0;

// ------------------------------------------------------------------ PNG
export function pngBlob(u, { title = "", cursors = [] } = {}) {
  const src = u.ctx.canvas;
  const r = src.width / u.width || 1;
  const font = (px, bold = false) => `${bold ? "bold " : ""}${Math.round(px * r)}px sans-serif`;
  const entries = legendEntries(u);
  const tmp = document.createElement("canvas").getContext("2d");
  tmp.font = font(11);
  // legend entries laid out in rows across the width
  const lay = [];
  let x = 8 * r;
  let row = 0;
  for (const e of entries) {
    const w = (26 + 6) * r + tmp.measureText(e.label).width + 14 * r;
    if (x + w > src.width && x > 8 * r) {
      row++;
      x = 8 * r;
    }
    lay.push({ ...e, x, row });
    x += w;
  }
  const titleH = title ? 22 * r : 0;
  const legH = entries.length ? (row + 1) * 18 * r + 6 * r : 0;
  const c = document.createElement("canvas");
  c.width = src.width;
  c.height = src.height + titleH + legH;
  const ctx = c.getContext("2d");
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, c.width, c.height);
  ctx.fillStyle = "#111";
  if (title) {
    ctx.font = font(13, true);
    ctx.textBaseline = "middle";
    ctx.fillText(title, 8 * r, titleH / 2);
  }
  ctx.drawImage(src, 0, titleH);
  // the cursors (DOM lines on the page) drawn into the image
  for (const cu of cursors) {
    const px = u.valToPos(cu.x, "x", true);
    if (!Number.isFinite(px)) continue;
    ctx.strokeStyle = cu.color;
    ctx.lineWidth = r;
    ctx.setLineDash([4 * r, 3 * r]);
    ctx.beginPath();
    ctx.moveTo(px, titleH + u.bbox.top);
    ctx.lineTo(px, titleH + u.bbox.top + u.bbox.height);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = cu.color;
    ctx.font = font(11, true);
    ctx.fillText(cu.name, px + 3 * r, titleH + u.bbox.top + 10 * r);
  }
  ctx.font = font(11);
  ctx.textBaseline = "middle";
  for (const e of lay) {
    const y = src.height + titleH + 6 * r + e.row * 18 * r + 9 * r;
    ctx.strokeStyle = e.stroke;
    ctx.lineWidth = Math.max(1, e.width) * r;
    ctx.setLineDash((e.dash || []).map((d) => d * r));
    ctx.beginPath();
    ctx.moveTo(e.x, y);
    ctx.lineTo(e.x + 26 * r, y);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = "#111";
    ctx.fillText(e.label, e.x + 32 * r, y);
  }
  return new Promise((resolve, reject) => c.toBlob((b) => (b ? resolve(b) : reject(new Error("PNG encoding failed"))), "image/png"));
}

// ------------------------------------------------------------------ SVG
const esc = (s) => String(s).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;").replace(/"/g, "&quot;");
const f2 = (v) => (Math.round(v * 100) / 100).toString();

function niceTicks(min, max, count = 6) {
  const span = max - min;
  if (!(span > 0)) return { splits: [min], incr: 1 };
  const raw = span / count;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const incr = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) ?? 10 * mag;
  const splits = [];
  for (let v = Math.ceil(min / incr - 1e-9) * incr; v <= max + incr * 1e-9; v += incr) splits.push(Math.abs(v) < incr * 1e-9 ? 0 : v);
  return { splits, incr };
}

function scaleMap(sc, lo, hi) {
  const log = sc.distr === 3;
  const tr = (v) => (log ? Math.log10(v) : v);
  const a = tr(sc.min);
  const b = tr(sc.max);
  return { log, map: (v) => (log && !(v > 0) ? NaN : lo + ((tr(v) - a) / (b - a)) * (hi - lo)) };
}

function axisTicks(u, sc) {
  if (sc.distr === 3) {
    const splits = decades(sc.min, sc.max); // bounded (a 0 minimum stepped from -Infinity)
    return { splits, labels: splits.map((v) => num(v, 3)) };
  }
  const { splits, incr } = niceTicks(sc.min, sc.max);
  return { splits, labels: ticks(u, splits, 0, 0, incr) };
}

// The chart as an SVG document (string). Plot area and size as on the page.
export function svgText(u, { title = "", cursors = [] } = {}) {
  const r = u.ctx.canvas.width / u.width || 1;
  const bb = { left: u.bbox.left / r, top: u.bbox.top / r, width: u.bbox.width / r, height: u.bbox.height / r };
  const titleH = title ? 22 : 0;
  const entries = legendEntries(u);
  const legRows = Math.ceil(entries.length / 4);
  const W = u.width;
  const H = titleH + u.height + legRows * 18 + (legRows ? 6 : 0);
  const top = titleH + bb.top;
  const out = [];
  out.push(`<svg xmlns="http://www.w3.org/2000/svg" width="${W}" height="${H}" viewBox="0 0 ${W} ${H}" font-family="sans-serif" font-size="11">`);
  out.push(`<rect width="${W}" height="${H}" fill="#fff"/>`);
  if (title) out.push(`<text x="8" y="15" font-size="13" font-weight="bold">${esc(title)}</text>`);
  const xs = u.scales.x;
  const X = scaleMap(xs, bb.left, bb.left + bb.width);
  const Y = {};
  for (const [key, sc] of Object.entries(u.scales)) {
    if (key !== "x" && sc.min !== null && sc.max !== null && Number.isFinite(sc.min) && Number.isFinite(sc.max) && sc.max > sc.min) Y[key] = scaleMap(sc, top + bb.height, top);
  }
  // axes: grid, ticks, labels
  out.push(`<g stroke="#e3e3e3" stroke-width="1">`);
  const xt = axisTicks(u, xs);
  for (const v of xt.splits) out.push(`<line x1="${f2(X.map(v))}" y1="${f2(top)}" x2="${f2(X.map(v))}" y2="${f2(top + bb.height)}"/>`);
  const yAxes = u.axes.map((a, i) => ({ a, i })).filter(({ a, i }) => i > 0 && a.show !== false && Y[a.scale ?? "y"]);
  const yTicks = yAxes.map(({ a }) => ({ a, t: axisTicks(u, u.scales[a.scale ?? "y"]) }));
  if (yTicks.length) for (const v of yTicks[0].t.splits) out.push(`<line x1="${f2(bb.left)}" y1="${f2(Y[yTicks[0].a.scale ?? "y"].map(v))}" x2="${f2(bb.left + bb.width)}" y2="${f2(Y[yTicks[0].a.scale ?? "y"].map(v))}"/>`);
  out.push(`</g><rect x="${f2(bb.left)}" y="${f2(top)}" width="${f2(bb.width)}" height="${f2(bb.height)}" fill="none" stroke="#888"/>`);
  out.push(`<g fill="#333" text-anchor="middle">`);
  xt.splits.forEach((v, k) => out.push(`<text x="${f2(X.map(v))}" y="${f2(top + bb.height + 14)}">${esc(xt.labels[k])}</text>`));
  if (u.axes[0].label) out.push(`<text x="${f2(bb.left + bb.width / 2)}" y="${f2(top + bb.height + 28)}">${esc(u.axes[0].label)}</text>`);
  out.push(`</g>`);
  for (const { a, t } of yTicks) {
    const right = a.side === 1;
    const Ym = Y[a.scale ?? "y"];
    const xTick = right ? bb.left + bb.width + 4 : bb.left - 4;
    out.push(`<g fill="#333" text-anchor="${right ? "start" : "end"}">`);
    t.splits.forEach((v, k) => out.push(`<text x="${f2(xTick)}" y="${f2(Ym.map(v) + 4)}">${esc(t.labels[k])}</text>`));
    out.push(`</g>`);
    if (a.label) {
      const lx = right ? W - 6 : 10;
      const ly = top + bb.height / 2;
      out.push(`<text x="${f2(lx)}" y="${f2(ly)}" text-anchor="middle" transform="rotate(-90 ${f2(lx)} ${f2(ly)})">${esc(a.label)}</text>`);
    }
  }
  // series
  out.push(`<clipPath id="plot"><rect x="${f2(bb.left)}" y="${f2(top)}" width="${f2(bb.width)}" height="${f2(bb.height)}"/></clipPath><g clip-path="url(#plot)" fill="none">`);
  const mode2 = u.mode === 2;
  u.series.forEach((s, i) => {
    if (i === 0 || !s.show) return;
    const Ym = Y[s.scale ?? "y"];
    if (!Ym) return;
    const xsd = mode2 ? u.data[i]?.[0] ?? [] : u.data[0];
    const ysd = mode2 ? u.data[i]?.[1] ?? [] : u.data[i] ?? [];
    const stroke = strokeOf(u, i);
    const pts = [];
    for (let j = 0; j < xsd.length; j++) {
      const x = X.map(xsd[j]);
      const y = ysd[j] === null || ysd[j] === undefined ? NaN : Ym.map(ysd[j]);
      pts.push(Number.isFinite(x) && Number.isFinite(y) ? [x, y] : null);
    }
    if (pointsOnly(s) || (s.points && s.points.show === true)) {
      const fill = typeof s.points?.fill === "string" ? s.points.fill : stroke;
      const rad = (s.points?.size ?? 5) / 2;
      out.push(`<g data-series="${esc(s.label)}" stroke="${esc(stroke)}" fill="${esc(fill)}">${pts.filter(Boolean).map(([x, y]) => `<circle cx="${f2(x)}" cy="${f2(y)}" r="${f2(rad)}"/>`).join("")}</g>`);
    }
    if (pointsOnly(s)) return;
    let d = "";
    let pen = false;
    for (const p of pts) {
      if (!p) {
        if (!s.spanGaps) pen = false;
        continue;
      }
      d += `${pen ? "L" : "M"}${f2(p[0])} ${f2(p[1])}`;
      pen = true;
    }
    const dash = s.dash && s.dash.length ? ` stroke-dasharray="${s.dash.join(" ")}"` : "";
    if (d) out.push(`<path data-series="${esc(s.label)}" stroke="${esc(stroke)}" stroke-width="${s.width ?? 1}"${dash} d="${d}"/>`);
  });
  for (const cu of cursors) {
    const x = X.map(cu.x);
    if (!Number.isFinite(x)) continue;
    out.push(`<line data-cursor="${cu.name}" x1="${f2(x)}" y1="${f2(top)}" x2="${f2(x)}" y2="${f2(top + bb.height)}" stroke="${cu.color}" stroke-dasharray="4 3"/>`);
    out.push(`<text x="${f2(x + 3)}" y="${f2(top + 10)}" fill="${cu.color}" stroke="none" font-weight="bold">${cu.name}</text>`);
  }
  out.push(`</g>`);
  // legend, four entries a row
  entries.forEach((e, k) => {
    const lx = 8 + (k % 4) * (W / 4);
    const ly = titleH + u.height + 6 + Math.floor(k / 4) * 18 + 9;
    const dash = e.dash && e.dash.length ? ` stroke-dasharray="${e.dash.join(" ")}"` : "";
    out.push(`<line x1="${f2(lx)}" y1="${f2(ly)}" x2="${f2(lx + 26)}" y2="${f2(ly)}" stroke="${esc(e.stroke)}" stroke-width="${Math.max(1, e.width)}"${dash}/>`);
    out.push(`<text x="${f2(lx + 32)}" y="${f2(ly + 4)}">${esc(e.label)}</text>`);
  });
  out.push(`</svg>`);
  return out.join("\n");
}
