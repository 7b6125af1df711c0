// Amplitude spectrum of the tracking error (Hann window, log magnitude, Hz), computed in the page
// from the samples it already holds (fft.js): the live buffer over the visible window or the last
// N seconds, and a recorded move (History) over its chart's visible window.
import { COLORS, destroyChart, staticChart } from "./charts.js";
import { $ } from "./dom.js";
import { amplitudeSpectrum } from "./fft.js";
import { decadeRange } from "./logscale.js";
import { ChartTools } from "./tools.js";
import { factor, fmt, num, onChange, unit } from "./units.js";

export const MAX_SAMPLES = 1 << 17; // the newest ones of a longer window (~131 s at 1 kHz)

// The longest run of evenly spaced samples in t[i0, i1) (a dropped telemetry frame or a
// recording gap leaves a hole; the DFT needs a uniform grid): [a, b, dt].
export function uniformRun(t, i0, i1) {
  if (i1 - i0 < 2) return [i0, i1, NaN];
  const steps = [];
  const stride = Math.max(1, Math.floor((i1 - i0) / 1024));
  for (let i = i0 + 1; i < i1; i += stride) steps.push(t[i] - t[i - 1]);
  steps.sort((p, q) => p - q);
  const dt = steps[steps.length >> 1];
  let best = [i0, i0];
  let a = i0;
  for (let i = i0 + 1; i <= i1; i++) {
    if (i === i1 || !(Math.abs(t[i] - t[i - 1] - dt) <= 0.25 * dt)) {
      if (i - a > best[1] - best[0]) best = [a, i];
      a = i;
    }
  }
  return [best[0], best[1], dt];
}

// Spectrum of y over t[i0, i1): {f, amp [SI], n, df, peak, dt, t0, t1, whole}.
export function errorSpectrum(t, y, i0, i1) {
  const [a, b, dt] = uniformRun(t, i0, i1);
  const from = Math.max(a, b - MAX_SAMPLES);
  if (b - from < 8) throw new Error(`too few evenly spaced samples (${b - from})`);
  const seg = new Float64Array(b - from);
  for (let i = from; i < b; i++) {
    const v = y[i];
    if (v === null || !Number.isFinite(v)) throw new Error(`no error sample at t = ${t[i]}`);
    seg[i - from] = v;
  }
  const s = amplitudeSpectrum(seg, dt);
  return { ...s, dt, t0: t[from], t1: t[b - 1], whole: from === i0 && b === i1 };
}

export function describe(res) {
  const span = res.t1 - res.t0 + res.dt;
  return `${res.n} samples (${fmt(span, "time")}${res.whole ? "" : ", the longest gap-free stretch"}), Δf = ${num(res.df, 4)} Hz; peak ${num(res.peak.f, 5)} Hz, ${fmt(res.peak.amp, "error")}`;
}

// A log-magnitude spectrum chart with the export/cursor tools; show([{label, res}]).
export class SpectrumChart {
  constructor(el, name) {
    this.el = el;
    this.plot = null;
    this.sets = [];
    this.tools = new ChartTools(el.closest("figure"), { name, xKind: "frequency", plot: () => this.plot, csv: () => this.csv() });
    onChange(() => this.show(this.sets));
  }

  show(sets) {
    this.sets = sets;
    if (!sets.length) {
      destroyChart(this.plot);
      this.plot = null;
      this.el.replaceChildren();
      return;
    }
    const k = factor("error");
    const base = sets[0].res;
    // one frequency grid per chart: every set of a comparison has the same length and dt, or is
    // put on the first one's bins (nearest)
    const f = Array.from(base.f).slice(1);
    const cols = sets.map(({ res }) => f.map((fi) => {
      const j = Math.round(fi / res.df);
      const v = j > 0 && j < res.amp.length ? res.amp[j] * k : null;
      return v > 0 ? v : null;
    }));
    const data = [f, ...cols];
    const key = `${sets.map((x) => x.label).join("|")}|${unit("error")}`;
    if (!this.plot || key !== this.key) {
      destroyChart(this.plot);
      this.el.replaceChildren();
      this.key = key;
      this.zoomed = false;
      this._own = true; // scale changes of our own, not the user's zoom
      this.plot = staticChart(this.el, {
        xLabel: "f [Hz]",
        yLabel: unit("error"),
        height: 190,
        yLog: true,
        digits: 4,
        ariaLabel: "Amplitude spectrum of the tracking error",
        series: sets.map((s, i) => ({ label: s.label, stroke: s.stroke ?? [COLORS[3], COLORS[1]][i % 2], width: 1.25 })),
        data: [[], ...cols.map(() => [])],
        hooks: { setScale: [(u, sk) => sk === "x" && !this._own && (this.zoomed = true)] },
      });
      this.plot.over.addEventListener("dblclick", () => {
        this.zoomed = false; // uPlot's own reset of the zoom
        this._fit();
      });
      this.tools.bind(this.plot);
    }
    this.data = data;
    this._fit();
  }

