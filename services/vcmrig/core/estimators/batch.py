r"""Many estimators at once: :class:`BatchEstimator`, the numpy batch of the scalar fast path.

``n`` estimators updated at once with numpy arrays of shape ``(n, 4)`` and ``(n, 4, 4)``: ``n``
streams, or one stream shared by estimators that differ in ``lam``/``p0``.  Same recursion as the
scalar path (:mod:`.kernels`: RLS or auxiliary-model RIVE, prefilter, Coulomb term,
integrator-preserving auxiliary model, motion gate, excitation monitor, health resets per row).

It implements the standard covariance update
:math:`d = \lambda + \phi^T P z`, :math:`\theta \mathrel{+}= P z \varepsilon / d`,
:math:`P \leftarrow (P - P z \phi^T P / d) / \lambda` (see :mod:`vcmrig.core.estimators.regression`
for why the paper's eq. 8 is wrong).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from vcmrig.core.estimators.kernels import KernelParams
from vcmrig.core.model import theta_to_KTm_batch

__all__ = ["BatchEstimator"]

FloatArray = npt.NDArray[np.float64]


class BatchEstimator:
    r"""``n`` estimators updated together with numpy (``theta`` ``(n, 4)``, ``P`` ``(n, 4, 4)``).

    Same recursion and signal chain as the scalar fast path (:func:`run_kernel4`): RLS or RIVE
    with the u-driven auxiliary model, single rate, ``free`` or ``int`` (+ Coulomb) layout,
    prefilter, integrator-preserving auxiliary model, RLS warm-up, motion gate (a run length
    of the friction sign per row), excitation monitor and per-row health resets.
    The rows may differ in ``lam`` and ``p0``.

    Parameters
    ----------
    kp : KernelParams
        Common constants.
    n : int
        Number of estimators.
    lam, p0 : array_like, optional
        Per-row forgetting factors / initial covariances (default: ``kp.lam``, ``kp.p0``).
    theta0 : array_like, optional
        Initial parameters, shape ``(4,)`` or ``(n, 4)``, scaled units.

    Notes
    -----
    :meth:`update` accepts scalars (one stream shared by all rows) or arrays of shape ``(n,)``
    (``n`` streams).  Rows whose input sample is not finite are left unchanged, except that their
    signal history restarts, exactly as in the scalar path.  Internally the rows are the last,
    contiguous axis (``theta`` is stored ``(4, n)`` and ``P`` ``(4, 4, n)``), so every operation
    is a long vector operation.
    """

    _STATE = (
        "_th", "_P", "yfa", "yfb", "yfc", "ufa", "ufb", "ufc", "sfa", "sfb", "xfa", "xfb",
        "xfc", "y1", "y2", "u1", "u2", "xr1", "xr2", "ur1", "ur2", "s1", "_fth", "r1", "r1ok",
        "filled", "n_updates", "gen_on", "resets", "ev", "exc", "idle", "run", "gated",
    )  # fmt: skip

    def __init__(
        self,
        kp: KernelParams,
        n: int,
        lam: npt.ArrayLike | None = None,
        p0: npt.ArrayLike | None = None,
        theta0: npt.ArrayLike | None = None,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.kp = kp
        self.n = n
        self.lam = np.broadcast_to(np.asarray(kp.lam if lam is None else lam, float), (n,)).copy()
        if not ((self.lam > 0.0) & (self.lam <= 1.0)).all():
            raise ValueError("lam must be in (0, 1]")
        self._il = 1.0 / self.lam
        self.p0 = np.broadcast_to(np.asarray(kp.p0 if p0 is None else p0, float), (n,)).copy()
        if not (self.p0 > 0.0).all():
            raise ValueError("p0 must be > 0")
        self._theta0 = np.zeros((n, 4))
        if theta0 is not None:
            self._theta0[:] = np.asarray(theta0, float)
        self.reset()

    def reset(self) -> None:
        """Initial state for every row."""
        n = self.n
        self._th = np.ascontiguousarray(self._theta0.T)
        self._P = np.zeros((4, 4, n))
        for i in range(4):
            self._P[i, i] = self.p0
        z = np.zeros
        self.yfa, self.yfb, self.yfc = z(n), z(n), z(n)
        self.ufa, self.ufb, self.ufc = z(n), z(n), z(n)
        self.sfa, self.sfb = z(n), z(n)
        self.xfa, self.xfb, self.xfc = z(n), z(n), z(n)
        self.y1, self.y2, self.u1, self.u2 = z(n), z(n), z(n), z(n)
        self.xr1, self.xr2, self.ur1, self.ur2 = z(n), z(n), z(n), z(n)
        self.s1 = z(n)
        self._fth = np.zeros((5, n))
        self.r1 = z(n)
        self.r1ok = np.zeros(n, dtype=bool)
        self.filled = np.zeros(n, dtype=np.int64)
        self.n_updates = np.zeros(n, dtype=np.int64)
        self.gen_on = np.zeros(n, dtype=bool)
        self.resets = np.zeros(n, dtype=np.int64)
        self.rejected = np.zeros(n, dtype=np.int64)
        self.ev = z(n)
        self.exc = z(n)
        self.idle = np.zeros(n, dtype=np.int64)
        self.run = np.zeros(n, dtype=np.int64)  # samples the friction sign has kept its value
        self.gated = np.zeros(n, dtype=np.int64)  # regression steps skipped by the motion gate
        self._zeros = np.zeros(n)
        # Python-level summaries of the row masks (avoid mask work in the steady state)
        self._any_first = True
        self._all_do = False
        self._gen_any = False
        self._gen_all = False

    @property
    def theta(self) -> FloatArray:
        """Parameters, shape ``(n, 4)`` (scaled units, copy)."""
        return self._th.T.copy()

    @property
    def P(self) -> FloatArray:
        """Covariances, shape ``(n, 4, 4)`` (copy)."""
        return np.moveaxis(self._P, 2, 0).copy()

    @property
    def theta_si(self) -> FloatArray:
        """``[a1, a2, b1, b2]`` per row in SI (``b`` in m/V), shape ``(n, 4)``."""
        th = self._th
        s = self.kp.scale
        if self.kp.integrator_layout:
            a2 = th[0]
            return np.column_stack((-(1.0 + a2), a2, th[1] / s, th[2] / s))
        return np.column_stack((th[0], th[1], th[2] / s, th[3] / s))

    def KTm(self, T: float) -> tuple[FloatArray, FloatArray]:
        """Per-row ``(K [m/(V s)], Tm [s])`` at sample period ``T``; NaN where not physical."""
        return theta_to_KTm_batch(self.theta_si, T)

    def update(self, y: npt.ArrayLike, u: npt.ArrayLike, r: npt.ArrayLike | None = None) -> None:
        """One sample for every row: ``y`` [m], ``u`` [V], ``r`` [m] scalars or shape ``(n,)``."""
        kp, n = self.kp, self.n
        Y = np.broadcast_to(np.asarray(y, float), (n,))
        U = np.broadcast_to(np.asarray(u, float), (n,))
        R = None if r is None else np.broadcast_to(np.asarray(r, float), (n,))
        valid = np.isfinite(Y + U if R is None else Y + U + R)
        all_valid = bool(valid.all())
        saved = None if all_valid else {k: np.copy(getattr(self, k)) for k in self._STATE}
        al, sc = kp.alpha, kp.scale
        bb = 1.0 - al
        ys = Y * sc
        any_first = self._any_first
        first = self.filled == 0 if any_first else None
        if al > 0.0:
            yf = al * self.yfa + bb * ys
            uf = al * self.ufa + bb * U
        else:
            yf = ys.copy()
            uf = U.copy()
        if any_first:
            yf[first] = ys[first]
            uf[first] = (bb * U if al > 0.0 else U)[first]
            self.y1[first] = ys[first]
            self.y2[first] = ys[first]
            self.u1[first] = U[first]
            self.u2[first] = U[first]
        iv = kp.iv
        gen_on = self.gen_on
        any_gen = iv and self._gen_any
        if any_gen:
            f = self._fth
            xp = f[0] * self.xr1
            xp += f[1] * self.xr2
            np.negative(xp, out=xp)
            xp += f[2] * self.ur1
            xp += f[3] * self.ur2
            xp -= f[4] * self.s1
        if kp.need_sign:
            v = ys - self.y1
            if any_gen:
                if first is None:
                    v = xp - self.xr1 if self._gen_all else np.where(gen_on, xp - self.xr1, v)
                else:
                    v = np.where(gen_on & ~first, xp - self.xr1, v)
            if R is not None and kp.ref_sign:
                v = np.where(self.r1ok, (R - self.r1) * sc, v)
            sk = (v > kp.db).astype(float)
            sk -= v < -kp.db
            if any_first:
                sk[first] = 0.0
        else:
            sk = self._zeros
        if al > 0.0:
            sf = al * self.sfa + bb * sk
            if any_first:
                sf[first] = 0.0
        else:
            sf = sk
        if iv:
            if any_gen:
                xr = xp - self._fth[4] * 0.5 * (sk - self.s1)
                xf = al * self.xfa + bb * xr if al > 0.0 else xr
                if any_first:
                    anchor = gen_on & first
                    xf[anchor] = yf[anchor]
                    xr[anchor] = ys[anchor]
                if not self._gen_all:
                    xf[~gen_on] = 0.0
                    xr = np.where(gen_on, xr, self.xr1)
                    self.xr2 = np.where(gen_on, self.xr1, self.xr2)
                    self.ur2 = np.where(gen_on, self.ur1, self.ur2)
                    self.ur1 = np.where(gen_on, U, self.ur1)
                else:
                    self.xr2 = self.xr1
                    self.ur2 = self.ur1
                    self.ur1 = U.copy()
                if any_first:
                    anchor = gen_on & first
                    self.xr2[anchor] = ys[anchor]
                    self.ur2[anchor] = U[anchor]
                self.xr1 = xr
            else:
                xf = self._zeros
            self.xfc, self.xfb, self.xfa = self.xfb, self.xfa, xf
        gate = kp.gate_window > 0
        if gate:  # run length of the sign: 0 at rest, 1 at a change (first samples: sk = 0)
            self.run = np.where(sk == 0.0, 0, np.where(sk == self.s1, self.run + 1, 1))
        self.s1 = sk
        self.yfc, self.yfb, self.yfa = self.yfb, self.yfa, yf
        self.ufc, self.ufb, self.ufa = self.ufb, self.ufa, uf
        self.sfb, self.sfa = self.sfa, sf
        self.y2, self.y1 = self.y1, ys
        self.u2, self.u1 = self.u1, U.copy()
        if R is not None:
            self.r1 = R.copy()
        self.r1ok = np.full(n, R is not None)
        self.filled += 1
        self._any_first = False
        if gate:
            do = self.filled > kp.min_fill
            held = do & (self.run < kp.gate_window)
            self.gated += held
            do &= ~held
            if kp.exc_thr > 0.0:
                self._excitation_step(do)
            elif bool(do.all()):
                self._regress(None)
            elif bool(do.any()):
                self._regress(do)
        elif kp.exc_thr > 0.0:
            self._excitation_step(self.filled > kp.min_fill)
        elif self._all_do:
            self._regress(None)
        else:
            do = self.filled > kp.min_fill
            if bool(do.all()):
                self._all_do = True
                self._regress(None)
            elif bool(do.any()):
                self._regress(do)
        if saved is not None:
            bad = ~valid
            for k, old in saved.items():
                cur = getattr(self, k)
                cur[..., bad] = old[..., bad]
                setattr(self, k, cur)
            self.filled[bad] = 0
            self.rejected[bad] += 1
            self.r1ok[bad] = False
            self._any_first = True
            self._all_do = False
            self._gen_any = bool(self.gen_on.any())
            self._gen_all = bool(self.gen_on.all())

    def _excitation_step(self, do: npt.NDArray[np.bool_]) -> None:
        """Excitation monitor (as the scalar kernel): regress only the excited rows of ``do``.

        ``do``: the rows past the start-up fill and not held by the motion gate.
        """
        kp = self.kp
        more = self.filled > 1
        dv = self.yfa - self.yfb
        ev = kp.exc_beta * self.ev + (1.0 - kp.exc_beta) * dv * dv
        self.ev = np.where(more, ev, self.ev)
        hot = more & (self.ev > kp.exc_thr)
        cool = more & ~hot & (self.exc > 0.0)
        self.exc = np.where(hot, kp.exc_hold, np.where(cool, self.exc - 1.0, self.exc))
        rest = do & (self.exc <= 0.0)
        if bool(rest.any()):
            self.idle[rest] += 1
            if kp.iv:
                anchor = rest & self.gen_on
                self.xr1 = np.where(anchor, self.y1, self.xr1)
                self.xr2 = np.where(anchor, self.y2, self.xr2)
                self.xfa = np.where(anchor, self.yfa, self.xfa)
                self.xfb = np.where(anchor, self.yfb, self.xfb)
                self.xfc = np.where(anchor, self.yfc, self.xfc)
            do = do & ~rest
        if bool(do.all()):
            self._regress(None)
        elif bool(do.any()):
            self._regress(do)

    def _regress(self, do: npt.NDArray[np.bool_] | None) -> None:
        """Regression step for the rows in ``do`` (``None``: all rows)."""
        kp = self.kp
        if kp.integrator_layout:
            f1 = self.yfb - self.yfc
            f2, f3 = self.ufb, self.ufc
            f4 = -0.5 * (self.sfa + self.sfb) if kp.coulomb else self._zeros
            target = self.yfa - self.yfb
        else:
            f1, f2, f3, f4 = -self.yfb, -self.yfc, self.ufb, self.ufc
            target = self.yfa
        phi = np.stack((f1, f2, f3, f4))
        if kp.iv and self._gen_any:
            zz = phi.copy()
            on = self.gen_on
            if kp.integrator_layout:
                zz[0] = self.xfb - self.xfc
                if not self._gen_all:
                    zz[0] = np.where(on, zz[0], f1)
            else:
                zz[0] = -self.xfb
                zz[1] = -self.xfc
                if not self._gen_all:
                    zz[0] = np.where(on, zz[0], f1)
                    zz[1] = np.where(on, zz[1], f2)
        else:
            zz = phi
        P = self._P
        g = (P * zz[None, :, :]).sum(axis=1)
        d = (phi * g).sum(axis=0)
        d += self.lam
        h = (P * phi[:, None, :]).sum(axis=0)
        with np.errstate(all="ignore"):
            e = (target - (phi * self._th).sum(axis=0)) / d
            k = g / d
            Pn = k[:, None, :] * h[None, :, :]
            np.subtract(P, Pn, out=Pn)
            Pn *= self._il
            tr = Pn[0, 0] + Pn[1, 1] + Pn[2, 2] + Pn[3, 3]
            ok = np.isfinite(e + tr) & (np.abs(d) > 1e-300) & (tr <= kp.trace_limit)
        if not kp.iv:
            ok &= (Pn[0, 0] > 0.0) & (Pn[1, 1] > 0.0) & (Pn[2, 2] > 0.0) & (Pn[3, 3] > 0.0)
        acc = ok if do is None else ok & do
        if bool(acc.all()):
            self._th += g * e
            self._P = Pn
        else:
            self._th = np.where(acc, self._th + g * e, self._th)
            Pn = np.where(acc, Pn, P)
            bad = ~ok if do is None else do & ~ok
            if bool(bad.any()):
                Pn[:, :, bad] = 0.0
                for i in range(4):
                    Pn[i, i, bad] = self.p0[bad]
                self.resets[bad] += 1
            self._P = Pn
        self.n_updates += acc
        if kp.iv:
            th = self._th
            if kp.integrator_layout:
                c2, c3, c4 = th[0], th[1], th[2]
                c1 = -(1.0 + c2)
            else:
                c1, c2, c3, c4 = th[0], th[1], th[2], th[3]
            c5 = th[3] if kp.coulomb else self._zeros
            if kp.preserving:
                c1 = -(1.0 + c2)
                upd = (c2 > 0.0) & (c2 < 1.0) & (c3 + c4 > 0.0)
                if do is not None:
                    upd &= do
            else:
                upd = np.ones(self.n, dtype=bool) if do is None else do
            new = np.stack((c1, c2, c3, c4, c5))
            self._fth = new if bool(upd.all()) else np.where(upd, new, self._fth)
            if self._gen_all:
                return
            sw = ~self.gen_on & (self.n_updates >= kp.warmup)
            if kp.preserving:  # the auxiliary model must be physical (see the scalar kernel)
                sw &= self._fth[2] + self._fth[3] > 0.0
            if do is not None:
                sw &= do
            if bool(sw.any()):
                self.gen_on = self.gen_on | sw
                self._gen_any = True
                self._gen_all = bool(self.gen_on.all())
                self.xr1 = np.where(sw, self.y1, self.xr1)
                self.xr2 = np.where(sw, self.y2, self.xr2)
                self.ur1 = np.where(sw, self.u1, self.ur1)
                self.ur2 = np.where(sw, self.u2, self.ur2)
                self.xfa = np.where(sw, self.yfa, self.xfa)
                self.xfb = np.where(sw, self.yfb, self.xfb)
                self.xfc = np.where(sw, self.yfc, self.xfc)
