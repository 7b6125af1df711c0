"""In-process closed loop: plant + servo controller + on-line estimators, sample by sample.

This is the same wiring as the distributed runtime (rig, controller and estimator processes), with
the same timing convention (``docs/CONTRACTS.md``):

- at tick ``k`` the plant is measured, giving ``y(k)``;
- the command computed by the controller from ``y(k-1)`` is the one applied over ``[t_k, t_{k+1})``
  (one-sample computational delay, as on a DSP), so the servo's output at ``k`` becomes ``u(k+1)``;
- every estimator sees ``(y(k), u(k), r(k))`` and never sits on the control path;
- every ``params_every`` samples the estimate of the *compensation source* estimator is offered to
  the servo, which accepts it only through its plausibility guard.

Pure: no clock, no I/O. Randomness lives in the plant (its generator is passed in).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

import numpy as np

from vcmrig.core.plant import VoiceCoilPlant
from vcmrig.core.servo import MoveRequest, ServoController, ServoOutput

# ServoOutput fields read by index in the loop (tests/test_sim_pinned.py checks the names)
_U: Final = 0
_R: Final = 1
_EVENTS: Final = 15


class OnlineEstimator(Protocol):
    """What the loop needs from an estimator (see :mod:`vcmrig.core.estimators`)."""

    @property
    def name(self) -> str: ...

    @property
    def n_updates(self) -> int: ...

    @property
    def theta(self) -> Any: ...

    @property
    def coulomb_volts(self) -> float: ...

    def update(self, y: float, u: float, r: float | None = None) -> object: ...

    def update_many(self, y: Sequence[float], u: Sequence[float], r: Sequence[float]) -> object: ...

    def estimate(self, Ka: float, Kf: float, Kbemf: float) -> Any: ...


@dataclass(frozen=True, slots=True)
class PlannedMove:
    """A move requested at sample ``k`` (as an operator would over the API)."""

    k: int
    request: MoveRequest


@dataclass(frozen=True, slots=True)
class ParamTrace:
    """Estimates of one estimator, sampled every ``params_every`` samples."""

    name: str
    k: np.ndarray
    K: np.ndarray
    Tm: np.ndarray
    m: np.ndarray
    b: np.ndarray
    valid: np.ndarray
    theta: np.ndarray  # (n, 4)


@dataclass(slots=True)
class SimResult:
    """Every sample of a closed-loop run (SI units), plus events and parameter traces."""

    T: float
    k: np.ndarray
    t: np.ndarray
    y: np.ndarray  # measured position y(k) [m]
    u: np.ndarray  # command applied over [t_k, t_{k+1}) [V]
    r: np.ndarray  # reference position at k [m]
    v_ref: np.ndarray
    a_ref: np.ndarray
    error: np.ndarray  # r(k) - y(k) [m]
    u_cmd: np.ndarray  # command computed at k (applied at k+1) [V]
    u_p: np.ndarray
    u_i: np.ndarray
    u_d: np.ndarray
    u_ff_inertia: np.ndarray
    u_ff_viscous: np.ndarray
    u_ff_coulomb: np.ndarray
    saturated: np.ndarray  # applied command saturated in the plant
    x_true: np.ndarray
    v_true: np.ndarray
    m_true: np.ndarray
    b_true: np.ndarray
    state: list[str]
    move_id: list[str | None]
    events: list[dict[str, Any]] = field(default_factory=list)
    params: dict[str, ParamTrace] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.k.shape[0])

    def columns(self) -> dict[str, np.ndarray]:
        """The per-sample numeric columns, in export order."""
        return {
            "k": self.k,
            "t": self.t,
            "y": self.y,
            "u": self.u,
            "r": self.r,
            "v_ref": self.v_ref,
            "a_ref": self.a_ref,
            "error": self.error,
            "u_cmd": self.u_cmd,
            "u_p": self.u_p,
            "u_i": self.u_i,
            "u_d": self.u_d,
            "u_ff_inertia": self.u_ff_inertia,
            "u_ff_viscous": self.u_ff_viscous,
            "u_ff_coulomb": self.u_ff_coulomb,
            "saturated": self.saturated.astype(np.int8),
            "x_true": self.x_true,
            "v_true": self.v_true,
            "m_true": self.m_true,
            "b_true": self.b_true,
        }


def _floats(values: Sequence[float]) -> np.ndarray:
    """A column of Python floats as a float64 array (packed with :mod:`struct`: about half the
    cost of ``np.asarray(values, dtype=float)``, which inspects every element; same values)."""
    return np.frombuffer(struct.pack(f"{len(values)}d", *values), dtype=float).copy()


def offerable(
    valid: bool, K: float, Tm: float, updates: int, min_updates: int, coulomb_volts: float
) -> tuple[float, float, float | None] | None:
    """The adaptation's offer rule, shared by :func:`run_closed_loop` and the controller process:
    an estimate reaches the servo's guard only if valid, finite, and taken after at least
    ``min_updates`` regression steps; a non-finite Coulomb estimate keeps the servo's own.

    Returns
    -------
    (K, Tm, coulomb_volts or None), or None when the estimate is not offered.
    """
    if not (valid and math.isfinite(K) and math.isfinite(Tm)) or updates < min_updates:
        return None
    return K, Tm, (coulomb_volts if math.isfinite(coulomb_volts) else None)


def run_closed_loop(
    plant: VoiceCoilPlant,
    servo: ServoController,
    estimators: Sequence[OnlineEstimator],
    moves: Sequence[PlannedMove],
    n_samples: int,
    *,
    Ka: float,
    Kf: float,
    Kbemf: float,
    params_every: int = 20,
    params_delay: int = 0,
    compensation_source: str | None = None,
    min_updates: int = 0,
    record_truth: bool = True,
) -> SimResult:
    """Run ``n_samples`` samples of the closed loop.

    Parameters
    ----------
    plant, servo, estimators
        Core objects, already configured; the estimators are updated with every sample.
    moves
        Move requests with the sample index at which each is issued (sorted or not).
    n_samples
        Number of samples to run.
    Ka, Kf, Kbemf
        Drive constants used to turn ``theta`` into ``K, Tm, m, b``.
    params_every
        Every this many samples each estimator's estimate is sampled; the one named
        ``compensation_source`` is offered to the servo (``None``: no adaptation).
    params_delay
        An estimate computed from the samples up to ``j`` is offered before step
        ``j + 1 + params_delay`` (0: at once), as the lock-step runtime does with
        ``runtime.lockstep_params_delay``: a delay lets the estimator process run beside the
        loop instead of the loop waiting for it.
    min_updates
        Estimates are offered only after the source estimator has taken this many regression
        steps (its start-up transient never reaches the feedforward).
    record_truth
        Record the emulator's true state (off: the truth columns are NaN).
    """
    if n_samples < 0:
        raise ValueError("n_samples must be >= 0")
    if params_every < 1:
        raise ValueError("params_every must be >= 1")
    if params_delay < 0:
        raise ValueError("params_delay must be >= 0")
    names = [e.name for e in estimators]
    if compensation_source is not None and compensation_source not in names:
        raise ValueError(f"compensation_source {compensation_source!r} is not one of {names}")
    plan = sorted(moves, key=lambda mv: mv.k)
    plan_i = 0
    k_move = plan[0].k if plan else n_samples  # sample of the next move request
    T = plant.T

    # per-sample records, made into columns after the loop
    ys: list[float] = []  # y(k), also the estimators' input
    us: list[float] = []  # u(k) as the estimators see it: the command computed at k - 1
    rs: list[float] = []  # r(k), also the estimators' input
    outs: list[ServoOutput] = []
    # per step: true (x, v, m, b) at t_k, then the applied command and saturation flag of the step
    plant_rec: list[tuple[float, float, float, float, float, bool]] = []
    events: list[dict[str, Any]] = []
    ptrace: dict[str, dict[str, list[Any]]] = {
        n: {"k": [], "K": [], "Tm": [], "m": [], "b": [], "valid": [], "theta": []} for n in names
    }
    y_ap, u_ap, r_ap, out_ap = ys.append, us.append, rs.append, outs.append
    plant_ap = plant_rec.append
    measure, advance, servo_step = plant.measure, plant.advance_traced, servo.step
    feeds = [est.update_many for est in estimators]
    fed = 0  # samples given to the estimators so far (they get them in blocks of params_every)
    u_next = 0.0
    # offers waiting for their step: (apply before step, K, Tm, coulomb volts or None, j)
    offers: deque[tuple[int, float, float, float | None, int]] = deque()
    k_offer = n_samples  # step before which the next offer is applied
    countdown = params_every
    for k in range(n_samples):
        if k >= k_offer:
            while offers and offers[0][0] <= k:
                _, oK, oTm, ocv, oj = offers.popleft()
                servo.offer_params(oK, oTm, ocv, oj)
            k_offer = offers[0][0] if offers else n_samples
        if k >= k_move:
            while plan_i < len(plan) and plan[plan_i].k <= k:
                decision = servo.request_move(plan[plan_i].request, k)
                events.append(
                    {
                        "type": "move_request",
                        "k": k,
                        "accepted": decision.accepted,
                        "reason": decision.reason,
                        "move_id": decision.move_id,
                    }
                )
                plan_i += 1
            k_move = plan[plan_i].k if plan_i < len(plan) else n_samples
        y = measure()
        out = servo_step(k, y)
        # ServoOutput fields by index (cheaper than the NamedTuple's attribute descriptors)
        if out[_EVENTS]:
            events.extend(out[_EVENTS])
        y_ap(y)
        u_ap(u_next)
        r_ap(out[_R])
        countdown -= 1
        if not countdown:
            countdown = params_every
            # the estimators see (y(k), u(k), r(k)) of every sample up to k, in order
            for feed in feeds:
                feed(ys[fed:], us[fed:], rs[fed:])
            fed = k + 1
            for est in estimators:
                e = est.estimate(Ka, Kf, Kbemf)
                tr = ptrace[est.name]
                tr["k"].append(k)
                tr["K"].append(e.K)
                tr["Tm"].append(e.Tm)
                tr["m"].append(e.m)
                tr["b"].append(e.b)
                tr["valid"].append(bool(e.valid))
                tr["theta"].append(np.asarray(est.theta, dtype=float).copy())
                if est.name == compensation_source:
                    args = offerable(
                        bool(e.valid), e.K, e.Tm, est.n_updates, min_updates, est.coulomb_volts
                    )
                    if args is not None:
                        offers.append((k + 1 + params_delay, *args, k))
                        k_offer = offers[0][0]
        plant_ap(advance(u_next))
        out_ap(out)
        u_next = out[_U]
    if fed < n_samples:
        for feed in feeds:
            feed(ys[fed:], us[fed:], rs[fed:])

    kk = np.arange(n_samples, dtype=np.int64)
    fcols = list(zip(*outs, strict=True)) if outs else [()] * len(ServoOutput._fields)
    col = dict(zip(ServoOutput._fields, fcols, strict=True))
    arr = {
        key: _floats(col[field])
        for key, field in (
            ("v_ref", "v_ref"),
            ("a_ref", "a_ref"),
            ("error", "error"),
            ("u_cmd", "u"),
            ("u_p", "u_p"),
            ("u_i", "u_i"),
            ("u_d", "u_d"),
            ("u_ff_inertia", "u_ff_inertia"),
            ("u_ff_viscous", "u_ff_viscous"),
            ("u_ff_coulomb", "u_ff_coulomb"),
        )
    }
    pcols = list(zip(*plant_rec, strict=True)) if plant_rec else [()] * 6
    arr["y"] = _floats(ys)
    arr["u"] = _floats(pcols[4])
    arr["r"] = _floats(rs)
    if record_truth:
        for i, key in enumerate(("x_true", "v_true", "m_true", "b_true")):
            arr[key] = _floats(pcols[i])
    else:
        for key in ("x_true", "v_true", "m_true", "b_true"):
            arr[key] = np.full(n_samples, np.nan)
    states = list(col["state"])
    move_ids = list(col["move_id"])
    params = {
        n: ParamTrace(
            name=n,
            k=np.asarray(d["k"], dtype=np.int64),
            K=np.asarray(d["K"], dtype=float),
            Tm=np.asarray(d["Tm"], dtype=float),
            m=np.asarray(d["m"], dtype=float),
            b=np.asarray(d["b"], dtype=float),
            valid=np.asarray(d["valid"], dtype=bool),
            theta=np.asarray(d["theta"], dtype=float).reshape(-1, 4),
        )
        for n, d in ptrace.items()
    }
    return SimResult(
        T=T,
        k=kk,
        t=kk * T,
        saturated=np.asarray(pcols[5], dtype=bool),
        state=states,
        move_id=move_ids,
        events=events,
        params=params,
        **arr,
    )
