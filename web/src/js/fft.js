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

const TWIDDLES = new Map(); // n -> [cos, sin] of 2πk/n, k < n/2

function twiddles(n) {
  let t = TWIDDLES.get(n);
  if (!t) {
    const c = new Float64Array(n / 2);
    const sn = new Float64Array(n / 2);
    for (let k = 0; k < n / 2; k++) {
      c[k] = Math.cos((2 * Math.PI * k) / n);
      sn[k] = Math.sin((2 * Math.PI * k) / n);
    }
    if (TWIDDLES.size > 8) TWIDDLES.clear();
    TWIDDLES.set(n, (t = [c, sn]));
  }
  return t;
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
      const tr = re[i];
      re[i] = re[j];
      re[j] = tr;
      const ti = im[i];
      im[i] = im[j];
      im[j] = ti;
    }
  }
  const [cosT, sinT] = n > 1 ? twiddles(n) : [null, null];
  const sign = inverse ? 1 : -1;
  for (let size = 2; size <= n; size *= 2) {
    const half = size >> 1;
    const step = n / size;
    for (let i = 0; i < n; i += size) {
      for (let j = 0, k = 0; j < half; j++, k += step) {
        const wr = cosT[k];
        const wi = sign * sinT[k];
        const a = i + j;
        const b = a + half;
        const tr = re[b] * wr - im[b] * wi;
        const ti = re[b] * wi + im[b] * wr;
        re[b] = re[a] - tr;
        im[b] = im[a] - ti;
        re[a] += tr;
        im[a] += ti;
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

const CHIRPS = new Map(); // n -> [m, chirp re, im, FFT of the conjugate chirp (length m) re, im]

function chirp(n) {
  let c = CHIRPS.get(n);
  if (c) return c;
  const m = nextPow2(2 * n - 1);
  const cr = new Float64Array(n);
  const ci = new Float64Array(n);
  for (let k = 0; k < n; k++) {
    const a = (Math.PI * ((k * k) % (2 * n))) / n; // k² mod 2n keeps the angle exact
    cr[k] = Math.cos(a);
    ci[k] = -Math.sin(a);
  }
  const br = new Float64Array(m);
  const bi = new Float64Array(m);
  br[0] = cr[0];
  bi[0] = -ci[0];
  for (let k = 1; k < n; k++) {
    br[k] = br[m - k] = cr[k];
    bi[k] = bi[m - k] = -ci[k];
  }
  fftRadix2(br, bi);
  if (CHIRPS.size > 4) CHIRPS.clear();
  CHIRPS.set(n, (c = [m, cr, ci, br, bi]));
  return c;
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
  const [m, cr, ci, br, bi] = chirp(n);
  const ar = new Float64Array(m);
  const ai = new Float64Array(m);
  for (let k = 0; k < n; k++) {
    ar[k] = re[k] * cr[k] - im[k] * ci[k];
    ai[k] = re[k] * ci[k] + im[k] * cr[k];
  }
  fftRadix2(ar, ai);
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
    amp[k] = ((edge ? 1 : 2) * Math.sqrt(re[k] * re[k] + im[k] * im[k])) / sw;
    if (k > 0 && amp[k] > peak.amp) peak = { f: f[k], amp: amp[k] };
  }
  return { f, amp, n, df, peak };
}
