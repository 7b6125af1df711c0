"""A generated family of identification records and every shipped method run on it (issue 12).

Closed-loop runs of the in-process emulator (the core's plant, PID, feedforward and profiles, the
timing of docs/CONTRACTS.md as in ``tests/_closed_loop.py``) varied one factor at a time around a
PID-only base cell, two plants, plus open-loop PRBS and chirp records.  ``bench/bench_ident.py``
prints the whole table (>= 10 seeds per cell); ``tests/test_ident_family.py`` asserts the claims on
a subset.

Cell factors: controller gain level (all PID gains x0.5, x1, x2 -- x2 of the 30 Hz design is
beyond what pole placement reaches at T = 1 ms, so the level scales the gains), feedforward on/off,
white noise 0.3-3 um, AR(1) 1 um, 1 um quantisation, move size 1-20 mm, duration 30-200 ms,
dwell 0-100 ms, record 0.6-3 s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from vcmrig.core.control import PID, Feedforward, FeedforwardParams
from vcmrig.core.estimators import make_estimator, preset_config
from vcmrig.core.model import physical_to_KTm
from vcmrig.core.offline import identify_batch
from vcmrig.core.plant import PlantParams, VoiceCoilPlant
from vcmrig.core.profiles import make_profile
from vcmrig.core.servo import DEFAULT_GAINS
from vcmrig.identify import FF_DETECT_V

FloatArray = npt.NDArray[np.float64]
T = 1e-3
KA, KF, KBEMF = 1.0, 10.0, 10.0
PLANTS: dict[str, tuple[float, float, float]] = {
    # name: (m [kg], b [N s/m], Coulomb [N])
    "default": (0.5, 5.0, 0.3),
    "heavy": (0.8, 3.0, 0.2),
}
FF_LEAD = 1.5


@dataclass(frozen=True)
class Cell:
    """One experimental condition."""

    name: str
    plant: str = "default"
    gain: float = 1.0
    ff: bool = False
    noise: str = "white"  # white | ar1 | quant | none
    sigma: float = 1e-6
    move: float = 5e-3
    dur: float = 0.06
    dwell: float = 0.02
    record: float = 1.2
    open_loop: str | None = None  # prbs | chirp

    @property
    def truth(self) -> tuple[float, float]:
        m, b, _ = PLANTS[self.plant]
        return m, b

    @property
    def peak_accel(self) -> float:
        """Peak reference acceleration of the cubic move [m/s^2] (6 S / D^2)."""
        return 6.0 * self.move / self.dur**2 if self.open_loop is None else math.inf


@dataclass(frozen=True)
class Record:
    y: FloatArray
    u: FloatArray
    r: FloatArray | None


def _params(cell: Cell) -> PlantParams:
    m, b, fc = PLANTS[cell.plant]
    kind = {"quant": "none"}.get(cell.noise, cell.noise)
    return PlantParams(
        m=m,
        b=b,
        Ka=KA,
        Kf=KF,
        Kbemf=KBEMF,
        T=T,
        coulomb_pos=fc,
        coulomb_neg=fc,
        breakaway_pos=1.2 * fc,
        breakaway_neg=1.2 * fc,
        noise_kind=kind,  # type: ignore[arg-type]
        noise_sigma=0.0 if cell.noise in ("quant", "none") else cell.sigma,
        ar1_pole=0.9,
        encoder_resolution=1e-6 if cell.noise == "quant" else 0.0,
    )


def _moves(cell: Cell, n: int, rng: np.random.Generator) -> tuple[FloatArray, ...]:
    """Back-and-forth cubic moves 0 <-> +-size (+-20 % duration / dwell jitter)."""
    r = np.zeros(n)
    v = np.zeros(n)
    a = np.zeros(n)
    k = 20
    pos = 0.0
    side = 1.0 if rng.random() < 0.5 else -1.0
    while k < n:
        target = 0.0 if pos != 0.0 else side * cell.move
        if target == 0.0:
            side = -side
        dur = cell.dur * rng.uniform(0.8, 1.2)
        prof = make_profile("cubic", pos, target, dur)
        nk = int(round(dur / T))
        t = np.arange(min(nk, n - k)) * T
        r[k : k + t.size] = prof.sample(t)[0]
        _, pv, pa = prof.sample(t + FF_LEAD * T)
        v[k : k + t.size], a[k : k + t.size] = pv, pa
        k += t.size
        dwell = int(round(cell.dwell * rng.uniform(0.8, 1.2) / T))
        r[k : k + dwell] = target
        k += dwell
        pos = target
    return r, v, a


def generate(cell: Cell, seed: int) -> Record:
    """One seeded record of ``cell``."""
    params = _params(cell)
    n = int(round(cell.record / T))
    plant = VoiceCoilPlant(params, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 100_000)
    y = np.empty(n)
    u = np.empty(n)
    if cell.open_loop is not None:
        level, hold = 1.0, 0
        f0, f1 = 5.0, 150.0
        for k in range(n):
            y[k] = plant.measure()
            if cell.open_loop == "prbs":
                if hold <= 0:
                    level = 1.0 if rng.random() < 0.5 else -1.0
                    hold = int(rng.integers(5, 20))
                hold -= 1
                sq = 1.5 if (k // 100) % 2 == 0 else -1.5
                uk = sq + level
            else:
                tk = k * T
                ph = 2 * math.pi * (f0 * tk + 0.5 * (f1 - f0) * tk * tk / cell.record)
                uk = 2.0 * math.sin(ph)
            uk -= 100.0 * plant.truth().position
            u[k] = uk
            plant.advance(uk)
        return Record(y, u, None)
    g = cell.gain
    gains = replace(
        DEFAULT_GAINS, kp=g * DEFAULT_GAINS.kp, ki=g * DEFAULT_GAINS.ki, kd=g * DEFAULT_GAINS.kd
    )
    pid = PID(gains, T, -params.u_max, params.u_max)
    m, b, fc = PLANTS[cell.plant]
    ff = Feedforward(FeedforwardParams.from_physical(m, b, KA, KF, KBEMF, Fc=fc))
    r, v, a = _moves(cell, n, rng)
    pid.reset(plant.measure())
    u_next = 0.0
    r_prev = 0.0
    for k in range(n):
        yk = plant.measure()
        rk = float(r[k])
        y[k], u[k] = yk, u_next
        uff = sum(ff.compute(float(v[k]), float(a[k]))) if cell.ff else 0.0
        cmd = pid.step(rk, yk, uff, (rk - r_prev) / T)
        r_prev = rk
        plant.advance(u_next)
        u_next = cmd
    return Record(y, u, r)


# ----------------------------------------------------------------------------- methods
@dataclass(frozen=True)
class Estimate:
    m: float
    b: float
    sm: float = math.nan  # one sigma (nan = not reported)
    sb: float = math.nan


def _online(preset: str, **over: object) -> Callable[[Cell, Record], Estimate]:
    def run(cell: Cell, rec: Record) -> Estimate:
        extra = dict(over)
        if preset == "rive_reference":
            g = cell.gain
            extra.update(
                ref_kp=g * DEFAULT_GAINS.kp,
                ref_ki=g * DEFAULT_GAINS.ki,
                ref_kd=g * DEFAULT_GAINS.kd,
                ref_feedforward=cell.ff,
            )
        if "prefilter_tau" in extra and extra["prefilter_tau"] == "4Tm":
            m, b = cell.truth
            _, Tm = physical_to_KTm(m, b, KA, KF, KBEMF)
            extra["prefilter_tau"] = 4.0 * Tm
        est = make_estimator(preset_config(preset, **extra), T)
        est.update_many(rec.y, rec.u, rec.r)
        me = est.estimate(KA, KF, KBEMF)
        sd = est.sigma(KA, KF, KBEMF)
        return Estimate(me.m, me.b, sd["m"], sd["b"])

    return run


def _batch(**kw: object) -> Callable[[Cell, Record], Estimate]:
    def run(cell: Cell, rec: Record) -> Estimate:
        res = identify_batch(rec.y, rec.u, rec.r, T, KA, KF, KBEMF, **kw)  # type: ignore[arg-type]
        return Estimate(res.m, res.b, res.sigma_m, res.sigma_b)

    return run


def _identify(cell: Cell, rec: Record) -> Estimate:
    """What ``vcmrig identify`` does by default: clriv, or the on-line default on records whose
    controller has a Coulomb feedforward (see ``vcmrig.identify.FF_DETECT_V``)."""
    res = identify_batch(rec.y, rec.u, rec.r, T, KA, KF, KBEMF)
    if abs(res.coulomb_feedforward) > FF_DETECT_V:
        return _online("default", sign_source="reference")(cell, rec)
    return Estimate(res.m, res.b, res.sigma_m, res.sigma_b)


#: Every shipped method plus the baseline (RLS with a first-order prefilter of 4 Tm).
METHODS: dict[str, Callable[[Cell, Record], Estimate]] = {
    "identify": _identify,
    "clriv": _batch(),
    # clriv without the refined-IV prefilter (the offline default before it)
    "clriv_plain": _batch(prefilter_model=False),
    "clriv_gate": _batch(gate=3),
    "default": _online("default"),
    # the on-line default with the friction sign from the reference and without the motion gate
    # (what it was before issue 12)
    "default_rsign": _online("default", sign_source="reference", motion_gate=0),
    "rls": _online("rls"),
    "rive_paper": _online("rive_paper"),
    "rive_reference": _online("rive_reference"),
    "dual_rate": _online("dual_rate"),
    "rls_pf4Tm": _online("rls", prefilter_tau="4Tm"),
}

BASE = Cell("base")
CELLS: list[Cell] = [
    BASE,
    replace(BASE, name="ff_on", ff=True),
    replace(BASE, name="gain_x0.5", gain=0.5),
    replace(BASE, name="gain_x2", gain=2.0),
    replace(BASE, name="white_0.3um", sigma=0.3e-6),
    replace(BASE, name="white_3um", sigma=3e-6),
    replace(BASE, name="ar1_1um", noise="ar1"),
    replace(BASE, name="quant_1um", noise="quant"),
    replace(BASE, name="move_1mm", move=1e-3),
    replace(BASE, name="move_20mm_100ms", move=20e-3, dur=0.1),
    replace(BASE, name="dur_30ms", dur=0.03, move=2e-3),
    replace(BASE, name="dur_150ms", dur=0.15),
    replace(BASE, name="dur_200ms_1mm_3um", dur=0.2, move=1e-3, sigma=3e-6),
    replace(BASE, name="dwell_0", dwell=0.0),
    replace(BASE, name="dwell_100ms", dwell=0.1),
    replace(BASE, name="record_0.6s", record=0.6),
    replace(BASE, name="record_3s", record=3.0),
    Cell("heavy_fast_0.5um", plant="heavy", sigma=0.5e-6, dur=0.06),
    Cell("heavy_fast_2um_x2", plant="heavy", sigma=2e-6, dur=0.06, gain=2.0),
    Cell("heavy_slow_0.5um_small", plant="heavy", sigma=0.5e-6, dur=0.15, move=2e-3),
    Cell("heavy_slow_2um_large_x0.5", plant="heavy", sigma=2e-6, dur=0.15, move=10e-3, gain=0.5),
    Cell("heavy_ff_on", plant="heavy", ff=True),
    Cell("prbs", open_loop="prbs"),
    Cell("chirp", open_loop="chirp"),
    Cell("heavy_prbs", plant="heavy", open_loop="prbs"),
]


def errors(cell: Cell, est: Estimate) -> tuple[float, float]:
    """Relative errors (m, b)."""
    m, b = cell.truth
    return (est.m - m) / m, (est.b - b) / b


#: Cells where the record is not informative (the result says "poorly excited"): left out of
#: the overall coverage figures.
UNINFORMATIVE = ("dur_200ms_1mm_3um",)


def inside(cell: Cell, est: Estimate, k: float = 2.0) -> tuple[bool, bool]:
    """Truth inside +-k sigma, for m and for b separately (False when no sigma)."""
    m, b = cell.truth
    return bool(abs(est.m - m) <= k * est.sm), bool(abs(est.b - b) <= k * est.sb)


def within(cell: Cell, est: Estimate, k: float = 2.0) -> bool:
    """Truth inside +-k sigma for both m and b."""
    m, b = cell.truth
    return bool(abs(est.m - m) <= k * est.sm and abs(est.b - b) <= k * est.sb)
