r"""Discrete PID with anti-windup, model-inverse feedforward, parameter guard and gain design.

Everything here is pure: plain floats in the per-sample paths (:meth:`PID.step`,
:meth:`Feedforward.compute`), numpy only in the off-line design helpers.

Discrete PID (derivative on measurement)
----------------------------------------
With sample period :math:`T`, error :math:`e(k) = r(k) - y(k)` and total command
:math:`v(k) = u_{pid}(k) + u_{ff}(k)`:

.. math::

    u_p(k) &= k_p\,e(k) \\
    \dot y_f(k) &= g\,\dot y_f(k-1) + \frac{y(k) - y(k-1)}{T_f + T},\quad g = \frac{T_f}{T_f+T}
        \qquad \text{(backward Euler of } \dot y_f = s\,y/(T_f s + 1)\text{)} \\
    \dot r_f(k) &= g\,\dot r_f(k-1) + (1 - g)\,v_r(k)
        \qquad \text{(same filter on the supplied reference velocity)} \\
    u_d(k) &= k_d\,\bigl(\dot r_f(k) - \dot y_f(k)\bigr) \\
    u_i(k) &= I(k) \qquad \text{(integrator state, in volts)} \\
    u(k) &= \operatorname{sat}_{[u_{min}, u_{max}]}\bigl(u_p(k) + u_i(k) + u_d(k) + u_{ff}(k)\bigr)

The integrator is a forward-Euler integrator kept in volts (so a change of :math:`k_i`
leaves :math:`u_i` continuous):

.. math::

    I(k+1) = I(k) + k_i T\,e(k) + \Delta_{aw}(k)

with the anti-windup term

* ``'none'``: :math:`\Delta_{aw} = 0` (the integrator winds up);
* ``'clamp'`` (conditional integration): the whole update is skipped when the output is
  saturated *and* :math:`e` has the sign that drives further into saturation;
* ``'backcalc'`` (back-calculation, Åström & Hägglund): :math:`\Delta_{aw} = k_{aw} T\,(u - v)`,
  i.e. the integrator is driven by :math:`k_{aw}(u_{sat} - u_{unsat})`; stable and
  non-oscillating for :math:`0 \le k_{aw} T \le 1`.

Limits apply to the *total* command including feedforward, so anti-windup accounts for it.
The derivative acts on the measurement (no derivative kick on reference steps) plus an
optional reference velocity :math:`v_r` supplied by the caller (default 0, the classic
derivative-on-measurement PID). When tracking a profile the servo passes
:math:`v_r(k) = (r(k) - r(k-1))/T`, which makes the D term act on the velocity *error*: without
it, :math:`-k_d\dot y` brakes every tracked motion and fights the feedforward (≈ −2.3 V at
0.3 m/s for the default gains). The backward-Euler filter is stable for every :math:`T_f \ge 0`
and :math:`T_f = 0` gives the plain backward difference.

Feedforward (paper Fig. 4, NOTES §3)
------------------------------------
The inverse of :math:`G(s) = K/(s(T_m s + 1))` plus a Coulomb term:

.. math::

    u_{ff} = \underbrace{\frac{T_m}{K} a_{ref}}_{\text{inertia}}
           + \underbrace{\frac{1}{K} v_{ref}}_{\text{viscous}}
           + \underbrace{U_c \tanh(v_{ref}/\varepsilon_v)}_{\text{Coulomb}},
    \qquad U_c = \frac{F_c}{K_a K_f}.

For this voltage-driven plant the "viscous" term :math:`v_{ref}/K` contains both the mechanical
damping *b* and the back-emf :math:`K_a K_f K_{bemf}`: it is the exact model inverse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from vcmrig.core._checks import finite as _finite
from vcmrig.core.bounds import BOUNDS
from vcmrig.core.model import zoh_theta

AntiWindup = Literal["clamp", "backcalc", "none"]
_AW_CODES: dict[str, int] = {"none": 0, "clamp": 1, "backcalc": 2}


# --------------------------------------------------------------------------------------------
# PID
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class PIDGains:
    """Gains of the discrete PID.

    Parameters
    ----------
    kp : float
        Proportional gain [V/m], ``>= 0``.
    ki : float
        Integral gain [V/(m·s)], ``>= 0``.
    kd : float
        Derivative gain [V·s/m], ``>= 0`` (acts on the measurement).
    d_filter_tau : float
        Time constant :math:`T_f` [s] of the first-order derivative filter, ``>= 0``
        (0 = plain backward difference).
    anti_windup : {'clamp', 'backcalc', 'none'}
        Anti-windup scheme (see module docstring).
    kaw : float
        Back-calculation gain :math:`k_{aw}` [1/s], ``>= 0``; used only with ``'backcalc'``.
        The PID requires :math:`k_{aw} T \\le 1`.

    Raises
    ------
    ValueError
        On non-finite or negative values or an unknown anti-windup mode.
    """

    kp: float
    ki: float
    kd: float
    d_filter_tau: float = 0.0
    anti_windup: AntiWindup = "clamp"
    kaw: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "d_filter_tau", "kaw"):
            BOUNDS[name].check(name, getattr(self, name))  # vcmrig.core.bounds
        if self.anti_windup not in _AW_CODES:
            raise ValueError(
                f"anti_windup must be one of {sorted(_AW_CODES)}, got {self.anti_windup!r}"
            )


#: Default PID gains for the default plant (m=0.5 kg, b=5 N·s/m, Ka=1 A/V, Kf=10 N/A,
#: Kbemf=10 V·s/m → K=0.095238 m/s/V, Tm=4.762 ms) at T=1 ms:
#: ``propose_pid_gains(K, Tm, 30.0, 1e-3, d_filter_tau=2.5e-4)`` — discrete triple closed-loop pole
#: at 30 Hz (z=0.828) including ZOH and the one-sample delay, rounded as in ``[controller]`` of the
#: shipped ``config/vcmrig.toml`` (the source of truth; tests/test_defaults.py pins them to it).
#: Loop: crossover 31 Hz, phase margin 46°, Ms 1.56; reference→position −3 dB bandwidth 64 Hz.
DEFAULT_GAINS = PIDGains(
    kp=2577.3, ki=131213.0, kd=7.5918, d_filter_tau=2.5e-4, anti_windup="backcalc", kaw=131.47
)


class PIDOutput(NamedTuple):
    """Result of one PID update.

    Attributes
    ----------
    u : float
        Saturated total command :math:`\\operatorname{sat}(u_p+u_i+u_d+u_{ff})` [V].
    u_p, u_i, u_d : float
        Proportional, integral and derivative contributions [V] (before saturation).
    saturated : bool
        True when the limit was active this sample.
    """

    u: float
    u_p: float
    u_i: float
    u_d: float
    saturated: bool


class PID:
    """Discrete PID, derivative on measurement, output limits on the total command.

    See the module docstring for the exact difference equations.

    Parameters
    ----------
    gains : PIDGains
        Controller gains.
    T : float
        Sample period [s], ``> 0``.
    u_min, u_max : float
        Limits [V] of the total command ``u_pid + u_ff``; ``u_min < u_max``.

    Raises
    ------
    ValueError
        On a non-positive ``T``, empty limit interval, or ``kaw·T > 1`` with back-calculation.
    """

    __slots__ = (
        "T",
        "_aw",
        "_cd",
        "_gains",
        "_gd",
        "_i",
        "_kawT",
        "_kd",
        "_kiT",
        "_kp",
        "_vr",
        "_y_prev",
        "_yd",
        "saturated",
        "u",
        "u_d",
        "u_i",
        "u_max",
        "u_min",
        "u_p",
    )

    def __init__(self, gains: PIDGains, T: float, u_min: float, u_max: float) -> None:
        T = _finite("T", T)
        if T <= 0.0:
            raise ValueError(f"T must be > 0, got {T}")
        self.T = T
        self.u_min = 0.0
        self.u_max = 0.0
        self.set_limits(u_min, u_max)
        self._gains = gains
        self._kp = self._kiT = self._kd = self._gd = self._cd = self._kawT = 0.0
        self._aw = 0
        self.set_gains(gains)
        self._i = 0.0
        self._yd = 0.0
        self._vr = 0.0
        self._y_prev = 0.0
        self.u = self.u_p = self.u_i = self.u_d = 0.0
        self.saturated = False

    # -- configuration ---------------------------------------------------------------------
    @property
    def gains(self) -> PIDGains:
        """Gains currently in use."""
        return self._gains

    @property
    def integrator(self) -> float:
        """Integrator state :math:`I(k)` [V] (the next ``u_i``)."""
        return self._i

    def set_limits(self, u_min: float, u_max: float) -> None:
        """Set the limits of the total command.

        Parameters
        ----------
        u_min, u_max : float
            Limits [V]; ``u_min < u_max``.

        Raises
        ------
        ValueError
            On non-finite limits or an empty interval.
        """
        lo = _finite("u_min", u_min)
        hi = _finite("u_max", u_max)
        if not lo < hi:
            raise ValueError(f"need u_min < u_max, got {lo} >= {hi}")
        self.u_min = lo
        self.u_max = hi

    def set_gains(self, gains: PIDGains) -> None:
        """Replace the gains, bumpless for the integral action.

        The integrator is stored in volts, so :math:`u_i` is continuous across the change;
        the derivative filter state is stored in m/s and also carries over. ``u_p`` and ``u_d``
        change at once with the new gains (that is what a gain change means).

        Raises
        ------
        ValueError
            If ``gains.kaw * T > 1`` with back-calculation.
        """
        T = self.T
        if gains.anti_windup == "backcalc" and gains.kaw * T > 1.0:
            raise ValueError(
                f"kaw*T = {gains.kaw * T:.3g} > 1: back-calculation would oscillate; "
                f"use kaw <= {1.0 / T:.6g} 1/s"
            )
        self._gains = gains
        self._kp = gains.kp
        self._kiT = gains.ki * T
        self._kd = gains.kd
        tf = gains.d_filter_tau
        self._gd = tf / (tf + T)
        self._cd = 1.0 / (tf + T)
        self._aw = _AW_CODES[gains.anti_windup]
        self._kawT = gains.kaw * T

    def reset(self, y: float, u_i: float = 0.0) -> None:
        """Reset the states, bumpless with respect to the measurement.

        Parameters
        ----------
        y : float
            Current measurement [m]; becomes :math:`y(k-1)` so the next derivative does not kick.
        u_i : float
            Initial integrator contribution [V].
        """
        self._y_prev = float(y)
        self._yd = 0.0
        self._vr = 0.0
        self._i = float(u_i)
        self.u = self.u_p = self.u_d = 0.0
        self.u_i = self._i
        self.saturated = False

    def set_integrator(self, u_i: float) -> None:
        """Set the integrator contribution [V] (other states unchanged)."""
        self._i = float(u_i)
        self.u_i = self._i

    # -- per-sample --------------------------------------------------------------------------
    def step(self, r: float, y: float, u_ff: float = 0.0, v_ref: float = 0.0) -> float:
        """Fast update: return the saturated command [V]; parts are left in attributes.

        After the call ``self.u_p``, ``self.u_i``, ``self.u_d``, ``self.saturated`` hold the
        parts of this sample. Plain float arithmetic only (hot path).

        Parameters
        ----------
        r : float
            Reference position :math:`r(k)` [m].
        y : float
            Measured position :math:`y(k)` [m].
        u_ff : float
            Feedforward command [V] added before saturation.
        v_ref : float
            Reference velocity :math:`v_r(k)` [m/s] for the D term (0 = derivative on
            measurement only).

        Returns
        -------
        float
            :math:`u(k)` [V].
        """
        e = r - y
        gd = self._gd
        yd = gd * self._yd + self._cd * (y - self._y_prev)
        vr = gd * self._vr + (1.0 - gd) * v_ref
        self._yd = yd
        self._vr = vr
        self._y_prev = y
        up = self._kp * e
        ud = self._kd * (vr - yd)
        ui = self._i
        v = up + ui + ud + u_ff
        if v > self.u_max:
            u = self.u_max
            sat = True
        elif v < self.u_min:
            u = self.u_min
            sat = True
        else:
            u = v
            sat = False
        aw = self._aw
        if aw == 2:
            self._i = ui + self._kiT * e + self._kawT * (u - v)
        elif aw == 1:
            if not sat or (v > u and e < 0.0) or (v < u and e > 0.0):
                self._i = ui + self._kiT * e
        else:
            self._i = ui + self._kiT * e
        self.u = u
        self.u_p = up
        self.u_i = ui
        self.u_d = ud
        self.saturated = sat
        return u

    def update(self, r: float, y: float, u_ff: float = 0.0, v_ref: float = 0.0) -> PIDOutput:
        """One PID sample returning all parts (see :meth:`step`)."""
        u = self.step(r, y, u_ff, v_ref)
        return PIDOutput(u, self.u_p, self.u_i, self.u_d, self.saturated)


# --------------------------------------------------------------------------------------------
# Feedforward
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class FeedforwardParams:
    """Parameters of the model-inverse feedforward.

    Parameters
    ----------
    K : float
        Plant velocity gain [m/s/V], :math:`K = K_a K_f/(b + K_a K_f K_{bemf})`, ``> 0``.
    Tm : float
        Mechanical time constant [s], :math:`T_m = m/(b + K_a K_f K_{bemf})`, ``> 0``.
    coulomb_volts : float
        Coulomb friction expressed as command [V], :math:`U_c = F_c/(K_a K_f)`, ``>= 0``.
    """

    K: float
    Tm: float
    coulomb_volts: float = 0.0

    def __post_init__(self) -> None:
        if not (_finite("K", self.K) > 0.0):
            raise ValueError(f"K must be > 0, got {self.K}")
        if not (_finite("Tm", self.Tm) > 0.0):
            raise ValueError(f"Tm must be > 0, got {self.Tm}")
        if _finite("coulomb_volts", self.coulomb_volts) < 0.0:
            raise ValueError(f"coulomb_volts must be >= 0, got {self.coulomb_volts}")

    @classmethod
    def from_physical(
        cls, m: float, b: float, Ka: float, Kf: float, Kbemf: float, *, Fc: float = 0.0
    ) -> FeedforwardParams:
        """Build from physical parameters (paper eqs. 2–3).

        Parameters
        ----------
        m : float
            Moving mass [kg].
        b : float
            Viscous friction [N·s/m].
        Ka : float
            Amplifier gain [A/V].
        Kf : float
            Force constant [N/A].
        Kbemf : float
            Back-emf constant [V·s/m].
        Fc : float
            Coulomb friction [N].

        Returns
        -------
        FeedforwardParams
            :math:`K = K_aK_f/c`, :math:`T_m = m/c`, :math:`U_c = F_c/(K_aK_f)` with
            :math:`c = b + K_aK_fK_{bemf}`.
        """
        kakf = Ka * Kf
        c = b + kakf * Kbemf
        return cls(K=kakf / c, Tm=m / c, coulomb_volts=Fc / kakf)


class Feedforward:
    """Feedforward :math:`u_{ff} = (T_m/K)a + v/K + U_c\\,\\mathrm{sgn}_\\varepsilon(v)`.

    Parameters
    ----------
    params : FeedforwardParams
        Model parameters in use (replace with :meth:`set_params`).
    enable_inertia, enable_viscous, enable_coulomb : bool
        Switch each term on or off.
    coulomb_velocity_eps : float
        Velocity scale :math:`\\varepsilon_v` [m/s] of the smooth sign
        :math:`\\mathrm{sgn}_\\varepsilon(v) = \\tanh(v/\\varepsilon_v)`; ``0`` gives the hard sign
        with :math:`\\mathrm{sgn}(0) = 0`. Either way the term is zero at rest (no chatter).
    """

    __slots__ = (
        "_a_gain",
        "_eps",
        "_params",
        "_uc",
        "_v_gain",
        "enable_coulomb",
        "enable_inertia",
        "enable_viscous",
    )

    def __init__(
        self,
        params: FeedforwardParams,
        enable_inertia: bool = True,
        enable_viscous: bool = True,
        enable_coulomb: bool = True,
        coulomb_velocity_eps: float = 1e-3,
    ) -> None:
        eps = _finite("coulomb_velocity_eps", coulomb_velocity_eps)
        if eps < 0.0:
            raise ValueError(f"coulomb_velocity_eps must be >= 0, got {eps}")
        self._eps = eps
        self.enable_inertia = bool(enable_inertia)
        self.enable_viscous = bool(enable_viscous)
        self.enable_coulomb = bool(enable_coulomb)
        self._params = params
        self._a_gain = self._v_gain = self._uc = 0.0
        self.set_params(params)

    @property
    def params(self) -> FeedforwardParams:
        """Parameters in use."""
        return self._params

    @property
    def coulomb_velocity_eps(self) -> float:
        """Velocity scale of the smooth sign [m/s]."""
        return self._eps

    def set_params(self, params: FeedforwardParams) -> None:
        """Use new model parameters from the next :meth:`compute` on.

        Parameters
        ----------
        params : FeedforwardParams
            K [m/s/V], Tm [s], Coulomb command [V].
        """
        self._params = params
        self._a_gain = params.Tm / params.K
        self._v_gain = 1.0 / params.K
        self._uc = params.coulomb_volts

    def compute(self, v_ref: float, a_ref: float) -> tuple[float, float, float]:
        """Feedforward parts (hot path, plain floats).

        Parameters
        ----------
        v_ref : float
            Reference velocity [m/s].
        a_ref : float
            Reference acceleration [m/s²].

        Returns
        -------
        tuple of float
            ``(inertia, viscous, coulomb)`` in volts; disabled terms are 0.
        """
        ui = self._a_gain * a_ref if self.enable_inertia else 0.0
        uv = self._v_gain * v_ref if self.enable_viscous else 0.0
        if self.enable_coulomb and v_ref != 0.0:
            eps = self._eps
            if eps > 0.0:
                uc = self._uc * math.tanh(v_ref / eps)
            else:
                uc = self._uc if v_ref > 0.0 else -self._uc
        else:
            uc = 0.0
        return ui, uv, uc


def discrete_inverse_coefficients(
    K: float, Tm: float, T: float
) -> tuple[float, float, float, float]:
    r"""Exact inverse of the ZOH model, split into viscous and inertia parts.

    Plant from the applied command: :math:`y = q^{-1}B(q^{-1})/A(q^{-1})\,u`,
    :math:`A = (1 - q^{-1})(1 - e q^{-1})`, :math:`B = b_1 + b_2 q^{-1}` (:func:`zoh_theta`,
    :math:`e = e^{-T/T_m}`). Tracking :math:`y(k) = r(k)` at every sample needs

    .. math::

        b_1 u(n) + b_2 u(n-1) = A(q^{-1})\,r(n+1)
            = (1-e)\,\Delta r(n+1) + e\,\Delta^2 r(n+1),

    a recursion whose pole is the plant zero :math:`-b_2/b_1`. For
    :math:`G(s) = K/(s(T_m s+1))` with ZOH that zero lies inside the unit circle for every
    :math:`T/T_m > 0` (:math:`0 < b_2 < b_1`), so the causal inverse is stable, but close to
    −1 (−0.932 at T/Tm = 0.21, → −1 as T/Tm → 0): a lightly damped Nyquist-frequency mode,
    excited by the reference's acceleration steps and decaying by :math:`b_2/b_1` per sample.
    The zero's radius is returned so that a caller can refuse a model whose zero is too close
    to the circle (zero-phase-error tracking would then be the robust choice; its gain error
    :math:`-b_1b_2/B(1)^2\,\Delta^2 r` is ~6 µm on the bench's 48 m/s² cubic moves, so it is not
    used here). The command applied over :math:`[t_n, t_{n+1})` is computed at step
    :math:`n-1`: two samples of reference preview.

    Returns
    -------
    tuple of float
        ``(b2/b1, c_visc, c_inert, zero_radius)``: ``u_v(n) = c_visc Δr(n+1) - (b2/b1)
        u_v(n-1)``, ``u_i(n) = c_inert Δ²r(n+1) - (b2/b1) u_i(n-1)``, ``c_visc = (1-e)/b1``,
        ``c_inert = e/b1``.
    """
    _a1, a2, b1, b2 = (float(c) for c in zoh_theta(K, Tm, T))
    return b2 / b1, (1.0 - a2) / b1, a2 / b1, abs(b2 / b1)


# --------------------------------------------------------------------------------------------
# Parameter guard
# --------------------------------------------------------------------------------------------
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


# --------------------------------------------------------------------------------------------
# Gain design
# --------------------------------------------------------------------------------------------
def _loop_polynomials(
    K: float, Tm: float, T: float, g: float, delay_samples: int
) -> tuple[np.ndarray, np.ndarray]:
    """Plant·controller-denominator polynomial A(z) and plant numerator B(z) (descending)."""
    a1, a2, b1, b2 = (float(c) for c in zoh_theta(K, Tm, T))
    den_plant = np.polymul([1.0, a1, a2], np.r_[1.0, np.zeros(delay_samples)])
    den_ctrl = np.polymul([1.0, -1.0], [1.0, -g])
    return np.polymul(den_plant, den_ctrl), np.array([b1, b2])


def _controller_numerator(gains: PIDGains, T: float) -> np.ndarray:
    """Numerator of C(z)·(z-1)(z-g) for the PID of this module (feedback path on y)."""
    tf = gains.d_filter_tau
    g = tf / (tf + T)
    kdp = gains.kd / (tf + T)
    return np.polyadd(
        np.polyadd(
            gains.kp * np.polymul([1.0, -1.0], [1.0, -g]), gains.ki * T * np.array([1.0, -g])
        ),
        kdp * np.polymul([1.0, -1.0], [1.0, -1.0]),
    )


def closed_loop_poles(
    gains: PIDGains, K: float, Tm: float, T: float, delay_samples: int = 1
) -> np.ndarray:
    """Closed-loop poles of this module's PID around the ZOH plant with computational delay.

    Loop: :math:`G(z) = z^{-d}(b_1 z + b_2)/(z^2 + a_1 z + a_2)` with ``d = delay_samples``
    (1 = the command computed from ``y(k)`` is applied at ``k+1``, CONTRACTS.md), and
    :math:`C(z) = k_p + k_iT/(z-1) + k_d/(T_f+T)\\,(z-1)/(z-g)`, :math:`g = T_f/(T_f+T)`.

    Parameters
    ----------
    gains : PIDGains
        Controller gains.
    K, Tm, T : float
        Plant velocity gain [m/s/V], time constant [s], sample period [s].
    delay_samples : int
        Computational delay [samples].

    Returns
    -------
    numpy.ndarray
        Complex poles (the loop is stable iff all have modulus < 1).
    """
    tf = gains.d_filter_tau
    A, B = _loop_polynomials(K, Tm, T, tf / (tf + T), delay_samples)
    return np.roots(np.polyadd(A, np.polymul(B, _controller_numerator(gains, T))))


@dataclass(frozen=True, slots=True)
class PIDDesign:
    """Result of :func:`design_pid`.

    Attributes
    ----------
    gains : PIDGains
        Proposed gains.
    pole_hz : float
        Requested closed-loop pole frequency [Hz] (triple pole at :math:`z_0=e^{-2\\pi f T}`).
    poles : tuple of complex
        All closed-loop poles.
    max_pole_radius : float
        Largest pole modulus (< 1 means stable).
    bandwidth_3db_hz : float
        −3 dB bandwidth [Hz] of the reference-to-position response (PID only, no feedforward,
        derivative on error as used by the servo).
    phase_margin_deg : float
        Phase margin [deg] of the loop at its gain crossover.
    crossover_hz : float
        Gain-crossover frequency [Hz].
    sensitivity_peak : float
        :math:`M_s = \\max|1/(1+L)|`.
    warnings : tuple of str
        Soft problems (e.g. a non-dominant pole slower than requested).
    """

    gains: PIDGains
    pole_hz: float
    poles: tuple[complex, ...]
    max_pole_radius: float
    bandwidth_3db_hz: float
    phase_margin_deg: float
    crossover_hz: float
    sensitivity_peak: float
    warnings: tuple[str, ...] = field(default=())


def loop_frequency_metrics(
    gains: PIDGains,
    K: float,
    Tm: float,
    T: float,
    *,
    delay_samples: int = 1,
    derivative_on_error: bool = True,
    n: int = 20000,
) -> tuple[float, float, float, float]:
    """Frequency-domain metrics of the discrete loop (PID only, no feedforward).

    Parameters
    ----------
    gains : PIDGains
        Gains.
    K, Tm, T : float
        Plant velocity gain [m/s/V], time constant [s], sample period [s].
    delay_samples : int
        Computational delay [samples].
    derivative_on_error : bool
        True: :math:`Y/R = GC/(1+GC)` (the servo supplies the reference velocity to the D term);
        False: :math:`Y/R = G(k_p + k_iT/(z-1))/(1+GC)` (classic derivative on measurement).
    n : int
        Number of log-spaced frequencies up to Nyquist.

    Returns
    -------
    tuple of float
        ``(bandwidth_3db_hz, phase_margin_deg, crossover_hz, sensitivity_peak)``; NaN where
        undefined within the Nyquist band.
    """
    a1, a2, b1, b2 = (float(c) for c in zoh_theta(K, Tm, T))
    w = np.logspace(-1.0, math.log10(math.pi / T), n)
    z = np.exp(1j * w * T)
    G = (b1 * z + b2) / ((z * z + a1 * z + a2) * z**delay_samples)
    tf = gains.d_filter_tau
    g = tf / (tf + T)
    c_r = gains.kp + gains.ki * T / (z - 1.0)
    c_y = c_r + gains.kd / (tf + T) * (z - 1.0) / (z - g)
    L = G * c_y
    S = 1.0 / (1.0 + L)
    Try = G * (c_y if derivative_on_error else c_r) * S
    below = np.nonzero(np.abs(Try) < 1.0 / math.sqrt(2.0))[0]
    bw = float(w[below[0]] / (2 * math.pi)) if below.size else math.nan
    cross = np.nonzero(np.abs(L) < 1.0)[0]
    if cross.size:
        ic = int(cross[0])
        pm = float(180.0 + np.degrees(np.angle(L[ic])))
        fc = float(w[ic] / (2 * math.pi))
    else:
        pm = fc = math.nan
    return bw, pm, fc, float(np.abs(S).max())


def design_pid(
    K: float,
    Tm: float,
    bandwidth_hz: float,
    T: float,
    *,
    d_filter_tau: float = 0.0,
    anti_windup: AntiWindup = "backcalc",
    kaw: float | None = None,
    delay_samples: int = 1,
) -> PIDDesign:
    r"""Design PID gains by discrete triple-pole placement, including ZOH and delay.

    Design rule: with the exact ZOH plant and ``delay_samples`` samples of computational delay,
    :math:`G(z) = z^{-d}B(z)/((z-1)(z-e))`, :math:`B(z) = b_1z + b_2`, and the PID of this module
    :math:`C(z) = Q(z)/((z-1)(z-g))`, :math:`Q(z) = q_0z^2+q_1z+q_2`, the characteristic
    polynomial :math:`\chi(z) = z^d(z^2+a_1z+a_2)(z-1)(z-g) + B(z)Q(z)` is made to have a
    **triple root at** :math:`z_0 = \exp(-2\pi f_{bw}T)`: :math:`\chi(z_0)=\chi'(z_0)=\chi''(z_0)=0`
    is linear in :math:`q` (3×3 solve), and

    .. math::

        q_0 = k_p + k_d',\quad q_1 = -k_p(1+g) + k_iT - 2k_d',\quad q_2 = k_pg - k_iTg + k_d',
        \quad k_d' = k_d/(T_f+T)

    gives the gains. The remaining :math:`d+1` poles are not placed; the design warns when one
    of them is slower than :math:`z_0` (the requested pole frequency is then too high for this
    T and delay; for the default plant at T = 1 ms this happens above ≈ 43 Hz with
    :math:`T_f = 0`, ≈ 37 Hz with :math:`T_f = 0.25` ms). Because
    the design accounts for the delay it stays valid up to the limit, unlike continuous
    pole placement which goes unstable near 40 Hz at T = 1 ms.

    ``bandwidth_hz`` is the *pole* frequency; the reference-to-position −3 dB bandwidth is
    higher (≈ 1.7× for the default plant) because of the PI zeros, and is reported.

    Parameters
    ----------
    K : float
        Plant velocity gain [m/s/V].
    Tm : float
        Mechanical time constant [s].
    bandwidth_hz : float
        Closed-loop pole frequency :math:`f_{bw}` [Hz]; must be ``<= 1/(10 T)``.
    T : float
        Sample period [s].
    d_filter_tau : float
        Derivative filter :math:`T_f` [s] (0 = plain backward difference; larger values cost
        phase and lower the reachable bandwidth).
    anti_windup : {'clamp', 'backcalc', 'none'}
        Mode written into the gains.
    kaw : float or None
        Back-calculation gain [1/s]; ``None`` uses Åström's rule
        :math:`k_{aw} = 1/\sqrt{T_iT_d} = \sqrt{k_i/k_d}`, capped at :math:`1/T`.
    delay_samples : int
        Computational delay in samples (1 per CONTRACTS.md).

    Returns
    -------
    PIDDesign
        Gains plus closed-loop analysis.

    Raises
    ------
    ValueError
        Non-positive inputs, ``bandwidth_hz > 1/(10T)``, a gain that comes out negative
        (bandwidth too low for a PID with positive gains: use smaller Tm or a PI), or an
        unstable result.
    """
    for name, v in (("K", K), ("Tm", Tm), ("bandwidth_hz", bandwidth_hz), ("T", T)):
        if not (_finite(name, v) > 0.0):
            raise ValueError(f"{name} must be > 0, got {v}")
    if _finite("d_filter_tau", d_filter_tau) < 0.0:
        raise ValueError(f"d_filter_tau must be >= 0, got {d_filter_tau}")
    if delay_samples < 0:
        raise ValueError(f"delay_samples must be >= 0, got {delay_samples}")
    f_max = 1.0 / (10.0 * T)
    if bandwidth_hz > f_max:
        raise ValueError(
            f"bandwidth {bandwidth_hz:g} Hz too high for T = {T:g} s: must be <= 1/(10T) = "
            f"{f_max:g} Hz"
        )
    g = d_filter_tau / (d_filter_tau + T)
    z0 = math.exp(-2.0 * math.pi * bandwidth_hz * T)
    A, B = _loop_polynomials(K, Tm, T, g, delay_samples)
    basis = [np.polymul(B, m) for m in ([1.0, 0.0, 0.0], [1.0, 0.0], [1.0])]
    M = np.empty((3, 3))
    rhs = np.empty(3)
    for d in range(3):
        for j, p in enumerate(basis):
            M[d, j] = np.polyval(np.polyder(p, d) if d else p, z0)
        rhs[d] = -np.polyval(np.polyder(A, d) if d else A, z0)
    # Column scaling: B's coefficients are ~1e-5, q ~1e3.
    scale = np.abs(M).max(axis=0)
    q = np.linalg.solve(M / scale, rhs) / scale
    N = np.array([[1.0, 0.0, 1.0], [-(1.0 + g), 1.0, -2.0], [g, -g, 1.0]])
    kp, kiT, kdp = np.linalg.solve(N, q)
    kp, ki, kd = float(kp), float(kiT / T), float(kdp * (d_filter_tau + T))
    if min(kp, ki, kd) < 0.0:
        raise ValueError(
            f"design for {bandwidth_hz:g} Hz gives a negative gain (kp={kp:.4g}, ki={ki:.4g}, "
            f"kd={kd:.4g}); the requested bandwidth does not suit this plant/T"
        )
    if kaw is None:
        kaw = math.sqrt(ki / kd) if kd > 0.0 else (ki / kp if kp > 0.0 else 0.0)
        kaw = min(kaw, 1.0 / T)
    gains = PIDGains(
        kp=kp, ki=ki, kd=kd, d_filter_tau=d_filter_tau, anti_windup=anti_windup, kaw=kaw
    )
    # Deflate the placed triple root: the free poles are the roots of chi/(z-z0)^3 (numerically
    # cleaner than np.roots of chi, which splits a triple root by ~eps^(1/3)).
    chi = np.polyadd(A, np.polymul(B, _controller_numerator(gains, T)))
    quotient, _ = np.polydiv(chi, np.poly([z0, z0, z0]))
    free = np.roots(quotient) if quotient.size > 1 else np.zeros(0, dtype=complex)
    poles = np.r_[np.full(3, z0, dtype=complex), free]
    radius = float(np.abs(poles).max())
    if radius >= 1.0:
        raise ValueError(
            f"design for {bandwidth_hz:g} Hz is unstable (pole radius {radius:.4f}); "
            "lower the bandwidth or the derivative filter"
        )
    warnings: list[str] = []
    if radius > z0 * (1.0 + 1e-9):
        f_eff = -math.log(radius) / (2.0 * math.pi * T)
        warnings.append(
            f"a non-placed pole (|z|={radius:.4f}, ≈{f_eff:.1f} Hz) is slower than the requested "
            f"{bandwidth_hz:g} Hz: bandwidth too high for T={T:g} s with {delay_samples} "
            "sample(s) delay"
        )
    bw, pm, fc, ms = loop_frequency_metrics(gains, K, Tm, T, delay_samples=delay_samples)
    if ms > 2.0:
        warnings.append(f"sensitivity peak Ms = {ms:.2f} > 2: poor robustness")
    return PIDDesign(
        gains=gains,
        pole_hz=float(bandwidth_hz),
        poles=tuple(complex(p) for p in poles),
        max_pole_radius=radius,
        bandwidth_3db_hz=bw,
        phase_margin_deg=pm,
        crossover_hz=fc,
        sensitivity_peak=ms,
        warnings=tuple(warnings),
    )


def propose_pid_gains(
    K: float,
    Tm: float,
    bandwidth_hz: float,
    T: float,
    *,
    d_filter_tau: float = 0.0,
    anti_windup: AntiWindup = "backcalc",
    kaw: float | None = None,
    delay_samples: int = 1,
) -> PIDGains:
    """Proposed PID gains (see :func:`design_pid` for the rule, parameters and errors).

    Returns
    -------
    PIDGains
        ``design_pid(...).gains``; call :func:`design_pid` to see warnings and loop metrics.
    """
    return design_pid(
        K,
        Tm,
        bandwidth_hz,
        T,
        d_filter_tau=d_filter_tau,
        anti_windup=anti_windup,
        kaw=kaw,
        delay_samples=delay_samples,
    ).gains
