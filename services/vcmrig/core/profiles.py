"""Point-to-point motion profiles: cubic, quintic, trapezoidal and jerk-limited S-curve.

Every profile moves a single axis from ``start`` to ``target`` [m] in ``duration`` [s], starting
and ending at rest.  Time ``t`` is measured in seconds since the start of the move.  Outside the
move the profile holds: for ``t < 0`` it returns ``(start, 0, 0)`` and for ``t >= duration`` it
returns ``(target, 0, 0)``.

Conventions
-----------
Let ``d = target - start`` be the signed distance, ``D = |d|`` and ``s = sign(d)``.

* **Right-continuity.**  Where the acceleration is discontinuous (the ends of a cubic, the corners
  of a trapezoid) ``sample`` returns the value just *after* ``t``.  At ``t = 0`` a cubic therefore
  returns ``a = 6 d / T**2``: with the sample-timing convention of ``docs/CONTRACTS.md`` (the
  command ``u(k)`` is applied over ``[t_k, t_k+1)``) this is the acceleration the feedforward must
  deliver during the first sample.  Position and velocity are continuous for every kind.
* **Peak values** (``peak_velocity``, ``peak_acceleration``, ``peak_jerk``) are magnitudes,
  computed analytically.  A profile whose acceleration steps (cubic, trapezoid) has an unbounded
  jerk (a Dirac impulse), so its ``peak_jerk`` is ``math.inf``; ``accel_step`` gives the size of
  the largest step.
* **Zero-distance moves** are valid and simply hold ``start``.  A profile built from limits for a
  zero distance has ``duration == 0``.

Shapes
------
``cubic``
    The paper's third-order polynomial, ``p = start + d (3 tau**2 - 2 tau**3)``, ``tau = t / T``.
    Zero velocity at both ends; the acceleration jumps from 0 to ``6 d / T**2`` at ``t = 0`` and
    from ``-6 d / T**2`` to 0 at ``t = T``.
``quintic``
    ``p = start + d (10 tau**3 - 15 tau**4 + 6 tau**5)``: zero velocity and acceleration at both
    ends.
``trapezoid``
    Trapezoidal velocity: constant acceleration for ``t_accel``, cruise, symmetric deceleration for
    ``t_accel``.  ``t_accel = duration / 2`` gives the triangular profile.
``scurve``
    Jerk-limited, seven segments (jerk ``+j, 0, -j``, cruise, ``-j, 0, +j``), symmetric.
    Described by ``t_accel`` (length of the whole acceleration phase, jerk segments included) and
    ``t_jerk`` (length of one jerk segment, ``0 < 2 t_jerk <= t_accel``).  ``2 t_jerk = t_accel``
    means the acceleration limit is not reached (no constant-acceleration segment);
    ``2 t_accel = duration`` means no cruise.

Constructors
------------
Each class has ``from_duration`` (a documented fixed shape scaled to the requested time) and
``from_limits`` (the minimum-time profile that respects ``v_max``, ``a_max`` [and ``j_max``]).
:func:`make_profile` is the validating factory used by the rest of the system.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Final, TypeVar, overload

import numpy as np
from numpy.typing import NDArray

from vcmrig.core._checks import finite as _as_finite
from vcmrig.core._checks import positive as _as_positive
from vcmrig.core.bounds import BOUNDS

FloatArray = NDArray[np.float64]
_T = TypeVar("_T", float, FloatArray)

PROFILE_KINDS: Final[tuple[str, ...]] = ("cubic", "quintic", "trapezoid", "scurve")
"""Names accepted by :func:`make_profile`, in display order."""

TRAPEZOID_ACCEL_FRACTION: Final[float] = 1.0 / 3.0
"""``t_accel / duration`` of a trapezoid built from a duration (accel, cruise, decel equal)."""

SCURVE_ACCEL_FRACTION: Final[float] = 1.0 / 3.0
"""``t_accel / duration`` of an S-curve built from a duration."""

SCURVE_JERK_FRACTION: Final[float] = 0.5
"""``2 t_jerk / t_accel`` of an S-curve built from a duration (half the accel phase is jerk)."""


_MIN_DURATION: Final[float] = 1e-12
"""Shortest non-zero profile duration [s] any constructor accepts (``T^2`` stays normal)."""


@dataclass(frozen=True)
class Profile(ABC):
    """Base class of all point-to-point profiles (immutable).

    Parameters
    ----------
    start : float
        Start position [m].
    target : float
        End position [m].
    duration : float
        Length of the move ``T`` [s]; ``>= 0``, and ``> 0`` unless ``start == target``.

    Notes
    -----
    Subclasses implement the motion for ``0 <= t < duration``; the base class handles the holds
    before and after the move and the float/array dispatch of :meth:`sample`.
    """

    start: float
    target: float
    duration: float
    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        self._validate()

    def _validate(self) -> None:
        """Coerce the fields to float and check them; subclasses extend it (call ``super()``)."""
        for name in ("start", "target", "duration"):
            object.__setattr__(self, name, _as_finite(name, getattr(self, name)))
        if self.duration < 0.0:
            raise ValueError(f"duration must be >= 0, got {self.duration!r}")
        if self.duration == 0.0 and self.distance != 0.0:
            raise ValueError("duration must be > 0 for a move of non-zero distance")
        if 0.0 < self.duration < _MIN_DURATION:
            raise ValueError(
                f"duration {self.duration!r} s is degenerate (< {_MIN_DURATION:g} s: the peak "
                "acceleration would overflow)"
            )

    # ------------------------------------------------------------------ geometry
    @property
    def distance(self) -> float:
        """Signed distance ``d = target - start`` [m]."""
        return self.target - self.start

    @property
    def direction(self) -> float:
        """Sign of the move: ``+1.0``, ``-1.0``, or ``0.0`` for a zero-distance move."""
        d = self.distance
        return 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)

    # ------------------------------------------------------------------ peaks
    @property
    @abstractmethod
    def peak_velocity(self) -> float:
        """Largest ``|v(t)|`` over the move [m/s]."""

    @property
    @abstractmethod
    def peak_acceleration(self) -> float:
        """Largest ``|a(t)|`` over the move [m/s²]."""

    @property
    @abstractmethod
    def peak_jerk(self) -> float:
        """Largest ``|da/dt|`` over the move [m/s³]; ``math.inf`` if the acceleration steps."""

    @property
    def accel_step(self) -> float:
        """Largest jump of the acceleration anywhere, including at the ends [m/s²] (0 if none)."""
        return 0.0

    @property
    @abstractmethod
    def breakpoints(self) -> tuple[float, ...]:
        """Times [s] where the piecewise definition changes, ``0`` and ``duration`` included."""

    # ------------------------------------------------------------------ sampling
    @abstractmethod
    def _inside(self, t: float) -> tuple[float, float, float]:
        """``(p, v, a)`` for a scalar ``t`` with ``0 <= t < duration``."""

    @abstractmethod
    def _inside_array(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(p, v, a)`` for an array ``t`` with every element in ``[0, duration)`` (or NaN)."""

    @overload
    def sample(self, t: float) -> tuple[float, float, float]: ...

    @overload
    def sample(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]: ...

    def sample(
        self, t: float | FloatArray
    ) -> tuple[float, float, float] | tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration at time ``t`` since the start of the move.

        Parameters
        ----------
        t : float or ndarray
            Time(s) [s] since the move start.  Any shape.  NaN gives NaN.

        Returns
        -------
        p, v, a : float or ndarray
            Position [m], velocity [m/s], acceleration [m/s²], each of the shape of ``t`` (Python
            floats for a scalar ``t``).  ``t < 0`` gives ``(start, 0, 0)``; ``t >= duration`` gives
            ``(target, 0, 0)``.  Discontinuous accelerations are right-continuous.
        """
        if not isinstance(t, np.ndarray):
            ts = float(t)
            if math.isnan(ts):
                return math.nan, math.nan, math.nan
            if ts < 0.0:
                return self.start, 0.0, 0.0
            if ts >= self.duration:
                return self.target, 0.0, 0.0
            p_s, v_s, a_s = self._inside(ts)
            return float(p_s), float(v_s) + 0.0, float(a_s) + 0.0  # + 0.0 turns -0.0 into 0.0
        ta = np.asarray(t, dtype=np.float64)
        p = np.full(ta.shape, self.target, dtype=np.float64)
        v = np.zeros(ta.shape, dtype=np.float64)
        a = np.zeros(ta.shape, dtype=np.float64)
        before = ta < 0.0
        p[before] = self.start
        inside = ~(before | (ta >= self.duration))
        if np.any(inside):
            pi, vi, ai = self._inside_array(ta[inside])
            p[inside] = pi
            v[inside] = vi
            a[inside] = ai
        nan = np.isnan(ta)
        p[nan] = v[nan] = a[nan] = np.nan
        return p, v, a

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, float | str]:
        """The parameters defining the profile, JSON-friendly.

        Returns
        -------
        dict
            ``kind``, ``start`` [m], ``target`` [m], ``duration`` [s] and any kind-specific shape
            parameters (``t_accel`` [s], ``t_jerk`` [s]).  :func:`profile_from_dict` inverts it.
        """
        return {
            "kind": self.kind,
            "start": self.start,
            "target": self.target,
            "duration": self.duration,
        }


# ====================================================================== cubic
@dataclass(frozen=True)
class CubicProfile(Profile):
    """Third-order polynomial move (the paper's profile).

    With ``tau = t / T`` and ``d = target - start``:

    .. math::

        p = p_0 + d\\,(3\\tau^2 - 2\\tau^3), \\quad
        v = \\frac{6d}{T}\\,\\tau(1-\\tau), \\quad
        a = \\frac{6d}{T^2}(1 - 2\\tau), \\quad
        j = -\\frac{12 d}{T^3}

    Peaks: ``|v| = 1.5 D / T`` at mid-move, ``|a| = 6 D / T**2`` at the ends.  The acceleration
    steps by ``6 D / T**2`` at both ends, so ``peak_jerk`` is infinite (the interior jerk is
    ``12 D / T**3``).
    """

    kind: ClassVar[str] = "cubic"

    @classmethod
    def from_duration(cls, start: float, target: float, duration: float) -> CubicProfile:
        """Cubic move from ``start`` to ``target`` [m] in ``duration`` [s]."""
        return cls(start, target, duration)

    @classmethod
    def from_limits(cls, start: float, target: float, v_max: float, a_max: float) -> CubicProfile:
        """Shortest cubic with ``|v| <= v_max`` [m/s] and ``|a| <= a_max`` [m/s²].

        .. math:: T = \\max\\left(\\frac{3 D}{2 v_{max}}, \\sqrt{\\frac{6 D}{a_{max}}}\\right)
        """
        v_max = _as_positive("v_max", v_max)
        a_max = _as_positive("a_max", a_max)
        dist = abs(_as_finite("target", target) - _as_finite("start", start))
        if dist == 0.0:
            return cls(start, target, 0.0)
        return cls(start, target, max(1.5 * dist / v_max, math.sqrt(6.0 * dist / a_max)))

    @property
    def peak_velocity(self) -> float:
        """``1.5 D / T`` [m/s]."""
        return 1.5 * abs(self.distance) / self.duration if self.duration > 0.0 else 0.0

    @property
    def peak_acceleration(self) -> float:
        """``6 D / T**2`` [m/s²] (at both ends)."""
        return 6.0 * abs(self.distance) / self.duration**2 if self.duration > 0.0 else 0.0

    @property
    def peak_jerk(self) -> float:
        """``math.inf`` for a real move (acceleration steps at the ends), 0 for a hold [m/s³]."""
        return math.inf if self.distance != 0.0 else 0.0

    @property
    def accel_step(self) -> float:
        """``6 D / T**2`` [m/s²]: the acceleration jump at each end."""
        return self.peak_acceleration

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return (0.0, self.duration)

    def _poly(self, t: _T) -> tuple[_T, _T, _T]:
        T = self.duration
        d = self.distance
        tau = t / T
        p = self.start + d * tau * tau * (3.0 - 2.0 * tau)
        v = (6.0 * d / T) * tau * (1.0 - tau)
        a = (6.0 * d / (T * T)) * (1.0 - 2.0 * tau)
        return p, v, a

    def _inside(self, t: float) -> tuple[float, float, float]:
        return self._poly(t)

    def _inside_array(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self._poly(t)


# ====================================================================== quintic
@dataclass(frozen=True)
class QuinticProfile(Profile):
    """Fifth-order polynomial move with zero velocity and acceleration at both ends.

    With ``tau = t / T``:

    .. math::

        p = p_0 + d\\,(10\\tau^3 - 15\\tau^4 + 6\\tau^5), \\quad
        v = \\frac{30 d}{T}\\tau^2(1-\\tau)^2, \\quad
        a = \\frac{60 d}{T^2}\\tau(1-\\tau)(1-2\\tau), \\quad
        j = \\frac{60 d}{T^3}(1 - 6\\tau + 6\\tau^2)

    Peaks: ``|v| = 15 D / (8 T)`` at mid-move, ``|a| = 10 D / (sqrt(3) T**2)`` at
    ``tau = 1/2 -+ 1/(2 sqrt 3)``, ``|j| = 60 D / T**3`` at the ends.
    """

    kind: ClassVar[str] = "quintic"

    @classmethod
    def from_duration(cls, start: float, target: float, duration: float) -> QuinticProfile:
        """Quintic move from ``start`` to ``target`` [m] in ``duration`` [s]."""
        return cls(start, target, duration)

    @classmethod
    def from_limits(cls, start: float, target: float, v_max: float, a_max: float) -> QuinticProfile:
        """Shortest quintic with ``|v| <= v_max`` [m/s] and ``|a| <= a_max`` [m/s²].

        .. math::

            T = \\max\\left(\\frac{15 D}{8 v_{max}},
                \\sqrt{\\frac{10}{\\sqrt 3}\\frac{D}{a_{max}}}\\right)
        """
        v_max = _as_positive("v_max", v_max)
        a_max = _as_positive("a_max", a_max)
        dist = abs(_as_finite("target", target) - _as_finite("start", start))
        if dist == 0.0:
            return cls(start, target, 0.0)
        t_v = 15.0 / 8.0 * dist / v_max
        t_a = math.sqrt(10.0 / math.sqrt(3.0) * dist / a_max)
        return cls(start, target, max(t_v, t_a))

    @property
    def peak_velocity(self) -> float:
        """``15 D / (8 T)`` [m/s]."""
        return 15.0 / 8.0 * abs(self.distance) / self.duration if self.duration > 0.0 else 0.0

    @property
    def peak_acceleration(self) -> float:
        """``10 D / (sqrt(3) T**2)`` [m/s²]."""
        if self.duration == 0.0:
            return 0.0
        return 10.0 / math.sqrt(3.0) * abs(self.distance) / self.duration**2

    @property
    def peak_jerk(self) -> float:
        """``60 D / T**3`` [m/s³] (at both ends)."""
        return 60.0 * abs(self.distance) / self.duration**3 if self.duration > 0.0 else 0.0

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return (0.0, self.duration)

    def _poly(self, t: _T) -> tuple[_T, _T, _T]:
        T = self.duration
        d = self.distance
        tau = t / T
        one_m = 1.0 - tau
        p = self.start + d * tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        v = (30.0 * d / T) * tau * tau * one_m * one_m
        a = (60.0 * d / (T * T)) * tau * one_m * (1.0 - 2.0 * tau)
        return p, v, a

    def _inside(self, t: float) -> tuple[float, float, float]:
        return self._poly(t)

    def _inside_array(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self._poly(t)


# ====================================================================== symmetric piecewise
@dataclass(frozen=True)
class _SymmetricProfile(Profile):
    """Profiles that are point-symmetric about mid-move.

    The first half is evaluated forwards from ``start`` with the *half function*
    ``h(tau)`` (distance travelled since the start, ``tau = t``); the second half backwards from
    ``target`` with ``tau = T - t``:

    .. math::

        t < T/2:\\ p = p_0 + s\\,h(t),\\ v = s\\,h'(t),\\ a = s\\,h''(t); \\qquad
        t \\ge T/2:\\ p = p_1 - s\\,h(T-t),\\ v = s\\,h'(T-t),\\ a = -s\\,h''(T-t)

    This keeps both ends exact to rounding.

    Both kinds accelerate over ``t_a`` (field ``t_accel`` [s], ``0 <= 2 t_a <= T``), cruise
    at ``v_p`` for ``T - 2 t_a`` and decelerate over ``t_a``; the velocity ramp is
    point-symmetric, so it covers ``v_p t_a / 2`` and ``D = v_p (T - t_a)``.
    """

    t_accel: float = 0.0

    def _validate(self) -> None:
        super()._validate()
        ta = _as_finite("t_accel", self.t_accel)
        object.__setattr__(self, "t_accel", ta)
        if ta < 0.0 or 2.0 * ta > self.duration:
            raise ValueError(f"t_accel must satisfy 0 <= 2*t_accel <= duration, got {ta!r}")

    @property
    def t_cruise(self) -> float:
        """Cruise time ``T - 2 t_a`` [s]."""
        return self.duration - 2.0 * self.t_accel

    @property
    def peak_velocity(self) -> float:
        """``v_p = D / (T - t_a)`` [m/s]."""
        if self.duration == 0.0:
            return 0.0
        return abs(self.distance) / (self.duration - self.t_accel)

    def to_dict(self) -> dict[str, float | str]:
        out = super().to_dict()
        out["t_accel"] = self.t_accel
        return out

    @abstractmethod
    def _half(self, tau: float, second: bool) -> tuple[float, float, float]:
        """``(h, h', h'')`` at a scalar ``tau`` in ``[0, T/2]``."""

    @abstractmethod
    def _half_array(
        self, tau: FloatArray, second: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(h, h', h'')`` at an array of ``tau`` in ``[0, T/2]``."""

    def _inside(self, t: float) -> tuple[float, float, float]:
        s = self.direction
        T = self.duration
        if t < 0.5 * T:
            h, hd, hdd = self._half(t, False)
            return self.start + s * h, s * hd, s * hdd
        h, hd, hdd = self._half(T - t, True)
        return self.target - s * h, s * hd, -s * hdd

    def _inside_array(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        s = self.direction
        T = self.duration
        p = np.empty_like(t)
        v = np.empty_like(t)
        a = np.empty_like(t)
        first = t < 0.5 * T
        second = ~first
        h, hd, hdd = self._half_array(t[first], False)
        p[first] = self.start + s * h
        v[first] = s * hd
        a[first] = s * hdd
        h, hd, hdd = self._half_array(T - t[second], True)
        p[second] = self.target - s * h
        v[second] = s * hd
        a[second] = -s * hdd
        return p, v, a


# ====================================================================== trapezoid
@dataclass(frozen=True)
class TrapezoidProfile(_SymmetricProfile):
    """Trapezoidal-velocity move: accelerate, cruise, decelerate (symmetric).

    Parameters
    ----------
    start, target : float
        Positions [m].
    duration : float
        ``T`` [s].
    t_accel : float
        Length of the acceleration (and of the deceleration) phase ``t_a`` [s],
        ``0 < t_a <= T/2`` (0 only for a zero-distance move).  ``t_a = T/2`` is triangular.

    Notes
    -----
    Cruise ``t_c = T - 2 t_a``; from ``D = v_p (t_a + t_c) = v_p (T - t_a)``:

    .. math:: v_p = \\frac{D}{T - t_a}, \\qquad a_p = \\frac{v_p}{t_a}

    Half function: ``h = a_p tau**2 / 2`` for ``tau < t_a``, else
    ``h = a_p t_a**2 / 2 + v_p (tau - t_a)``.
    """

    kind: ClassVar[str] = "trapezoid"

    def _validate(self) -> None:
        super()._validate()
        if self.t_accel == 0.0 and self.distance != 0.0:
            raise ValueError("t_accel must be > 0 for a move of non-zero distance")

    @classmethod
    def from_duration(
        cls,
        start: float,
        target: float,
        duration: float,
        accel_fraction: float = TRAPEZOID_ACCEL_FRACTION,
    ) -> TrapezoidProfile:
        """Trapezoid of ``duration`` [s] with ``t_accel = accel_fraction * duration``.

        Parameters
        ----------
        accel_fraction : float
            In ``(0, 0.5]``; the default 1/3 gives equal accel, cruise and decel phases, with
            ``v_p = 1.5 D / T`` and ``a_p = 4.5 D / T**2``.  0.5 is triangular.
        """
        frac = _as_positive("accel_fraction", accel_fraction)
        if frac > 0.5:
            raise ValueError(f"accel_fraction must be in (0, 0.5], got {frac!r}")
        duration = _as_finite("duration", duration)
        return cls(start, target, duration, t_accel=frac * duration)

    @classmethod
    def from_limits(
        cls, start: float, target: float, v_max: float, a_max: float
    ) -> TrapezoidProfile:
        """Time-optimal trapezoid with ``|v| <= v_max`` [m/s], ``|a| <= a_max`` [m/s²].

        .. math::

            D \\ge v_{max}^2/a_{max}:\\ t_a = \\frac{v_{max}}{a_{max}},\\
                T = \\frac{D}{v_{max}} + \\frac{v_{max}}{a_{max}}; \\qquad
            \\text{else (triangular)}:\\ t_a = \\sqrt{D / a_{max}},\\ T = 2 t_a
        """
        v_max = _as_positive("v_max", v_max)
        a_max = _as_positive("a_max", a_max)
        dist = abs(_as_finite("target", target) - _as_finite("start", start))
        if dist == 0.0:
            return cls(start, target, 0.0, t_accel=0.0)
        if dist * a_max >= v_max * v_max:
            ta = v_max / a_max
            tc = max(0.0, dist / v_max - ta)
        else:
            ta = math.sqrt(dist / a_max)
            tc = 0.0
        return cls(start, target, 2.0 * ta + tc, t_accel=ta)

    @property
    def peak_acceleration(self) -> float:
        """``v_p / t_a`` [m/s²]."""
        if self.t_accel == 0.0:
            return 0.0
        return self.peak_velocity / self.t_accel

    @property
    def peak_jerk(self) -> float:
        """``math.inf`` for a real move (acceleration steps at the corners), 0 for a hold [m/s³]."""
        return math.inf if self.distance != 0.0 else 0.0

    @property
    def accel_step(self) -> float:
        """``a_p`` (``2 a_p`` at mid-move when triangular) [m/s²]."""
        a_p = self.peak_acceleration
        return 2.0 * a_p if self.t_cruise <= 0.0 and a_p > 0.0 else a_p

    @property
    def breakpoints(self) -> tuple[float, ...]:
        T, ta = self.duration, self.t_accel
        return (0.0, ta, T - ta, T)

    def _half(self, tau: float, second: bool) -> tuple[float, float, float]:
        ta = self.t_accel
        vp = self.peak_velocity
        ap = self.peak_acceleration
        # right-continuity: the decel phase owns its first instant (tau == t_a in the 2nd half)
        if tau < ta or (second and tau <= ta):
            return 0.5 * ap * tau * tau, ap * tau, ap
        return 0.5 * ap * ta * ta + vp * (tau - ta), vp, 0.0

    def _half_array(
        self, tau: FloatArray, second: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        ta = self.t_accel
        vp = self.peak_velocity
        ap = self.peak_acceleration
        ramp = tau <= ta if second else tau < ta
        h = np.where(ramp, 0.5 * ap * tau * tau, 0.5 * ap * ta * ta + vp * (tau - ta))
        hd = np.where(ramp, ap * tau, vp)
        hdd = np.where(ramp, ap, 0.0)
        return h, hd, hdd


# ====================================================================== S-curve
@dataclass(frozen=True)
class SCurveProfile(_SymmetricProfile):
    """Jerk-limited seven-segment move (symmetric acceleration and deceleration).

    Parameters
    ----------
    start, target : float
        Positions [m].
    duration : float
        ``T`` [s].
    t_accel : float
        Whole acceleration phase ``T_a`` [s] (three segments: jerk up, constant acceleration, jerk
        down), ``0 < T_a <= T/2``.
    t_jerk : float
        One jerk segment ``t_j`` [s], ``0 < 2 t_j <= T_a``.

    Notes
    -----
    Constant-acceleration time ``t_ca = T_a - 2 t_j``, cruise ``t_v = T - 2 T_a``.  The velocity
    ramp is point-symmetric, so the acceleration phase covers ``v_p T_a / 2`` and

    .. math::

        D = v_p (T - T_a), \\quad v_p = a_p (T_a - t_j), \\quad a_p = j\\,t_j

    Half function (distance from the nearer end) for ``tau`` in ``[0, T/2]``:

    * ``tau < t_j``: ``h = j tau**3 / 6``
    * ``t_j <= tau < t_j + t_ca``: ``h = j t_j**3/6 + (j t_j**2/2) u + a_p u**2/2``,
      ``u = tau - t_j``
    * ``t_j + t_ca <= tau < T_a``: ``h = v_p T_a/2 - v_p w + j w**3/6``, ``w = T_a - tau``
    * ``tau >= T_a``: ``h = v_p T_a/2 + v_p (tau - T_a)``
    """

    t_jerk: float = 0.0
    kind: ClassVar[str] = "scurve"

    def _validate(self) -> None:
        super()._validate()
        ta = self.t_accel
        tj = _as_finite("t_jerk", self.t_jerk)
        object.__setattr__(self, "t_jerk", tj)
        if tj < 0.0 or 2.0 * tj > ta:
            raise ValueError(f"t_jerk must satisfy 0 <= 2*t_jerk <= t_accel, got {tj!r}")
        if tj == 0.0 and self.distance != 0.0:
            raise ValueError("t_jerk must be > 0 for a move of non-zero distance")

    @classmethod
    def from_duration(
        cls,
        start: float,
        target: float,
        duration: float,
        accel_fraction: float = SCURVE_ACCEL_FRACTION,
        jerk_fraction: float = SCURVE_JERK_FRACTION,
    ) -> SCurveProfile:
        """S-curve of ``duration`` [s] with a fixed shape.

        Parameters
        ----------
        accel_fraction : float
            ``T_a / T`` in ``(0, 0.5]``.  Default 1/3.
        jerk_fraction : float
            ``2 t_j / T_a`` in ``(0, 1]``.  Default 1/2.

        Notes
        -----
        With the defaults ``T_a = T/3``, ``t_j = T/12`` and ``v_p = 1.5 D / T``,
        ``a_p = 6 D / T**2``, ``j = 72 D / T**3``.
        """
        fa = _as_positive("accel_fraction", accel_fraction)
        if fa > 0.5:
            raise ValueError(f"accel_fraction must be in (0, 0.5], got {fa!r}")
        fj = _as_positive("jerk_fraction", jerk_fraction)
        if fj > 1.0:
            raise ValueError(f"jerk_fraction must be in (0, 1], got {fj!r}")
        duration = _as_finite("duration", duration)
        ta = fa * duration
        return cls(start, target, duration, t_accel=ta, t_jerk=0.5 * fj * ta)

    @classmethod
    def from_limits(
        cls, start: float, target: float, v_max: float, a_max: float, j_max: float
    ) -> SCurveProfile:
        """Time-optimal rest-to-rest S-curve within ``v_max``, ``a_max`` and ``j_max``.

        Parameters
        ----------
        v_max, a_max, j_max : float
            Limits [m/s], [m/s²], [m/s³].

        Notes
        -----
        Acceleration phase reaching ``v_max``: if ``v_max j_max >= a_max**2`` then
        ``t_j = a_max / j_max``, ``T_a = v_max / a_max + a_max / j_max``; otherwise ``a_max`` is not
        reached, ``t_j = sqrt(v_max / j_max)``, ``T_a = 2 t_j``.  If ``D >= v_max T_a`` the move
        cruises for ``D / v_max - T_a``.  Otherwise ``v_max`` is not reached and ``T = 2 T_a`` with

        * ``D >= 2 a_max**3 / j_max**2``: ``t_j = a_max / j_max``,
          ``v_p = 2 D a / (a**2/j + sqrt(a**4/j**2 + 4 D a))`` (root of ``v_p**2/a + v_p a/j = D``),
          ``T_a = v_p / a + a / j``;
        * else neither ``v_max`` nor ``a_max`` is reached: ``t_j = (D / (2 j))**(1/3)``,
          ``T_a = 2 t_j``.
        """
        v = _as_positive("v_max", v_max)
        a = _as_positive("a_max", a_max)
        j = _as_positive("j_max", j_max)
        dist = abs(_as_finite("target", target) - _as_finite("start", start))
        if dist == 0.0:
            return cls(start, target, 0.0, t_accel=0.0, t_jerk=0.0)
        if v * j >= a * a:
            tj = a / j
            ta = v / a + a / j
        else:
            tj = math.sqrt(v / j)
            ta = 2.0 * tj
        if dist >= v * ta:
            tv = max(0.0, dist / v - ta)
        else:
            tv = 0.0
            if dist >= 2.0 * a**3 / (j * j):
                tj = a / j
                vp = 2.0 * dist * a / (a * a / j + math.sqrt((a * a / j) ** 2 + 4.0 * dist * a))
                ta = vp / a + a / j
            else:
                tj = (dist / (2.0 * j)) ** (1.0 / 3.0)
                ta = 2.0 * tj
        tj = min(tj, 0.5 * ta)  # guard the 2*t_j <= T_a invariant against rounding
        return cls(start, target, 2.0 * ta + tv, t_accel=ta, t_jerk=tj)

    @property
    def t_const_accel(self) -> float:
        """Constant-acceleration time ``T_a - 2 t_j`` [s] (one phase)."""
        return self.t_accel - 2.0 * self.t_jerk

    @property
    def peak_acceleration(self) -> float:
        """``a_p = v_p / (T_a - t_j)`` [m/s²]."""
        if self.t_accel == 0.0:
            return 0.0
        return self.peak_velocity / (self.t_accel - self.t_jerk)

    @property
    def peak_jerk(self) -> float:
        """``j = a_p / t_j`` [m/s³]."""
        if self.t_jerk == 0.0:
            return 0.0
        return self.peak_acceleration / self.t_jerk

    @property
    def breakpoints(self) -> tuple[float, ...]:
        T, ta, tj = self.duration, self.t_accel, self.t_jerk
        return (0.0, tj, ta - tj, ta, T - ta, T - ta + tj, T - tj, T)

    def _half(self, tau: float, second: bool) -> tuple[float, float, float]:
        ta, tj = self.t_accel, self.t_jerk
        vp, ap, j = self.peak_velocity, self.peak_acceleration, self.peak_jerk
        if tau < tj:
            return j * tau * tau * tau / 6.0, 0.5 * j * tau * tau, j * tau
        if tau < ta - tj:
            u = tau - tj
            v1 = 0.5 * ap * tj
            return ap * tj * tj / 6.0 + v1 * u + 0.5 * ap * u * u, v1 + ap * u, ap
        if tau < ta:
            w = min(ta - tau, tj)  # rounding must not push |a| above a_p when t_j << T_a
            return 0.5 * vp * ta - vp * w + j * w * w * w / 6.0, vp - 0.5 * j * w * w, j * w
        return 0.5 * vp * ta + vp * (tau - ta), vp, 0.0

    def _half_array(
        self, tau: FloatArray, second: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        ta, tj = self.t_accel, self.t_jerk
        vp, ap, j = self.peak_velocity, self.peak_acceleration, self.peak_jerk
        u = tau - tj
        w = np.minimum(ta - tau, tj)  # rounding must not push |a| above a_p when t_j << T_a
        v1 = 0.5 * ap * tj
        conds = [tau < tj, tau < ta - tj, tau < ta]
        h = np.select(
            conds,
            [
                j * tau**3 / 6.0,
                ap * tj * tj / 6.0 + v1 * u + 0.5 * ap * u * u,
                0.5 * vp * ta - vp * w + j * w**3 / 6.0,
            ],
            0.5 * vp * ta + vp * (tau - ta),
        )
        hd = np.select(conds, [0.5 * j * tau * tau, v1 + ap * u, vp - 0.5 * j * w * w], vp)
        hdd = np.select(conds, [j * tau, np.full_like(tau, ap), j * w], 0.0)
        return h, hd, hdd

    def to_dict(self) -> dict[str, float | str]:
        out = super().to_dict()
        out["t_jerk"] = self.t_jerk
        return out


# ====================================================================== factory & schema
_CLASSES: Final[dict[str, type[Profile]]] = {
    "cubic": CubicProfile,
    "quintic": QuinticProfile,
    "trapezoid": TrapezoidProfile,
    "scurve": SCurveProfile,
}


def _check_kind(kind: object) -> str:
    if not isinstance(kind, str) or kind not in _CLASSES:
        raise ValueError(
            f"unknown profile kind {kind!r}; expected one of {', '.join(PROFILE_KINDS)}"
        )
    return kind


def make_profile(
    kind: str,
    start: float,
    target: float,
    duration: float | None = None,
    v_max: float | None = None,
    a_max: float | None = None,
    j_max: float | None = None,
) -> Profile:
    """Validated factory for every profile kind.

    Give *either* ``duration`` (the fixed shape of the kind's ``from_duration``) *or* the limits
    ``v_max`` and ``a_max`` (plus ``j_max`` for ``scurve``), which give the minimum-time profile.

    Parameters
    ----------
    kind : str
        One of :data:`PROFILE_KINDS`.
    start, target : float
        Positions [m]; finite.  ``start == target`` is a valid hold.
    duration : float, optional
        Move time [s], ``> 0``.
    v_max : float, optional
        Velocity limit [m/s], ``> 0``.
    a_max : float, optional
        Acceleration limit [m/s²], ``> 0``.
    j_max : float, optional
        Jerk limit [m/s³], ``> 0``; accepted only by ``scurve``, where the limits need it.

    Returns
    -------
    Profile

    Raises
    ------
    ValueError
        Unknown kind; a non-finite number; a non-positive duration or limit; both or neither of
        duration and limits; a missing limit; ``j_max`` for a kind other than ``scurve``.  The
        message names the offending parameter.
    """
    kind = _check_kind(kind)
    start_f = BOUNDS["position"].check("start", start)
    target_f = BOUNDS["position"].check("target", target)
    if j_max is not None and kind != "scurve":
        raise ValueError(f"j_max is only accepted by kind 'scurve', not {kind!r}")
    given_limits = [
        n for n, x in (("v_max", v_max), ("a_max", a_max), ("j_max", j_max)) if x is not None
    ]
    if duration is not None and given_limits:
        raise ValueError(
            "give either duration or the limits, not both "
            f"(got duration and {', '.join(given_limits)})"
        )
    if duration is None and not given_limits:
        limits = "v_max, a_max, j_max" if kind == "scurve" else "v_max, a_max"
        raise ValueError(f"give either duration or the limits ({limits})")
    if duration is not None:
        dur = BOUNDS["duration"].check("duration", duration)
        if kind == "cubic":
            return CubicProfile.from_duration(start_f, target_f, dur)
        if kind == "quintic":
            return QuinticProfile.from_duration(start_f, target_f, dur)
        if kind == "trapezoid":
            return TrapezoidProfile.from_duration(start_f, target_f, dur)
        return SCurveProfile.from_duration(start_f, target_f, dur)
    if v_max is None:
        raise ValueError(f"v_max is required when the limits are used (kind {kind!r})")
    if a_max is None:
        raise ValueError(f"a_max is required when the limits are used (kind {kind!r})")
    v = BOUNDS["v_max"].check("v_max", v_max)
    a = BOUNDS["a_max"].check("a_max", a_max)
    prof: Profile
    if kind == "cubic":
        prof = CubicProfile.from_limits(start_f, target_f, v, a)
    elif kind == "quintic":
        prof = QuinticProfile.from_limits(start_f, target_f, v, a)
    elif kind == "trapezoid":
        prof = TrapezoidProfile.from_limits(start_f, target_f, v, a)
    elif j_max is None:
        raise ValueError("j_max is required for kind 'scurve' when the limits are used")
    else:
        j = BOUNDS["j_max"].check("j_max", j_max)
        prof = SCurveProfile.from_limits(start_f, target_f, v, a, j)
    return prof


def profile_from_dict(data: dict[str, object]) -> Profile:
    """Rebuild a profile from :meth:`Profile.to_dict` output.

    Raises
    ------
    ValueError
        Unknown kind, missing or invalid parameters.
    """
    kind = _check_kind(data.get("kind"))
    cls = _CLASSES[kind]
    names = ["start", "target", "duration"]
    if kind == "trapezoid":
        names.append("t_accel")
    elif kind == "scurve":
        names += ["t_accel", "t_jerk"]
    missing = [n for n in names if n not in data]
    if missing:
        raise ValueError(f"profile dict for kind {kind!r} lacks {', '.join(missing)}")
    values = {n: _as_finite(n, data[n]) for n in names}
    return cls(**values)


_COMMON_PARAMS: Final[tuple[tuple[str, str, bool, str, str], ...]] = (
    ("start", "m", True, "always", "Start position."),
    ("target", "m", True, "always", "End position; equal to start for a hold."),
    (
        "duration",
        "s",
        False,
        "duration",
        "Move time (> 0). Give either duration or the limits, not both.",
    ),
    (
        "v_max",
        "m/s",
        False,
        "limits",
        "Velocity limit (> 0); with a_max gives the minimum-time move.",
    ),
    (
        "a_max",
        "m/s^2",
        False,
        "limits",
        "Acceleration limit (> 0); with v_max gives the minimum-time move.",
    ),
)

_KIND_NOTES: Final[dict[str, str]] = {
    "cubic": "Third-order polynomial (the paper's profile): zero velocity at the ends, "
    "acceleration steps at the ends.",
    "quintic": "Fifth-order polynomial: zero velocity and acceleration at the ends.",
    "trapezoid": "Trapezoidal velocity (accel, cruise, decel); triangular for short moves. "
    "With a duration: accel, cruise and decel each take a third.",
    "scurve": "Jerk-limited 7-segment S-curve. With a duration: acceleration phase a third of the "
    "move, half of it at constant jerk.",
}


def profile_parameter_schema() -> dict[str, dict[str, object]]:
    """Parameters accepted by :func:`make_profile`, per kind, as plain JSON-friendly dicts.

    Returns
    -------
    dict
        ``{kind: {"description": str, "parameters": [param, ...]}}`` where each ``param`` is
        ``{"name", "unit", "required" (bool: needed in every call), "mode" ("always", "duration" or
        "limits"), "description"}``.  Exactly one mode (``duration`` or ``limits``) must be used; in
        ``limits`` mode all parameters of that mode are needed.
    """
    out: dict[str, dict[str, object]] = {}
    for kind in PROFILE_KINDS:
        params: list[dict[str, object]] = [
            {"name": n, "unit": u, "required": r, "mode": m, "description": d}
            for n, u, r, m, d in _COMMON_PARAMS
        ]
        if kind == "scurve":
            params.append(
                {
                    "name": "j_max",
                    "unit": "m/s^3",
                    "required": False,
                    "mode": "limits",
                    "description": "Jerk limit (> 0); required together with v_max and a_max.",
                }
            )
        out[kind] = {"description": _KIND_NOTES[kind], "parameters": params}
    return out


def sample_profile(
    profile: Profile, T: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Sample a profile at ``t_k = k T`` from ``k = 0`` through the first ``t_k >= duration``.

    Parameters
    ----------
    profile : Profile
        The move.
    T : float
        Sample period [s], ``> 0``.

    Returns
    -------
    t, p, v, a : ndarray
        Times [s], positions [m], velocities [m/s], accelerations [m/s²]; ``len = N + 1`` where
        ``N = min{k : k T >= duration}``.  The last sample is therefore at rest on the target.
    """
    T = _as_positive("T", T)
    dur = profile.duration
    n = math.ceil(dur / T)
    while n > 0 and (n - 1) * T >= dur:
        n -= 1
    while n * T < dur:
        n += 1
    t = np.arange(n + 1, dtype=np.float64) * T
    p, v, a = profile.sample(t)
    return t, p, v, a


__all__ = [
    "PROFILE_KINDS",
    "SCURVE_ACCEL_FRACTION",
    "SCURVE_JERK_FRACTION",
    "TRAPEZOID_ACCEL_FRACTION",
    "CubicProfile",
    "Profile",
    "QuinticProfile",
    "SCurveProfile",
    "TrapezoidProfile",
    "make_profile",
    "profile_from_dict",
    "profile_parameter_schema",
    "sample_profile",
]
