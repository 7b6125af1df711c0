r"""Voice-coil model maps: zero-order-hold discretisation and physical parameters.

The manipulator is modelled (paper eqs. 1-3) as

.. math::

    G(s) = \frac{Y(s)}{U(s)} = \frac{K}{s (T_m s + 1)}, \qquad
    K = \frac{K_a K_f}{b + K_a K_f K_{bemf}}, \qquad
    T_m = \frac{m}{b + K_a K_f K_{bemf}},

with ``u`` the amplifier command [V], ``y`` the position [m], ``m`` the moving mass [kg], ``b``
the viscous friction coefficient [N s/m], ``Ka`` the amplifier gain [A/V], ``Kf`` the force
constant [N/A] and ``Kbemf`` the back-emf constant [V s/m].  ``K`` is in [m/(V s)], ``Tm`` in
[s].

With a zero-order hold and sample period ``T`` [s] (paper eq. 4),

.. math::

    G(z) = \frac{b_1 z^{-1} + b_2 z^{-2}}{1 + a_1 z^{-1} + a_2 z^{-2}},

and with :math:`x = T/T_m`, :math:`e = \exp(-x)`:

.. math::

    a_1 = -(1 + e), \quad a_2 = e, \quad
    b_1 = K T_m (x - 1 + e), \quad b_2 = K T_m (1 - e - x e).

The parameter vector is ``theta = [a1, a2, b1, b2]`` (paper eq. 11); ``a1, a2`` are dimensionless,
``b1, b2`` are in [m/V].  Identities: :math:`1 + a_1 + a_2 = 0` (integrator pole at z = 1) and
:math:`b_1 + b_2 = K T (1 - e)`.

Everything here is pure numpy / math: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from vcmrig.core._checks import nonnegative as _require_nonnegative_finite
from vcmrig.core._checks import positive as _require_positive_finite

__all__ = [
    "SERIES_THRESHOLD",
    "KTm_to_physical",
    "ModelEstimate",
    "physical_to_KTm",
    "theta_to_KTm_batch",
    "theta_to_model",
    "zoh_theta",
]

#: Below this value of ``x = T/Tm`` the numerator coefficients are evaluated by their power series;
#: the closed forms cancel catastrophically for small ``x`` (relative error ~ eps/x^2).
SERIES_THRESHOLD: float = 0.1

_SERIES_MAX_TERMS = 40


def _numerator_unit(x: float) -> tuple[float, float]:
    r"""Return ``(b1, b2) / (K Tm)`` for ``x = T/Tm`` with full relative accuracy.

    Parameters
    ----------
    x : float
        Normalised sample period ``T/Tm`` [-], positive and finite.

    Returns
    -------
    tuple of float
        :math:`\beta_1 = x - 1 + e^{-x} = \sum_{n \ge 2} (-x)^n / n!` and
        :math:`\beta_2 = 1 - e^{-x} - x e^{-x} = \sum_{n \ge 2} (-1)^n (n-1) x^n / n!`.

    Notes
    -----
    For ``x < SERIES_THRESHOLD`` the series are summed (largest term first; the terms alternate
    and shrink by at least ``x/3`` per step, so the sum is accurate to a few ulp).  Otherwise the
    closed forms are evaluated with ``expm1``; at ``x = 0.1`` the remaining cancellation costs a
    factor ~20, i.e. a relative error of order 1e-15.
    """
    if x < SERIES_THRESHOLD:
        term = 0.5 * x * x  # n = 2: (-x)^2 / 2!
        beta1 = term
        beta2 = term  # (n - 1) = 1
        n = 2
        while n < _SERIES_MAX_TERMS:
            n += 1
            term *= -x / n
            beta1 += term
            beta2 += (n - 1) * term
            if abs(term) * n < 1e-18 * beta2:
                break
        return beta1, beta2
    em1 = math.expm1(-x)  # e - 1
    e = em1 + 1.0
    return x + em1, -em1 - x * e


def zoh_theta(K: float, Tm: float, T: float) -> npt.NDArray[np.float64]:
    r"""Zero-order-hold discretisation of :math:`G(s) = K / (s (T_m s + 1))`.

    Parameters
    ----------
    K : float
        Velocity gain [m/(V s)], positive and finite.
    Tm : float
        Mechanical time constant [s], positive and finite.
    T : float
        Sample period [s], positive and finite.

    Returns
    -------
    numpy.ndarray
        ``theta = [a1, a2, b1, b2]`` (shape ``(4,)``, float64) with :math:`x = T/T_m`,
        :math:`e = e^{-x}`:

        .. math::

            a_1 = -(1+e),\; a_2 = e,\; b_1 = K T_m (x - 1 + e),\; b_2 = K T_m (1 - e - x e).

        ``a1, a2`` are dimensionless, ``b1, b2`` in [m/V].

    Raises
    ------
    ValueError
        If any argument is not a positive finite number.

    Notes
    -----
    ``b1`` and ``b2`` are computed by power series for ``x < SERIES_THRESHOLD`` so that they keep
    full *relative* accuracy down to ``x ~ 1e-300``; ``a1`` and ``a2`` are always accurate.
    """
    K = _require_positive_finite("K", K)
    Tm = _require_positive_finite("Tm", Tm)
    T = _require_positive_finite("T", T)
    x = T / Tm
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"T/Tm must be positive and finite, got T={T!r}, Tm={Tm!r}")
    e = math.exp(-x)
    beta1, beta2 = _numerator_unit(x)
    KTm = K * Tm
    return np.array([-(1.0 + e), e, KTm * beta1, KTm * beta2], dtype=np.float64)


def physical_to_KTm(m: float, b: float, Ka: float, Kf: float, Kbemf: float) -> tuple[float, float]:
    r"""Physical parameters to model gain and time constant (paper eqs. 2-3).

    Parameters
    ----------
    m : float
        Moving mass [kg], > 0.
    b : float
        Viscous friction coefficient [N s/m], >= 0.
    Ka : float
        Amplifier gain [A/V], > 0.
    Kf : float
        Force constant [N/A], > 0.
    Kbemf : float
        Back-emf constant [V s/m], >= 0.

    Returns
    -------
    tuple of float
        ``(K, Tm)`` with total damping :math:`c = b + K_a K_f K_{bemf}` [N s/m],
        :math:`K = K_a K_f / c` [m/(V s)] and :math:`T_m = m / c` [s].

    Raises
    ------
    ValueError
        If an argument is out of range or the total damping ``c`` is not positive (a pure double
        integrator has no finite ``K``/``Tm``).
    """
    m = _require_positive_finite("m", m)
    b = _require_nonnegative_finite("b", b)
    Ka = _require_positive_finite("Ka", Ka)
    Kf = _require_positive_finite("Kf", Kf)
    Kbemf = _require_nonnegative_finite("Kbemf", Kbemf)
    kakf = Ka * Kf
    c = b + kakf * Kbemf
    if not c > 0.0:
        raise ValueError("total damping b + Ka*Kf*Kbemf must be > 0 (got b = 0 and Kbemf = 0)")
    return kakf / c, m / c


def KTm_to_physical(K: float, Tm: float, Ka: float, Kf: float, Kbemf: float) -> tuple[float, float]:
    r"""Model gain and time constant to physical mass and viscous friction.

    Parameters
    ----------
    K : float
        Velocity gain [m/(V s)], > 0.
    Tm : float
        Mechanical time constant [s], > 0.
    Ka : float
        Amplifier gain [A/V], > 0.
    Kf : float
        Force constant [N/A], > 0.
    Kbemf : float
        Back-emf constant [V s/m], >= 0.

    Returns
    -------
    tuple of float
        ``(m, b)``: with :math:`c = K_a K_f / K` [N s/m],
        :math:`m = c T_m = K_a K_f T_m / K` [kg] and :math:`b = c - K_a K_f K_{bemf}` [N s/m].
        ``b`` is returned as computed and may be negative when ``K`` and ``Kbemf`` are inconsistent;
        the caller decides (see :func:`theta_to_model`).

    Raises
    ------
    ValueError
        If an argument is out of range.
    """
    K = _require_positive_finite("K", K)
    Tm = _require_positive_finite("Tm", Tm)
    Ka = _require_positive_finite("Ka", Ka)
    Kf = _require_positive_finite("Kf", Kf)
    Kbemf = _require_nonnegative_finite("Kbemf", Kbemf)
    kakf = Ka * Kf
    c = kakf / K
    return c * Tm, c - kakf * Kbemf


@dataclass(frozen=True, slots=True)
class ModelEstimate:
    """Physical interpretation of an identified parameter vector ``theta = [a1, a2, b1, b2]``.

    Attributes
    ----------
    K : float
        Velocity gain [m/(V s)]; NaN when ``theta`` is degenerate.
    Tm : float
        Mechanical time constant [s]; NaN when ``theta`` is degenerate.
    m : float
        Moving mass [kg]; NaN when ``theta`` is degenerate.
    b : float
        Viscous friction coefficient [N s/m]; NaN when ``theta`` is degenerate.  When the only
        problem is ``b < 0`` the computed (negative) value is kept so it can be displayed.
    valid : bool
        True when all four physical values are finite and physically meaningful.
    reason : str
        Empty when valid, otherwise a human-readable explanation.
    e_from_a1 : float
        Pole estimate :math:`-(1 + a_1)` [-] (equals ``exp(-T/Tm)`` for an exact model).
    e_from_a2 : float
        Pole estimate :math:`a_2` [-].
    mismatch : float
        :math:`|-(1 + a_1) - a_2|` [-]: zero for an exact integrator-plus-lag model; a growing value
        flags model mismatch or estimator trouble.
    """

    K: float
    Tm: float
    m: float
    b: float
    valid: bool
    reason: str
    e_from_a1: float
    e_from_a2: float
    mismatch: float


def _invalid(reason: str, e1: float, e2: float, mismatch: float) -> ModelEstimate:
    nan = math.nan
    return ModelEstimate(nan, nan, nan, nan, False, reason, e1, e2, mismatch)


def theta_to_model(
    theta: npt.ArrayLike, T: float, Ka: float, Kf: float, Kbemf: float
) -> ModelEstimate:
    r"""Interpret ``theta = [a1, a2, b1, b2]`` as ``K``, ``Tm``, ``m`` and ``b``.

    Parameters
    ----------
    theta : array_like
        Parameter vector ``[a1, a2, b1, b2]`` (4 elements; ``b1, b2`` in [m/V]) at period ``T``.
    T : float
        Sample period of ``theta`` [s], > 0.
    Ka : float
        Amplifier gain [A/V], > 0.
    Kf : float
        Force constant [N/A], > 0.
    Kbemf : float
        Back-emf constant [V s/m], >= 0.

    Returns
    -------
    ModelEstimate
        With :math:`T_m = -T / \ln a_2` (evaluated as ``-T / log1p(a2 - 1)``),
        :math:`K = (b_1 + b_2) / (T (1 - a_2))`, :math:`m = K_a K_f T_m / K` and
        :math:`b = K_a K_f / K - K_a K_f K_{bemf}`.  Degenerate vectors (non-finite entries,
        ``a2 <= 0``, ``a2 >= 1``, ``b1 + b2 <= 0``, overflow) give ``valid=False``, a reason and NaN
        physical values.  A negative viscous friction gives ``valid=False`` with reason
        ``"negative viscous friction ..."`` but keeps the finite ``K``, ``Tm``, ``m``, ``b``.

    Raises
    ------
    ValueError
        If ``theta`` does not have exactly 4 elements, or ``T``, ``Ka``, ``Kf``, ``Kbemf`` are out
        of range (these are configuration errors, not estimation failures).
    """
    th = np.asarray(theta, dtype=np.float64).reshape(-1)
    if th.shape != (4,):
        raise ValueError(f"theta must have 4 elements [a1, a2, b1, b2], got shape {th.shape}")
    T = _require_positive_finite("T", T)
    Ka = _require_positive_finite("Ka", Ka)
    Kf = _require_positive_finite("Kf", Kf)
    Kbemf = _require_nonnegative_finite("Kbemf", Kbemf)
    a1, a2, b1, b2 = (float(v) for v in th)
    e1 = -(1.0 + a1)
    e2 = a2
    mismatch = abs(e1 - e2)
    if not all(math.isfinite(v) for v in (a1, a2, b1, b2)):
        return _invalid("non-finite theta", e1, e2, mismatch)
    if a2 <= 0.0:
        return _invalid(f"a2 = {a2:.6g} <= 0: no pole in (0, 1), Tm undefined", e1, e2, mismatch)
    if a2 >= 1.0:
        return _invalid(
            f"a2 = {a2:.6g} >= 1: pole not inside the unit circle, Tm not positive",
            e1,
            e2,
            mismatch,
        )
    bsum = b1 + b2
    if not bsum > 0.0:
        return _invalid(f"b1 + b2 = {bsum:.6g} <= 0: gain K not positive", e1, e2, mismatch)
    # log1p(a2 - 1) is exact-argument for a2 near 1 (Sterbenz); log(a2) is better for small a2
    Tm = -T / (math.log1p(a2 - 1.0) if a2 > 0.5 else math.log(a2))
    K = bsum / (T * (1.0 - a2))
    if not (math.isfinite(Tm) and Tm > 0.0 and math.isfinite(K) and K > 0.0):
        return _invalid("K or Tm overflowed", e1, e2, mismatch)
    kakf = Ka * Kf
    c = kakf / K
    m = c * Tm
    b = c - kakf * Kbemf
    if not (math.isfinite(m) and m > 0.0 and math.isfinite(b)):
        return _invalid("m or b overflowed", e1, e2, mismatch)
    if b < 0.0:
        return ModelEstimate(
            K,
            Tm,
            m,
            b,
            False,
            f"negative viscous friction (b = {b:.6g} N s/m; check Kbemf calibration)",
            e1,
            e2,
            mismatch,
        )
    return ModelEstimate(K, Tm, m, b, True, "", e1, e2, mismatch)


def theta_to_KTm_batch(
    theta: npt.ArrayLike, T: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r"""Vectorised ``theta -> (K, Tm)`` for many parameter vectors.

    Parameters
    ----------
    theta : array_like
        Shape ``(n, 4)`` (or ``(4,)``) array of ``[a1, a2, b1, b2]`` rows at period ``T``.
    T : float
        Sample period [s], > 0.

    Returns
    -------
    K : numpy.ndarray
        Shape ``(n,)`` gains :math:`(b_1 + b_2) / (T (1 - a_2))` [m/(V s)].
    Tm : numpy.ndarray
        Shape ``(n,)`` time constants :math:`-T / \ln a_2` [s].

        Rows that are degenerate (non-finite, ``a2 <= 0``, ``a2 >= 1``, ``b1 + b2 <= 0``, overflow)
        are NaN in both outputs.

    Raises
    ------
    ValueError
        If ``theta`` is not of shape ``(n, 4)`` or ``T`` is out of range.
    """
    T = _require_positive_finite("T", T)
    th = np.asarray(theta, dtype=np.float64)
    if th.ndim == 1:
        th = th.reshape(1, -1)
    if th.ndim != 2 or th.shape[1] != 4:
        raise ValueError(f"theta must have shape (n, 4), got {np.shape(theta)}")
    a2 = th[:, 1]
    bsum = th[:, 2] + th[:, 3]
    ok = np.isfinite(th).all(axis=1) & (a2 > 0.0) & (a2 < 1.0) & (bsum > 0.0)
    a2s = np.where(ok, a2, 0.5)
    bs = np.where(ok, bsum, 1.0)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        Tm = -T / np.where(a2s > 0.5, np.log1p(a2s - 1.0), np.log(a2s))
        K = bs / (T * (1.0 - a2s))
    ok &= np.isfinite(Tm) & np.isfinite(K) & (Tm > 0.0) & (K > 0.0)
    nan = np.float64(np.nan)
    return np.where(ok, K, nan), np.where(ok, Tm, nan)
