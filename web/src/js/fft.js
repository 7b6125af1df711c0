// FFT (radix-2, in place; Bluestein's chirp-z on top of it for any other length, so a spectrum is
// the exact DFT of the samples, as numpy.fft.rfft) and the Hann-windowed amplitude spectrum.
// Pure: no DOM. Checked against numpy/scipy by tests/test_web_js.py and web/test/fft.test.mjs.

export function isPow2(n) {
  return n > 0 && (n & (n - 1)) === 0;
}

export function nextPow2(n) {
  let m = 1;
  while (m < n) m *= 2;
  return m;
}

// In-place radix-2 decimation-in-time FFT of (re, im), length a power of two.
export function fftRadix2(re, im, inverse = false) {
  const n = re.length;
  if (!isPow2(n) || im.length !== n) throw new Error(`fftRadix2: length ${n} is not a power of two`);
  for (let i = 1, j = 0; i < n; i++) {
    let bit = n >> 1;
    for (; j & bit; bit >>= 1) j ^= bit;
    j ^= bit;
    if (i < j) {
      [re[i], re[j]] = [re[j], re[i]];
      [im[i], im[j]] = [im[j], im[i]];
    }
  }
  const sign = inverse ? 1 : -1;
  for (let len = 2; len <= n; len *= 2) {
    const half = len / 2;
    const step = (sign * 2 * Math.PI) / len;
    for (let k = 0; k < half; k++) {
      const wr = Math.cos(step * k);
      const wi = Math.sin(step * k);
      for (let i = k; i < n; i += len) {
        const j = i + half;
        const tr = re[j] * wr - im[j] * wi;
        const ti = re[j] * wi + im[j] * wr;
        re[j] = re[i] - tr;
        im[j] = im[i] - ti;
        re[i] += tr;
        im[i] += ti;
      }
    }
  }
  if (inverse) {
    for (let i = 0; i < n; i++) {
      re[i] /= n;
      im[i] /= n;
    }
  }
}

// DFT of any length: X_k = sum_j x_j exp(-2πi jk/n). Returns new Float64Arrays [re, im].
export function dft(xr, xi = null) {
  const n = xr.length;
  const re = Float64Array.from(xr);
  const im = xi ? Float64Array.from(xi) : new Float64Array(n);
  if (n <= 1 || isPow2(n)) {
    if (n > 1) fftRadix2(re, im);
    return [re, im];
  }
  // Bluestein: jk = (j² + k² − (k−j)²)/2, so the DFT is a convolution with the chirp exp(iπm²/n)
  const m = nextPow2(2 * n - 1);
  const cr = new Float64Array(n);
  const ci = new Float64Array(n);
  for (let k = 0; k < n; k++) {
    const a = (Math.PI * ((k * k) % (2 * n))) / n; // k² mod 2n keeps the angle exact
    cr[k] = Math.cos(a);
    ci[k] = -Math.sin(a);
  }
  const ar = new Float64Array(m);
  const ai = new Float64Array(m);
  for (let k = 0; k < n; k++) {
    ar[k] = re[k] * cr[k] - im[k] * ci[k];
    ai[k] = re[k] * ci[k] + im[k] * cr[k];
  }
  const br = new Float64Array(m);
  const bi = new Float64Array(m);
  br[0] = cr[0];
  bi[0] = -ci[0];
  for (let k = 1; k < n; k++) {
    br[k] = br[m - k] = cr[k];
    bi[k] = bi[m - k] = -ci[k];
  }
  fftRadix2(ar, ai);
  fftRadix2(br, bi);
  for (let k = 0; k < m; k++) {
    const r = ar[k] * br[k] - ai[k] * bi[k];
    ai[k] = ar[k] * bi[k] + ai[k] * br[k];
    ar[k] = r;
  }
  fftRadix2(ar, ai, true);
  for (let k = 0; k < n; k++) {
    re[k] = ar[k] * cr[k] - ai[k] * ci[k];
    im[k] = ar[k] * ci[k] + ai[k] * cr[k];
  }
  return [re, im];
}

// Periodic Hann window (scipy.signal.get_window("hann", n)).
export function hann(n) {
  const w = new Float64Array(n);
  for (let k = 0; k < n; k++) w[k] = 0.5 - 0.5 * Math.cos((2 * Math.PI * k) / n);
  return w;
}

// One-sided amplitude spectrum of x sampled every dt [s]: mean removed, Hann window, scaled so
// that a sine of amplitude A on a bin reads A (2|X_k| / Σw; DC and Nyquist |X_k| / Σw).
// Returns {f [Hz], amp [x's unit], n, df, peak: {f, amp}} (peak above DC).
export function amplitudeSpectrum(x, dt) {
  const n = x.length;
  if (n < 4 || !(dt > 0)) throw new Error(`spectrum: need at least 4 samples and dt > 0 (got ${n}, ${dt})`);
  let mean = 0;
  for (let i = 0; i < n; i++) mean += x[i];
  mean /= n;
  const w = hann(n);
  let sw = 0;
  const xr = new Float64Array(n);
  for (let i = 0; i < n; i++) {
    xr[i] = (x[i] - mean) * w[i];
    sw += w[i];
  }
  const [re, im] = dft(xr);
  const nf = Math.floor(n / 2) + 1;
  const f = new Float64Array(nf);
  const amp = new Float64Array(nf);
  const df = 1 / (n * dt);
  let peak = { f: NaN, amp: -Infinity };
  for (let k = 0; k < nf; k++) {
    const edge = k === 0 || (n % 2 === 0 && k === n / 2);
    f[k] = k * df;
    amp[k] = ((edge ? 1 : 2) * Math.hypot(re[k], im[k])) / sw;
    if (k > 0 && amp[k] > peak.amp) peak = { f: f[k], amp: amp[k] };
  }
  return { f, amp, n, df, peak };
}
