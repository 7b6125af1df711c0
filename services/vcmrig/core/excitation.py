r"""Excitation signals for frequency-response measurements (pure numpy).

Every signal is *periodic* with a period of ``N`` samples, so that an integer number of periods
analysed with a rectangular window of length ``N`` is free of leakage
(:mod:`vcmrig.frf` does the estimation):

``multisine``
    :math:`x(k) = \sum_l A \cos(2\pi f_l kT + \varphi_l)` on lines :math:`f_l = n_l/(NT)` of the
    DFT grid in ``[f_lo, f_hi]`` (``lines`` log-spaced lines, or every bin when ``lines = 0``).
    Phases: Schroeder's :math:`\varphi_l = -\pi l(l-1)/L` (low crest factor for a flat
    spectrum) or random (seeded); optional crest-factor reduction by ``crest_iterations``
    rounds of clipping in time and restoring the amplitude spectrum on the lines
    (Van der Ouderaa et al.).
``sweep``
    One logarithmic sine sweep ``f_lo -> f_hi`` of amplitude ``A`` per period, phase-continuous
    across periods (its end frequency is rounded so that each period holds whole cycles).
``prbs``
    A maximum-length binary sequence (Fibonacci LFSR of order ``prbs_order``) of levels
    :math:`\pm A`, each bit held ``prbs_hold`` samples: ``N = (2^n - 1)·hold``.

The signal delivered to the servo (:func:`excitation_signal`) is ``settle_periods`` periods (the
first faded in with a raised cosine) followed by ``periods`` measured periods and one faded-out
period, so that a reference that carries it starts and ends at rest. ``injection`` says where the
servo adds it: to the position reference [m] or to the command [V].

Pure: the seed of the random phases is part of the specification.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

EXCITATION_KINDS = ("multisine", "sweep", "prbs")
INJECTIONS = ("reference", "command")
PHASES = ("schroeder", "random")

#: Bounds of a specification (physical sanity, not a safety limit: the servo's limits apply).
MAX_PERIOD_SAMPLES = 1 << 16
MAX_TOTAL_SAMPLES = 1 << 20
_PRBS_TAPS = {
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 11, 10, 4),
    13: (13, 12, 11, 8),
    14: (14, 13, 12, 2),
    15: (15, 14),
    16: (16, 15, 13, 4),
}


@dataclass(frozen=True, slots=True)
class ExcitationSpec:
    """What to inject (all SI; amplitudes in m for ``reference``, V for ``command``).

    Parameters
    ----------
    kind : str
        'multisine', 'sweep' or 'prbs'.
    injection : str
        'reference' (added to the position reference) or 'command' (added to the command).
    amplitude : float
        Multisine: amplitude of each line; sweep: sine amplitude; prbs: level.
    f_lo, f_hi : float
        Band [Hz] (``0 < f_lo < f_hi <= 1/(2T)``; prbs: analysed band only).
    period_samples : int
        Samples per period ``N`` (multisine, sweep); prbs derives it from order and hold.
    periods : int
        Measured periods (the estimate averages over them).
    settle_periods : int
        Periods before the measured ones (the first is faded in); >= 1.
    lines : int
        Multisine: number of log-spaced lines (0 = every DFT bin in the band).
    phases : str
        Multisine phases: 'schroeder' or 'random'.
    seed : int
        Seed of the random phases.
    crest_iterations : int
        Multisine: rounds of crest-factor reduction (0 = none).
    prbs_order, prbs_hold : int
        PRBS register length (5..16) and samples per bit.
    """

    kind: str = "multisine"
    injection: str = "reference"
    amplitude: float = 20e-6
    f_lo: float = 2.0
    f_hi: float = 400.0
    period_samples: int = 1000
    periods: int = 6
    settle_periods: int = 2
    lines: int = 60
    phases: str = "schroeder"
    seed: int = 0
    crest_iterations: int = 0
    prbs_order: int = 10
    prbs_hold: int = 1

    def validate(self, T: float) -> None:
        """Raise ValueError naming the first bad field for sample period ``T`` [s]."""
        if self.kind not in EXCITATION_KINDS:
            raise ValueError(f"excitation kind {self.kind!r} is not one of {EXCITATION_KINDS}")
        if self.injection not in INJECTIONS:
            raise ValueError(f"injection {self.injection!r} is not one of {INJECTIONS}")
        if self.phases not in PHASES:
            raise ValueError(f"phases {self.phases!r} is not one of {PHASES}")
        if not (math.isfinite(self.amplitude) and self.amplitude > 0.0):
            raise ValueError(f"amplitude must be > 0, got {self.amplitude!r}")
        nyq = 0.5 / T
        if not (math.isfinite(self.f_lo) and math.isfinite(self.f_hi)):
            raise ValueError("f_lo and f_hi must be finite")
        if not (0.0 < self.f_lo < self.f_hi <= nyq):
            raise ValueError(
                f"band must satisfy 0 < f_lo < f_hi <= {nyq:g} Hz, got [{self.f_lo:g}, "
                f"{self.f_hi:g}]"
            )
        if self.kind == "prbs":
            if self.prbs_order not in _PRBS_TAPS:
                raise ValueError(f"prbs_order must be 5..16, got {self.prbs_order}")
            if not (1 <= self.prbs_hold <= 64):
                raise ValueError(f"prbs_hold must be 1..64, got {self.prbs_hold}")
        n = self.n_period
        if not (16 <= n <= MAX_PERIOD_SAMPLES):
            raise ValueError(f"period must be 16..{MAX_PERIOD_SAMPLES} samples, got {n}")
        df = 1.0 / (n * T)
        if self.f_lo < df:
            raise ValueError(
                f"f_lo {self.f_lo:g} Hz is below the resolution 1/(N T) = {df:g} Hz; "
                "lengthen the period"
            )
        if not (1 <= self.periods <= 1000):
            raise ValueError(f"periods must be 1..1000, got {self.periods}")
        if not (1 <= self.settle_periods <= 100):
            raise ValueError(f"settle_periods must be 1..100, got {self.settle_periods}")
        if self.kind == "multisine" and not (0 <= self.lines <= n // 2):
            raise ValueError(f"lines must be 0..{n // 2}, got {self.lines}")
        if not (0 <= self.crest_iterations <= 1000):
            raise ValueError(f"crest_iterations must be 0..1000, got {self.crest_iterations}")
        if self.n_total > MAX_TOTAL_SAMPLES:
            raise ValueError(
                f"excitation of {self.n_total} samples exceeds {MAX_TOTAL_SAMPLES}; "
                "use fewer or shorter periods"
            )

    @property
    def n_period(self) -> int:
        """Samples per period ``N``."""
        if self.kind == "prbs":
            return ((1 << self.prbs_order) - 1) * self.prbs_hold
        return int(self.period_samples)

    @property
    def n_total(self) -> int:
        """Length of :func:`excitation_signal` (settle + measured + fade-out periods)."""
        return (self.settle_periods + self.periods + 1) * self.n_period

    @property
    def measure_start(self) -> int:
        """Index (from the start of the signal) of the first measured sample."""
        return self.settle_periods * self.n_period

    def duration(self, T: float) -> float:
        """Length [s] of the whole signal."""
        return self.n_total * T


def multisine_bins(n: int, T: float, f_lo: float, f_hi: float, lines: int) -> np.ndarray:
    """DFT bins (``f = bin/(nT)``) of the multisine lines: ``lines`` log-spaced distinct bins in
    ``[f_lo, f_hi]`` (fewer if the band holds fewer), or every bin when ``lines == 0``."""
    lo = max(1, math.ceil(f_lo * n * T - 1e-9))
    hi = min(n // 2 - (1 if n % 2 == 0 else 0), math.floor(f_hi * n * T + 1e-9))
    if hi < lo:
        raise ValueError(f"no DFT bin in [{f_lo:g}, {f_hi:g}] Hz with N={n}, T={T:g}")
    every = np.arange(lo, hi + 1)
    if lines == 0 or lines >= every.size:
        return every
    bins = np.unique(np.round(np.geomspace(lo, hi, lines)).astype(np.int64))
    return bins


def _lines_signal(n: int, bins: np.ndarray, amp: np.ndarray, phase: np.ndarray) -> FloatArray:
    spec = np.zeros(n // 2 + 1, dtype=complex)
    spec[bins] = amp * np.exp(1j * phase) * (n / 2.0)
    return np.fft.irfft(spec, n)


def crest_factor(x: FloatArray) -> float:
    """Peak over RMS."""
    rms = float(np.sqrt(np.mean(np.square(x))))
    return float(np.max(np.abs(x)) / rms) if rms > 0 else math.inf


def multisine(spec: ExcitationSpec, T: float) -> tuple[FloatArray, np.ndarray]:
    """One period of the multisine and its bins."""
    n = spec.n_period
    bins = multisine_bins(n, T, spec.f_lo, spec.f_hi, spec.lines)
    L = bins.size
    if spec.phases == "schroeder":
        ell = np.arange(1, L + 1)
        phase = -np.pi * ell * (ell - 1) / L
    else:
        phase = np.random.default_rng(spec.seed).uniform(-np.pi, np.pi, L)
    amp = np.full(L, spec.amplitude)
    x = _lines_signal(n, bins, amp, phase)
    best = x
    best_cf = crest_factor(x)
    for _ in range(spec.crest_iterations):
        rms = float(np.sqrt(np.mean(x * x)))
        clipped = np.clip(x, -0.9 * best_cf * rms, 0.9 * best_cf * rms)
        phase = np.angle(np.fft.rfft(clipped)[bins])
        x = _lines_signal(n, bins, amp, phase)
        cf = crest_factor(x)
        if cf < best_cf:
            best, best_cf = x, cf
    return best, bins


def sweep(spec: ExcitationSpec, T: float) -> FloatArray:
    """One period of a logarithmic sweep ``f_lo -> f_hi`` with whole cycles per period."""
    n = spec.n_period
    t = np.arange(n) * T
    dur = n * T
    ratio = spec.f_hi / spec.f_lo
    # phase(t) = 2 pi f_lo dur / ln(ratio) (ratio^(t/dur) - 1); make phase(dur) a multiple of 2 pi
    c = spec.f_lo * dur / math.log(ratio)
    cycles = c * (ratio - 1.0)
    c *= max(1.0, round(cycles)) / cycles
    phi = 2.0 * np.pi * c * (np.power(ratio, t / dur) - 1.0)
    return spec.amplitude * np.sin(phi)


def prbs(spec: ExcitationSpec) -> FloatArray:
    """One period of a maximum-length sequence of levels ``±amplitude``."""
    order = spec.prbs_order
    taps = _PRBS_TAPS[order]
    state = [1] * order
    bits = np.empty((1 << order) - 1, dtype=np.float64)
    for i in range(bits.size):
        fb = 0
        for tp in taps:
            fb ^= state[tp - 1]
        bits[i] = state[-1]
        state = [fb, *state[:-1]]
    x = spec.amplitude * (2.0 * bits - 1.0)
    return np.repeat(x, spec.prbs_hold)


def one_period(spec: ExcitationSpec, T: float) -> FloatArray:
    """One period of the signal (validated)."""
    spec.validate(T)
    if spec.kind == "multisine":
        return multisine(spec, T)[0]
    if spec.kind == "sweep":
        return sweep(spec, T)
    return prbs(spec)


def analysis_bins(spec: ExcitationSpec, T: float) -> np.ndarray:
    """DFT bins (of one period) that carry the excitation inside ``[f_lo, f_hi]``: the multisine
    lines, else the bins in the band holding at least 1e-3 of the peak line power."""
    n = spec.n_period
    if spec.kind == "multisine":
        return multisine_bins(n, T, spec.f_lo, spec.f_hi, spec.lines)
    X = np.abs(np.fft.rfft(one_period(spec, T))) ** 2
    f = np.arange(X.size) / (n * T)
    inband = (f >= spec.f_lo) & (f <= spec.f_hi) & (np.arange(X.size) > 0)
    if not np.any(inband):
        raise ValueError("no DFT bin in the band")
    keep = inband & (1e-3 * X[inband].max() <= X)
    return np.nonzero(keep)[0]


def excitation_signal(spec: ExcitationSpec, T: float) -> FloatArray:
    """The whole injected signal: faded-in settle periods, measured periods, faded-out period.

    Starts and ends at 0 (raised-cosine fades over one period each)."""
    x = one_period(spec, T)
    n = x.size
    reps = spec.settle_periods + spec.periods + 1
    sig = np.tile(x, reps)
    ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(n) / n))
    sig[:n] *= ramp
    sig[-n:] *= ramp[::-1]
    sig[-1] = 0.0
    sig[0] = 0.0
    return sig
