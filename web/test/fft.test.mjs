// node --test web/test: the FFT module against a direct DFT and known spectra.
import assert from "node:assert/strict";
import { test } from "node:test";
import { amplitudeSpectrum, dft, fftRadix2, hann } from "../src/js/fft.js";

function naive(x) {
  const n = x.length;
  const re = new Float64Array(n);
  const im = new Float64Array(n);
  for (let k = 0; k < n; k++) {
    for (let j = 0; j < n; j++) {
      const a = (-2 * Math.PI * j * k) / n;
      re[k] += x[j] * Math.cos(a);
      im[k] += x[j] * Math.sin(a);
    }
  }
  return [re, im];
}

function random(n, seed = 1) {
  let s = seed;
  return Float64Array.from({ length: n }, () => {
    s = (s * 16807) % 2147483647;
    return s / 2147483647 - 0.5;
  });
}

for (const n of [1, 2, 8, 64, 3, 7, 100, 1000]) {
  test(`dft matches the direct sum for n = ${n}`, () => {
    const x = random(n, n + 3);
    const [re, im] = dft(x);
    const [er, ei] = naive(x);
    for (let k = 0; k < n; k++) {
      assert.ok(Math.abs(re[k] - er[k]) < 1e-9 * n, `re[${k}]`);
      assert.ok(Math.abs(im[k] - ei[k]) < 1e-9 * n, `im[${k}]`);
    }
  });
}

test("radix-2 refuses other lengths and inverts", () => {
  assert.throws(() => fftRadix2(new Float64Array(6), new Float64Array(6)), /power of two/);
  const x = random(32);
  const re = Float64Array.from(x);
  const im = new Float64Array(32);
  fftRadix2(re, im);
  fftRadix2(re, im, true);
  for (let i = 0; i < 32; i++) assert.ok(Math.abs(re[i] - x[i]) < 1e-12 && Math.abs(im[i]) < 1e-12);
});

test("Hann window is the periodic one", () => {
  const w = hann(4);
  assert.deepEqual(Array.from(w, (v) => Number(v.toFixed(12))), [0, 0.5, 1, 0.5]);
});

test("a sine on a bin reads its amplitude at its frequency", () => {
  const dt = 1e-3;
  for (const n of [1000, 1024]) {
    const f0 = 40; // bin 40 for n = 1000, between bins for n = 1024
    const x = Float64Array.from({ length: n }, (_, i) => 3e-6 * Math.sin(2 * Math.PI * 40 * i * dt) + 1e-3);
    const s = amplitudeSpectrum(x, dt);
    assert.ok(Math.abs(s.peak.f - f0) <= s.df, `peak at ${s.peak.f} Hz`);
    if (n === 1000) assert.ok(Math.abs(s.peak.amp - 3e-6) < 1e-12, `amplitude ${s.peak.amp}`);
    else assert.ok(s.peak.amp > 3e-6 * 0.84 && s.peak.amp <= 3e-6 * 1.0001, `amplitude ${s.peak.amp}`); // Hann scalloping <= 1.42 dB
    assert.ok(s.amp[0] < 1e-7, `the 1 mm offset is removed (DC ${s.amp[0]})`);
  }
});
