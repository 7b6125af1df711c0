r"""Offline identification from a whole record: closed-loop refined instrumental variables.

Used by ``vcmrig identify`` as its default method.  The on-line estimators of
:mod:`vcmrig.core.estimators` must work sample by sample; offline we have the whole record and,
in closed loop, the reference ``r``, which is the only signal uncorrelated with the measurement
noise.  The method (``"clriv"``):

1. **Plant model** in the velocity form with the integrator imposed and a Coulomb input term,
   parametrised physically, :math:`p = (\log K, \log T_m, F_{cv})`:

   .. math::

       \Delta y(k) = a_2\,\Delta y(k-1) + b_1\,(u(k-1) - F_{cv} s(k))
                     + b_2\,(u(k-2) - F_{cv} s(k-1)),

   with ``[a1, a2, b1, b2] = zoh_theta(K, Tm, T)`` and ``s(k)`` the sign of the velocity over
   :math:`[t_{k-1}, t_k]` (from ``r`` when given: noise free).  Three parameters instead of the
   four of the linear regression: the weakly excited ``b1 - b2`` direction is gone.
2. **Controller model** (closed loop, ``r`` given): ``u`` is a deterministic function of the past
   ``u``, ``y`` and of ``r`` (PID + feedforward), so an LS fit of
   :math:`u(k) = \sum_{i\le 2} c_i u(k-i) + \sum_{i\le 3} d_i y(k-i) + \sum_j g_j r(k+j) +
   \sum_j h_j s(k+j) + c_0` has no equation error and is unbiased even though ``y`` is noisy.
3. **Instruments**: the current plant model in closed loop with the controller model, driven by
   ``r`` only, gives noise-free :math:`\hat x, \hat u`; ``z = [\Delta\hat x(k-1), \hat u(k-1),
   \hat u(k-2), s(k), s(k-1)]``.  They depend on ``r`` alone, hence the estimate is consistent in
   closed loop whatever the noise colour.  Without ``r`` (or when the simulated loop diverges)
   the model is driven by the measured ``u`` (auxiliary-model IV, consistent in open loop only)
   and the result says so.
4. **Estimate**: Gauss-Newton on the instrument-weighted criterion
   :math:`g^T Z (Z^T Z)^{-1} Z^T g` (non-linear two-stage least squares), then 2.-4. again with
   the new model (``iterations`` times; the refined IV iteration).  The equation (target,
   regressors and instruments alike) is first filtered by :math:`1/(1 - a_2 q^{-1})` of the
   current model (``prefilter_model``): the velocity-form equation error of white position noise
   is :math:`(1 - q^{-1})(1 - a_2 q^{-1}) n`, dominated by high frequencies, while K -- and with
   it b, which is the small part :math:`K_a K_f / K - K_a K_f K_{bemf}` of the total damping
   (b within 10 % needs K within 0.5 % on the default plant, 0.3 % on the heavy one) -- is
   carried by the low-frequency, near-constant-velocity part of the moves.  Measured on the family
   (bench_ident, 10-20 seeds per cell) the filter cuts the worst b error from 16.6 to 3.6 % at
   2 um with doubled gains, 10.3 to 1.6 % at 3 um, 16.5 to 2.7 % on slow large moves, and the
   median b error on the 1 um cells ~5x.
5. **Uncertainty**: the sandwich covariance
   :math:`(A^T W A)^{-1} A^T W S W A (A^T W A)^{-1}`, :math:`A = Z^T \Phi J`, with ``S`` the
   Newey-West (Bartlett, ``hac_lags``) estimate of :math:`\mathrm{Cov}(Z^T g)`: the equation error
   of a noisy integrator is strongly autocorrelated, so "P times the residual variance" alone
   would understate it.  Propagated to ``K, Tm, m, b`` by the delta method.  Plus a
   friction-model term: the excess disagreement with the fit that leaves out the rows at rest and
   at velocity reversals (:func:`_with_friction_term`).  With the prefilter each sigma is at
   least the unfiltered fit's (:func:`_with_plain_sigma`): the filtered sandwich is right about
   the scatter but blind to the friction-model bias the filter's low-frequency weighting brings
   out.

Pure numpy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from vcmrig.core.model import zoh_theta

__all__ = ["BatchResult", "identify_batch"]

FloatArray = npt.NDArray[np.float64]

#: Relative one-sigma of m above which the record is reported as poorly excited.
POOR_REL_SIGMA = 0.25
_R_LEADS = range(-3, 4)  # r(k-3) .. r(k+3) in the controller model
_S_LEADS = range(-2, 3)


@dataclass(frozen=True)
class BatchResult:
    """Result of :func:`identify_batch` (SI units; ``sigma_*`` one standard deviation).

    ``theta = [a1, a2, b1, b2]`` at ``T``; ``valid`` is False (with ``reason``) when no physical
    model was found.  ``instruments`` says how they were built ("closed-loop" or "open-loop").
    """

    K: float
    Tm: float
    m: float
    b: float
    coulomb_volts: float
    theta: tuple[float, float, float, float]
    sigma_K: float
    sigma_Tm: float
    sigma_m: float
    sigma_b: float
    sigma_coulomb_volts: float
    valid: bool
    reason: str
    instruments: str
    controller_fit: float
    iterations: int
    residual_rms: float
    notes: list[str] = field(default_factory=list)
    #: DC gain [V] of the controller model's sign(v_ref) terms: the Coulomb feedforward the record
    #: was taken with (0 for a PID-only loop; NaN without a controller model).
    coulomb_feedforward: float = math.nan


def _sgn_series(v: FloatArray, db: float) -> FloatArray:
    return np.where(v > db, 1.0, np.where(v < -db, -1.0, 0.0))


def _theta5(p: FloatArray, coulomb: bool, T: float) -> FloatArray:
    """Linear-in-regressors coefficients ``[a2, b1, b2, b1 F, b2 F]`` (scaled units)."""
    _, a2, b1, b2 = zoh_theta(math.exp(p[0]), math.exp(p[1]), T)
    F = float(p[2]) if coulomb else 0.0
    return np.array([a2, b1, b2, b1 * F, b2 * F])


def _jac(p: FloatArray, coulomb: bool, T: float) -> FloatArray:
    n = p.size
    J = np.empty((5, n))
    for i in range(n):
        h = 1e-6 if i < 2 else 1e-6 + 1e-6 * abs(float(p[i]))
        dp = np.zeros(n)
        dp[i] = h
        J[:, i] = (_theta5(p + dp, coulomb, T) - _theta5(p - dp, coulomb, T)) / (2.0 * h)
    return J


def _controller_fit(
    u: FloatArray, ys: FloatArray, rs: FloatArray, s: FloatArray
) -> tuple[FloatArray | None, float]:
    """LS fit of the controller; returns (coefficients, R^2 of the fit)."""
    n = u.size
    k0, k1 = 3, n - 3
    if k1 - k0 < 50:
        return None, 0.0
    idx = np.arange(k0, k1)
    cols = [u[idx - 1], u[idx - 2], ys[idx - 1], ys[idx - 2], ys[idx - 3]]
    cols += [rs[idx + j] for j in _R_LEADS]
    cols += [s[idx + j] for j in _S_LEADS]
    cols.append(np.ones(idx.size))
    X = np.column_stack(cols)
    target = u[idx]
    # scale columns for conditioning
    norms = np.linalg.norm(X, axis=0)
    norms[norms == 0.0] = 1.0
    c, *_ = np.linalg.lstsq(X / norms, target, rcond=None)
    c = c / norms
    res = target - X @ c
    var = float(np.var(target))
    r2 = 1.0 - float(np.var(res)) / var if var > 0.0 else 0.0
    return c, r2


def _simulate(
    p: FloatArray,
    coulomb: bool,
    T: float,
    ys: FloatArray,
    u: FloatArray,
    rs: FloatArray | None,
    s: FloatArray,
    ctrl: FloatArray | None,
    db: float,
    scale_T: float,
) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """Noise-free model output ``x`` (scaled) and input; closed loop when ``ctrl`` is given."""
    a2, b1, b2, _, _ = _theta5(p, coulomb, T).tolist()
    F = float(p[2]) if coulomb else 0.0
    m4 = (a2, b1, b2, F)
    n = ys.size
    x = np.empty(n)
    uh = u.copy()
    x[:3] = ys[:3]
    ulo, uhi = float(np.min(u)), float(np.max(u))
    span = 100.0 * (float(np.ptp(ys)) + 1.0)
    if ctrl is not None and rs is not None:
        c = ctrl.tolist()
        nr, ns = len(_R_LEADS), len(_S_LEADS)
        cr, c0 = c[5 : 5 + nr], c[-1]
        cs = c[5 + nr : 5 + nr + ns]

        # the reference/sign part does not depend on the simulation: precompute it
        ext = np.full(n, np.nan)
        idx = np.arange(3, n - 3)
        ext[idx] = c0
        for j, g in zip(_R_LEADS, cr, strict=True):
            ext[idx] += g * rs[idx + j]
        for j, h in zip(_S_LEADS, cs, strict=True):
            ext[idx] += h * s[idx + j]
        e = ext.tolist()
        c1, c2, d1, d2, d3 = c[:5]
        xl = x.tolist()
        ul = uh.tolist()
        ss = [0.0] * n
        for k in range(3, n):
            if k < n - 3:
                uk = c1 * ul[k - 1] + c2 * ul[k - 2] + d1 * xl[k - 1] + d2 * xl[k - 2]
                uk += d3 * xl[k - 3] + e[k]
                ul[k] = min(max(uk, ulo), uhi)
            sk, dx = _step(xl[k - 1] - xl[k - 2], ul[k - 1], ul[k - 2], ss[k - 1], m4, db)
            ss[k] = sk
            xl[k] = xl[k - 1] + dx
            if not abs(xl[k] - ys[0]) < span:
                return None
        return np.asarray(xl), np.asarray(ul), np.asarray(ss)
    xl = x.tolist()
    ul = u.tolist()
    ss = [0.0] * n
    for k in range(3, n):
        sk, dx = _step(xl[k - 1] - xl[k - 2], ul[k - 1], ul[k - 2], ss[k - 1], m4, db)
        ss[k] = sk
        xl[k] = xl[k - 1] + dx
    return np.asarray(xl), uh, np.asarray(ss)


def _step(
    v1: float, u1: float, u2: float, s1: float, m4: tuple[float, float, float, float], db: float
) -> tuple[float, float]:
    """One model step: (friction sign over the new interval, position increment).

    The sign is the one of the interval's own velocity: tried with the previous sign, then with
    the sign the result has; when neither is consistent the axis sticks (sign 0).
    """
    a2, b1, b2, F = m4
    base = a2 * v1 + b1 * u1 + b2 * (u2 - F * s1)
    sk = s1
    dx = base - b1 * F * sk
    sn = 1.0 if dx > db else (-1.0 if dx < -db else 0.0)
    if sn != sk:
        dx2 = base - b1 * F * sn
        s2 = 1.0 if dx2 > db else (-1.0 if dx2 < -db else 0.0)
        sk, dx = (sn, dx2) if s2 == sn else (0.0, base)
    return sk, dx


def _hac(Zg: FloatArray, lags: int) -> FloatArray:
    """Newey-West covariance of the column sums of ``Zg`` (rows = samples)."""
    S = Zg.T @ Zg
    n = Zg.shape[0]
    for lag in range(1, min(lags, n - 1) + 1):
        w = 1.0 - lag / (lags + 1.0)
        G = Zg[lag:].T @ Zg[:-lag]
        S += w * (G + G.T)
    return S


def identify_batch(
    y: npt.ArrayLike,
    u: npt.ArrayLike,
    r: npt.ArrayLike | None,
    T: float,
    Ka: float,
    Kf: float,
    Kbemf: float,
    *,
    coulomb: bool = True,
    iterations: int = 4,
    scale: float = 1e6,
    deadband: float = 1e-3,
    hac_lags: int = 120,
    p_init: tuple[float, float] | None = None,
    gate: int = 0,
    friction_check: bool = True,
    prefilter_tau: float | None = None,
    prefilter_model: bool = True,
    unfiltered_check: bool = True,
) -> BatchResult:
    """Closed-loop refined-IV identification of ``K, Tm`` (and ``m, b``) from a whole record.

    Parameters
    ----------
    y, u : array_like
        Position [m] and applied command [V] (``u(k)`` over :math:`[t_k, t_{k+1})`).
    r : array_like or None
        Reference [m]; ``None`` = open loop assumed.
    T : float
        Sample period [s].
    Ka, Kf, Kbemf : float
        Amplifier gain [A/V], force constant [N/A], back-emf constant [V s/m].
    coulomb : bool
        Estimate the Coulomb input term.
    iterations : int
        Refined-IV iterations (instrument regeneration).
    scale : float
        Internal position scale (1e6: micrometres).
    deadband : float
        Velocity [m/s] below which ``sign(v)`` counts as 0.
    hac_lags : int
        Bartlett window of the Newey-West covariance [samples].  Calibrated on the family of
        ``bench/bench_ident.py`` (17 closed- and open-loop cells x 6 seeds): RMS of the
        standardised error of m 0.57 / 0.87 / 1.1 at 30 / 120 / 250 lags (truth inside +-2 sigma
        in 98 / 96 / 91 % of the runs); the equation error of a noisy integrator is negatively
        correlated at short lags, so short windows overstate sigma.
    p_init : (K, Tm) or None
        Starting model; ``None`` = prefiltered least squares.
    gate : int
        Keep only the rows whose model velocity sign is constant and non-zero over
        ``+-gate`` samples (0 = all rows).
    friction_check : bool
        With ``gate = 0``: also fit with ``gate = 1`` and add the excess of the two estimates'
        squared difference over the difference of their variances to each variance (see
        :func:`_with_friction_term`).
    prefilter_tau : float or None
        Time constant [s] of a first-order low-pass (leaky integrator) applied to the equation
        (target, regressors and instruments alike); ``None`` = off.
    prefilter_model : bool
        Filter the equation by the current model's velocity pole, ``1/(1 - a2 q^-1)`` (the
        refined-IV prefilter for white position noise; with ``prefilter_tau`` also by a leaky
        integrator: measured worse, 20 ms-1 s, on the family).
    unfiltered_check : bool
        With a prefilter: also fit without it and report, per parameter, the larger of the two
        sigmas (:func:`_with_plain_sigma`).
    """
    ya = np.asarray(y, dtype=float).reshape(-1)
    ua = np.asarray(u, dtype=float).reshape(-1)
    n = ya.size
    if ua.size != n or n < 20:
        raise ValueError("y and u must have the same length (>= 20)")
    ra = None if r is None else np.asarray(r, dtype=float).reshape(-1)
    if ra is not None and ra.size != n:
        raise ValueError("r must have the same length as y")
    if not (np.isfinite(ya).all() and np.isfinite(ua).all()):
        raise ValueError("y and u must be finite")
    notes: list[str] = []
    ys = ya * scale
    dy = np.diff(ys, prepend=ys[0])  # dy[k] = y(k) - y(k-1)
    db = deadband * scale * T
    if ra is not None:
        rs = ra * scale
        vr = np.diff(rs, prepend=rs[0])
        s = _sgn_series(vr, db)
    else:
        rs = None
        # sign from a 5-sample smoothed velocity of y (first pass; later from the model output)
        sm = np.convolve(dy, np.ones(5) / 5.0, mode="same")
        s = _sgn_series(sm, db)
    k = np.arange(2, n)
    Y = dy[k]

    def phi_of(s_: FloatArray) -> FloatArray:
        return np.column_stack([dy[k - 1], ua[k - 1], ua[k - 2], -s_[k], -s_[k - 1]])

    Phi = phi_of(s)
    np_ = 3 if coulomb else 2
    # ---- initial model
    if p_init is not None:
        p = np.array([math.log(p_init[0] * scale), math.log(p_init[1]), 0.0][:np_])
    else:
        p = _initial(Y, Phi, T, coulomb, np_)
    ctrl = None
    ctrl_r2 = 0.0
    if rs is not None:
        ctrl, ctrl_r2 = _controller_fit(ua, ys, rs, s)
        if ctrl is None or ctrl_r2 < 0.9:
            notes.append(
                f"the controller model explains only R^2 = {ctrl_r2:.3f} of u; "
                "instruments from the measured u instead (open-loop assumption)"
            )
            ctrl = None
    else:
        notes.append(
            "no 'r' column: assumed open loop (u independent of the measurement noise); "
            "a closed-loop record without its reference gives biased estimates"
        )
    mode = "closed-loop" if ctrl is not None else "open-loop"
    W = np.eye(5)
    cols = slice(0, 5) if coulomb else slice(0, 3)
    Z = Phi[:, cols]
    Pm = Phi[:, cols]
    Yr = Y
    it_done = 0
    g = Y.copy()
    for _ in range(max(1, iterations)):
        sim = _simulate(p, coulomb, T, ys, ua, rs, s, ctrl, db, scale * T)
        if sim is None and ctrl is not None:
            notes.append("the simulated closed loop diverged; open-loop instruments used")
            ctrl, mode = None, "open-loop"
            sim = _simulate(p, coulomb, T, ys, ua, rs, s, None, db, scale * T)
        if sim is None:
            break
        x, uh, s = sim
        dx = np.diff(x, prepend=x[0])
        Phi = phi_of(s)  # friction sign of the noise-free model output
        Zfull = np.column_stack([dx[k - 1], uh[k - 1], uh[k - 2], -s[k], -s[k - 1]])
        rows = np.ones(k.size, dtype=bool)
        if gate:
            # keep rows whose model velocity sign is constant and non-zero over +-gate samples
            run = np.abs(np.convolve(s, np.ones(2 * gate + 1), mode="same"))
            rows = run[k] >= 2 * gate + 1 - 1e-9
        poles = _prefilter_poles(p, T, prefilter_tau, prefilter_model)
        if poles:
            # rows left out weigh 0 in the raw equation, then the whole equation is filtered
            w = rows.astype(float)[:, None]
            F = _filt(np.column_stack([Zfull[:, cols], Phi[:, cols], Y]) * w, poles)
            nc = 5 if coulomb else 3
            Z, Pm, Yr = F[:, :nc], F[:, nc : 2 * nc], F[:, 2 * nc]
        else:
            Z = Zfull[rows][:, cols]
            Pm = Phi[rows][:, cols]
            Yr = Y[rows]
        zn = np.linalg.norm(Z, axis=0)
        zn[zn == 0.0] = 1.0
        Zs = Z / zn
        W = np.linalg.pinv(Zs.T @ Zs)
        for _gn in range(8):
            th = _theta5(p, coulomb, T)[cols]
            g = Yr - Pm @ th
            A = Zs.T @ (Pm @ _jac(p, coulomb, T)[cols, :np_])
            bvec = Zs.T @ g
            H = A.T @ W @ A
            try:
                dp = np.linalg.solve(H, A.T @ W @ bvec)
            except np.linalg.LinAlgError:
                break
            dp[:2] = np.clip(dp[:2], -1.0, 1.0)
            p = p + dp
            if float(np.max(np.abs(dp[:2]))) < 1e-10:
                break
        it_done += 1
    th = _theta5(p, coulomb, T)[cols]
    g = Yr - Pm @ th
    zn = np.linalg.norm(Z, axis=0)
    zn[zn == 0.0] = 1.0
    Zs = Z / zn
    W = np.linalg.pinv(Zs.T @ Zs)
    A = Zs.T @ (Pm @ _jac(p, coulomb, T)[cols, :np_])
    cov_p = np.full((np_, np_), np.nan)
    try:
        Hinv = np.linalg.inv(A.T @ W @ A)
        S = _hac(Zs * g[:, None], hac_lags)
        M = A.T @ W
        cov_p = Hinv @ M @ S @ M.T @ Hinv
    except np.linalg.LinAlgError:
        notes.append("singular information matrix: no uncertainty")
    res = _result(p, cov_p, coulomb, T, scale, Ka, Kf, Kbemf, mode, ctrl_r2, it_done, g, notes)
    if ctrl is not None:
        nr, ns = len(_R_LEADS), len(_S_LEADS)
        den = 1.0 - float(ctrl[0]) - float(ctrl[1])
        cs = float(np.sum(ctrl[5 + nr : 5 + nr + ns]))
        res = replace(res, coulomb_feedforward=cs / den if abs(den) > 1e-9 else cs)

    def check_fit(
        *, gate: int, friction_check: bool, prefilter_tau: float | None, prefilter_model: bool
    ) -> BatchResult:
        """This fit again on the same record, model and settings but for the gate, friction
        check and prefilter given (a check fit: no unfiltered check of its own).

        Parameters
        ----------
        gate, friction_check, prefilter_tau, prefilter_model
            As for :func:`identify_batch` (``prefilter_tau`` in s).
        """
        return identify_batch(
            ya,
            ua,
            ra,
            T,
            Ka,
            Kf,
            Kbemf,
            coulomb=coulomb,
            iterations=iterations,
            scale=scale,
            deadband=deadband,
            hac_lags=hac_lags,
            p_init=p_init,
            gate=gate,
            friction_check=friction_check,
            prefilter_tau=prefilter_tau,
            prefilter_model=prefilter_model,
            unfiltered_check=False,
        )

    if friction_check and gate == 0:
        gated = check_fit(
            gate=1,
            friction_check=False,
            prefilter_tau=prefilter_tau,
            prefilter_model=prefilter_model,
        )
        res = _with_friction_term(res, gated)
    if unfiltered_check and gate == 0 and (prefilter_tau is not None or prefilter_model):
        plain = check_fit(
            gate=0, friction_check=friction_check, prefilter_tau=None, prefilter_model=False
        )
        res = _with_plain_sigma(res, plain)
    return res


def _poorly_excited(notes: list[str], sigma_m: float, m: float) -> list[str]:
    """``notes`` and, once, the note that the record is poorly excited when the relative sigma
    of the mass is :data:`POOR_REL_SIGMA` or more (or not a number).

    Parameters
    ----------
    notes : list of str
        The fit's notes so far (not changed).
    sigma_m, m : float
        One-sigma of the mass and the mass [kg].
    """
    rel_m = sigma_m / m if m > 0.0 else math.inf
    if rel_m < POOR_REL_SIGMA or any("poorly excited" in n for n in notes):
        return notes
    return [
        *notes,
        f"poorly excited record: sigma_m/m = {rel_m:.0%} (>= {POOR_REL_SIGMA:.0%}); "
        "the estimate is not informative (longer, faster or larger moves help)",
    ]


def _with_plain_sigma(res: BatchResult, plain: BatchResult) -> BatchResult:
    """Per parameter, the larger of the prefiltered fit's sigma and the unfiltered fit's.

    The prefilter ``1/(1 - a2 q^-1)`` (refined IV for white measurement noise) cuts the scatter
    of b by ~5x on the family (bench_ident), but its sandwich sigma, right about the scatter, does
    not see the friction-model bias (stiction, Coulomb at rest) that the heavier weighting of the
    low frequencies brings out: alone it put the truth inside +-2 sigma for m in 70-95 % of the
    runs per cell.  The unfiltered fit's sigma (wider) is kept as a floor.
    """
    if not plain.valid:
        return res
    upd: dict[str, float] = {}
    for _, sname in _SIGMA_FIELDS:
        sv, sp = float(getattr(res, sname)), float(getattr(plain, sname))
        if math.isfinite(sp) and (not math.isfinite(sv) or sp > sv):
            upd[sname] = sp
    if not upd:
        return res
    notes = list(res.notes)
    notes = _poorly_excited(notes, upd.get("sigma_m", res.sigma_m), res.m)
    return replace(res, notes=notes, **upd)  # type: ignore[arg-type]


def _prefilter_poles(p: FloatArray, T: float, tau: float | None, model: bool) -> list[float]:
    poles: list[float] = []
    if tau is not None:
        poles.append(math.exp(-T / tau))
    if model:
        poles.append(min(max(math.exp(-T / math.exp(float(p[1]))), 0.0), 0.999))
    return poles


def _filt(X: FloatArray, poles: list[float]) -> FloatArray:
    """Cascade of unit-DC-gain first-order low-passes along axis 0, started at rest."""
    out = np.array(X, dtype=float)
    for a in poles:
        acc = np.zeros(out.shape[1])
        bb = 1.0 - a
        for i in range(out.shape[0]):
            acc = a * acc + bb * out[i]
            out[i] = acc
    return out


_SIGMA_FIELDS = (
    ("K", "sigma_K"),
    ("Tm", "sigma_Tm"),
    ("m", "sigma_m"),
    ("b", "sigma_b"),
    ("coulomb_volts", "sigma_coulomb_volts"),
)


def _with_friction_term(res: BatchResult, gated: BatchResult) -> BatchResult:
    r"""Add a friction-model error term to the sandwich sigmas (a Hausman-type check).

    The regression rows at rest and at velocity reversals are where the Coulomb model (the
    model's own friction sign) is least right; the fit restricted to rows whose model velocity
    keeps its sign (``gate = 1``) does without them and is free of that bias, at the price of
    more scatter.  Measured on ``bench/bench_ident.py`` (24 seeds): on ``dwell_100ms`` the full
    fit's b was 1.2 sigma low on average (truth inside +-2 sigma in 75 % of the runs), the gated
    fit's 0.3 sigma (but its b scatter is up to 2x larger on other cells).  Per parameter,
    :math:`\sigma^2 \leftarrow \sigma^2 + \max(0, d^2 - |\sigma_g^2 - \sigma^2|)` with ``d`` the
    difference of the two estimates: no change where they agree within their sampling
    difference, the systematic part of the disagreement where they do not.
    """
    if not gated.valid:
        return res
    upd: dict[str, float] = {}
    grown = []
    for name, sname in _SIGMA_FIELDS:
        v, sv = float(getattr(res, name)), float(getattr(res, sname))
        vg, sg = float(getattr(gated, name)), float(getattr(gated, sname))
        if not all(math.isfinite(x) for x in (v, sv, vg, sg)):
            continue
        extra = max(0.0, (v - vg) ** 2 - abs(sg * sg - sv * sv))
        if extra > 0.0:
            upd[sname] = math.sqrt(sv * sv + extra)
            if name in ("m", "b") and upd[sname] > 1.2 * sv:
                grown.append(f"{name} {sv:.3g} -> {upd[sname]:.3g}")
    if not upd:
        return res
    notes = list(res.notes)
    if grown:
        notes.append(
            "the fit without the rows at rest / velocity reversals differs beyond its scatter "
            "(friction model): sigma includes that difference (" + ", ".join(grown) + ")"
        )
    notes = _poorly_excited(notes, upd.get("sigma_m", res.sigma_m), res.m)
    return replace(res, notes=notes, **upd)  # type: ignore[arg-type]


def _initial(Y: FloatArray, Phi: FloatArray, T: float, coulomb: bool, np_: int) -> FloatArray:
    """Starting model from a 10 ms prefiltered LS of the linear regression."""
    alpha = math.exp(-T / 0.01)
    Yf = _lowpass(Y, alpha)
    Pf = np.column_stack([_lowpass(Phi[:, j], alpha) for j in range(Phi.shape[1])])
    cols = 5 if coulomb else 3
    th, *_ = np.linalg.lstsq(Pf[:, :cols], Yf, rcond=None)
    a2, b1, b2 = float(th[0]), float(th[1]), float(th[2])
    if not (0.0 < a2 < 1.0 and b1 + b2 > 0.0):
        a2 = min(max(a2, 0.05), 0.98)
        b1 = b2 = max(abs(b1 + b2), 1e-12) / 2.0
    K = (b1 + b2) / (T * (1.0 - a2))
    Tm = -T / math.log(a2)
    F = 0.0
    if coulomb and b1 + b2 > 0.0:
        F = float(th[3] + th[4]) / (b1 + b2)
    return np.array([math.log(K), math.log(Tm), F][:np_])


def _lowpass(x: FloatArray, alpha: float) -> FloatArray:
    out = np.empty_like(x)
    acc = float(x[0])
    b = 1.0 - alpha
    xl = x.tolist()
    ol = out
    for i, v in enumerate(xl):
        acc = alpha * acc + b * v
        ol[i] = acc
    return out


def _result(
    p: FloatArray,
    cov_p: FloatArray,
    coulomb: bool,
    T: float,
    scale: float,
    Ka: float,
    Kf: float,
    Kbemf: float,
    mode: str,
    ctrl_r2: float,
    it_done: int,
    g: FloatArray,
    notes: list[str],
) -> BatchResult:
    K = math.exp(float(p[0])) / scale
    Tm = math.exp(float(p[1]))
    F = float(p[2]) if coulomb else math.nan
    kk = Ka * Kf
    m = kk * Tm / K
    b = kk / K - kk * Kbemf
    # delta method: d(K, Tm, m, b)/d(logK, logTm)
    Jp = np.array(
        [
            [K, 0.0],
            [0.0, Tm],
            [-m, m],  # m = kk Tm / K
            [-kk / K, 0.0],  # b = kk / K - ...
        ]
    )
    cov2 = cov_p[:2, :2]
    cov_out = Jp @ cov2 @ Jp.T
    sd = np.sqrt(np.clip(np.diag(cov_out), 0.0, None))
    if not np.isfinite(cov2).all():
        sd = np.full(4, np.nan)
    sF = (
        math.sqrt(max(float(cov_p[2, 2]), 0.0))
        if coulomb and np.isfinite(cov_p).all()
        else math.nan
    )
    th4 = zoh_theta(K, Tm, T)
    notes = _poorly_excited(notes, float(sd[2]), m)
    valid, reason = True, ""
    if not (math.isfinite(K) and math.isfinite(Tm) and K > 0 and Tm > 0):
        valid, reason = False, "no physical model (K or Tm not positive finite)"
    elif b < 0.0:
        valid, reason = False, f"negative viscous friction b = {b:.4g} N s/m"
    return BatchResult(
        K=K,
        Tm=Tm,
        m=m,
        b=b,
        coulomb_volts=F,
        theta=(float(th4[0]), float(th4[1]), float(th4[2]), float(th4[3])),
        sigma_K=float(sd[0]),
        sigma_Tm=float(sd[1]),
        sigma_m=float(sd[2]),
        sigma_b=float(sd[3]),
        sigma_coulomb_volts=sF,
        valid=valid,
        reason=reason,
        instruments=mode,
        controller_fit=ctrl_r2,
        iterations=it_done,
        residual_rms=float(np.sqrt(np.mean(g * g))) / scale,
        notes=notes,
    )
