"""Parameter guard: on-line estimates of (K, Tm, Uc) are checked before the feedforward uses
them (non-finite values, bounds, relative jumps, with a persistence rule for real changes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from vcmrig.core._checks import finite as _finite
from vcmrig.core.control.feedforward import FeedforwardParams


class GuardDecision(NamedTuple):
    """Outcome of :meth:`ParameterGuard.offer`: ``accepted`` and a human-readable ``reason``."""

    accepted: bool
    reason: str


@dataclass(frozen=True, slots=True)
class GuardSettings:
    """Plausibility limits for on-line feedforward parameters.

    Parameters
    ----------
    K_bounds : tuple of float
        Allowed ``(min, max)`` of K [m/s/V].
    Tm_bounds : tuple of float
        Allowed ``(min, max)`` of Tm [s].
    coulomb_bounds : tuple of float
        Allowed ``(min, max)`` of the Coulomb command [V].
    max_rel_jump : float
        Largest accepted relative change vs the last accepted value, e.g. 0.5 = ±50 %.
        For the Coulomb term the denominator is ``max(|last|, 0.1·max|coulomb_bounds|)``.
    jump_persistence : int
        Accept a *jumping* value anyway after this many consecutive offers that were rejected
        only for jumping and agree with each other within ``max_rel_jump`` (a real payload
        change is then followed after a delay); 0 = never.
    coulomb_jump_floor : float
        Floor [V] of the denominator of Coulomb relative jumps, ``max(|last|, floor)`` (was
        ``0.1 max|coulomb_bounds|`` = 0.2 V, which let a drop from 0.03 V to 0 pass at once).
    coulomb_floor_fraction : float
        Accepted Coulomb levels are never below this fraction of the nominal level [-]: a
        near-zero estimate after low excitation is raised to the floor, and the jump test sees the
        raised value (so it is not accepted at once either).
    """

    K_bounds: tuple[float, float] = (0.01, 1.0)
    Tm_bounds: tuple[float, float] = (2e-4, 0.1)
    coulomb_bounds: tuple[float, float] = (0.0, 1.0)
    max_rel_jump: float = 0.5
    jump_persistence: int = 10
    coulomb_jump_floor: float = 0.04
    coulomb_floor_fraction: float = 0.25

    def __post_init__(self) -> None:
        for name in ("K_bounds", "Tm_bounds", "coulomb_bounds"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name} must be finite with min < max, got {(lo, hi)}")
        if self.K_bounds[0] <= 0.0 or self.Tm_bounds[0] <= 0.0:
            raise ValueError("K_bounds and Tm_bounds must be positive")
        if self.coulomb_bounds[0] < 0.0:
            raise ValueError("coulomb_bounds must be >= 0")
        if not (_finite("max_rel_jump", self.max_rel_jump) > 0.0):
            raise ValueError(f"max_rel_jump must be > 0, got {self.max_rel_jump}")
        if self.jump_persistence < 0:
            raise ValueError(f"jump_persistence must be >= 0, got {self.jump_persistence}")
        if not (_finite("coulomb_jump_floor", self.coulomb_jump_floor) > 0.0):
            raise ValueError(f"coulomb_jump_floor must be > 0, got {self.coulomb_jump_floor}")
        if not 0.0 <= _finite("coulomb_floor_fraction", self.coulomb_floor_fraction) <= 1.0:
            raise ValueError(
                f"coulomb_floor_fraction must be in [0, 1], got {self.coulomb_floor_fraction}"
            )


class ParameterGuard:
    """Accept or reject on-line estimates of (K, Tm, Uc) before they reach the feedforward.

    Rejects non-finite values, values outside the bounds and relative jumps larger than
    ``max_rel_jump`` versus the last accepted set; keeps the last accepted (initially the nominal)
    parameters in :attr:`current` and counts rejections per reason.

    Parameters
    ----------
    nominal : FeedforwardParams
        Fall-back parameters; must satisfy the bounds.
    settings : GuardSettings
        Limits.

    Raises
    ------
    ValueError
        If the nominal parameters violate the bounds.
    """

    def __init__(self, nominal: FeedforwardParams, settings: GuardSettings) -> None:
        self.settings = settings
        bad = self._bounds_violation(nominal.K, nominal.Tm, nominal.coulomb_volts)
        if bad:
            raise ValueError(f"nominal parameters violate the guard bounds: {bad}")
        self.nominal = nominal
        self.current = nominal
        self.accepted = 0
        self.rejections = 0
        self.rejections_by_reason: dict[str, int] = {}
        self.last_decision = GuardDecision(True, "nominal")
        self._pending: FeedforwardParams | None = None
        self._pending_count = 0
        #: Lowest accepted Coulomb level [V] (``coulomb_floor_fraction`` x nominal).
        self.coulomb_floor = settings.coulomb_floor_fraction * max(nominal.coulomb_volts, 0.0)

    def _bounds_violation(self, K: float, Tm: float, uc: float) -> str:
        s = self.settings
        for name, v, (lo, hi), unit in (
            ("K", K, s.K_bounds, "m/s/V"),
            ("Tm", Tm, s.Tm_bounds, "s"),
            ("coulomb_volts", uc, s.coulomb_bounds, "V"),
        ):
            if not lo <= v <= hi:
                return f"{name}={v:.6g} {unit} outside [{lo:.6g}, {hi:.6g}]"
        return ""

    def _jump(self, ref: FeedforwardParams, K: float, Tm: float, uc: float) -> str:
        s = self.settings
        floor_c = s.coulomb_jump_floor
        for name, new, old, den in (
            ("K", K, ref.K, abs(ref.K)),
            ("Tm", Tm, ref.Tm, abs(ref.Tm)),
            ("coulomb_volts", uc, ref.coulomb_volts, max(abs(ref.coulomb_volts), floor_c)),
        ):
            rel = abs(new - old) / den
            if rel > s.max_rel_jump:
                return f"{name} jumps {rel:.0%} (> {s.max_rel_jump:.0%}) from {old:.6g}"
        return ""

    def _reject(self, key: str, reason: str) -> GuardDecision:
        self.rejections += 1
        self.rejections_by_reason[key] = self.rejections_by_reason.get(key, 0) + 1
        d = GuardDecision(False, reason)
        self.last_decision = d
        return d

    def offer(self, K: float, Tm: float, coulomb_volts: float | None = None) -> GuardDecision:
        """Offer a new parameter set.

        Parameters
        ----------
        K : float
            Estimated velocity gain [m/s/V].
        Tm : float
            Estimated time constant [s].
        coulomb_volts : float or None
            Estimated Coulomb command [V]; ``None`` keeps the current value.

        Returns
        -------
        GuardDecision
            ``accepted`` and the reason ("ok", "non-finite ...", "... outside [...]",
            "... jumps ...", "accepted after N consistent offers").
        """
        uc = self.current.coulomb_volts if coulomb_volts is None else coulomb_volts
        try:
            K = float(K)
            Tm = float(Tm)
            uc = float(uc)
        except (TypeError, ValueError):
            return self._reject("non-finite", "non-numeric parameter")
        if not (math.isfinite(K) and math.isfinite(Tm) and math.isfinite(uc)):
            self._pending = None
            return self._reject("non-finite", f"non-finite parameter (K={K}, Tm={Tm}, Uc={uc})")
        bad = self._bounds_violation(K, Tm, uc)
        if bad:
            self._pending = None
            return self._reject("out-of-bounds", bad)
        uc = max(uc, self.coulomb_floor)
        jump = self._jump(self.current, K, Tm, uc)
        if jump:
            n = self.settings.jump_persistence
            if n > 0:
                if self._pending is not None and not self._jump(self._pending, K, Tm, uc):
                    self._pending_count += 1
                else:
                    self._pending = FeedforwardParams(K, Tm, uc)
                    self._pending_count = 1
                if self._pending_count >= n:
                    self._pending = None
                    return self._accept(K, Tm, uc, f"accepted after {n} consistent offers")
            return self._reject("jump", jump)
        self._pending = None
        return self._accept(K, Tm, uc, "ok")

    def _accept(self, K: float, Tm: float, uc: float, reason: str) -> GuardDecision:
        self.current = FeedforwardParams(K, Tm, uc)
        self.accepted += 1
        d = GuardDecision(True, reason)
        self.last_decision = d
        return d

    def reset(self) -> None:
        """Fall back to the nominal parameters (counters are kept)."""
        self.current = self.nominal
        self._pending = None
        self._pending_count = 0
