// Logarithmic axes on uPlot, guarded.
//
// uPlot 1.6.32's log split generator (logAxisSplits) runs away for a scale minimum that is not a
// power of ten with a mantissa in [9.5, 10) (about 2 % of arbitrary values below 1): the first
// step rounds up to 1.1·10^(e+1), which becomes its increment; that increment is not in uPlot's
// decimals table, the next step is rounded to 0 decimals, i.e. to 0, and the loop then pushes 0
// until V8's array limit ("Invalid array length") with the page's main thread blocked for
// seconds. E.g. min 9.565e-10, max 7.32e-7 (an error spectrum's lo/2, hi*2 in m). A minimum of 0,
// a subnormal or one below ~1e-32 does the same, and a maximum of Infinity never ends.
//
// So every log scale we set is a pair of exact powers of ten (decadeRange), and every log axis
// gets its splits from logSplits (bounded, computed from integer exponents, never by stepping).

// decades uPlot's own generator also ends on (from any decade min >= 1e-25 to any max <= 1e32)
export const EXP_MIN = -24;
export const EXP_MAX = 24;

// 10^e as the decimal literal (10 ** -24 is 1.0000000000000001e-24; uPlot's tables hold 1e-24).
export const pow10 = (e) => Number(`1e${e}`);

const clampExp = (e) => Math.min(EXP_MAX, Math.max(EXP_MIN, e));

// The smallest decade range [10^a, 10^b] (a < b, exponents within [EXP_MIN, EXP_MAX]) holding
// [lo, hi]; null without a positive finite value (the caller leaves the scale alone).
export function decadeRange(lo, hi) {
  const ok = (v) => typeof v === "number" && Number.isFinite(v) && v > 0;
  if (!ok(lo) && !ok(hi)) return null;
  if (!ok(lo)) lo = hi;
  if (!ok(hi)) hi = lo;
  if (lo > hi) [lo, hi] = [hi, lo];
  let a = clampExp(Math.floor(Math.log10(lo)));
  let b = clampExp(Math.ceil(Math.log10(hi)));
  // log10 of an exact decade can land a hair off: keep [10^a, 10^b] around the data
  if (a > EXP_MIN && pow10(a) > lo) a--;
  if (b < EXP_MAX && pow10(b) < hi) b++;
  if (b <= a) {
    if (b < EXP_MAX) b = a + 1;
    else a = b - 1;
  }
  return [pow10(a), pow10(b)];
}

// uPlot `splits` for a log10 axis: m·10^e (m = 1..9) within [scaleMin, scaleMax]; [] for a
// scale that is not a positive finite range.
export function logSplits(u, axisIdx, scaleMin, scaleMax) {
  if (!(scaleMin > 0) || !(scaleMax >= scaleMin) || !Number.isFinite(scaleMax)) return [];
  const a = clampExp(Math.floor(Math.log10(scaleMin)));
  const b = clampExp(Math.ceil(Math.log10(scaleMax)));
  const out = [];
  for (let e = a; e <= b; e++) {
    for (let m = 1; m <= 9; m++) {
      const v = Number(`${m}e${e}`);
      if (v >= scaleMin * (1 - 1e-12) && v <= scaleMax * (1 + 1e-12)) out.push(v);
    }
  }
  return out;
}

// The decades within [min, max] (tick labels of an exported log axis).
export function decades(min, max) {
  return logSplits(null, 0, min, max).filter((v) => /^1e/.test(v.toExponential()));
}
