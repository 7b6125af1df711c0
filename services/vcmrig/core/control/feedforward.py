r"""Model-inverse feedforward: continuous inverse plus Coulomb term, and the exact discrete
inverse of the ZOH model.

Pure: plain floats in the per-sample path (:meth:`Feedforward.compute`).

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
from dataclasses import dataclass

from vcmrig.core._checks import finite as _finite
from vcmrig.core.model import zoh_theta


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
