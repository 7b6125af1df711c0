// node --test web/test: the guarded log axes (logscale.js) against uPlot's own split generator.
//
// uPlot's logAxisSplits is internal: the test imports a copy of the installed uPlot.esm.js that
// exports it, with a cap on its loop (a run-away throws RUNAWAY at 1e5 splits instead of pushing
// to V8's array limit with the process blocked).
import assert from "node:assert/strict";
import { mkdtempSync, readFileSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { test } from "node:test";
import { fileURLToPath, pathToFileURL } from "node:url";
import { decadeRange, decades, EXP_MAX, EXP_MIN, logSplits, pow10 } from "../src/js/logscale.js";

const here = fileURLToPath(new URL(".", import.meta.url));
let src = readFileSync(join(here, "../node_modules/uplot/dist/uPlot.esm.js"), "utf8");
const loop = "\tdo {\n\t\tsplits.push(split);";
assert.ok(src.includes(loop), "uPlot's logAxisSplits loop not found (uPlot version changed?)");
src = src.replace(loop, "\tdo {\n\t\tif (splits.length >= 1e5) throw new Error('RUNAWAY');\n\t\tsplits.push(split);");
const copy = join(mkdtempSync(join(tmpdir(), "uplot-")), "uPlot.internals.mjs");
writeFileSync(copy, `${src}\nexport { logAxisSplits };\n`);
const { logAxisSplits } = await import(pathToFileURL(copy).href);

const self = { scales: { y: { log: 10 } }, axes: [{ scale: "y" }, { scale: "y" }] };
const uplotSplits = (min, max) => logAxisSplits(self, 1, min, max, 0, 0, false);

// a seeded log-uniform sample of positive values over [1e-15, 1e5)
function samples(n, seed = 7) {
  let s = seed;
  return Array.from({ length: n }, () => {
    s = (s * 16807) % 2147483647;
    return 10 ** (-15 + 20 * (s / 2147483647));
  });
}

test("uPlot's own log splits run away from the range the spectrum used to set", () => {
  // measured in the browser (CDP pause of the blocked page): lo/2, hi*2 of a live error spectrum
  assert.throws(() => uplotSplits(9.565226892998298e-10, 7.321187901591168e-7), /RUNAWAY/);
  assert.throws(() => uplotSplits(0, 1e-6), /RUNAWAY/);
  assert.throws(() => uplotSplits(1e-9, Infinity), /RUNAWAY/);
  const bad = samples(2000).filter((lo) => {
    try {
      uplotSplits(lo / 2, lo * 1e3);
      return false;
    } catch {
      return true;
    }
  });
  assert.ok(bad.length > 10, `${bad.length} of 2000 arbitrary minimums run away`); // ~2 %
});

test("decadeRange gives exact decades around the data, and uPlot's splits end on them", () => {
  for (const lo of samples(2000)) {
    for (const ratio of [1, 1.5, 37, 1e4]) {
      const r = decadeRange(lo / 2, lo * ratio * 2);
      assert.ok(r, `${lo}`);
      const [a, b] = r;
      assert.ok(a <= lo / 2 && b >= lo * ratio * 2 && b > a, `${lo} ${ratio}: ${r}`);
      assert.equal(a, pow10(Math.round(Math.log10(a))));
      assert.equal(b, pow10(Math.round(Math.log10(b))));
      const n = uplotSplits(a, b).length; // throws RUNAWAY if it does not end
      assert.ok(n >= 9 && n <= 9 * (Math.log10(b) - Math.log10(a)) + 2, `${a} ${b}: ${n} splits`);
    }
  }
  // the captured case
  assert.deepEqual(decadeRange(9.565226892998298e-10, 7.321187901591168e-7), [1e-10, 1e-6]);
});

test("decadeRange refuses what is not a positive finite range and clamps the exponents", () => {
  for (const [lo, hi] of [[0, 0], [-1, -2], [NaN, NaN], [Infinity, Infinity], [null, undefined], [0, -1e-9]]) {
    assert.equal(decadeRange(lo, hi), null, `${lo} ${hi}`);
  }
  assert.deepEqual(decadeRange(0, 3e-7), [1e-7, 1e-6]); // one side positive: its decade
  assert.deepEqual(decadeRange(2e-6, Infinity), [1e-6, 1e-5]);
  assert.deepEqual(decadeRange(5e-324, 1e300), [pow10(EXP_MIN), pow10(EXP_MAX)]);
  assert.deepEqual(decadeRange(1e-3, 1e-3), [1e-3, 1e-2]);
  assert.deepEqual(decadeRange(1e300, 1e301), [pow10(EXP_MAX - 1), pow10(EXP_MAX)]);
  assert.deepEqual(decadeRange(3e-7, 2e-9), [1e-9, 1e-6]);
  for (const [a, b] of [decadeRange(5e-324, 1e300), decadeRange(1e300, 1e301)]) uplotSplits(a, b);
});

test("logSplits: bounded mantissa steps of any range, nothing for a degenerate one", () => {
  assert.deepEqual(logSplits(null, 1, 1e-9, 1e-8), [1e-9, 2e-9, 3e-9, 4e-9, 5e-9, 6e-9, 7e-9, 8e-9, 9e-9, 1e-8]);
  assert.deepEqual(logSplits(null, 1, 9.565226892998298e-10, 3e-9), [1e-9, 2e-9, 3e-9]);
  for (const [a, b] of [[0, 1], [-1, 1], [NaN, 1], [1, NaN], [1e-9, Infinity], [2, 1]]) {
    assert.deepEqual(logSplits(null, 1, a, b), [], `${a} ${b}`);
  }
  const all = logSplits(null, 1, 5e-324, 1e308);
  assert.equal(all.length, 9 * (EXP_MAX - EXP_MIN + 1));
  assert.deepEqual(decades(2e-9, 3e-6), [1e-8, 1e-7, 1e-6]);
  assert.deepEqual(decades(0, 1), []);
});
