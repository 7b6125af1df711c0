r"""The regression of the on-line estimators, one RLS/IV step, the exact lifted dual-rate model.

The design notes (the paper's misprinted eq. 8, dual rate) and the figures measured on simulated
experiments are in ``docs/ESTIMATORS.md``.

The plant :math:`G(s) = K / (s (T_m s + 1))` sampled with a zero-order hold (see
:mod:`vcmrig.core.model`) is the ARX-type difference equation

.. math::

    y(k) = \phi^T(k)\,\theta + v(k), \qquad
    \phi(k) = [-y(k-1),\ -y(k-2),\ u(k-1),\ u(k-2)]^T, \qquad
    \theta = [a_1,\ a_2,\ b_1,\ b_2]^T,

with ``y`` the measured position [m] and ``u`` the applied command [V] (timing per
``docs/CONTRACTS.md``: ``u(k)`` acts over :math:`[t_k, t_{k+1})`).

Recursion (standard form)
-------------------------
Both estimators use, with instrument ``z`` (``z = phi`` for RLS), forgetting factor
:math:`0 < \lambda \le 1` and :math:`P(0) = p_0 I`:

.. math::

    \varepsilon(k) = y(k) - \phi^T(k)\hat\theta(k-1), \qquad
    d(k) = \lambda + \phi^T(k) P(k-1) z(k),

    \hat\theta(k) = \hat\theta(k-1) + P(k-1) z(k)\,\varepsilon(k) / d(k), \qquad
    P(k) = \bigl(P(k-1) - P(k-1) z(k)\phi^T(k) P(k-1) / d(k)\bigr) / \lambda .

This is the matrix-inversion-lemma update of
:math:`P(k)^{-1} = \lambda P(k-1)^{-1} + z(k)\phi^T(k)`, so after ``N`` samples
:math:`\hat\theta = (\lambda^N P_0^{-1} + \sum \lambda^{N-k} z\phi^T)^{-1}
(\lambda^N P_0^{-1}\theta_0 + \sum \lambda^{N-k} z\,y)` -- exactly the batch normal-equation
(LS or IV) solution (checked by the test-suite).  The paper's eq. 8 divides the whole numerator by
:math:`1 + \phi^T P z` instead: a misprint, not used here (why: ``docs/ESTIMATORS.md``).

Dual rate
---------
``decimation = N > 1`` runs the regression every ``N``-th sample (period ``Ts = N T``).
``dual_rate_mode="mean"`` uses the block mean of ``u`` (an approximation with a small bias that
grows with ``Ts/Tm``); ``"lifted"`` uses the exact lifted regression

.. math::

    y(k) - y(k-N) = E\,(y(k-N) - y(k-2N)) + \sum_{i=1}^{2N} h_i u(k-i), \qquad E = e^{-N T/T_m},

whose :math:`\sum h_i = K N T (1 - E)` gives ``K`` and ``Tm = -N T / ln E``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from vcmrig.core.model import zoh_theta

__all__ = ["lifted_theta", "regression_step"]

FloatArray = npt.NDArray[np.float64]


def regression_step(
    theta: FloatArray,
    P: FloatArray,
    phi: FloatArray,
    z: FloatArray,
    y: float,
    lam: float,
) -> tuple[FloatArray, FloatArray, float]:
    r"""One standard RLS/IV step (no health checks), returning new arrays.

    Parameters
    ----------
    theta : ndarray, shape (n,)
        :math:`\hat\theta(k-1)`.
    P : ndarray, shape (n, n)
        :math:`P(k-1)`.
    phi, z : ndarray, shape (n,)
        Regressor and instrument (``z = phi`` for RLS).
    y : float
        Target :math:`y(k)`.
    lam : float
        Forgetting factor.

    Returns
    -------
    theta, P, d
        :math:`\hat\theta(k) = \hat\theta + P z \varepsilon / d`,
        :math:`P(k) = (P - P z \phi^T P / d) / \lambda`, :math:`d = \lambda + \phi^T P z`.
    """
    Pz = P @ z
    d = lam + float(phi @ Pz)
    eps = y - float(phi @ theta)
    theta_new = theta + Pz * (eps / d)
    P_new = (P - np.outer(Pz, phi @ P) / d) / lam
    return theta_new, P_new, d


def _lifted_coeffs(K: float, Tm: float, T: float, N: int) -> tuple[float, FloatArray]:
    """``(E, h)`` of the lifted regression for model ``(K, Tm)`` at fast period ``T``."""
    _, e, b1, b2 = (float(v) for v in zoh_theta(K, Tm, T))
    s1 = np.ones(N)
    se = e ** np.arange(N)
    h = np.convolve(np.convolve([b1, b2], s1), se)  # coefficients of q^-1 .. q^-2N
    return e**N, h[: 2 * N]


def lifted_theta(K: float, Tm: float, T: float, N: int) -> FloatArray:
    r"""Exact lifted dual-rate parameter vector ``[E, h_1, ..., h_2N]`` (SI).

    :math:`h(q) = B(q) \sum_{i<N} q^{-i} \sum_{i<N} e^i q^{-i}` and :math:`E = e^N`,
    :math:`e = \exp(-T/T_m)`, so that :math:`y(k) - (1+E) y(k-N) + E y(k-2N) = \sum h_i u(k-i)`.

    Parameters
    ----------
    K : float
        Velocity gain [m/(V s)].
    Tm : float
        Time constant [s].
    T : float
        Fast sample period [s].
    N : int
        Decimation factor (>= 1).
    """
    E, h = _lifted_coeffs(K, Tm, T, N)
    return np.concatenate(([E], h))
