r"""Voice-coil manipulator emulator physics.

Equation of motion (position ``x`` [m], velocity ``v`` [m/s]):

.. math::

    m \dot v = K_a K_f (u_{sat} - K_{bemf} v) - b v - F_{fr}(v) + F_{dist}(t)
             = F_{ext} - c\, v - F_{fr}(v), \qquad \dot x = v,

with :math:`F_{ext} = K_a K_f u_{sat} + F_{dist}` [N] and total damping
:math:`c = b + K_a K_f K_{bemf}` [N s/m].  Friction :math:`F_{fr}` is Coulomb friction with
static friction (stiction):

* moving (:math:`v > 0`): :math:`F_{fr} = F_{c+}`; moving (:math:`v < 0`): :math:`F_{fr} = -F_{c-}`;
* at rest (:math:`v = 0`): the mass sticks while :math:`-F_{s-} < F_{ext} < F_{s+}` (breakaway
  levels :math:`F_{s\pm} \ge F_{c\pm}`), otherwise it breaks away in the direction of
  :math:`F_{ext}` with kinetic friction :math:`F_{c\pm}`.

Integration is *exact* (closed form, no discretisation error): within one sample period the command
``u`` (zero-order hold), the disturbance and the parameters are constant, so between velocity zero
crossings the velocity ODE :math:`\dot v = (F - c v)/m` with constant :math:`F` has the solution

.. math::

    v(t) = v_\infty + (v_0 - v_\infty) e^{-t/\tau}, \quad
    x(t) = x_0 + v_\infty t + (v_0 - v_\infty)\, \tau (1 - e^{-t/\tau}), \quad
    \tau = m/c,\; v_\infty = F/c.

If the velocity would change sign inside the period, the crossing time
:math:`t^* = \tau \ln(1 - v_0/v_\infty)` is located analytically, the state is advanced to it with
``v = 0`` exactly, and the stick/break-away test decides what happens for the rest of the period.
There is therefore no chattering and the whole period costs a single closed-form update in the
common case.  With zero friction, the sampled positions equal the ZOH difference equation of
:func:`vcmrig.core.model.zoh_theta` to rounding error.

Hard end stops clamp the position and zero the velocity (perfectly inelastic contact).  An impact is
detected at the sample boundary and then localised by re-integrating that period in ``substeps``
exact sub-steps of ``T/substeps``.

Sample timing (docs/CONTRACTS.md): :meth:`VoiceCoilPlant.measure` returns ``y(k)`` at
``t_k = k T``; :meth:`VoiceCoilPlant.advance` applies ``u(k)`` over ``[t_k, t_{k+1})``.

Pure module: numpy and math only; randomness comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np

from vcmrig.core._checks import finite as _finite
from vcmrig.core._checks import nonnegative as _nonnegative
from vcmrig.core._checks import positive as _positive
from vcmrig.core.bounds import BOUNDS, time_constant_reason
from vcmrig.core.model import physical_to_KTm

__all__ = [
    "Disturbance",
    "FrictionRamp",
    "MassStep",
    "NoiseKind",
    "PlantParams",
    "PlantTruth",
    "ScheduleEvent",
    "VoiceCoilPlant",
]

NoiseKind: TypeAlias = Literal["none", "white", "ar1"]
_NOISE_CODES: dict[str, int] = {"none": 0, "white": 1, "ar1": 2}
_NORMAL_BLOCK = 1024


def _scaled_breakaway(old_fc: float, old_bk: float, new_fc: float) -> float:
    """Breakaway level [N] after Coulomb changes ``old_fc -> new_fc``: keep the ratio ``bk/fc``.

    When the old Coulomb level is zero the ratio is undefined; the old breakaway is kept, raised to
    ``new_fc`` if necessary so that breakaway >= Coulomb always holds.
    """
    if old_fc > 0.0:
        return new_fc * (old_bk / old_fc)
    return max(old_bk, new_fc)


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Nominal parameters of the emulated voice-coil axis.

    Attributes
    ----------
    m : float
        Moving mass [kg], > 0.
    b : float
        Viscous friction coefficient [N s/m], >= 0.
    Ka : float
        Amplifier (transconductance) gain [A/V], > 0.
    Kf : float
        Force constant [N/A], > 0.
    Kbemf : float
        Back-emf constant [V s/m], >= 0.  ``b + Ka*Kf*Kbemf`` must be > 0.
    coulomb_pos, coulomb_neg : float
        Kinetic Coulomb friction [N] opposing motion for ``v > 0`` / ``v < 0``, >= 0.
    breakaway_pos, breakaway_neg : float
        Static (breakaway) force [N] needed to start moving in the positive / negative direction,
        ``>= coulomb_pos`` / ``>= coulomb_neg``.
    u_max : float
        Command saturation [V], > 0: the applied command is clipped to ``[-u_max, u_max]``.
    T : float
        Sample period [s], > 0.
    substeps : int
        Number of exact sub-steps used to localise an end-stop impact inside a period, >= 1.
        (Friction and linear dynamics are integrated exactly regardless of this value.)
    x_min, x_max : float
        Hard end stops [m], ``x_min < x_max``; ``-inf``/``inf`` disables a stop.
    encoder_resolution : float
        Encoder quantisation step [m], >= 0 (0 = no quantisation).
    noise_kind : {"none", "white", "ar1"}
        Measurement noise process added to the true position before quantisation.
    noise_sigma : float
        Standard deviation of the noise process [m], >= 0 (for ``"ar1"``: the stationary std).
    ar1_pole : float
        Pole ``p`` of the AR(1) noise ``n(k) = p n(k-1) + sqrt(1-p^2) sigma w(k)``, ``-1 < p < 1``.
    x0 : float
        Initial position [m], within ``[x_min, x_max]``; the initial velocity is 0.
    """

    m: float = 0.5
    b: float = 5.0
    Ka: float = 1.0
    Kf: float = 10.0
    Kbemf: float = 10.0
    coulomb_pos: float = 0.3
    coulomb_neg: float = 0.3
    breakaway_pos: float = 0.36
    breakaway_neg: float = 0.36
    u_max: float = 10.0
    T: float = 1e-3
    substeps: int = 10
    x_min: float = -0.025
    x_max: float = 0.025
    encoder_resolution: float = 1e-6
    noise_kind: NoiseKind = "none"
    noise_sigma: float = 0.0
    ar1_pole: float = 0.9
    x0: float = 0.0

    def __post_init__(self) -> None:
        # physical bounds (vcmrig.core.bounds): no degenerate mass, gain or time constant
        for name, key in (
            ("m", "mass"),
            ("b", "viscous"),
            ("Ka", "amp_gain"),
            ("Kf", "force_constant"),
            ("Kbemf", "bemf"),
            ("coulomb_pos", "coulomb"),
            ("coulomb_neg", "coulomb"),
            ("breakaway_pos", "breakaway"),
            ("breakaway_neg", "breakaway"),
            ("u_max", "u_max"),
            ("T", "period"),
            ("encoder_resolution", "encoder_resolution"),
            ("noise_sigma", "noise_sigma"),
        ):
            BOUNDS[key].check(name, getattr(self, name))
        if not self.b + self.Ka * self.Kf * self.Kbemf > 0.0:
            raise ValueError("b, Kbemf: total damping b + Ka*Kf*Kbemf must be > 0")
        why = time_constant_reason(self.m, self.b + self.Ka * self.Kf * self.Kbemf)
        if why:
            raise ValueError(why)
        _nonnegative("coulomb_pos", self.coulomb_pos)
        _nonnegative("coulomb_neg", self.coulomb_neg)
        _nonnegative("breakaway_pos", self.breakaway_pos)
        _nonnegative("breakaway_neg", self.breakaway_neg)
        if self.breakaway_pos < self.coulomb_pos:
            raise ValueError(
                f"breakaway_pos ({self.breakaway_pos}) must be >= coulomb_pos ({self.coulomb_pos})"
            )
        if self.breakaway_neg < self.coulomb_neg:
            raise ValueError(
                f"breakaway_neg ({self.breakaway_neg}) must be >= coulomb_neg ({self.coulomb_neg})"
            )
        _positive("u_max", self.u_max)
        _positive("T", self.T)
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int | np.integer):
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        for name in ("x_min", "x_max", "x0"):
            if math.isnan(float(getattr(self, name))):
                raise ValueError(f"{name} must not be NaN")
        if not self.x_min < self.x_max:
            raise ValueError(f"x_min ({self.x_min}) must be < x_max ({self.x_max})")
        _finite("x0", self.x0)
        if not self.x_min <= self.x0 <= self.x_max:
            raise ValueError(f"x0 ({self.x0}) must lie within [x_min, x_max]")
        _nonnegative("encoder_resolution", self.encoder_resolution)
        if self.noise_kind not in _NOISE_CODES:
            raise ValueError(
                f"noise_kind must be one of {sorted(_NOISE_CODES)}, got {self.noise_kind!r}"
            )
        _nonnegative("noise_sigma", self.noise_sigma)
        p = _finite("ar1_pole", self.ar1_pole)
        if not -1.0 < p < 1.0:
            raise ValueError(f"ar1_pole must satisfy -1 < ar1_pole < 1, got {self.ar1_pole!r}")

    @property
    def c(self) -> float:
        """Total damping :math:`c = b + K_a K_f K_{bemf}` [N s/m]."""
        return self.b + self.Ka * self.Kf * self.Kbemf

    @property
    def K(self) -> float:
        """Model velocity gain :math:`K = K_a K_f / c` [m/(V s)]."""
        return physical_to_KTm(self.m, self.b, self.Ka, self.Kf, self.Kbemf)[0]

    @property
    def Tm(self) -> float:
        """Model time constant :math:`T_m = m / c` [s]."""
        return physical_to_KTm(self.m, self.b, self.Ka, self.Kf, self.Kbemf)[1]

    @property
    def coulomb(self) -> float:
        """Mean Coulomb level :math:`(F_{c+} + F_{c-})/2` [N]."""
        return 0.5 * (self.coulomb_pos + self.coulomb_neg)