  // New data; x: the whole band unless the user zoomed; y (log): the decades around the drawn data.
  _fit() {
    const u = this.plot;
    const [f, ...cols] = this.data;
    this._own = true;
    u.batch(() => {
      u.setData(this.data, false);
      const x0 = this.zoomed ? u.scales.x.min : f[0];
      const x1 = this.zoomed ? u.scales.x.max : f[f.length - 1];
      let lo = Infinity;
      let hi = 0;
      for (const c of cols) {
        for (let i = 0; i < f.length; i++) {
          const v = c[i];
          if (v > 0 && f[i] >= x0 && f[i] <= x1) {
            if (v < lo) lo = v;
            if (v > hi) hi = v;
          }
        }
      }
      u.setScale("x", { min: x0, max: x1 });
      // exact decades: uPlot's log splits run away from an arbitrary minimum (logscale.js)
      const yr = decadeRange(lo / 2, hi * 2);
      if (yr) u.setScale("y", { min: yr[0], max: yr[1] });
    });
    this._own = false;
  }

  csv() {
    if (!this.plot || !this.sets.length) return null;
    const { min, max } = this.plot.scales.x;
    const base = this.sets[0].res;
    const header = ["f [Hz]", ...this.sets.map((s) => `amplitude ${s.label} [m]`)];
    const rows = [];
    for (let j = 1; j < base.f.length; j++) {
      if (base.f[j] < min || base.f[j] > max) continue;
      rows.push([base.f[j], ...this.sets.map(({ res }) => {
        const i = Math.round(base.f[j] / res.df);
        return i < res.amp.length ? res.amp[i] : null;
      })]);
    }
    return { header, rows };
  }
}

// The Live tab's panel: the error buffer of the live charts over the visible window or the
// last N seconds; recomputed every second while "update" is ticked and the panel is on screen.
export class LiveSpectrum {
  constructor(charts) {
    this.charts = charts;
    this.chart = new SpectrumChart($("ch-spectrum"), "spectrum");
    this.last = null;
    $("btn-spectrum").addEventListener("click", () => this.update(true));
    onChange(() => {
      this.key = null; // the info line speaks the page's units
      this.update();
    });
    $("sp-source").addEventListener("change", () => this.update(true));
    // recomputed every second only while the panel is on screen (it is below the fold)
    this.onScreen = false;
    new IntersectionObserver((entries) => {
      this.onScreen = entries.some((e) => e.isIntersecting);
      if (this.onScreen) this.update();
    }).observe($("spectrum-panel"));
    setInterval(() => {
      if ($("sp-auto").checked && this.onScreen && !document.hidden) this.update();
    }, 1000);
  }

  update(announce = false) {
    const info = $("sp-info");
    const buf = this.charts.error.buf;
    const src = $("sp-source").value;
    const [x0, x1] = src === "view" ? this.charts.window() : [this.charts.lastT - Number(src), this.charts.lastT];
    const i0 = buf.indexOf(x0);
    const i1 = buf.indexOf(x1 + 1e-9);
    // the same samples as last time (paused, or a zoom on old data): nothing to recompute
    const key = `${i0}|${i1}|${buf.x[i0]}|${buf.x[i1 - 1]}`;
    if (!announce && key === this.key && info.dataset.state === "ok") return;
    this.key = key;
    try {
      const res = errorSpectrum(buf.x, buf.ys[0], i0, i1);
      this.last = res;
      this.chart.show([{ label: "r − y", res }]);
      info.textContent = describe(res);
      Object.assign(info.dataset, { peakHz: String(res.peak.f), peakAmp: String(res.peak.amp), n: String(res.n), state: "ok" });
    } catch (err) {
      if (announce || info.dataset.state !== "none") info.textContent = `No spectrum: ${err.message}`;
      info.dataset.state = "none";
    }
  }
}
