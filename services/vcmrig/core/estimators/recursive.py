r"""The recursive estimator: :class:`RecursiveEstimator` (RLS and RIVE, every option) and
:func:`make_estimator`.

The regression and the recursion it runs: :mod:`.regression`; the options: :mod:`.config`; the
design notes and the figures measured on simulated experiments: ``docs/ESTIMATORS.md``.

Scaling
-------
Inside the estimator positions are multiplied by ``scale`` (default 1e6, i.e. micrometres) so
that ``a`` and ``b`` have similar magnitudes (``b`` ~ 10 um/V instead of 1e-5 m/V).
:attr:`RecursiveEstimator.theta` is always SI; ``P`` is in the internal (scaled) units.

Health
------
A step that produces a non-finite ``theta``/``P`` (or a vanishing ``d``), a trace above
``trace_limit`` or, for RLS, a non-positive diagonal of ``P`` is rejected: ``P`` is reset to
``p0 I`` keeping the last good ``theta``, and the event is counted in
:attr:`RecursiveEstimator.health`.  (An IV ``P`` is the inverse of the non-symmetric
:math:`\sum z \phi^T`; its diagonal can legitimately be negative in weakly excited directions,
so the diagonal test applies to RLS only.)  Non-finite input samples are skipped and restart the
signal history.

Implementation
--------------
:meth:`RecursiveEstimator._update_generic` is the reference implementation of every option
(numpy for the regression step).  Single-rate RLS / auxiliary-model RIVE with four parameters run
in the scalar kernels of :mod:`.kernels` (the same arithmetic up to rounding;
``tests/test_estimator_kernels.py``), and
:class:`~vcmrig.core.estimators.batch.BatchEstimator` runs many such estimators at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from vcmrig.core._checks import positive as _positive
from vcmrig.core.control import PIDGains
from vcmrig.core.estimators.config import EstimatorConfig
from vcmrig.core.estimators.instruments import InstrumentController, PIDInstrumentController
from vcmrig.core.estimators.kernels import (
    STATE_FIELDS,
    KernelFn,
    KernelParams,
    initial_state,
    select_kernel,
)
from vcmrig.core.estimators.regression import lifted_theta
from vcmrig.core.model import ModelEstimate, theta_to_model, zoh_theta

__all__ = ["EstimatorHealth", "RecursiveEstimator", "make_estimator"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EstimatorHealth:
    """Snapshot of an estimator's health counters.

    Attributes
    ----------
    ok : bool
        The last regression step was accepted (no reset).
    warming_up : bool
        Still in the RLS bootstrap phase of a RIVE estimator.
    resets : int
        Covariance resets to ``p0 I`` (sum of the event counters below).
    nan_events, blowup_events, indefinite_events, singular_events : int
        Non-finite ``theta``/``P``; ``trace(P) > trace_limit``; non-positive diagonal of ``P``;
        ``|d| = |lam + phi^T P z|`` vanishing.
    rejected_samples : int
        Input samples skipped because ``y``, ``u`` or ``r`` was not finite.
    gated_samples : int
        Regression steps skipped by the motion gate.
    last_event : str
        Description of the last event ("" if none).
    """

    ok: bool
    warming_up: bool
    resets: int
    nan_events: int
    blowup_events: int
    indefinite_events: int
    singular_events: int
    rejected_samples: int
    gated_samples: int
    last_event: str


_I_NUP: Final = STATE_FIELDS.index("nup")
_I_GEN: Final = STATE_FIELDS.index("gen")
_I_FA: Final = STATE_FIELDS.index("fa1")
_I_REJ: Final = STATE_FIELDS.index("rejected")
_I_GATED: Final = STATE_FIELDS.index("gated")
_I_OK: Final = STATE_FIELDS.index("ok")
_I_EW: Final = STATE_FIELDS.index("ew")
_I_EV: Final = STATE_FIELDS.index("ev")
_I_FILLED: Final = STATE_FIELDS.index("filled")
_I_R1OK: Final = STATE_FIELDS.index("r1ok")


def _floats(x: npt.ArrayLike) -> list[float]:
    """``x`` flattened to a list of Python floats (a flat list without numpy: the live loop and
    the simulation give the estimators lists of ~20 samples)."""
    if type(x) is list:
        try:
            return list(map(float, x))
        except TypeError:  # nested: let numpy flatten it
            pass
    return np.asarray(x, dtype=float).reshape(-1).tolist()


def _length(x: npt.ArrayLike) -> int:
    """Number of elements of ``x`` once flattened (without numpy for a flat list of floats)."""
    if type(x) is list and all(type(v) is float for v in x):
        return len(x)
    return int(np.asarray(x).reshape(-1).shape[0])


def _sgn(v: float, db: float) -> float:
    return 1.0 if v > db else (-1.0 if v < -db else 0.0)


class _Hist:
    """Fixed-length history, newest first."""

    __slots__ = ("v",)

    def __init__(self, n: int) -> None:
        self.v = [0.0] * n

    def push(self, x: float) -> None:
        v = self.v
        v.insert(0, x)
        v.pop()

    def fill(self, values: Sequence[float]) -> None:
        self.v = list(values)[: len(self.v)] + self.v[len(values) :]


@dataclass
class _Counters:
    resets: int = 0
    nan: int = 0
    blowup: int = 0
    indefinite: int = 0
    singular: int = 0
    rejected: int = 0
    gated: int = 0
    last_event: str = ""
    ok: bool = True


class RecursiveEstimator:
    """RLS / RIVE estimator of ``theta = [a1, a2, b1, b2]`` (:mod:`.regression`, :mod:`.config`).

    Parameters
    ----------
    cfg : EstimatorConfig
        Configuration.
    T : float
        Fast (input) sample period [s].
    controller : InstrumentController, optional
        Controller copy for ``instrument="reference"``; default a :class:`PIDInstrumentController`
        with the ``ref_*`` gains of ``cfg``.

    Notes
    -----
    Call :meth:`update` once per sample with ``y(k)`` [m], ``u(k)`` [V] (applied over
    :math:`[t_k, t_{k+1})`) and optionally ``r(k)`` [m].  Each instance has its own state, so any
    number of estimators can run side by side on the same stream.
    """

    def __init__(
        self, cfg: EstimatorConfig, T: float, controller: InstrumentController | None = None
    ) -> None:
        self.cfg = cfg
        self.T = _positive("T", T)
        self.N = cfg.decimation
        self.Ts = self.T * self.N
        self.name = cfg.name
        self.n_params = cfg.n_params
        self._alpha = 0.0 if cfg.prefilter_tau is None else math.exp(-self.T / cfg.prefilter_tau)
        self._trace_limit = (
            cfg.trace_limit if cfg.trace_limit is not None else 100.0 * self.n_params * cfg.p0
        )
        self._iv = cfg.method == "rive"
        self._gate = cfg.motion_gate > 0
        self._gate_window = max(cfg.motion_gate, 2 * self.N + 1)
        self._need_sign = cfg.coulomb or self._gate
        self._db = cfg.coulomb_deadband * cfg.scale * self.T
        settle = 0 if cfg.prefilter_tau is None else math.ceil(5.0 * cfg.prefilter_tau / self.T)
        self._min_fill = 2 * self.N + settle
        ve = cfg.excitation_velocity * cfg.scale * self.T
        self._exc_thr = ve * ve
        self._exc_beta = math.exp(-self.T / cfg.excitation_window)
        self._kp: KernelParams | None = None
        self._fast: tuple[KernelParams, KernelFn, KernelFn] | None = None
        if cfg.fast and self.fast_path_supported(cfg):
            self._kp = KernelParams(
                lam=cfg.lam,
                p0=cfg.p0,
                alpha=self._alpha,
                scale=cfg.scale,
                db=self._db,
                integrator_layout=cfg.known_integrator,
                iv=self._iv,
                coulomb=cfg.coulomb,
                need_sign=self._need_sign,
                gate_window=self._gate_window if self._gate else 0,
                min_fill=self._min_fill,
                warmup=cfg.warmup,
                preserving=cfg.integrator_preserving,
                trace_limit=self._trace_limit,
                exc_thr=self._exc_thr,
                exc_hold=float(cfg.excitation_hold),
                exc_beta=self._exc_beta,
                ref_sign=cfg.sign_source == "reference",
            )
            # the constants and the kernels for samples without and with r, chosen once
            self._fast = (self._kp, select_kernel(self._kp, False), select_kernel(self._kp, True))
        self._ref = self._iv and cfg.instrument == "reference"
        # r is used for the friction sign only (aux/RLS): drop it when the sign comes from the model
        self._drop_r = not self._ref and cfg.sign_source == "model"
        # reference-driven copy of a PID-only loop with sign_source="model": the Coulomb
        # regressor's sign is the one of the copy's closed-loop output (it lags r as the axis
        # does), not of r.  With feedforward the axis tracks r and the reference sign is right
        # (bench_ident: with the copy's sign there m was off by 5 %, b by 47 %).
        self._ref_model_sign = self._ref and cfg.sign_source == "model" and not cfg.ref_feedforward
        self.controller: InstrumentController | None = None
        if self._ref:
            self.controller = controller or PIDInstrumentController(
                PIDGains(
                    cfg.ref_kp,
                    cfg.ref_ki,
                    cfg.ref_kd,
                    cfg.ref_d_tau,
                    "backcalc",
                    cfg.ref_kaw,
                ),
                self.T,
                cfg.ref_u_max,
                cfg.ref_feedforward,
            )
        self.reset()

    @staticmethod
    def fast_path_supported(cfg: EstimatorConfig) -> bool:
        """Whether :func:`~vcmrig.core.estimators.kernels.run_kernel4` implements ``cfg``.

        Single rate, RLS or auxiliary-model RIVE, and either the paper's layout without Coulomb
        term or the known-integrator layout with it (4 parameters).
        """
        if cfg.decimation != 1:
            return False
        if cfg.method == "rive" and cfg.instrument != "aux":
            return False
        return cfg.known_integrator == cfg.coulomb

    @property
    def uses_fast_path(self) -> bool:
        """True when updates run in the hand-unrolled kernel."""
        return self._kp is not None

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to the initial state (``theta0``, ``P = p0 I``, empty histories, zero counts)."""
        self._stale = False  # the fast kernel ran since the last _sync
        cfg, N = self.cfg, self.N
        n = self.n_params
        self._theta = np.zeros(n)
        if cfg.theta0 is not None:
            self._theta[:] = self._theta_from_si4(np.asarray(cfg.theta0, dtype=float))
        self._P = np.eye(n) * cfg.p0
        self._theta_fast = np.zeros(5)
        self._copy_KTm: tuple[float, float] | None = None
        self._update_theta_fast()
        L = 2 * N + 1
        self._yf, self._uf, self._sf = _Hist(L), _Hist(L), _Hist(L)
        self._xf, self._ufh = _Hist(L), _Hist(L)
        self._y1 = self._y2 = self._u1 = self._u2 = 0.0
        self._xr1 = self._xr2 = self._ur1 = self._ur2 = 0.0
        self._xr1f = self._ur1f = 0.0
        self._pending = 0.0
        self._s1 = 0.0
        self._run = 0
        self._r1: float | None = None
        self._filled = 0
        self._dec = 0
        self._gen_on = False
        self._n_updates = 0
        self._ew = self._wn = self._w2 = 0.0
        self._ev = self._exc = 0.0
        self._idle = 0
        self._c = _Counters()
        if self.controller is not None:
            self.controller.reset()
        self._fs: list[float] = []
        self._events: list[tuple[str, str]] = []
        if self._kp is not None:
            self._fs = initial_state(self._theta.tolist(), self.cfg.p0, self._theta_fast.tolist())

    def _sync(self) -> None:
        """Copy the fast kernel's state into the attributes used by the read-outs."""
        if not self._stale:
            return
        self._stale = False
        st = self._fs
        self._theta = np.array(st[0:4])
        self._P = np.array(st[4:20]).reshape(4, 4)
        self._n_updates = int(st[_I_NUP])
        self._gen_on = bool(st[_I_GEN])
        self._theta_fast = np.array(st[_I_FA : _I_FA + 5])
        c = self._c
        c.rejected = int(st[_I_REJ])
        c.gated = int(st[_I_GATED])
        c.ok = bool(st[_I_OK])
        self._ew, self._wn, self._w2 = st[_I_EW], st[_I_EW + 1], st[_I_EW + 2]
        self._ev, self._exc, self._idle = st[_I_EV], st[_I_EV + 1], int(st[_I_EV + 2])

    def _drain_events(self) -> None:
        c = self._c
        for kind, msg in self._events:
            setattr(c, kind, getattr(c, kind) + 1)
            c.resets += 1
            c.last_event = msg
        self._events.clear()

    def _theta_from_si4(self, th4: FloatArray) -> FloatArray:
        s = self.cfg.scale
        if self.cfg.lifted:
            me = theta_to_model(th4, self.Ts, 1.0, 1.0, 0.0)
            if not me.valid:
                return np.zeros(self.n_params)
            out = np.zeros(self.n_params)
            lt = lifted_theta(me.K, me.Tm, self.T, self.N)
            lt[1:] *= s
            out[: lt.size] = lt
            return out
        out = np.zeros(self.n_params)
        if self.cfg.known_integrator:
            out[:3] = [th4[1], th4[2] * s, th4[3] * s]
        else:
            out[:4] = [th4[0], th4[1], th4[2] * s, th4[3] * s]
        return out

    def _theta4s(self) -> list[float]:
        """``[a1, a2, b1, b2]`` in scaled units (single-rate / block-mean layouts)."""
        th = self._theta
        if self.cfg.known_integrator:
            a2 = float(th[0])
            return [-(1.0 + a2), a2, float(th[1]), float(th[2])]
        return [float(th[0]), float(th[1]), float(th[2]), float(th[3])]

    # --------------------------------------------------------------- readout
    @property
    def theta(self) -> FloatArray:
        """``[a1, a2, b1, b2]`` in SI (``b`` in m/V) at the estimator period ``Ts``."""
        self._sync()
        if self.cfg.lifted:
            K, Tm = self._lifted_KTm()
            if K is None or Tm is None:
                return np.full(4, np.nan)
            return zoh_theta(K, Tm, self.Ts)
        a1, a2, b1, b2 = self._theta4s()
        s = self.cfg.scale
        return np.array([a1, a2, b1 / s, b2 / s])

    @property
    def theta_internal(self) -> FloatArray:
        """The raw regression parameters (scaled units; lifted: ``[E, h..]``, Coulomb last)."""
        self._sync()
        return self._theta.copy()

    @property
    def P(self) -> FloatArray:
        """Covariance matrix of :attr:`theta_internal` (scaled units, copy)."""
        self._sync()
        return self._P.copy()

    @property
    def covariance_diag(self) -> FloatArray:
        """Diagonal of :attr:`P`."""
        self._sync()
        return np.diag(self._P).copy()

    @property
    def coulomb_volts(self) -> float:
        r"""Estimated Coulomb level :math:`F_{cv} = F_c/(K_a K_f)` [V] (NaN without ``coulomb``)."""
        if not self.cfg.coulomb:
            return math.nan
        self._sync()
        th = self._theta
        if self.cfg.lifted:
            bsum = float(np.sum(th[1:-1]))
        else:
            t4 = self._theta4s()
            bsum = t4[2] + t4[3]
        return float(th[-1]) / bsum if bsum > 0.0 else math.nan

    @property
    def residual_variance(self) -> float:
        """Forgetting-weighted mean square a-priori error (scaled units; NaN before any step)."""
        self._sync()
        return self._ew / self._wn if self._wn > 0.0 else math.nan

    @property
    def covariance(self) -> FloatArray:
        r"""Covariance of :attr:`theta_internal`: :math:`\sigma^2 (w_2 / w_n) P_{sym}`.

        ``P`` scaled by the residual variance :math:`\sigma^2` (:attr:`residual_variance`),
        with :math:`w_n = \sum \lambda^i`, :math:`w_2 = \sum \lambda^{2i}` (so ``sigma^2 P`` for
        ``lam = 1`` and ``sigma^2 P / (1 + lam)`` in steady state with forgetting).  For IV the
        symmetric part of ``P`` stands in for :math:`P \sum z z^T P^T`.  It assumes a white
        equation error, which the prefiltered noise is not, so it is a scale, not a confidence
        interval: measured on ``bench/bench_ident.py`` (the on-line default, 50 seeds per cell)
        the standardised error's RMS is 0.03-0.5 on most cells (sigma 2-30x too wide), yet
        the biases are not seen (``dwell_100ms`` before the default's motion gate: b -15 %,
        truth inside +-2 sigma in 0 % of the runs; with it 0.3 %, 10 of 10 runs).  A calibrated
        on-line sigma would need the kernel to carry the a-posteriori residual and lagged
        instrument-residual sums (a Newey-West sandwich, as ``clriv``).
        """
        self._sync()
        if not self._wn > 0.0:
            return np.full((self.n_params, self.n_params), np.nan)
        P = 0.5 * (self._P + self._P.T)
        return (self._ew / self._wn) * (self._w2 / self._wn) * P

    @property
    def excited(self) -> bool:
        """False while the excitation monitor holds the estimate (always True without it)."""
        self._sync()
        return self._exc_thr <= 0.0 or self._exc > 0.0

    @property
    def idle_samples(self) -> int:
        """Regression steps skipped by the excitation monitor so far."""
        self._sync()
        return self._idle

    def _physical(self, th: FloatArray, Ka: float, Kf: float, Kbemf: float) -> FloatArray:
        """``[K, Tm, m, b, Fc]`` of an internal parameter vector (NaN when not physical)."""
        saved = self._theta
        self._theta = th
        try:
            K, Tm = self._current_KTm()
            cv = self.coulomb_volts_of(th)
        finally:
            self._theta = saved
        if K is None or Tm is None:
            return np.full(5, np.nan)
        K = K / self.cfg.scale
        kk = Ka * Kf
        return np.array([K, Tm, kk * Tm / K, kk / K - kk * Kbemf, cv * kk])

    def coulomb_volts_of(self, th: FloatArray) -> float:
        """Coulomb level [V] of an internal parameter vector (NaN without ``coulomb``)."""
        if not self.cfg.coulomb:
            return math.nan
        if self.cfg.lifted:
            bsum = float(np.sum(th[1:-1]))
        else:
            bsum = float(th[-3] + th[-2]) if self.cfg.known_integrator else float(th[2] + th[3])
        return float(th[-1]) / bsum if bsum > 0.0 else math.nan

    def sigma(self, Ka: float, Kf: float, Kbemf: float) -> dict[str, float]:
        """One standard deviation of ``K, Tm, m, b`` and the Coulomb force (delta method).

        From :attr:`covariance` (``P`` scaled by the residual variance) through a numerical
        Jacobian of the map to the physical parameters; NaN when not available.
        """
        self._sync()
        th = self._theta.copy()
        C = self.covariance
        f0 = self._physical(th, Ka, Kf, Kbemf)
        keys = ("K", "Tm", "m", "b", "coulomb_force")
        if not (np.isfinite(f0[:4]).all() and np.isfinite(C).all()):
            return dict.fromkeys(keys, math.nan)
        J = np.zeros((5, th.size))
        for i in range(th.size):
            h = 1e-7 * max(abs(float(th[i])), 1e-6)
            tp, tm = th.copy(), th.copy()
            tp[i] += h
            tm[i] -= h
            J[:, i] = (self._physical(tp, Ka, Kf, Kbemf) - self._physical(tm, Ka, Kf, Kbemf)) / (
                2.0 * h
            )
        var = np.einsum("ij,jk,ik->i", J, C, J)
        sd = np.sqrt(np.where(np.isfinite(var), np.clip(var, 0.0, None), np.nan))
        return {k: float(v) for k, v in zip(keys, sd, strict=True)}

    @property
    def n_updates(self) -> int:
        """Accepted regression steps so far."""
        self._sync()
        return self._n_updates

    @property
    def health(self) -> EstimatorHealth:
        """Health counters (see :class:`EstimatorHealth`)."""
        self._sync()
        c = self._c
        return EstimatorHealth(
            ok=c.ok,
            warming_up=self._iv and self._n_updates < self.cfg.warmup,
            resets=c.resets,
            nan_events=c.nan,
            blowup_events=c.blowup,
            indefinite_events=c.indefinite,
            singular_events=c.singular,
            rejected_samples=c.rejected,
            gated_samples=c.gated,
            last_event=c.last_event,
        )

    def _lifted_KTm(self) -> tuple[float | None, float | None]:
        th = self._theta
        E = float(th[0])
        hsum = float(np.sum(th[1 : 2 * self.N + 1])) / self.cfg.scale
        if not (0.0 < E < 1.0) or not hsum > 0.0 or not math.isfinite(hsum):
            return None, None
        return hsum / (self.T * self.N * (1.0 - E)), -self.Ts / math.log(E)

    def estimate(self, Ka: float, Kf: float, Kbemf: float) -> ModelEstimate:
        """Physical interpretation (``K``, ``Tm``, ``m``, ``b``) via :func:`~model.theta_to_model`.

        Parameters
        ----------
        Ka : float
            Amplifier gain [A/V].
        Kf : float
            Force constant [N/A].
        Kbemf : float
            Back-emf constant [V s/m].
        """
        self._sync()
        if self.cfg.lifted:
            K, Tm = self._lifted_KTm()
            if K is None or Tm is None:
                E = float(self._theta[0])
                nan = math.nan
                return ModelEstimate(
                    nan, nan, nan, nan, False, f"lifted E = {E:.6g} or sum(h) invalid", nan, nan, 0
                )
            return theta_to_model(zoh_theta(K, Tm, self.Ts), self.Ts, Ka, Kf, Kbemf)
        return theta_to_model(self.theta, self.Ts, Ka, Kf, Kbemf)

    # ----------------------------------------------------------------- update
    def update(self, y: float, u: float, r: float | None = None) -> bool:
        """Process one sample; return True when a regression step was taken.

        Parameters
        ----------
        y : float
            Measured position ``y(k)`` [m].
        u : float
            Command ``u(k)`` applied over :math:`[t_k, t_{k+1})` [V].
        r : float, optional
            Reference ``r(k)`` [m] (closed loop); ``None`` = open loop.
        """
        if self._drop_r:
            r = None
        fast = self._fast
        if fast is None:
            return self._update_generic(y, u, r)
        self._stale = True
        if r is None:
            took = fast[1](self._fs, fast[0], (y,), (u,), None, self._events)
        else:
            took = fast[2](self._fs, fast[0], (y,), (u,), (r,), self._events)
        if self._events:
            self._drain_events()
        return took != 0.0

    def restart(self) -> None:
        """Declare a discontinuity: the next sample does not follow the last one.

        Call it when samples were lost (a gap in the stream): no regression may span the gap,
        since ``y(k-1)``, ``y(k-2)`` and the filter and auxiliary-model states would belong to
        samples before it. The signal histories restart on the next sample exactly as after a
        non-finite sample (the prefilter and the auxiliary model start at rest there and
        ``2 N + 5 Tf / T`` samples pass before the next step); ``theta``, ``P``, the residual
        statistics, the excitation monitor and the counters are kept (nothing is counted as
        rejected).
        """
        self._filled = 0
        self._r1 = None
        if self._fast is not None:
            self._fs[_I_FILLED] = 0.0
            self._fs[_I_R1OK] = 0.0

    def update_many(
        self, y: npt.ArrayLike, u: npt.ArrayLike, r: npt.ArrayLike | None = None
    ) -> int:
        """Process arrays of samples (same semantics as repeated :meth:`update`).

        Returns
        -------
        int
            Number of regression steps taken.
        """
        ya = _floats(y)
        ua = _floats(u)
        if len(ya) != len(ua):
            raise ValueError("y and u must have the same length")
        if self._drop_r and r is not None:
            if _length(r) != len(ya):
                raise ValueError("r must have the same length as y")
            r = None
        ra = None if r is None else _floats(r)
        if ra is not None and len(ra) != len(ya):
            raise ValueError("r must have the same length as y")
        fast = self._fast
        if fast is not None:
            self._stale = True
            kern = fast[1] if ra is None else fast[2]
            took = kern(self._fs, fast[0], ya, ua, ra, self._events)
            if self._events:
                self._drain_events()
            return int(took)
        n = 0
        if r is None:
            for yk, uk in zip(ya, ua, strict=True):
                n += self._update_generic(yk, uk, None)
        elif ra is not None:
            for yk, uk, rk in zip(ya, ua, ra, strict=True):
                n += self._update_generic(yk, uk, rk)
        return n

    def _event(self, kind: str, msg: str) -> None:
        c = self._c
        setattr(c, kind, getattr(c, kind) + 1)
        c.resets += 1
        c.ok = False
        c.last_event = f"update {self._n_updates}: {msg}"
        self._P = np.eye(self.n_params) * self.cfg.p0

    def _step(self, phi: FloatArray, z: FloatArray, target: float) -> bool:
        cfg = self.cfg
        th, P = self._theta, self._P
        with np.errstate(all="ignore"):  # overflow is detected below and handled as an event
            Pz = P @ z
            d = cfg.lam + float(phi @ Pz)
            if not (math.isfinite(d) and abs(d) > 1e-300):
                self._event("singular", f"d = {d!r}")
                return False
            eps = target - float(phi @ th)
            th_new = th + Pz * (eps / d)
            P_new = (P - np.outer(Pz, phi @ P) / d) / cfg.lam
        if not (np.isfinite(th_new).all() and np.isfinite(P_new).all()):
            self._event("nan", "non-finite theta or P")
            return False
        diag = np.diag(P_new)
        if float(np.sum(diag)) > self._trace_limit:
            self._event("blowup", f"trace(P) = {float(np.sum(diag)):.3g} > limit")
            return False
        if not self._iv and not (diag > 0.0).all():
            self._event("indefinite", "non-positive diagonal of P")
            return False
        self._theta, self._P = th_new, P_new
        self._c.ok = True
        lam = cfg.lam
        self._ew = lam * self._ew + eps * eps
        self._wn = lam * self._wn + 1.0
        self._w2 = lam * lam * self._w2 + 1.0
        return True

    def _update_theta_fast(self) -> None:
        """Fast-rate instrument model ``[a1, a2, b1, b2, c]`` (scaled) from the estimate."""
        cfg, th = self.cfg, self._theta
        if self._ref:
            self._update_copy_model()
            return
        if self.N == 1:
            tf = [*self._theta4s(), 0.0]
            if cfg.coulomb:
                tf[4] = float(th[-1])
            if cfg.integrator_preserving:
                tf[0] = -(1.0 + tf[1])
                if not (0.0 < tf[1] < 1.0 and tf[2] + tf[3] > 0.0):
                    return  # keep the last physically valid instrument model
            self._theta_fast[:] = tf
            return
        if cfg.lifted:
            K, Tm = self._lifted_KTm()
            bsum = float(np.sum(th[1 : 2 * self.N + 1]))
        else:
            me = theta_to_model(self.theta, self.Ts, 1.0, 1.0, 0.0)
            K, Tm = (me.K, me.Tm) if me.valid else (None, None)
            t4 = self._theta4s()
            bsum = t4[2] + t4[3]
        if K is None or Tm is None:
            return
        fast = zoh_theta(K * cfg.scale, Tm, self.T)
        c = 0.0
        if cfg.coulomb and bsum > 0.0:
            c = float(fast[2] + fast[3]) * float(th[-1]) / bsum
        self._theta_fast[:] = [*fast.tolist(), c]

    def _current_KTm(self) -> tuple[float | None, float | None]:
        """``(K, Tm)`` of the current estimate (K in scaled units), ``None`` if not physical."""
        if self.cfg.lifted:
            K, Tm = self._lifted_KTm()
            return (None, None) if K is None or Tm is None else (K * self.cfg.scale, Tm)
        _, a2, b1, b2 = self._theta4s()
        if not (0.0 < a2 < 1.0 and b1 + b2 > 0.0):
            return None, None
        return (b1 + b2) / (self.Ts * (1.0 - a2)), -self.Ts / math.log(a2)

    def _update_copy_model(self) -> None:
        """Reference mode: the copy simulates a smoothed, always-physical ``(K, Tm)`` model."""
        K, Tm = self._current_KTm()
        if K is None or Tm is None:
            return
        if self._copy_KTm is None:
            lk, lt = math.log(K), math.log(Tm)
        else:
            g = self.cfg.ref_model_gain
            lk0, lt0 = self._copy_KTm
            lk = lk0 + g * (math.log(K) - lk0)
            lt = lt0 + g * (math.log(Tm) - lt0)
        self._copy_KTm = (lk, lt)
        fast = zoh_theta(math.exp(lk), math.exp(lt), self.T)
        self._theta_fast[:] = [*fast.tolist(), 0.0]

    def _update_generic(self, y: float, u: float, r: float | None) -> bool:
        """Reference implementation of one sample (all configurations)."""
        cfg = self.cfg
        if not (math.isfinite(y) and math.isfinite(u) and (r is None or math.isfinite(r))):
            self._c.rejected += 1
            self._filled = 0
            self._r1 = None
            return False
        s = cfg.scale
        ys = y * s
        a = self._alpha
        b = 1.0 - a
        first = self._filled == 0
        if first:
            # filter state = "at rest before this sample": exact when it was; otherwise the
            # start-up transient is skipped (``_settle`` samples)
            yf, uf = ys, (b * u if self._alpha > 0.0 else u)
            self._y1 = self._y2 = ys
            self._u1 = self._u2 = u
        else:
            yf = a * self._yf.v[0] + b * ys
            uf = a * self._uf.v[0] + b * u
        # sign of the velocity over [t_{k-1}, t_k]: s(k-1)
        sk = 0.0
        gen = self._gen_on and not first
        if gen:
            fa1, fa2, fb1, fb2, fc = self._theta_fast.tolist()
            if self._ref and r is not None:
                fc = 0.0  # closed-loop copy: linear model, no Coulomb compensation either
            # a-priori model output with the previous friction sign (exact when it persists)
            xp = (
                -fa1 * self._xr1
                - fa2 * self._xr2
                + fb1 * self._ur1
                + fb2 * self._ur2
                - fc * self._s1
            )
        if self._need_sign and not first:
            db = self._db
            if r is not None and self._r1 is not None and not (gen and self._ref_model_sign):
                sk = _sgn((r - self._r1) * s, db)
            elif gen:
                sk = _sgn(xp - self._xr1, db)
            else:
                sk = _sgn(ys - self._y1, db)
        sf = sk if first else a * self._sf.v[0] + b * sk
        # instrument generator (fast rate, a-priori model)
        xf = ufh = 0.0
        if self._gen_on:
            if first:  # after a gap: re-anchor on the data
                self._xr1 = self._xr2 = ys
                self._ur1 = self._ur2 = u
                xf, ufh = yf, uf
            else:
                xr = xp - fc * 0.5 * (sk - self._s1)
                if self._ref and r is not None and self.controller is not None:
                    ur = self._pending
                    self._pending = self.controller.step(r, xr / s)
                else:
                    ur = u
                xf = a * self._xf.v[0] + b * xr
                ufh = a * self._ufh.v[0] + b * ur
                self._xr2, self._xr1 = self._xr1, xr
                self._ur2, self._ur1 = self._ur1, ur
        if sk == 0.0:
            self._run = 0
        elif sk == self._s1:
            self._run += 1
        else:
            self._run = 1
        self._s1 = sk
        self._yf.push(yf)
        self._uf.push(uf)
        self._sf.push(sf)
        self._xf.push(xf)
        self._ufh.push(ufh)
        self._y2, self._y1 = self._y1, ys
        self._u2, self._u1 = self._u1, u
        self._r1 = r
        self._filled += 1
        if self._exc_thr > 0.0 and self._filled > 1:
            dv = self._yf.v[0] - self._yf.v[1]
            self._ev = self._exc_beta * self._ev + (1.0 - self._exc_beta) * dv * dv
            if self._ev > self._exc_thr:
                self._exc = float(cfg.excitation_hold)
            elif self._exc > 0.0:
                self._exc -= 1.0
        N = self.N
        if self._filled > self._min_fill:
            self._dec += 1
            if self._dec >= N:
                self._dec = 0
                if self._gate and self._run < self._gate_window:
                    self._c.gated += 1
                    return False
                if self._exc_thr > 0.0 and self._exc <= 0.0:
                    self._idle += 1
                    if self._gen_on and not self._ref:
                        self._xr1, self._xr2 = self._y1, self._y2
                        self._xf.fill(self._yf.v)
                    return False
                return self._regress()
        return False

    def _vectors(self, yh: list[float], uh: list[float], sh: list[float]) -> FloatArray:
        """Regressor-like vector from (filtered) y, u, s histories (newest first)."""
        cfg, N = self.cfg, self.N
        out = np.empty(self.n_params)
        if cfg.lifted:
            out[0] = yh[N] - yh[2 * N]
            out[1 : 2 * N + 1] = uh[1 : 2 * N + 1]
            if cfg.coulomb:
                out[-1] = -sum(sh[: 2 * N]) / (2 * N)
            return out
        if cfg.known_integrator:
            out[0] = yh[N] - yh[2 * N]
            i = 1
        else:
            out[0] = -yh[N]
            out[1] = -yh[2 * N]
            i = 2
        out[i] = sum(uh[1 : N + 1]) / N
        out[i + 1] = sum(uh[N + 1 : 2 * N + 1]) / N
        if cfg.coulomb:
            out[i + 2] = -0.5 * (sum(sh[:N]) + sum(sh[N : 2 * N])) / N
        return out

    def _regress(self) -> bool:
        cfg, N = self.cfg, self.N
        yh = self._yf.v
        phi = self._vectors(yh, self._uf.v, self._sf.v)
        target = yh[0] - yh[N] if (cfg.lifted or cfg.known_integrator) else yh[0]
        z = self._vectors(self._xf.v, self._ufh.v, self._sf.v) if self._gen_on else phi
        ok = self._step(phi, z, target)
        if ok:
            self._n_updates += 1
        self._update_theta_fast()
        if self._iv:
            if not self._gen_on and self._n_updates >= cfg.warmup and self._model_ready():
                self._start_generator()
            if self._ref and self.controller is not None and ok:
                self._push_model_to_controller()
        return ok

    def _model_ready(self) -> bool:
        """The instrument model can take over from the RLS warm-up.

        An integrator-preserving (or reference-driven, or dual-rate) instrument model is only
        ever set from a physical estimate (or ``theta0``); until one was seen it is the zero model,
        whose output is constant: its instruments are zero and its velocity sign is 0, so with
        the motion gate no regression step would ever be taken again (a deadlock seen with
        ``warmup = 0``).  The warm-up then goes on until the model is physical.  (The free
        auxiliary model of the paper is the raw estimate and takes over after ``warmup`` steps.)
        """
        tf = self._theta_fast
        return not self.cfg.integrator_preserving or float(tf[2] + tf[3]) > 0.0

    def _push_model_to_controller(self) -> None:
        if self.controller is None:
            return
        if self._copy_KTm is not None:
            lk, lt = self._copy_KTm
            self.controller.set_model(math.exp(lk) / self.cfg.scale, math.exp(lt))

    def _start_generator(self) -> None:
        """Switch from the RLS bootstrap to IV: anchor the instrument model on the data."""
        self._gen_on = True
        self._xr1, self._xr2 = self._y1, self._y2
        self._ur1, self._ur2 = self._u1, self._u2
        self._xf.fill(self._yf.v)
        self._ufh.fill(self._uf.v)
        if self.controller is not None:
            self.controller.reset()
            self._push_model_to_controller()
            r = self._r1 if self._r1 is not None else self._y1 / self.cfg.scale
            self._pending = self.controller.step(r, self._y1 / self.cfg.scale)


def make_estimator(
    cfg: EstimatorConfig, T: float, controller: InstrumentController | None = None
) -> RecursiveEstimator:
    """Create an estimator for sample period ``T`` [s] (fast path when supported).

    Parameters
    ----------
    cfg : EstimatorConfig
        Configuration.
    T : float
        Fast sample period [s].
    controller : InstrumentController, optional
        Controller copy for reference-driven instruments.
    """
    return RecursiveEstimator(cfg, T, controller)