@dataclass(frozen=True, slots=True)
class MassStep:
    """Step change of the moving mass (payload pick-up / drop) at time ``t``.

    Attributes
    ----------
    t : float
        Time [s] >= 0; applied from the first sample ``k`` with ``k T >= t``.
    m : float
        New moving mass [kg], > 0.
    """

    t: float
    m: float

    def __post_init__(self) -> None:
        _nonnegative("t", self.t)
        BOUNDS["mass"].check("m", self.m)


@dataclass(frozen=True, slots=True)
class FrictionRamp:
    """Linear drift of the friction parameters between ``t_start`` and ``t_end``.

    The values in effect when the ramp starts are interpolated linearly, sample by sample, to the
    end values (reached at the first sample ``k`` with ``k T >= t_end``).  ``None`` leaves a
    parameter alone.  Breakaway levels follow the Coulomb levels keeping their ratio.  While a ramp
    is active it overrides runtime setters of the parameters it drives.

    Attributes
    ----------
    t_start, t_end : float
        Ramp start and end times [s], ``0 <= t_start <= t_end`` (equal: a step).
    b_end : float or None
        Final viscous friction [N s/m], >= 0.
    coulomb_end : float or None
        Final positive-direction Coulomb level [N], >= 0 (also the negative one unless
        ``coulomb_neg_end`` is given).
    coulomb_neg_end : float or None
        Final negative-direction Coulomb level [N], >= 0.
    """

    t_start: float
    t_end: float
    b_end: float | None = None
    coulomb_end: float | None = None
    coulomb_neg_end: float | None = None

    def __post_init__(self) -> None:
        _nonnegative("t_start", self.t_start)
        _nonnegative("t_end", self.t_end)
        if self.t_end < self.t_start:
            raise ValueError(f"t_end ({self.t_end}) must be >= t_start ({self.t_start})")
        if self.b_end is None and self.coulomb_end is None and self.coulomb_neg_end is None:
            raise ValueError("b_end, coulomb_end: a FrictionRamp must change at least one value")
        if self.b_end is not None:
            BOUNDS["viscous"].check("b_end", self.b_end)
        if self.coulomb_end is not None:
            BOUNDS["coulomb"].check("coulomb_end", self.coulomb_end)
        if self.coulomb_neg_end is not None:
            BOUNDS["coulomb"].check("coulomb_neg_end", self.coulomb_neg_end)


