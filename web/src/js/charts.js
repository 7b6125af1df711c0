// Streaming charts on uPlot (loaded as the global `uPlot` from vendor/uPlot.iife.min.js).
//
// A Buffer keeps full-rate rows (x + one column per series) in growable typed arrays; a
// StreamChart renders the selected time window, min/max-decimated to ~2 points per pixel so the
// cost of a frame does not grow with the sample rate.  Pause freezes the view (data keeps coming
// into the buffer); drag-to-zoom pauses too; "Live" resumes.
/* global uPlot */
import { logSplits } from "./logscale.js";
import { factor, logTicks, siUnit, ticks, unit } from "./units.js";

export const COLORS = ["#1f5fbf", "#d84315", "#2e7d32", "#6a1b9a", "#00838f", "#ef6c00", "#5d4037"];
export const TRUTH_COLOR = "#111111";
export const SYNC_KEY = "vcmrig-live";

export class Buffer {
  constructor(nSeries, capacity = 65536, maxCapacity = 262144) {
    this.n = nSeries;
    this.cap = capacity;
    this.maxCap = maxCapacity;
    this.len = 0;
    this.x = new Float64Array(capacity);
    this.ys = Array.from({ length: nSeries }, () => new Float64Array(capacity));
    this.version = 0;
  }

  clear() {
    this.len = 0;
    this.version++;
  }

  _room(extra) {
    if (this.len + extra <= this.cap) return;
    if (this.cap < this.maxCap) {
      const cap = Math.min(this.maxCap, Math.max(this.cap * 2, this.len + extra));
      const grow = (a) => {
        const b = new Float64Array(cap);
        b.set(a.subarray(0, this.len));
        return b;
      };
      this.x = grow(this.x);
      this.ys = this.ys.map(grow);
      this.cap = cap;
      if (this.len + extra <= this.cap) return;
    }
    // full: drop the oldest half
    const keep = Math.max(0, Math.min(this.len, Math.floor(this.cap / 2) - extra));
    const from = this.len - keep;
    this.x.copyWithin(0, from, this.len);
    for (const y of this.ys) y.copyWithin(0, from, this.len);
    this.len = keep;
  }

  // Append columns: xs (array), cols[i] (array, same length; null/undefined -> NaN).
  pushColumns(xs, cols) {
    const m = xs.length;
    if (!m) return;
    // drop rows that go back in time (a restarted rig): start over
    if (this.len && xs[0] < this.x[this.len - 1] - 1e-9) this.len = 0;
    this._room(m);
    this.x.set(xs, this.len);
    for (let i = 0; i < this.n; i++) {
      const c = cols[i];
      const y = this.ys[i];
      for (let j = 0; j < m; j++) {
        const v = c ? c[j] : undefined;
        y[this.len + j] = v === null || v === undefined ? NaN : v;
      }
    }
    this.len += m;
    this.version++;
  }

  // Insert older rows in front (rows with x >= the current first x are dropped).
  prependColumns(xs, cols) {
    const first = this.len ? this.x[0] : Infinity;
    let m = 0;
    while (m < xs.length && xs[m] < first) m++;
    if (!m) return;
    const oldX = Array.from(this.x.subarray(0, this.len));
    const oldYs = this.ys.map((y) => Array.from(y.subarray(0, this.len)));
    this.len = 0;
    this.pushColumns(xs.slice(0, m), cols.map((c) => c.slice(0, m)));
    this.pushColumns(oldX, oldYs);
  }

  pushRow(x, values) {
    this.pushColumns([x], values.map((v) => [v]));
  }

  lastX() {
    return this.len ? this.x[this.len - 1] : NaN;
  }

  // First index with x >= t (binary search).
  indexOf(t) {
    let lo = 0;
    let hi = this.len;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.x[mid] < t) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }
}

