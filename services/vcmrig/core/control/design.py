r"""Gain design for the PID of :mod:`vcmrig.core.control.pid`: discrete triple-pole placement
including the ZOH and the computational delay (:func:`design_pid`), the closed-loop poles and
the loop's frequency-domain metrics.

Pure: numpy only (off-line helpers, not on the per-sample path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vcmrig.core._checks import finite as _finite
from vcmrig.core.control.pid import AntiWindup, PIDGains
from vcmrig.core.model import zoh_theta


def _loop_polynomials(
    K: float, Tm: float, T: float, g: float, delay_samples: int
) -> tuple[np.ndarray, np.ndarray]:
    """Plant·controller-denominator polynomial A(z) and plant numerator B(z) (descending)."""
    a1, a2, b1, b2 = (float(c) for c in zoh_theta(K, Tm, T))
    den_plant = np.polymul([1.0, a1, a2], np.r_[1.0, np.zeros(delay_samples)])
    den_ctrl = np.polymul([1.0, -1.0], [1.0, -g])
    return np.polymul(den_plant, den_ctrl), np.array([b1, b2])


def _controller_numerator(gains: PIDGains, T: float) -> np.ndarray:
    """Numerator of C(z)·(z-1)(z-g) for the PID of :mod:`vcmrig.core.control.pid` (feedback path
    on y)."""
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
    """Closed-loop poles of the PID (:class:`~vcmrig.core.control.pid.PID`) around the ZOH plant
    with computational delay.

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
    :math:`G(z) = z^{-d}B(z)/((z-1)(z-e))`, :math:`B(z) = b_1z + b_2`, and the PID of
    :mod:`vcmrig.core.control.pid`, :math:`C(z) = Q(z)/((z-1)(z-g))`,
    :math:`Q(z) = q_0z^2+q_1z+q_2`, the characteristic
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