@dataclass(frozen=True, slots=True)
class Disturbance:
    """External force acting on the mass for ``t_start <= t_k < t_end``.

    Attributes
    ----------
    t_start : float
        Start time [s], >= 0.
    t_end : float
        End time [s], > ``t_start`` (may be ``inf``: permanent).
    force : float
        Force [N] (positive pushes towards ``+x``); overlapping disturbances add.
    """

    t_start: float
    t_end: float
    force: float

    def __post_init__(self) -> None:
        _nonnegative("t_start", self.t_start)
        if math.isnan(float(self.t_end)) or not self.t_end > self.t_start:
            raise ValueError(f"t_end ({self.t_end}) must be > t_start ({self.t_start})")
        BOUNDS["disturbance"].check("force", self.force)


ScheduleEvent: TypeAlias = MassStep | FrictionRamp | Disturbance


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """Ground truth of the emulator at the current sample (for tests, logging, scoring).

    Attributes
    ----------
    m : float
        Moving mass [kg].
    b : float
        Viscous friction coefficient [N s/m].
    coulomb : float
        Mean Coulomb level [N] (see ``coulomb_pos``/``coulomb_neg`` for the two directions).
    K : float
        Model velocity gain [m/(V s)].
    Tm : float
        Model time constant [s].
    position : float
        True position ``x(t_k)`` [m] (no noise, no quantisation).
    velocity : float
        True velocity ``v(t_k)`` [m/s].
    at_end_stop : bool
        True when the mass rests against an end stop.
    coulomb_pos, coulomb_neg : float
        Kinetic Coulomb levels for positive / negative motion [N].
    breakaway_pos, breakaway_neg : float
        Breakaway (static) levels [N].
    disturbance : float
        External force acting over the coming period [N].
    k : int
        Sample index.
    t : float
        Sample time ``k T`` [s].
    end_stop_hits : int
        Number of end-stop impacts so far.
    """

    m: float
    b: float
    coulomb: float
    K: float
    Tm: float
    position: float
    velocity: float
    at_end_stop: bool
    coulomb_pos: float
    coulomb_neg: float
    breakaway_pos: float
    breakaway_neg: float
    disturbance: float
    k: int
    t: float
    end_stop_hits: int

    @property
    def Fc(self) -> float:
        """Alias of :attr:`coulomb` [N] (name used in docs/CONTRACTS.md)."""
        return self.coulomb