// Min/max decimation of rows [i0, i1) into ~`buckets` buckets: keeps the envelope of noisy data.
export function decimate(buf, i0, i1, buckets, scales) {
  const n = i1 - i0;
  const out = [[]];
  for (let s = 0; s < buf.n; s++) out.push([]);
  if (n <= 0) return out;
  if (n <= buckets * 2) {
    out[0] = Array.from(buf.x.subarray(i0, i1));
    for (let s = 0; s < buf.n; s++) {
      const k = scales[s];
      const src = buf.ys[s];
      const dst = out[s + 1];
      for (let i = i0; i < i1; i++) {
        const v = src[i];
        dst.push(Number.isNaN(v) ? null : v * k);
      }
    }
    return out;
  }
  const step = n / buckets;
  for (let b = 0; b < buckets; b++) {
    const a = i0 + Math.floor(b * step);
    const e = Math.min(i1, i0 + Math.floor((b + 1) * step));
    if (e <= a) continue;
    const mid = (a + e - 1) >> 1;
    out[0].push(buf.x[a], buf.x[mid]);
    for (let s = 0; s < buf.n; s++) {
      const src = buf.ys[s];
      let lo = Infinity;
      let hi = -Infinity;
      let iLo = -1;
      let iHi = -1;
      for (let i = a; i < e; i++) {
        const v = src[i];
        if (v < lo) { lo = v; iLo = i; }
        if (v > hi) { hi = v; iHi = i; }
      }
      const k = scales[s];
      const dst = out[s + 1];
      if (iLo < 0) {
        dst.push(null, null);
      } else if (iLo <= iHi) {
        dst.push(lo * k, hi * k);
      } else {
        dst.push(hi * k, lo * k);
      }
    }
  }
  return out;
}

// y range that never collapses below `minSpan` (idle noise is not blown up to full height).
// `clip()` may return [lo, hi] limits (e.g. around the truth) so one wild estimate does not
// squash the rest of the chart; the legend still shows the actual value.
export function spanRange(minSpanOf, clip) {
  return (u, min, max) => {
    const minSpan = typeof minSpanOf === "function" ? minSpanOf() : minSpanOf;
    const lim = clip ? clip() : null;
    if (lim && Number.isFinite(min) && Number.isFinite(max)) {
      min = Math.max(min, lim[0]);
      max = Math.min(max, lim[1]);
      if (!(max > min)) [min, max] = lim;
    }
    if (min === null || max === null || !Number.isFinite(min) || !Number.isFinite(max)) return [-minSpan / 2, minSpan / 2];
    let span = max - min;
    if (span < minSpan) {
      const mid = (min + max) / 2;
      min = mid - minSpan / 2;
      max = mid + minSpan / 2;
      span = minSpan;
    }
    const pad = span * 0.06;
    return [min - pad, max + pad];
  };
}

// Axis width from its longest tick label (from the uPlot demos).
export function autoSize(self, values, axisIdx, cycleNum) {
  const axis = self.axes[axisIdx];
  if (cycleNum > 1) return axis._size;
  let size = axis.ticks.size + axis.gap + (axis.labelSize ?? 0);
  const longest = (values ?? []).reduce((acc, v) => (v.length > acc.length ? v : acc), "");
  if (longest !== "") {
    self.ctx.font = axis.font[0];
    size += self.ctx.measureText(longest).width / devicePixelRatio;
  }
  return Math.ceil(size) + 2;
}

function fmt(v, digits = 3) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  const a = Math.abs(v);
  if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(2);
  return v.toFixed(digits);
}

