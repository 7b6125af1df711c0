"""Physical bounds of every numeric input: ONE table used by the core, the settings, the scenario
files, the REST schemas and the Zenoh request structs (nothing else writes these numbers).

Validation is by physics, not by sign: each quantity has a closed interval ``[lo, hi]`` chosen so
that the numerical core cannot divide by zero, overflow or lose numerical stability, and wide
enough for any voice-coil axis vcmrig is meant for (grams to tens of kilograms of moving mass,
sub-millisecond to second time constants).  Why each bound is where it is:

* ``mass`` >= 1 g: with ``c = b + Ka Kf Kbemf`` the exact step uses ``exp(-T/tau)``, ``tau = m/c``;
  5e-324 kg made ``T/tau`` divide by zero in the rig loop, 1e-12 kg is no voice coil.
* ``time_constant`` (derived ``tau = m/c``) in [1 us, 1000 s]: keeps ``T/tau`` <= 1e6 at any
  allowed period, so every exponential and logarithm of the exact integration stays finite.
* ``duration`` >= 1 ms (one sample at 1 kHz) and <= 60 s: a cubic's peak acceleration is
  ``6 D / T^2``; 5e-324 s underflows ``T^2`` to zero.  Limits-based moves are capped at 60 s too.
* ``v_max``/``a_max``/``j_max`` lower bounds keep the derived duration finite (then capped at 60 s).
* gains are bounded where ``gain x (largest error)`` still fits a float with margin.
* ``lam`` >= 0.9 (memory >= 10 samples): below that the covariance ``P/lam`` grows by orders of
  magnitude per sample and the estimator blows up numerically.

Pure module (no imports beyond the standard library): :meth:`Bound.check` raises ``ValueError``
naming the parameter, the interval and the unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final


@dataclass(frozen=True, slots=True)
class Bound:
    """A closed physical interval ``[lo, hi]`` in ``unit``."""

    lo: float
    hi: float
    unit: str
    what: str

    def contains(self, value: float) -> bool:
        return math.isfinite(value) and self.lo <= value <= self.hi

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"[{self.lo:g}, {self.hi:g}]{unit}"

    def reason(self, name: str, value: object) -> str:
        """``""`` if ``value`` lies within the bound, else why not (naming ``name``)."""
        if isinstance(value, bool):
            return f"{name} must be a number, got a bool"
        try:
            x = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return f"{name} must be a number, got {value!r}"
        if not math.isfinite(x):
            return f"{name} must be finite, got {value!r}"
        if not self.lo <= x <= self.hi:
            return f"{name} ({self.what}) must lie within {self.describe()}, got {value!r}"
        return ""

    def check(self, name: str, value: object) -> float:
        """``value`` as a float within the bound, else ``ValueError`` naming ``name``."""
        why = self.reason(name, value)
        if why:
            raise ValueError(why)
        return float(value)  # type: ignore[arg-type]


_TABLE: dict[str, Bound] = {
    # ---- plant / model physics
    "mass": Bound(1e-3, 100.0, "kg", "moving mass"),
    "viscous": Bound(0.0, 1e4, "N s/m", "viscous friction"),
    "coulomb": Bound(0.0, 100.0, "N", "Coulomb friction"),
    "breakaway": Bound(0.0, 150.0, "N", "breakaway (static) friction"),
    "amp_gain": Bound(1e-3, 1e3, "A/V", "amplifier gain Ka"),
    "force_constant": Bound(1e-2, 1e3, "N/A", "force constant Kf"),
    "bemf": Bound(0.0, 1e3, "V s/m", "back-emf constant Kbemf"),
    "time_constant": Bound(1e-6, 1e3, "s", "mechanical time constant m/(b + Ka Kf Kbemf)"),
    "u_max": Bound(1e-3, 1e3, "V", "command limit"),
    "travel": Bound(1e-4, 1.0, "m", "travel (end stop)"),
    "encoder_resolution": Bound(0.0, 1e-3, "m", "encoder step"),
    "noise_sigma": Bound(0.0, 1e-3, "m", "measurement noise std"),
    "ar1_pole": Bound(-0.999, 0.999, "", "AR(1) noise pole"),
    "disturbance": Bound(-100.0, 100.0, "N", "external force"),
    "rate_hz": Bound(1.0, 20000.0, "Hz", "sample rate"),
    "period": Bound(5e-5, 1.0, "s", "sample period"),
    # ---- motion
    "position": Bound(-1.0, 1.0, "m", "position"),
    "duration": Bound(1e-3, 60.0, "s", "move time"),
    "v_max": Bound(1e-6, 100.0, "m/s", "velocity limit"),
    "a_max": Bound(1e-6, 1e6, "m/s^2", "acceleration limit"),
    "j_max": Bound(1e-6, 1e9, "m/s^3", "jerk limit"),
    "ramp_rate": Bound(1e-3, 1e3, "V/s", "open-loop ramp rate"),
    "ramp_travel": Bound(1e-7, 1.0, "m", "open-loop ramp travel"),
    "ramp_timeout": Bound(1e-3, 600.0, "s", "open-loop ramp timeout"),
    # ---- controller
    "kp": Bound(0.0, 1e9, "V/m", "proportional gain"),
    "ki": Bound(0.0, 1e12, "V/(m s)", "integral gain"),
    "kd": Bound(0.0, 1e6, "V s/m", "derivative gain"),
    "d_filter_tau": Bound(0.0, 10.0, "s", "derivative filter time constant"),
    "kaw": Bound(0.0, 1e9, "1/s", "back-calculation gain"),
    "soft_limit": Bound(1e-4, 1.0, "m", "soft position limit"),
    "following_error_limit": Bound(0.0, 1.0, "m", "following-error trip (0 = off)"),
    "settle_band": Bound(1e-9, 1e-2, "m", "settling band"),
    "settle_time": Bound(0.0, 10.0, "s", "settling dwell"),
    "settle_timeout": Bound(1e-3, 60.0, "s", "settling timeout"),
    "bandwidth_hz": Bound(0.1, 1000.0, "Hz", "closed-loop pole frequency"),
    # ---- estimator
    "lam": Bound(0.9, 1.0, "", "forgetting factor"),
    "p0": Bound(1e-6, 1e12, "", "initial covariance (scaled units)"),
    "prefilter_tau": Bound(1e-5, 10.0, "s", "prefilter time constant"),
    "decimation": Bound(1, 1000, "", "estimator decimation"),
    "estimator_scale": Bound(1.0, 1e9, "1/m", "estimator position scale (1e6: micrometres)"),
    # ---- runtime
    "watchdog_ms": Bound(1.0, 1000.0, "ms", "command watchdog"),
    "publish_rate_hz": Bound(0.1, 1000.0, "Hz", "publish rate"),
}

BOUNDS: Final = MappingProxyType(_TABLE)
"""Every physical bound by key (read-only)."""


def bound(key: str) -> Bound:
    """The bound named ``key`` (``KeyError`` names the known keys)."""
    try:
        return BOUNDS[key]
    except KeyError:
        raise KeyError(f"no bound {key!r}; known: {', '.join(sorted(BOUNDS))}") from None


def check(key: str, value: object, name: str | None = None) -> float:
    """``value`` checked against bound ``key`` (``ValueError`` names ``name`` or ``key``)."""
    return bound(key).check(name or key, value)


def time_constant_reason(m: float, c: float) -> str:
    """``""`` if ``tau = m/c`` is a usable time constant, else why not."""
    if not (math.isfinite(c) and c > 0.0):
        return f"total damping b + Ka*Kf*Kbemf must be > 0, got {c!r}"
    return BOUNDS["time_constant"].reason("m/(b + Ka*Kf*Kbemf)", m / c)
