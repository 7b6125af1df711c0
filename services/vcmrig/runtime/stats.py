"""Cheap latency statistics for the loop: a fixed log-linear histogram (1 µs bins to 1 ms)."""

from __future__ import annotations

from array import array

import numpy as np

# [µs]: 1 µs bins below 1 ms, 10 µs bins below 10 ms, 100 µs bins below 100 ms
_B1, _B2, _B3 = 1000, 10_000, 100_000
_N = _B1 + (_B2 - _B1) // 10 + (_B3 - _B2) // 100 + 1


def _index(us: int) -> int:
    if us < _B1:
        return us if us > 0 else 0
    if us < _B2:
        return _B1 + (us - _B1) // 10
    if us < _B3:
        return _B1 + 900 + (us - _B2) // 100
    return _N - 1


def _value(i: int) -> float:
    """Representative value [µs] of bin ``i`` (its centre)."""
    if i < _B1:
        return i + 0.5
    if i < _B1 + 900:
        return _B1 + (i - _B1) * 10 + 5.0
    if i < _N - 1:
        return _B2 + (i - _B1 - 900) * 100 + 50.0
    return float(_B3)


class LatencyHistogram:
    """Adds in O(1) (~0.1 µs); quantiles exact to the bin width (1 µs below 1 ms)."""

    __slots__ = ("counts", "max_ns", "n")

    def __init__(self) -> None:
        self.counts = array("q", bytes(8 * _N))  # numpy reads it in place for the quantiles
        self.n = 0
        self.max_ns = 0

    def add(self, ns: int) -> None:
        self.counts[_index(ns // 1000)] += 1
        self.n += 1
        self.max_ns = max(self.max_ns, ns)

    def quantiles_us(self, qs: tuple[float, ...]) -> list[float]:
        """Quantiles [µs] (~10 µs for all bins: it runs in the rig's loop thread)."""
        if self.n == 0:
            return [0.0 for _ in qs]
        cum = np.cumsum(np.frombuffer(self.counts, dtype=np.int64))
        total = int(cum[-1])
        idx = np.searchsorted(cum, [max(1.0, q * total) for q in qs], side="left")
        return [_value(min(int(i), _N - 1)) for i in idx]

    def summary_us(self) -> tuple[float, float, float, float, int]:
        """(p50, p99, p99.9, max) in µs and the count."""
        p50, p99, p999 = self.quantiles_us((0.5, 0.99, 0.999))
        return p50, p99, p999, self.max_ns / 1e3, self.n