export class StreamChart {
  // opts: { el, series: [{label, stroke, dash, width, scale, field}], yKind (vcmrig units kind of
  // every series: the page's unit system scales it), yLabel (text or () => text; default the
  // unit), minSpan [SI], height, sync, points }.  The buffer holds SI values.
  constructor(opts) {
    this.el = opts.el;
    this.series = opts.series;
    this.buf = opts.buffer || new Buffer(opts.series.length, opts.capacity, opts.maxCapacity);
    this.yKind = opts.yKind ?? "count";
    this.yLabelOf = typeof opts.yLabel === "function" ? opts.yLabel : () => opts.yLabel ?? unit(this.yKind);
    this.scales = this._scales();
    this.height = opts.height || 140;
    this.digits = opts.digits ?? 3;
    this.onZoom = opts.onZoom;
    this._drawnVersion = -1;
    this._drawnKey = "";
    this._programmatic = false;
    const width = Math.max(200, this.el.clientWidth || 400);
    const self = this;
    const minSpan = opts.minSpan ?? 1e-9;
    this.plot = new uPlot(
      {
        width,
        height: this.height,
        pxAlign: 0,
        legend: { live: true },
        cursor: {
          sync: opts.sync ? { key: opts.sync, setSeries: false } : undefined,
          drag: { x: true, y: false, setScale: false },
        },
        scales: { x: { time: false }, y: { range: spanRange(() => minSpan * factor(this.yKind), opts.clip) } },
        bands: opts.bands,
        axes: [
          { label: opts.xLabel ?? "t [s]", labelSize: 14, size: 30, font: "11px sans-serif", labelFont: "11px sans-serif" },
          { label: this.yLabelOf(), labelSize: 14, size: autoSize, values: ticks, font: "11px sans-serif", labelFont: "11px sans-serif" },
        ],
        series: [
          { label: "t", value: (u, v) => (v === null ? "–" : v.toFixed(3)) },
          ...opts.series.map((s) => ({
            label: s.label,
            stroke: s.stroke,
            width: s.width ?? 1.25,
            dash: s.dash,
            spanGaps: s.spanGaps ?? true,
            show: s.show ?? true,
            points: { show: opts.points ?? false },
            value: (u, v) => fmt(v, self.digits),
          })),
        ],
        hooks: {
          setSelect: [
            (u) => {
              if (u.select.width > 2 && self.onZoom) {
                const x0 = u.posToVal(u.select.left, "x");
                const x1 = u.posToVal(u.select.left + u.select.width, "x");
                u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
                self.onZoom(x0, x1);
              }
            },
          ],
        },
      },
      [[], ...opts.series.map(() => [])],
      this.el,
    );
    this.plot.root.setAttribute("role", "img");
    this.plot.root.setAttribute("aria-label", opts.ariaLabel || this.yLabelOf() || "chart");
    // band edges (series with `band: true`) are drawn but not listed in the legend
    const rows = this.plot.root.querySelectorAll(".u-legend .u-series");
    opts.series.forEach((s, i) => {
      if (s.band && rows[i + 1]) rows[i + 1].style.display = "none";
    });
    this._ro = new ResizeObserver(() => this.resize());
    this._ro.observe(this.el);
  }

  resize() {
    const w = Math.floor(this.el.clientWidth);
    if (w > 50 && Math.abs(w - this.plot.width) > 1) {
      this.plot.setSize({ width: w, height: this.height });
      this._drawnKey = "";
    }
  }

  _scales() {
    return this.series.map((s) => (s.scale ?? 1) * factor(this.yKind));
  }

  // The page's unit system changed: rescale (the buffer is SI) and relabel.
  setUnits() {
    this.scales = this._scales();
    this.plot.axes[1].label = this.yLabelOf();
    this._drawnKey = "";
    this._drawnVersion = -1;
  }

  // Full-rate rows in the visible x window, SI, for the CSV export.
  csv() {
    const { min, max } = this.plot.scales.x;
    const b = this.buf;
    const i0 = b.indexOf(min);
    const i1 = b.indexOf(max + 1e-9);
    const u = siUnit(this.yKind);
    const header = ["t [s]", ...this.series.map((s) => `${s.field ?? s.label} [${u}]`)];
    const rows = [];
    for (let i = i0; i < i1; i++) rows.push([b.x[i], ...b.ys.map((y) => y[i])]);
    return { header, rows };
  }

