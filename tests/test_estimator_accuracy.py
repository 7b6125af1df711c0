"""Accuracy of the estimators on simulated experiments (closed loop, open loop, payload step).

Plant: m = 0.5 kg, b = 5 N s/m, Ka = 1 A/V, Kf = 10 N/A, Kbemf = 10 V s/m, Coulomb 0.3 N
(breakaway 0.36 N), T = 1 ms.  Closed loop: the servo's default PID (D on the error) with the
nominal feedforward (inertia, viscous, Coulomb), one sample of computational delay, back-and-forth
cubic moves of 5..10 mm in 50..100 ms with 10..30 ms dwells, 1.2 s of data
(``tests/_closed_loop.py``).

``b`` is ~20x more sensitive than ``K`` (``db/b = (c/b) dK/K``, ``c/b = 21``), so b within 10 %
needs K within ~0.5 %.  Measured on these seeds (max |error| over the 5 seeds):

=============  ==================  ==================  ==================
case           default m / b       plain RLS m / b     paper RIVE m / b
=============  ==================  ==================  ==================
white 1 um     0.3 % / 0.9 %       3.9 % / 32 %        1.6 % / 30 %
AR(1) 1 um     0.3 % / 1.0 %       0.4 % / 29 %        0.4 % / 29 %
quant. 1 um    0.2 % / 0.8 %       0.3 % / 29 %        0.3 % / 29 %
=============  ==================  ==================  ==================

(see the printed tables with ``pytest -s``).  Since issue 12 the default takes the friction sign
from its model instead of the reference (``sign_source="model"``): on these feedforward records b
went from within 0.9 % to within 3.6 %, on PID-only records (``tests/test_ident_family.py``) from
up to 34 % to within 1 %.  The motion gate (``motion_gate = 3``, the default since 2026-12-25)
brought b back within 1.0 % here (m 0.4 -> 0.3 %, K 0.17 -> 0.05 %); 3 um noise m within 1.3 %
(1.0 % without), open-loop PRBS m within 0.23 % (0.13 %), b within 3.4 % (3.8 %).  The
RLS/paper-RIVE errors in ``b`` come from the unmodelled Coulomb friction, which is correlated
with ``u`` in both move directions.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from vcmrig.core.estimators import DEFAULT_ESTIMATOR, PRESETS, EstimatorConfig, make_estimator
from vcmrig.core.model import physical_to_KTm
from vcmrig.core.plant import MassStep

from tests._closed_loop import (
    B_TRUE,
    KA,
    KBEMF,
    KF,
    M_TRUE,
    LoopData,
    T,
    closed_loop,
    cubic_moves,
    open_loop_prbs,
    plant_params,
)

pytestmark = pytest.mark.slow

K_TRUE, _ = physical_to_KTm(M_TRUE, B_TRUE, KA, KF, KBEMF)
SEEDS = (1, 2, 3, 4, 5)
CASES = {
    "white": ("white", 1e-6, 0.0),
    "ar1": ("ar1", 1e-6, 0.0),  # AR(1), pole 0.9, stationary std 1 um
    "quant": ("none", 0.0, 1e-6),  # 1 um encoder quantisation only
}
N_SAMPLES = 1200


def _errors(cfg: EstimatorConfig, d: LoopData) -> tuple[float, float, float]:
    """Relative errors [%] of m, b and K after processing the whole record."""
    est = make_estimator(cfg, T)
    est.update_many(d.y, d.u, d.r)
    e = est.estimate(KA, KF, KBEMF)
    assert np.isfinite(e.K), e.reason
    return (
        100.0 * (e.m / M_TRUE - 1.0),
        100.0 * (e.b / B_TRUE - 1.0),
        100.0 * (e.K / K_TRUE - 1.0),
    )


@pytest.fixture(scope="module")
def closed_loop_data() -> dict[str, list[LoopData]]:
    return {
        case: [closed_loop(N_SAMPLES, s, plant_params(*args)) for s in SEEDS]
        for case, args in CASES.items()
    }


@pytest.mark.parametrize("case", list(CASES))
def test_default_is_consistent_in_closed_loop_baselines_are_biased(
    case: str, closed_loop_data: dict[str, list[LoopData]]
) -> None:
    rows = []
    for seed, d in zip(SEEDS, closed_loop_data[case], strict=True):
        m_d, b_d, k_d = _errors(DEFAULT_ESTIMATOR, d)
        m_r, b_r, _ = _errors(PRESETS["rls"], d)
        m_p, b_p, _ = _errors(PRESETS["rive_paper"], d)
        rows.append((seed, m_d, b_d, k_d, m_r, b_r, m_p, b_p))
        assert abs(m_d) < 2.0, (case, seed, m_d)
        assert abs(b_d) < 10.0, (case, seed, b_d)
        assert abs(k_d) < 0.5, (case, seed, k_d)
        # the same data, the plain methods: visibly biased (Coulomb friction)
        assert abs(b_r) > 10.0, (case, seed, b_r)
        assert abs(b_p) > 10.0, (case, seed, b_p)
    print(f"\n{case}: seed | default m% b% K% | rls m% b% | rive_paper m% b%")
    fmt = "  {:d} | {:+6.2f} {:+6.2f} {:+6.3f} | {:+6.2f} {:+6.2f} | {:+6.2f} {:+6.2f}"
    for row in rows:
        print(fmt.format(*row))


def test_noise_biases_rls_but_not_the_default_at_3um() -> None:
    """3 um white noise + 1 um quantisation: RLS underestimates m, the default does not."""
    m_rls, m_def = [], []
    for seed in SEEDS:
        d = closed_loop(N_SAMPLES, seed, plant_params("white", 3e-6, 1e-6))
        m_def.append(_errors(DEFAULT_ESTIMATOR, d)[0])
        m_rls.append(_errors(PRESETS["rls"], d)[0])
    print(f"\n3 um: m% default {np.round(m_def, 2)}, rls {np.round(m_rls, 2)}")
    assert max(abs(v) for v in m_def) < 2.5
    assert np.mean(m_rls) < -5.0


def test_open_loop_prbs_recovers_m_within_1_percent() -> None:
    rows = []
    for seed in SEEDS:
        d = open_loop_prbs(N_SAMPLES, seed, plant_params("white", 1e-6, 0.0))
        m_d, b_d, _ = _errors(DEFAULT_ESTIMATOR, d)
        m_r, b_r, _ = _errors(PRESETS["rls"], d)
        rows.append((seed, m_d, b_d, m_r, b_r))
        assert abs(m_d) < 1.0, (seed, m_d)
        assert abs(b_d) < 10.0, (seed, b_d)
        assert abs(b_r) > 10.0, (seed, b_r)  # Coulomb friction again
    print("\nopen-loop PRBS: seed | default m% b% | rls m% b%")
    for row in rows:
        print("  {:d} | {:+6.2f} {:+6.2f} | {:+6.2f} {:+6.2f}".format(*row))


def test_payload_step_reconverges_within_three_memory_lengths() -> None:
    """0.5 -> 0.8 kg at the first dwell after t = 1 s, lam = 0.98 (memory 50 updates): m is back
    inside 5 % of 0.8 kg within 3 memory lengths (150 regression steps) and stays there from 4
    memory lengths (200 steps) on.

    Without the motion gate m approached 0.8 kg monotonically and stayed inside from its first
    entry, within 3 memory lengths.  The default's gate (``motion_gate = 3``, issue 12) skips the
    rows around reversals and move starts (4-8 % of the rows after the step here), which carry
    much of the information on ``Tm``, so at this short memory the estimate is noisier.  Measured
    on seeds 1-20 (2026-12-25), steps / ms after the step, without -> with the gate: first inside
    33-145 (median 76) -> 36-119 (median 38) steps; last outside 33-145 / 33-145 ms (median 76 /
    76) -> 36-198 steps / 52-234 ms (median 72 / 88).  Seed 4 is the one over 150: inside after
    ~80 steps, it leaves the band once more in the middle of a move (m 5.5 % high at ~230 ms) and
    is back for good after 198 steps / 234 ms (114 / 114 without the gate).  The 200-step bound
    is that measurement (the data are seeded), not a margin.
    """
    lam = 0.98
    limit = 3.0 / (1.0 - lam)  # 150 regression steps: the first entry
    limit_stay = 4.0 / (1.0 - lam)  # 200: inside for good (see the docstring)
    cfg = replace(DEFAULT_ESTIMATOR, lam=lam)
    n = 2600
    for seed in SEEDS:
        r, _, _ = cubic_moves(n, seed + 1000)  # the reference closed_loop() will use
        k0 = next(k for k in range(1000, n) if np.all(r[k : k + 5] == r[k]))
        d = closed_loop(n, seed, plant_params("white", 1e-6, 0.0), [MassStep(k0 * T, 0.8)])
        assert d.m[k0 - 1] == M_TRUE and d.m[k0 + 1] == 0.8
        est = make_estimator(cfg, T)
        est.update_many(d.y[: k0 + 1], d.u[: k0 + 1], d.r[: k0 + 1])
        m_before = est.estimate(KA, KF, KBEMF).m
        n0 = est.n_updates
        trace = []
        for k in range(k0 + 1, n):
            if est.update(float(d.y[k]), float(d.u[k]), float(d.r[k])):
                trace.append((est.n_updates - n0, est.estimate(KA, KF, KBEMF).m))
        steps, m = np.array(trace).T
        inside = np.abs(m / 0.8 - 1.0) < 0.05
        first = steps[np.argmax(inside)]
        outside = np.nonzero(~inside)[0]
        settled = steps[outside[-1] + 1] if outside.size else steps[0]
        print(
            f"\nseed {seed}: m before {m_before:.3f} kg, within 5 % of 0.8 kg at update "
            f"{first:.0f} (limit {limit:.0f}), for good from {settled:.0f} on (limit "
            f"{limit_stay:.0f}); mean of the last 500: {m[-500:].mean():.4f}"
        )
        assert abs(m_before / M_TRUE - 1.0) < 0.05
        assert inside.any() and first <= limit, (seed, first)
        assert settled <= limit_stay, (seed, settled)
        # short memory: the mean of the last 500 estimates is within 0.32 % of 0.8 kg on seeds
        # 1-20 (0.16 % without the gate; the +1..2.5 % once written here predates the model
        # sign); the feedforward still uses the nominal 0.5 kg, so the tracking error is larger
        assert m[-500:].mean() == pytest.approx(0.8, rel=0.03)
