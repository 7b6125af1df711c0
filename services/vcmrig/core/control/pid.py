r"""Discrete PID with anti-windup, derivative on measurement, limits on the total command.

Pure: plain floats in the per-sample path (:meth:`PID.step`); no numpy.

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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

from vcmrig.core._checks import finite as _finite
from vcmrig.core.bounds import BOUNDS

AntiWindup = Literal["clamp", "backcalc", "none"]
_AW_CODES: dict[str, int] = {"none": 0, "clamp": 1, "backcalc": 2}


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