def _sample_index(t: float, T: float) -> int:
    """First sample index ``k`` with ``k T >= t`` (tolerant to rounding of ``t/T``)."""
    return max(0, math.ceil(t / T - 1e-6))


@dataclass(slots=True)
class _ActiveRamp:
    k0: int
    k1: int
    b0: float
    b1: float | None
    fcp0: float
    fcp1: float | None
    fcn0: float
    fcn1: float | None
    bkp0: float
    bkn0: float


class VoiceCoilPlant:
    """Sampled voice-coil emulator (see the module docstring for the physics).

    Parameters
    ----------
    params : PlantParams
        Initial parameters.
    rng : numpy.random.Generator
        Source of measurement noise.  The same seed and the same call sequence give identical
        samples.  Normal deviates are drawn in blocks of 1024.
    schedule : sequence of ScheduleEvent
        Parameter changes (:class:`MassStep`, :class:`FrictionRamp`, :class:`Disturbance`) applied
        at the first sample at or after their time.

    Notes
    -----
    Per-sample cost is a handful of float operations (plain Python floats, precomputed
    exponentials); constants are recomputed only when a parameter changes.  Runtime setters take
    effect for the next :meth:`advance`; a value already returned by :meth:`measure` for the current
    sample is not changed.
    """

    __slots__ = (
        "_Ka",
        "_Kbemf",
        "_Kf",
        "_T",
        "_active_dist",
        "_ar1_pole",
        "_ar1_scale",
        "_b",
        "_bk_neg",
        "_bk_pos",
        "_buf",
        "_bufi",
        "_c",
        "_eS",
        "_eT",
        "_fc_neg",
        "_fc_pos",
        "_fdist",
        "_fdist_sched",
        "_fdist_user",
        "_gS",
        "_gT",
        "_hS",
        "_inv_c",
        "_k",
        "_kakf",
        "_m",
        "_next_sched_k",
        "_noise_code",
        "_noise_k",
        "_noise_kind",
        "_noise_sigma",
        "_noise_z",
        "_params",
        "_pending",
        "_ramps",
        "_res",
        "_rng",
        "_saturated",
        "_stop_hits",
        "_substeps",
        "_tau",
        "_u_applied",
        "_u_max",
        "_v",
        "_x",
        "_x_max",
        "_x_min",
        "_y",
        "_y_k",
    )

    def __init__(
        self,
        params: PlantParams,
        rng: np.random.Generator,
        schedule: Sequence[ScheduleEvent] = (),
    ) -> None:
        if not isinstance(params, PlantParams):
            raise TypeError(f"params must be a PlantParams, got {type(params).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._params = params
        self._rng = rng
        self._T = float(params.T)
        self._m = float(params.m)
        self._b = float(params.b)
        self._Ka = float(params.Ka)
        self._Kf = float(params.Kf)
        self._Kbemf = float(params.Kbemf)
        self._kakf = self._Ka * self._Kf
        self._fc_pos = float(params.coulomb_pos)
        self._fc_neg = float(params.coulomb_neg)
        self._bk_pos = float(params.breakaway_pos)
        self._bk_neg = float(params.breakaway_neg)
        self._u_max = float(params.u_max)
        self._substeps = int(params.substeps)
        self._x_min = float(params.x_min)
        self._x_max = float(params.x_max)
        self._res = float(params.encoder_resolution)
        self._noise_kind: NoiseKind = params.noise_kind
        self._noise_code = _NOISE_CODES[params.noise_kind]
        self._noise_sigma = float(params.noise_sigma)
        self._ar1_pole = float(params.ar1_pole)
        self._ar1_scale = math.sqrt(1.0 - self._ar1_pole * self._ar1_pole)
        self._noise_z = 0.0
        self._noise_k = -1  # sample index of _noise_z; -1: AR(1) state not initialised
        self._buf: list[float] = []
        self._bufi = 0
        self._x = float(params.x0)
        self._v = 0.0
        self._k = 0
        self._u_applied = 0.0
        self._saturated = False
        self._stop_hits = 0
        self._y = 0.0
        self._y_k = -1
        self._fdist_sched = 0.0
        self._fdist_user = 0.0
        self._fdist = 0.0
        # constants set by _recompute
        self._c = self._inv_c = self._tau = 0.0
        self._eT = self._gT = self._hS = self._eS = self._gS = 0.0
        self._recompute()
        # schedule: pending (k_start, order, event); active ramps; active disturbances (k_end, f)
        pending: list[tuple[int, int, ScheduleEvent]] = []
        for i, ev in enumerate(schedule):
            if isinstance(ev, MassStep):
                why = time_constant_reason(ev.m, self._c)
                if why:
                    raise ValueError(f"schedule[{i}]: {why}")
                pending.append((_sample_index(ev.t, self._T), i, ev))
            elif isinstance(ev, FrictionRamp | Disturbance):
                pending.append((_sample_index(ev.t_start, self._T), i, ev))
            else:
                raise TypeError(f"schedule[{i}] is not a ScheduleEvent: {ev!r}")
        pending.sort(key=lambda item: (item[0], item[1]))
        self._pending = pending
        self._ramps: list[_ActiveRamp] = []
        self._active_dist: list[tuple[float, float]] = []
        self._next_sched_k: float = 0.0  # next sample index with schedule work (or inf)
        self._apply_schedule()

    # ------------------------------------------------------------------ constants
    def _recompute(self) -> None:
        """Recompute damping, time constant and the exact-step exponentials."""
        c = self._b + self._kakf * self._Kbemf
        self._c = c
        self._inv_c = 1.0 / c
        tau = self._m / c
        self._tau = tau
        T = self._T
        em1 = math.expm1(-T / tau)
        self._eT = em1 + 1.0  # exp(-T/tau)
        self._gT = -tau * em1  # tau (1 - exp(-T/tau))
        hS = T / self._substeps
        em1s = math.expm1(-hS / tau)
        self._hS = hS
        self._eS = em1s + 1.0
        self._gS = -tau * em1s

    # ------------------------------------------------------------------ schedule
    def _apply_schedule(self) -> None:
        """Apply scheduled events due at the current sample ``k`` (called when ``k`` changes)."""
        k = self._k
        changed = False
        pending = self._pending
        while pending and pending[0][0] <= k:
            _, _, ev = pending.pop(0)
            if isinstance(ev, MassStep):
                self._m = float(ev.m)
                changed = True
            elif isinstance(ev, FrictionRamp):
                self._ramps.append(
                    _ActiveRamp(
                        k0=k,
                        k1=max(k, _sample_index(ev.t_end, self._T)),
                        b0=self._b,
                        b1=ev.b_end,
                        fcp0=self._fc_pos,
                        fcp1=ev.coulomb_end,
                        fcn0=self._fc_neg,
                        fcn1=ev.coulomb_neg_end
                        if ev.coulomb_neg_end is not None
                        else ev.coulomb_end,
                        bkp0=self._bk_pos,
                        bkn0=self._bk_neg,
                    )
                )
            else:
                k_end = _sample_index(ev.t_end, self._T) if math.isfinite(ev.t_end) else math.inf
                self._active_dist.append((float(k_end), float(ev.force)))
        if self._ramps:
            still: list[_ActiveRamp] = []
            for r in self._ramps:
                frac = 1.0 if r.k1 <= r.k0 else min(1.0, (k - r.k0) / (r.k1 - r.k0))
                if r.b1 is not None:
                    self._b = r.b0 + (r.b1 - r.b0) * frac
                if r.fcp1 is not None:
                    fc = r.fcp0 + (r.fcp1 - r.fcp0) * frac
                    self._bk_pos = _scaled_breakaway(r.fcp0, r.bkp0, fc)
                    self._fc_pos = fc
                if r.fcn1 is not None:
                    fc = r.fcn0 + (r.fcn1 - r.fcn0) * frac
                    self._bk_neg = _scaled_breakaway(r.fcn0, r.bkn0, fc)
                    self._fc_neg = fc
                if frac < 1.0:
                    still.append(r)
            self._ramps = still
            changed = True
        self._active_dist = [(ke, f) for (ke, f) in self._active_dist if k < ke]
        self._fdist_sched = math.fsum(f for _, f in self._active_dist)
        self._fdist = self._fdist_sched + self._fdist_user
        if changed:
            self._recompute()
        nxt = math.inf
        if pending:
            nxt = float(pending[0][0])
        if self._ramps:
            nxt = min(nxt, float(k + 1))
        for ke, _ in self._active_dist:
            nxt = min(nxt, ke)
        self._next_sched_k = nxt

    # ------------------------------------------------------------------ integration
    def _segment(
        self, x: float, v: float, fext: float, h: float, eh: float, gh: float
    ) -> tuple[float, float]:
        """Advance ``(x, v)`` exactly over ``h`` [s] with constant external force ``fext`` [N].

        ``eh = exp(-h/tau)`` and ``gh = tau (1 - eh)`` are passed in (precomputed for the usual
        step lengths).  Handles stiction, break-away and velocity zero crossings.
        """
        if v == 0.0:
            if fext >= self._bk_pos and fext > 0.0:
                f = fext - self._fc_pos
            elif fext <= -self._bk_neg and fext < 0.0:
                f = fext + self._fc_neg
            else:
                return x, 0.0  # stuck: static friction balances the applied force
            vinf = f * self._inv_c  # same sign as the motion (or 0): no crossing from rest
            return x + vinf * h - vinf * gh, vinf - vinf * eh
        f = fext - self._fc_pos if v > 0.0 else fext + self._fc_neg
        vinf = f * self._inv_c
        v1 = vinf + (v - vinf) * eh
        if (v1 > 0.0) if v > 0.0 else (v1 < 0.0):
            return x + vinf * h + (v - vinf) * gh, v1
        # velocity reaches zero inside the step at t*: exp(-t*/tau) = vinf / (vinf - v) = 1 + r
        tau = self._tau
        r = v / (vinf - v)  # in (-1, 0) for a genuine crossing
        tstar = -tau * math.log1p(r) if r > -1.0 else h
        if not tstar < h:  # rounding: v1 is ~0 but the crossing is not inside the step
            tstar = h
            r = math.expm1(-h / tau)
        x = x + vinf * tstar - (v - vinf) * tau * r
        rest = h - tstar
        if rest <= 0.0:
            return x, 0.0
        em1 = math.expm1(-rest / tau)
        return self._segment(x, 0.0, fext, rest, em1 + 1.0, -tau * em1)

    def _period_with_stops(self, x: float, v: float, fext: float) -> tuple[float, float]:
        """Integrate one period in ``substeps`` exact sub-steps, clamping at the end stops."""
        xmax = self._x_max
        xmin = self._x_min
        hS, eS, gS = self._hS, self._eS, self._gS
        for _ in range(self._substeps):
            if v == 0.0 and ((x >= xmax and fext >= 0.0) or (x <= xmin and fext <= 0.0)):
                return x, 0.0  # pinned against the stop for the rest of the period
            x, v = self._segment(x, v, fext, hS, eS, gS)
            if x > xmax:
                x, v = xmax, 0.0
                self._stop_hits += 1
            elif x < xmin:
                x, v = xmin, 0.0
                self._stop_hits += 1
        return x, v

    def advance(self, u: float) -> None:
        """Apply command ``u`` [V] over ``[t_k, t_{k+1})`` and move to sample ``k + 1``.

        Parameters
        ----------
        u : float
            Commanded amplifier input [V]; saturated to ``[-u_max, u_max]``
            (see :attr:`applied_command`, :attr:`saturated`).

        Raises
        ------
        ValueError
            If ``u`` is NaN or infinite (the state is left unchanged).
        """
        u = float(u)
        if not math.isfinite(u):
            raise ValueError(f"command u must be finite, got {u!r}")
        um = self._u_max
        if u > um:
            u = um
            self._saturated = True
        elif u < -um:
            u = -um
            self._saturated = True
        else:
            self._saturated = False
        self._u_applied = u
        fext = self._kakf * u + self._fdist
        x = self._x
        v = self._v
        eT = self._eT
        # fast path: moving, no zero crossing in this period
        if v > 0.0:
            vinf = (fext - self._fc_pos) * self._inv_c
            v1 = vinf + (v - vinf) * eT
            if v1 > 0.0:
                x1 = x + vinf * self._T + (v - vinf) * self._gT
            else:
                x1, v1 = self._segment(x, v, fext, self._T, eT, self._gT)
        elif v < 0.0:
            vinf = (fext + self._fc_neg) * self._inv_c
            v1 = vinf + (v - vinf) * eT
            if v1 < 0.0:
                x1 = x + vinf * self._T + (v - vinf) * self._gT
            else:
                x1, v1 = self._segment(x, v, fext, self._T, eT, self._gT)
        else:
            x1, v1 = self._segment(x, 0.0, fext, self._T, eT, self._gT)
        if x1 > self._x_max or x1 < self._x_min:
            x1, v1 = self._period_with_stops(x, v, fext)
        self._x = x1
        self._v = v1
        k = self._k + 1
        self._k = k
        if k >= self._next_sched_k:
            self._apply_schedule()

    def advance_traced(self, u: float) -> tuple[float, float, float, float, float, bool]:
        """:meth:`advance` for a loop that records the truth of every sample (one call instead
        of six property reads).

        Returns
        -------
        tuple
            ``(position, velocity, mass, viscous)`` at ``t_k`` (before the step), then
            ``(applied_command, saturated)`` of the step.
        """
        x, v, m, b = self._x, self._v, self._m, self._b
        self.advance(u)
        return x, v, m, b, self._u_applied, self._saturated

    # ------------------------------------------------------------------ measurement
    def _normal(self) -> float:
        i = self._bufi
        buf = self._buf
        if i >= len(buf):
            buf = self._rng.standard_normal(_NORMAL_BLOCK).tolist()
            self._buf = buf
            i = 0
        self._bufi = i + 1
        return buf[i]

    def measure(self) -> float:
        r"""Measured position ``y(k)`` [m] at ``t_k``.

        ``y(k) = Q(x(t_k) + n(k))`` with ``n`` the noise process (none / white / AR(1) with
        stationary std ``sigma``) and :math:`Q(z) = \mathrm{round}(z/r)\, r` the encoder
        quantiser of resolution ``r`` (identity for ``r = 0``).  Idempotent within a sample: calling
        it again before :meth:`advance` returns the cached value and draws no new noise.

        Returns
        -------
        float
            Measured position [m].
        """
        k = self._k
        if self._y_k == k:
            return self._y
        y = self._x
        code = self._noise_code
        sigma = self._noise_sigma
        if code and sigma > 0.0:
            if code == 1:
                # self._normal() written out (hot path: one call less per sample)
                i = self._bufi
                buf = self._buf
                if i >= len(buf):
                    buf = self._rng.standard_normal(_NORMAL_BLOCK).tolist()
                    self._buf = buf
                    i = 0
                self._bufi = i + 1
                y += sigma * buf[i]
            else:
                d = k - self._noise_k
                p = self._ar1_pole
                if self._noise_k < 0 or d <= 0:
                    z = self._normal()  # stationary initial state
                elif d == 1:
                    z = p * self._noise_z + self._ar1_scale * self._normal()
                else:  # samples were skipped: exact d-step transition of the AR(1) process
                    pd = p**d
                    z = pd * self._noise_z + math.sqrt(1.0 - pd * pd) * self._normal()
                self._noise_z = z
                self._noise_k = k
                y += sigma * z
        res = self._res
        if res > 0.0:
            y = round(y / res) * res
        self._y = y
        self._y_k = k
        return y

    # ------------------------------------------------------------------ runtime scenario controls
    def set_mass(self, m: float) -> None:
        """Set the moving mass [kg] (within ``bounds.mass``) from the next period on.

        Refused with ``ValueError`` (and nothing changed) when ``m`` or the resulting time
        constant ``m/c`` lies outside its physical bound."""
        m = BOUNDS["mass"].check("m", m)
        why = time_constant_reason(m, self._b + self._kakf * self._Kbemf)
        if why:
            raise ValueError(why)
        self._m = m
        self._recompute()

    def set_viscous(self, b: float) -> None:
        """Set the viscous friction coefficient [N s/m] (within ``bounds.viscous``) from the next
        period on (refused, nothing changed, if the time constant would leave its bound)."""
        b = BOUNDS["viscous"].check("b", b)
        if not b + self._kakf * self._Kbemf > 0.0:
            raise ValueError("b: total damping b + Ka*Kf*Kbemf must be > 0")
        why = time_constant_reason(self._m, b + self._kakf * self._Kbemf)
        if why:
            raise ValueError(why)
        self._b = b
        self._recompute()

    def set_coulomb(
        self,
        fc: float,
        fc_neg: float | None = None,
        breakaway: float | None = None,
        breakaway_neg: float | None = None,
    ) -> None:
        """Set the Coulomb friction levels [N] from the next period on.

        Parameters
        ----------
        fc : float
            Positive-direction Coulomb level [N], >= 0 (also the negative one unless ``fc_neg``).
        fc_neg : float or None
            Negative-direction Coulomb level [N], >= 0.
        breakaway, breakaway_neg : float or None
            Breakaway levels [N], >= the matching Coulomb level.  ``None`` keeps the current
            breakaway/Coulomb ratio (or, if the old Coulomb level was 0, the old breakaway raised to
            the new Coulomb level if needed).
        """
        fcp = BOUNDS["coulomb"].check("fc", fc)
        fcn = fcp if fc_neg is None else BOUNDS["coulomb"].check("fc_neg", fc_neg)
        bkp = (
            _scaled_breakaway(self._fc_pos, self._bk_pos, fcp)
            if breakaway is None
            else BOUNDS["breakaway"].check("breakaway", breakaway)
        )
        if breakaway_neg is not None:
            bkn = BOUNDS["breakaway"].check("breakaway_neg", breakaway_neg)
        elif breakaway is not None and fc_neg is None:
            bkn = bkp
        else:
            bkn = _scaled_breakaway(self._fc_neg, self._bk_neg, fcn)
        if bkp < fcp:
            raise ValueError(f"breakaway ({bkp}) must be >= fc ({fcp})")
        if bkn < fcn:
            raise ValueError(f"breakaway_neg ({bkn}) must be >= fc_neg ({fcn})")
        self._fc_pos, self._fc_neg, self._bk_pos, self._bk_neg = fcp, fcn, bkp, bkn

    def set_noise(
        self, sigma: float, kind: NoiseKind | None = None, ar1_pole: float | None = None
    ) -> None:
        """Set the measurement noise std [m] (>= 0), optionally its kind and AR(1) pole.

        The AR(1) process is stored normalised (unit stationary variance), so changing ``sigma``
        rescales it immediately without a transient.  Takes effect from the next new sample.
        """
        sigma = BOUNDS["noise_sigma"].check("sigma", sigma)
        if kind is not None and kind not in _NOISE_CODES:
            raise ValueError(f"kind must be one of {sorted(_NOISE_CODES)}, got {kind!r}")
        if ar1_pole is not None:
            p = _finite("ar1_pole", ar1_pole)
            if not -1.0 < p < 1.0:
                raise ValueError(f"ar1_pole must satisfy -1 < ar1_pole < 1, got {ar1_pole!r}")
            self._ar1_pole = p
            self._ar1_scale = math.sqrt(1.0 - p * p)
        if kind is not None:
            self._noise_kind = kind
            self._noise_code = _NOISE_CODES[kind]
        self._noise_sigma = sigma

    def set_disturbance(self, force: float) -> None:
        """Set a constant external force [N] (added to scheduled ones) from the next period on."""
        self._fdist_user = BOUNDS["disturbance"].check("force", force)
        self._fdist = self._fdist_sched + self._fdist_user

    # ------------------------------------------------------------------ state access
    @property
    def k(self) -> int:
        """Current sample index ``k``."""
        return self._k

    @property
    def t(self) -> float:
        """Current sample time ``t_k = k T`` [s]."""
        return self._k * self._T

    @property
    def T(self) -> float:
        """Sample period [s]."""
        return self._T

    @property
    def params(self) -> PlantParams:
        """The nominal parameters given at construction (see :meth:`current_params`)."""
        return self._params

    @property
    def applied_command(self) -> float:
        """Command applied over the last period, after saturation [V] (0 before the first one)."""
        return self._u_applied

    @property
    def saturated(self) -> bool:
        """True when the last command was clipped to ``+-u_max``."""
        return self._saturated

    @property
    def position(self) -> float:
        """True position ``x(t_k)`` [m]."""
        return self._x

    @property
    def velocity(self) -> float:
        """True velocity ``v(t_k)`` [m/s]."""
        return self._v

    @property
    def mass(self) -> float:
        """Current moving mass [kg] (cheap alternative to ``truth().m``)."""
        return self._m

    @property
    def viscous(self) -> float:
        """Current viscous friction coefficient [N s/m] (cheap alternative to ``truth().b``)."""
        return self._b

    @property
    def at_end_stop(self) -> bool:
        """True when the mass is resting against an end stop."""
        return self._v == 0.0 and (self._x >= self._x_max or self._x <= self._x_min)

    def truth(self) -> PlantTruth:
        """Snapshot of the true parameters and state at the current sample."""
        K = self._kakf * self._inv_c
        return PlantTruth(
            m=self._m,
            b=self._b,
            coulomb=0.5 * (self._fc_pos + self._fc_neg),
            K=K,
            Tm=self._tau,
            position=self._x,
            velocity=self._v,
            at_end_stop=self.at_end_stop,
            coulomb_pos=self._fc_pos,
            coulomb_neg=self._fc_neg,
            breakaway_pos=self._bk_pos,
            breakaway_neg=self._bk_neg,
            disturbance=self._fdist,
            k=self._k,
            t=self._k * self._T,
            end_stop_hits=self._stop_hits,
        )

    def current_params(self) -> PlantParams:
        """The parameters currently in effect, as a :class:`PlantParams` (``x0`` = position)."""
        return PlantParams(
            m=self._m,
            b=self._b,
            Ka=self._Ka,
            Kf=self._Kf,
            Kbemf=self._Kbemf,
            coulomb_pos=self._fc_pos,
            coulomb_neg=self._fc_neg,
            breakaway_pos=self._bk_pos,
            breakaway_neg=self._bk_neg,
            u_max=self._u_max,
            T=self._T,
            substeps=self._substeps,
            x_min=self._x_min,
            x_max=self._x_max,
            encoder_resolution=self._res,
            noise_kind=self._noise_kind,
            noise_sigma=self._noise_sigma,
            ar1_pole=self._ar1_pole,
            x0=self._x,
        )
