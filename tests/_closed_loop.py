"""Small data generators for the estimator tests: closed-loop cubic moves and open-loop PRBS.

Uses the real core modules (plant, PID, feedforward, profiles).  Timing follows docs/CONTRACTS.md:
at tick ``k`` the plant is measured (``y(k)``), the command computed from ``y(k)`` is applied over
``[t_{k+1}, t_{k+2})`` (one-sample computational delay), and the estimators see
``(y(k), u(k), r(k))`` with ``u(k)`` the command applied over ``[t_k, t_{k+1})``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from vcmrig.core.control import PID, Feedforward, FeedforwardParams, PIDGains
from vcmrig.core.plant import MassStep, PlantParams, VoiceCoilPlant
from vcmrig.core.profiles import make_profile
from vcmrig.core.servo import DEFAULT_GAINS

FloatArray = npt.NDArray[np.float64]

T = 1e-3
KA, KF, KBEMF = 1.0, 10.0, 10.0
M_TRUE, B_TRUE = 0.5, 5.0
#: The servo's default gains (derivative on the error, as in ServoController).
GAINS = DEFAULT_GAINS
#: Feedforward lead [samples]: one sample of computational delay + half a sample of ZOH (servo).
FF_LEAD = 1.5


@dataclass(frozen=True)
class LoopData:
    """One recorded experiment (SI units)."""

    y: FloatArray
    u: FloatArray
    r: FloatArray | None
    m: FloatArray  # true mass per sample
    b: FloatArray  # true viscous friction per sample


def cubic_moves(
    n: int, seed: int, amp: tuple[float, float] = (5e-3, 10e-3)
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Back-and-forth cubic moves (+-5..10 mm, 50..100 ms, 10..30 ms dwells) sampled at ``T``.

    Returns ``r(k)`` and the feedforward velocity/acceleration evaluated ``FF_LEAD`` samples ahead.
    """
    rng = np.random.default_rng(seed)
    r = np.zeros(n)
    v = np.zeros(n)
    a = np.zeros(n)
    k = 20
    pos = 0.0
    sign = 1.0
    while k < n:
        target = sign * rng.uniform(*amp)
        dur = rng.uniform(0.05, 0.1)
        prof = make_profile("cubic", pos, target, dur)
        nk = int(round(dur / T))
        t = np.arange(min(nk, n - k)) * T
        pr = prof.sample(t)[0]
        _, pv, pa = prof.sample(t + FF_LEAD * T)
        r[k : k + t.size], v[k : k + t.size], a[k : k + t.size] = pr, pv, pa
        k += t.size
        dwell = int(rng.integers(10, 30))
        r[k : k + dwell] = target
        k += dwell
        pos = target
        sign = -sign
    return r, v, a


def plant_params(
    noise: str = "white", sigma: float = 1e-6, resolution: float = 0.0, pole: float = 0.9
) -> PlantParams:
    """Default plant (m = 0.5 kg, b = 5 N s/m, Fc = 0.3 N) with the given measurement noise."""
    return PlantParams(
        m=M_TRUE,
        b=B_TRUE,
        Ka=KA,
        Kf=KF,
        Kbemf=KBEMF,
        T=T,
        noise_kind=noise,  # type: ignore[arg-type]
        noise_sigma=sigma,
        ar1_pole=pole,
        encoder_resolution=resolution,
    )


def closed_loop(
    n: int,
    seed: int,
    params: PlantParams,
    schedule: Sequence[MassStep] = (),
    gains: PIDGains = GAINS,
) -> LoopData:
    """Closed loop: the servo's PID (D on error) + nominal feedforward, cubic moves."""
    plant = VoiceCoilPlant(params, np.random.default_rng(seed), schedule)
    pid = PID(gains, T, -params.u_max, params.u_max)
    ff = Feedforward(
        FeedforwardParams.from_physical(params.m, params.b, KA, KF, KBEMF, Fc=params.coulomb)
    )
    r, v, a = cubic_moves(n, seed + 1000)
    y = np.empty(n)
    u = np.empty(n)
    m = np.empty(n)
    b = np.empty(n)
    pid.reset(plant.measure())
    u_next = 0.0
    r_prev = 0.0
    for k in range(n):
        yk = plant.measure()
        tr = plant.truth()
        rk = float(r[k])
        y[k], u[k], m[k], b[k] = yk, u_next, tr.m, tr.b
        ui, uv, uc = ff.compute(float(v[k]), float(a[k]))
        cmd = pid.step(rk, yk, ui + uv + uc, (rk - r_prev) / T)
        r_prev = rk
        plant.advance(u_next)
        u_next = cmd
    return LoopData(y, u, r, m, b)


def open_loop_prbs(
    n: int, seed: int, params: PlantParams, amp: float = 1.0, carrier: float = 0.0
) -> LoopData:
    """Open loop: PRBS +-amp [V] (hold 5..20 samples) on a +-carrier [V] square wave at 5 Hz.

    With ``carrier > amp`` the velocity keeps its sign over each half period: the PRBS excites the
    dynamics without a velocity reversal (and Coulomb-friction flip) at every PRBS switch.  A weak
    centring term ``-100 V/m * x`` uses the *true* position, so the input is independent of the
    measurement noise (a genuinely open-loop experiment).
    """
    plant = VoiceCoilPlant(params, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 7)
    y = np.empty(n)
    u = np.empty(n)
    level = amp
    hold = 0
    half = int(round(0.1 / T))
    for k in range(n):
        y[k] = plant.measure()
        if hold <= 0:
            level = amp if rng.random() < 0.5 else -amp
            hold = int(rng.integers(5, 20))
        hold -= 1
        sq = carrier if (k // half) % 2 == 0 else -carrier
        uk = sq + level - 100.0 * plant.truth().position
        u[k] = uk
        plant.advance(uk)
    mm = np.full(n, params.m)
    return LoopData(y, u, None, mm, np.full(n, params.b))