  // Series i (uPlot index) at x, as shown: the full-rate sample nearest x.
  value(i, x) {
    const b = this.buf;
    if (!b.len) return null;
    let j = Math.min(b.len - 1, b.indexOf(x));
    if (j > 0 && Math.abs(b.x[j - 1] - x) < Math.abs(b.x[j] - x)) j--;
    const v = b.ys[i - 1][j];
    return Number.isNaN(v) ? null : v * this.scales[i - 1];
  }

  // Draw rows with x in [x0, x1].  Returns true if it drew.
  render(x0, x1) {
    const buf = this.buf;
    const key = `${x0}|${x1}|${this.plot.width}`;
    if (buf.version === this._drawnVersion && key === this._drawnKey) return false;
    this._drawnVersion = buf.version;
    this._drawnKey = key;
    if (!buf.len || !Number.isFinite(x0) || !Number.isFinite(x1)) {
      this.plot.setData([[], ...this.series.map(() => [])]);
      return true;
    }
    const i0 = Math.max(0, buf.indexOf(x0) - 1);
    const i1 = Math.min(buf.len, buf.indexOf(x1 + 1e-9) + 1);
    const data = decimate(buf, i0, i1, Math.max(100, this.plot.width), this.scales);
    this.plot.batch(() => {
      this.plot.setData(data, false);
      this.plot.setScale("x", { min: x0, max: x1 });
      // legend: the newest values while the mouse is not over the chart
      if (this.plot.cursor.left < 0 && data[0].length) this.plot.setLegend({ idx: data[0].length - 1 }, false);
    });
    return true;
  }

  // Static data (history / experiments): data = [xs, ys...] already scaled.
  setStatic(data) {
    this.plot.setData(data);
  }

  destroy() {
    this._ro.disconnect();
    this.plot.destroy();
  }
}

// A plain (non-streaming) uPlot chart for history traces, previews and experiment plots.
// yLog: logarithmic y (spectra); set its range with decadeRange (logscale.js).
export function staticChart(el, { series, xLabel, yLabel, height = 200, data, points, digits = 4, ariaLabel, mode, yLog, hooks }) {
  const width = Math.max(200, el.clientWidth || 400);
  const plot = new uPlot(
    {
      width,
      height,
      mode: mode ?? 1,
      legend: { live: true },
      cursor: { drag: { x: true, y: false, setScale: true } },
      scales: { x: { time: false }, y: yLog ? { distr: 3 } : {} },
      axes: [
        { label: xLabel, labelSize: 14, size: 30, values: ticks, font: "11px sans-serif", labelFont: "11px sans-serif" },
        { label: yLabel, labelSize: 14, size: autoSize, values: yLog ? logTicks : ticks, splits: yLog ? logSplits : undefined, font: "11px sans-serif", labelFont: "11px sans-serif" },
      ],
      series: [
        { label: xLabel },
        ...series.map((s, i) => ({
          label: s.label,
          stroke: s.stroke ?? COLORS[i % COLORS.length],
          width: s.width ?? 1.25,
          dash: s.dash,
          spanGaps: s.spanGaps ?? false,
          paths: s.paths,
          points: s.points ?? { show: points ?? false },
          value: (u, v) => fmt(v, digits),
        })),
      ],
      hooks: hooks ?? {},
    },
    data ?? [[], ...series.map(() => [])],
    el,
  );
  plot.root.setAttribute("role", "img");
  plot.root.setAttribute("aria-label", ariaLabel || yLabel || "chart");
  const ro = new ResizeObserver(() => {
    const w = Math.floor(el.clientWidth);
    if (w > 50 && Math.abs(w - plot.width) > 1) plot.setSize({ width: w, height });
  });
  ro.observe(el);
  plot._ro = ro;
  return plot;
}

export function destroyChart(plot) {
  if (!plot) return;
  if (plot._ro) plot._ro.disconnect();
  plot.destroy();
}

export { fmt };
