r"""The scalar fast path of :mod:`vcmrig.core.estimators`: hand-unrolled kernels.

* :func:`run_kernel4` -- one estimator with four regression parameters at the input rate
  (``decimation = 1``), RLS or RIVE with the u-driven auxiliary model, in plain Python floats with
  every state in a local variable (no numpy, no attribute access in the loop).  It implements
  the arithmetic of the reference implementation (``RecursiveEstimator._update_generic``) up to
  rounding (the tests compare them to 1e-6 relative; ~1e-8 is typical).  Layouts:

  - ``free``:   ``theta = [a1, a2, b1, b2]``, ``phi = [-y(k-1), -y(k-2), u(k-1), u(k-2)]``,
    target ``y(k)`` (the paper's regression);
  - ``int``:    ``theta = [a2, b1, b2, c]``,
    ``phi = [dy(k-1), u(k-1), u(k-2), -(s(k-1) + s(k-2))/2]``, target ``dy(k) = y(k) - y(k-1)``
    (integrator known, Coulomb term ``c = (b1 + b2) F_cv``).

The kernels implement the standard covariance update
:math:`d = \lambda + \phi^T P z`, :math:`\theta \mathrel{+}= P z \varepsilon / d`,
:math:`P \leftarrow (P - P z \phi^T P / d) / \lambda` (see :mod:`vcmrig.core.estimators.regression`
for why the paper's eq. 8 is wrong).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = [
    "STATE_FIELDS",
    "KernelFn",
    "KernelParams",
    "initial_state",
    "run_kernel4",
    "select_kernel",
]

#: Layout of the scalar kernel's state list (``theta``, ``P`` row-major, then the signal chain).
STATE_FIELDS: tuple[str, ...] = (
    *(f"t{i}" for i in range(1, 5)),
    *(f"p{i}{j}" for i in range(1, 5) for j in range(1, 5)),
    # filtered histories: y(k), y(k-1), y(k-2); u likewise; s(k-1), s(k-2); aux x likewise
    "yfa", "yfb", "yfc", "ufa", "ufb", "ufc", "sfa", "sfb", "xfa", "xfb", "xfc",
    # raw histories (scaled y), aux model raw states, last sign, sign run length
    "y1", "y2", "u1", "u2", "xr1", "xr2", "ur1", "ur2", "s1", "run",
    # theta of the auxiliary model
    "fa1", "fa2", "fb1", "fb2", "fc",
    # previous reference and its validity, counters and flags
    "r1", "r1ok", "filled", "nup", "gen", "rejected", "gated", "ok",
    # residual statistics: sum lam^i eps^2, sum lam^i, sum lam^2i (a-priori errors)
    "ew", "wn", "w2",
    # excitation monitor: velocity energy, hold countdown, idle (unexcited) samples
    "ev", "exc", "idle",
)  # fmt: skip


@dataclass(frozen=True)
class KernelParams:
    """Constants of one scalar kernel (derived from an ``EstimatorConfig``).

    Attributes
    ----------
    lam, p0 : float
        Forgetting factor and initial covariance scale.
    alpha : float
        Prefilter pole :math:`e^{-T/T_f}` (0 = off).
    scale : float
        Internal position scale.
    db : float
        Sign dead band in scaled position units per sample.
    integrator_layout : bool
        ``int`` layout (else ``free``).
    iv : bool
        RIVE (else RLS).
    coulomb : bool
        Coulomb parameter present (``int`` layout only).
    need_sign : bool
        The velocity sign is needed (Coulomb term or motion gate).
    gate_window : int
        Minimum run of equal non-zero signs for a regression step (0 = no gate).
    min_fill : int
        Samples needed after a (re)start before the first regression step.
    warmup : int
        RLS bootstrap steps of a RIVE estimator.
    preserving : bool
        Integrator-preserving auxiliary model.
    trace_limit : float
        Covariance blow-up limit on ``trace(P)``.
    exc_thr : float
        Excitation monitor: threshold on the smoothed squared velocity of the (filtered) ``y``
        [scaled units^2 per sample^2]; 0 = no monitor (always excited).
    exc_hold : float
        Regression steps still taken after the last excited sample.
    exc_beta : float
        Pole of the velocity-energy smoother.
    ref_sign : bool
        With ``r`` given, take the friction sign from the reference velocity (else from the
        auxiliary model / ``y``; the scalar path is then simply called without ``r``).
    """

    lam: float
    p0: float
    alpha: float
    scale: float
    db: float
    integrator_layout: bool
    iv: bool
    coulomb: bool
    need_sign: bool
    gate_window: int
    min_fill: int
    warmup: int
    preserving: bool
    trace_limit: float
    exc_thr: float = 0.0
    exc_hold: float = 0.0
    exc_beta: float = 0.0
    ref_sign: bool = True


def initial_state(theta: Sequence[float], p0: float, theta_fast: Sequence[float]) -> list[float]:
    """State list for :func:`run_kernel4` (``theta`` scaled, ``P = p0 I``, empty histories)."""
    st = [0.0] * len(STATE_FIELDS)
    st[0:4] = [float(v) for v in theta]
    for i in range(4):
        st[4 + 5 * i] = float(p0)
    i0 = STATE_FIELDS.index("fa1")
    st[i0 : i0 + 5] = [float(v) for v in theta_fast]
    st[STATE_FIELDS.index("ok")] = 1.0
    return st


# The scalar kernels.  Every state lives in a local variable for a whole block of samples (the
# state list is unpacked on entry and packed on exit): attribute and list access per sample is
# what would make a Python kernel slow.  ``_kernel_general`` implements every configuration, its
# options being local booleans tested per sample; ``_kernel_default`` is the same loop written out
# for the options of the shipped default (:data:`~vcmrig.core.estimators.DEFAULT_ESTIMATOR`, the
# hot path of the live loop and of the in-process simulation) with the untaken branches removed,
# and :func:`select_kernel` picks it when it applies.  ``tests/test_estimator_kernels.py`` compares
# the two bit for bit, and the general kernel with the reference implementation for every option
# set an ``EstimatorConfig`` can reach.

#: Signature of a scalar kernel: ``(state, params, ys, us, rs or None, events) -> accepted steps``.
KernelFn = Callable[
    [list[float], KernelParams, Sequence[float], Sequence[float], Sequence[float] | None,
     list[tuple[str, str]]],
    float,
]  # fmt: skip


def _kernel_general(
    st: list[float],
    kp: KernelParams,
    ys: Sequence[float],
    us: Sequence[float],
    rs: Sequence[float] | None,
    events: list[tuple[str, str]],
) -> float:
    """Scalar kernel for every configuration (see :func:`run_kernel4`); returns accepted steps."""
    (
        t1, t2, t3, t4,
        p11, p12, p13, p14, p21, p22, p23, p24, p31, p32, p33, p34, p41, p42, p43, p44,
        yfa, yfb, yfc, ufa, ufb, ufc, sfa, sfb, xfa, xfb, xfc,
        y1, y2, u1, u2, xr1, xr2, ur1, ur2, s1, run,
        fa1, fa2, fb1, fb2, fc,
        r1, r1ok, filled, nup, gen_on, rejected, gated, okf,
        ew, wn, w2, ev, exc, idle,
    ) = st  # fmt: skip
    # options
    pf = kp.alpha > 0.0  # prefilter
    sign = kp.need_sign  # velocity sign (Coulomb term or motion gate)
    iv = kp.iv  # RIVE with the u-driven auxiliary model (else RLS)
    intl = kp.integrator_layout  # ``int`` layout (else ``free``)
    coul = kp.coulomb  # Coulomb regressor
    gate = kp.gate_window > 0  # motion gate
    pres = kp.preserving  # integrator-preserving auxiliary model
    excm = kp.exc_thr > 0.0  # excitation monitor
    has_r = rs is not None  # reference given
    # constants
    lam = kp.lam
    il = 1.0 / lam
    p0 = kp.p0
    al = kp.alpha
    bb = 1.0 - al
    sc = kp.scale
    db = kp.db
    gw = kp.gate_window
    min_fill = kp.min_fill
    warmup = kp.warmup
    tlim = kp.trace_limit
    ethr = kp.exc_thr
    ehold = kp.exc_hold
    eb = kp.exc_beta
    eb1 = 1.0 - eb  # loop constants, the same values the expressions computed each sample
    lam2 = lam * lam
    inf = math.inf
    nup0 = nup
    xp = 0.0
    if rs is None:
        rs = ys  # the finiteness test below then tests y twice
        if len(ys):
            r1ok = 0.0  # the generic path forgets r(k-1) on a sample without r
    for y, u, r in zip(ys, us, rs, strict=False):
        if y - y + u - u + r - r != 0.0:  # a sample that is not finite restarts the history
            rejected += 1
            filled = 0
            r1ok = 0.0
            continue
        ys_ = y * sc
        if filled == 0:  # (re)start: the filters start at rest on this sample
            yf = ys_
            uf = bb * u if pf else u
            y1 = y2 = ys_
            u1 = u2 = u
            sk = 0.0
            sf = 0.0
            if iv:
                if gen_on:
                    xr1 = xr2 = ys_
                    xf = yf
                else:
                    xf = 0.0
        else:
            if pf:
                yf = al * yfa + bb * ys_
                uf = al * ufa + bb * u
            else:
                yf = ys_
                uf = u
            ivg = iv and gen_on
            if ivg:  # a-priori auxiliary model output with the previous friction sign
                xp = -fa1 * xr1 - fa2 * xr2 + fb1 * u1 + fb2 * u2 - fc * s1
            if sign:
                v = xp - xr1 if ivg else ys_ - y1
                if r1ok:  # set only when r is given
                    v = (r - r1) * sc
                sk = 1.0 if v > db else (-1.0 if v < -db else 0.0)
            else:
                sk = 0.0
            sf = al * sfa + bb * sk if pf else sk
            if iv:
                if gen_on:
                    xr = xp - fc * 0.5 * (sk - s1)
                    xf = al * xfa + bb * xr if pf else xr
                    xr2 = xr1
                    xr1 = xr
                else:
                    xf = 0.0
        if gate:
            if sk == 0.0:
                run = 0
            elif sk == s1:
                run += 1
            else:
                run = 1
        s1 = sk
        yfc = yfb
        yfb = yfa
        yfa = yf
        ufc = ufb
        ufb = ufa
        ufa = uf
        sfb = sfa
        sfa = sf
        if iv:
            xfc = xfb
            xfb = xfa
            xfa = xf
        y2 = y1
        y1 = ys_
        u2 = u1
        u1 = u
        if has_r:
            r1 = r
            r1ok = 1.0
        filled += 1
        if excm and filled > 1:
            dv = yfa - yfb
            ev = eb * ev + eb1 * dv * dv
            if ev > ethr:
                exc = ehold
            elif exc > 0.0:
                exc -= 1.0
        if filled <= min_fill:
            continue
        if gate and run < gw:
            gated += 1
            continue
        if excm and exc <= 0.0:  # at rest: hold the estimate, re-anchor the auxiliary model
            idle += 1
            if iv and gen_on:
                xr1 = y1
                xr2 = y2
                xfa = yfa
                xfb = yfb
                xfc = yfc
            continue
        # regressor phi = (f1, f2, f3, f4), instrument z = (z1, z2, f3, f4)
        if intl:
            f1 = yfb - yfc
            f2 = ufb
            f3 = ufc
            f4 = -0.5 * (sfa + sfb) if coul else 0.0
            target = yfa - yfb
        else:
            f1 = -yfb
            f2 = -yfc
            f3 = ufb
            f4 = ufc
            target = yfa
        if iv and gen_on:
            if intl:
                z1 = xfb - xfc
                z2 = f2
            else:
                z1 = -xfb
                z2 = -xfc
        else:
            z1 = f1
            z2 = f2
        g1 = p11 * z1 + p12 * z2 + p13 * f3 + p14 * f4
        g2 = p21 * z1 + p22 * z2 + p23 * f3 + p24 * f4
        g3 = p31 * z1 + p32 * z2 + p33 * f3 + p34 * f4
        g4 = p41 * z1 + p42 * z2 + p43 * f3 + p44 * f4
        d = lam + f1 * g1 + f2 * g2 + f3 * g3 + f4 * g4
        kind = ""
        if not (1e-300 < d < inf or -inf < d < -1e-300):  # |d| without abs()
            kind = "singular"
        else:
            if iv:  # phi^T P (RLS keeps P symmetric: phi^T P = (P phi)^T = g^T)
                h1 = f1 * p11 + f2 * p21 + f3 * p31 + f4 * p41
                h2 = f1 * p12 + f2 * p22 + f3 * p32 + f4 * p42
                h3 = f1 * p13 + f2 * p23 + f3 * p33 + f4 * p43
                h4 = f1 * p14 + f2 * p24 + f3 * p34 + f4 * p44
            else:
                h1 = g1
                h2 = g2
                h3 = g3
                h4 = g4
            di = 1.0 / d
            eps0 = target - (f1 * t1 + f2 * t2 + f3 * t3 + f4 * t4)
            e = eps0 * di
            k1 = g1 * di
            k2 = g2 * di
            k3 = g3 * di
            k4 = g4 * di
            # P is updated in place: a rejected step resets it to p0 I anyway
            p11 = (p11 - k1 * h1) * il
            p12 = (p12 - k1 * h2) * il
            p13 = (p13 - k1 * h3) * il
            p14 = (p14 - k1 * h4) * il
            p22 = (p22 - k2 * h2) * il
            p23 = (p23 - k2 * h3) * il
            p24 = (p24 - k2 * h4) * il
            p33 = (p33 - k3 * h3) * il
            p34 = (p34 - k3 * h4) * il
            p44 = (p44 - k4 * h4) * il
            tr = p11 + p22 + p33 + p44
            if iv:
                p21 = (p21 - k2 * h1) * il
                p31 = (p31 - k3 * h1) * il
                p32 = (p32 - k3 * h2) * il
                p41 = (p41 - k4 * h1) * il
                p42 = (p42 - k4 * h2) * il
                p43 = (p43 - k4 * h3) * il
                good = e - e == 0.0 and tr <= tlim
            else:
                p21 = p12
                p31 = p13
                p32 = p23
                p41 = p14
                p42 = p24
                p43 = p34
                good = (
                    e - e == 0.0
                    and tr <= tlim
                    and p11 > 0.0
                    and p22 > 0.0
                    and p33 > 0.0
                    and p44 > 0.0
                )
            if not good:
                chk = e + tr
                if chk - chk != 0.0:
                    kind = "nan"
                elif tr > tlim:
                    kind = "blowup"
                else:
                    kind = "indefinite"
            else:
                t1 += g1 * e
                t2 += g2 * e
                t3 += g3 * e
                t4 += g4 * e
                okf = 1.0
                nup += 1
                ew = lam * ew + eps0 * eps0
                wn = lam * wn + 1.0
                w2 = lam2 * w2 + 1.0
        if kind:
            okf = 0.0
            events.append((kind, _event_message(kind, d, nup)))
            p11 = p22 = p33 = p44 = p0
            p12 = p13 = p14 = p21 = p23 = p24 = p31 = p32 = p34 = p41 = p42 = p43 = 0.0
        if iv:  # auxiliary model from the new estimate (only a physical one if preserving)
            if intl:
                if not pres or (0.0 < t1 < 1.0 and t2 + t3 > 0.0):
                    fa1 = -(1.0 + t1)
                    fa2 = t1
                    fb1 = t2
                    fb2 = t3
                    if coul:
                        fc = t4
            elif not pres:
                fa1 = t1
                fa2 = t2
                fb1 = t3
                fb2 = t4
            elif 0.0 < t2 < 1.0 and t3 + t4 > 0.0:
                fa1 = -(1.0 + t2)
                fa2 = t2
                fb1 = t3
                fb2 = t4
            # end of the RLS warm-up: anchor on the data, once the (preserving) auxiliary model
            # is physical (a model that never was, e.g. theta0 = 0, would output a constant)
            if not gen_on and nup >= warmup and (not pres or fb1 + fb2 > 0.0):
                gen_on = 1.0
                xr1 = y1
                xr2 = y2
                xfa = yfa
                xfb = yfb
                xfc = yfc
    st[:] = [
        t1, t2, t3, t4,
        p11, p12, p13, p14, p21, p22, p23, p24, p31, p32, p33, p34, p41, p42, p43, p44,
        yfa, yfb, yfc, ufa, ufb, ufc, sfa, sfb, xfa, xfb, xfc,
        y1, y2, u1, u2, xr1, xr2, ur1, ur2, s1, run,
        fa1, fa2, fb1, fb2, fc,
        r1, r1ok, filled, nup, gen_on, rejected, gated, okf,
        ew, wn, w2, ev, exc, idle,
    ]  # fmt: skip
    return nup - nup0


def _kernel_default(
    st: list[float],
    kp: KernelParams,
    ys: Sequence[float],
    us: Sequence[float],
    rs: Sequence[float] | None,
    events: list[tuple[str, str]],
) -> float:
    """:func:`_kernel_general` for the default's options only (see :func:`select_kernel`).

    No ``r``, prefilter, velocity sign from the auxiliary model, RIVE, ``int`` layout with the
    Coulomb term, integrator-preserving auxiliary model, excitation monitor; the motion gate on
    (the default's ``motion_gate = 3``) or off.
    """
    (
        t1, t2, t3, t4,
        p11, p12, p13, p14, p21, p22, p23, p24, p31, p32, p33, p34, p41, p42, p43, p44,
        yfa, yfb, yfc, ufa, ufb, ufc, sfa, sfb, xfa, xfb, xfc,
        y1, y2, u1, u2, xr1, xr2, ur1, ur2, s1, run,
        fa1, fa2, fb1, fb2, fc,
        r1, r1ok, filled, nup, gen_on, rejected, gated, okf,
        ew, wn, w2, ev, exc, idle,
    ) = st  # fmt: skip
    gate = kp.gate_window > 0  # motion gate
    lam = kp.lam
    il = 1.0 / lam
    p0 = kp.p0
    al = kp.alpha
    bb = 1.0 - al
    sc = kp.scale
    db = kp.db
    gw = kp.gate_window
    min_fill = kp.min_fill
    warmup = kp.warmup
    tlim = kp.trace_limit
    ethr = kp.exc_thr
    ehold = kp.exc_hold
    eb = kp.exc_beta
    eb1 = 1.0 - eb  # loop constants, the same values the expressions computed each sample
    lam2 = lam * lam
    inf = math.inf
    nup0 = nup
    if len(ys):
        r1ok = 0.0
    for y, u in zip(ys, us, strict=False):
        if y - y + u - u != 0.0:
            rejected += 1
            filled = 0
            r1ok = 0.0
            continue
        ys_ = y * sc
        if filled == 0:
            yf = ys_
            uf = bb * u
            y1 = y2 = ys_
            u1 = u2 = u
            sk = 0.0
            sf = 0.0
            if gen_on:
                xr1 = xr2 = ys_
                xf = yf
            else:
                xf = 0.0
        else:
            yf = al * yfa + bb * ys_
            uf = al * ufa + bb * u
            if gen_on:
                xp = -fa1 * xr1 - fa2 * xr2 + fb1 * u1 + fb2 * u2 - fc * s1
                v = xp - xr1
                sk = 1.0 if v > db else (-1.0 if v < -db else 0.0)
                xr = xp - fc * 0.5 * (sk - s1)
                xf = al * xfa + bb * xr
                xr2 = xr1
                xr1 = xr
            else:
                v = ys_ - y1
                sk = 1.0 if v > db else (-1.0 if v < -db else 0.0)
                xf = 0.0
            sf = al * sfa + bb * sk
        if gate:
            if sk == 0.0:
                run = 0
            elif sk == s1:
                run += 1
            else:
                run = 1
        s1 = sk
        yfc = yfb
        yfb = yfa
        yfa = yf
        ufc = ufb
        ufb = ufa
        ufa = uf
        sfb = sfa
        sfa = sf
        xfc = xfb
        xfb = xfa
        xfa = xf
        y2 = y1
        y1 = ys_
        u2 = u1
        u1 = u
        filled += 1
        if filled > 1:
            dv = yfa - yfb
            ev = eb * ev + eb1 * dv * dv
            if ev > ethr:
                exc = ehold
            elif exc > 0.0:
                exc -= 1.0
        if filled <= min_fill:
            continue
        if gate and run < gw:
            gated += 1
            continue
        if exc <= 0.0:
            idle += 1
            if gen_on:
                xr1 = y1
                xr2 = y2
                xfa = yfa
                xfb = yfb
                xfc = yfc
            continue
        f1 = yfb - yfc
        f3 = ufc
        f4 = -0.5 * (sfa + sfb)
        z1 = xfb - xfc if gen_on else f1
        g1 = p11 * z1 + p12 * ufb + p13 * f3 + p14 * f4
        g2 = p21 * z1 + p22 * ufb + p23 * f3 + p24 * f4
        g3 = p31 * z1 + p32 * ufb + p33 * f3 + p34 * f4
        g4 = p41 * z1 + p42 * ufb + p43 * f3 + p44 * f4
        d = lam + f1 * g1 + ufb * g2 + f3 * g3 + f4 * g4
        kind = ""
        if not (1e-300 < d < inf or -inf < d < -1e-300):  # |d| without abs()
            kind = "singular"
        else:
            h1 = f1 * p11 + ufb * p21 + f3 * p31 + f4 * p41
            h2 = f1 * p12 + ufb * p22 + f3 * p32 + f4 * p42
            h3 = f1 * p13 + ufb * p23 + f3 * p33 + f4 * p43
            h4 = f1 * p14 + ufb * p24 + f3 * p34 + f4 * p44
            di = 1.0 / d
            eps0 = (yfa - yfb) - (f1 * t1 + ufb * t2 + f3 * t3 + f4 * t4)
            e = eps0 * di
            k1 = g1 * di
            k2 = g2 * di
            k3 = g3 * di
            k4 = g4 * di
            p11 = (p11 - k1 * h1) * il
            p12 = (p12 - k1 * h2) * il
            p13 = (p13 - k1 * h3) * il
            p14 = (p14 - k1 * h4) * il
            p21 = (p21 - k2 * h1) * il
            p22 = (p22 - k2 * h2) * il
            p23 = (p23 - k2 * h3) * il
            p24 = (p24 - k2 * h4) * il
            p31 = (p31 - k3 * h1) * il
            p32 = (p32 - k3 * h2) * il
            p33 = (p33 - k3 * h3) * il
            p34 = (p34 - k3 * h4) * il
            p41 = (p41 - k4 * h1) * il
            p42 = (p42 - k4 * h2) * il
            p43 = (p43 - k4 * h3) * il
            p44 = (p44 - k4 * h4) * il
            tr = p11 + p22 + p33 + p44
            if not (e - e == 0.0 and tr <= tlim):
                chk = e + tr
                if chk - chk != 0.0:
                    kind = "nan"
                elif tr > tlim:
                    kind = "blowup"
                else:
                    kind = "indefinite"
            else:
                t1 += g1 * e
                t2 += g2 * e
                t3 += g3 * e
                t4 += g4 * e
                okf = 1.0
                nup += 1
                ew = lam * ew + eps0 * eps0
                wn = lam * wn + 1.0
                w2 = lam2 * w2 + 1.0
        if kind:
            okf = 0.0
            events.append((kind, _event_message(kind, d, nup)))
            p11 = p22 = p33 = p44 = p0
            p12 = p13 = p14 = p21 = p23 = p24 = p31 = p32 = p34 = p41 = p42 = p43 = 0.0
        if 0.0 < t1 < 1.0 and t2 + t3 > 0.0:
            fa1 = -(1.0 + t1)
            fa2 = t1
            fb1 = t2
            fb2 = t3
            fc = t4
        if not gen_on and nup >= warmup and fb1 + fb2 > 0.0:
            gen_on = 1.0
            xr1 = y1
            xr2 = y2
            xfa = yfa
            xfb = yfb
            xfc = yfc
    st[:] = [
        t1, t2, t3, t4,
        p11, p12, p13, p14, p21, p22, p23, p24, p31, p32, p33, p34, p41, p42, p43, p44,
        yfa, yfb, yfc, ufa, ufb, ufc, sfa, sfb, xfa, xfb, xfc,
        y1, y2, u1, u2, xr1, xr2, ur1, ur2, s1, run,
        fa1, fa2, fb1, fb2, fc,
        r1, r1ok, filled, nup, gen_on, rejected, gated, okf,
        ew, wn, w2, ev, exc, idle,
    ]  # fmt: skip
    return nup - nup0


def default_kernel_applies(kp: KernelParams, has_r: bool) -> bool:
    """Whether :func:`_kernel_default` implements ``kp`` (called without ``r`` if not ``has_r``)."""
    return (
        not has_r
        and kp.alpha > 0.0
        and kp.need_sign
        and kp.iv
        and kp.integrator_layout
        and kp.coulomb
        and kp.preserving
        and kp.exc_thr > 0.0
    )


def select_kernel(kp: KernelParams, has_r: bool) -> KernelFn:
    """The scalar kernel for ``kp``, called with (``has_r``) or without a reference.

    The written-out default kernel when it applies, else the general one; both give the same
    result bit for bit.
    """
    return _kernel_default if default_kernel_applies(kp, has_r) else _kernel_general


def run_kernel4(
    st: list[float],
    kp: KernelParams,
    ys: Sequence[float],
    us: Sequence[float],
    rs: Sequence[float] | None,
    events: list[tuple[str, str]],
) -> int:
    """Run the scalar fast path over samples, updating the state list ``st`` in place.

    Parameters
    ----------
    st : list of float
        State (layout :data:`STATE_FIELDS`), modified in place.
    kp : KernelParams
        Constants.
    ys, us : sequence of float
        Measured positions ``y(k)`` [m] and applied commands ``u(k)`` [V].
    rs : sequence of float or None
        References ``r(k)`` [m] (closed loop) or ``None``.
    events : list
        Health events ``(kind, message)`` are appended here.

    Returns
    -------
    int
        Number of accepted regression steps.

    Notes
    -----
    The kernel (:func:`select_kernel`) keeps every state in a local variable for the whole block.
    For RLS ``P`` is kept symmetric (``phi^T P = (P phi)^T``), so only 10 of the 16 entries are
    computed.  The finiteness check is on ``eps/d`` and ``trace(P)``: a non-finite gain or
    ``phi^T P`` entry ``i`` makes the new diagonal entry ``i`` non-finite (``inf * 0`` is NaN), so
    with finite inputs only an overflow of an off-diagonal entry could escape it, and the trace
    limit comes first.
    """
    return int(select_kernel(kp, rs is not None)(st, kp, ys, us, rs, events))


def _event_message(kind: str, d: float, nup: float) -> str:
    text = {
        "singular": f"d = {d!r}",
        "nan": "non-finite theta or P",
        "blowup": "trace(P) > limit",
        "indefinite": "non-positive diagonal of P",
    }[kind]
    return f"update {int(nup)}: {text}"
