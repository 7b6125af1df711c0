"""Accuracy claims of the offline default (``clriv``) on the generated family (issue 12).

A seeded subset of ``tests/ident_family.py`` (the full table with 10 seeds per cell is
``bench/bench_ident.py``).  Claims: on informative closed-loop records (peak acceleration
>= 5 m/s^2, noise <= 2 um, feedforward off: the PID-only axis of the issue) m within 2 % and b
within 10 %; open loop m within 1 %; never worse than the baseline (RLS with a 4 Tm prefilter);
the refined-IV prefilter cuts the b scatter; the truth inside the reported +-2 sigma per
parameter in >= 90 % of the runs of a seeded subset (bench_ident, 30 seeds per cell: 658 / 660 /
658 of 660 runs for m / b / both), including the cells where the full fit is biased by the
friction model (dwell_100ms, small or slow moves); ``rive_reference`` unbiased on PID-only
records.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from vcmrig.core.offline import identify_batch
from vcmrig.core.plant import PlantParams, VoiceCoilPlant

from tests.ident_family import CELLS, METHODS, Cell, T, _online, errors, generate, inside, within

SEEDS = range(3)
_BY_NAME = {c.name: c for c in CELLS}
INFORMATIVE = [
    "base",
    "gain_x0.5",
    "gain_x2",
    "white_0.3um",
    "ar1_1um",
    "quant_1um",
    "move_20mm_100ms",
    "dur_30ms",
    "dwell_0",
    "record_0.6s",
    "heavy_fast_0.5um",
    "heavy_fast_2um_x2",
]
#: b bound per cell: 10 % (the issue's goal); before the refined-IV prefilter the scatter alone
#: reached ~17 % at 2 um noise with doubled gains (bench_ident) and this cell had a 20 % bound.
B_BOUND: dict[str, float] = {}
OPEN_LOOP = ["prbs", "heavy_prbs", "chirp"]


def _run(cell: Cell, method: str) -> list[tuple[float, float, bool]]:
    out = []
    for seed in SEEDS:
        est = METHODS[method](cell, generate(cell, seed))
        em, eb = errors(cell, est)
        out.append((em, eb, within(cell, est) if math.isfinite(est.sm) else False))
    return out


@pytest.fixture(scope="module")
def clriv_runs() -> dict[str, list[tuple[float, float, bool]]]:
    return {name: _run(_BY_NAME[name], "clriv") for name in INFORMATIVE + OPEN_LOOP}


@pytest.mark.parametrize("name", INFORMATIVE)
def test_closed_loop_informative_within_goals(
    name: str, clriv_runs: dict[str, list[tuple[float, float, bool]]]
) -> None:
    cell = _BY_NAME[name]
    assert not cell.ff and cell.peak_accel >= 5.0 and cell.sigma <= 2e-6
    for em, eb, _ in clriv_runs[name]:
        assert abs(em) < 0.02, f"{name}: m error {em:+.2%}"
        assert abs(eb) < B_BOUND.get(name, 0.10), f"{name}: b error {eb:+.2%}"


@pytest.mark.parametrize("name", OPEN_LOOP)
def test_open_loop_mass_within_1_percent(
    name: str, clriv_runs: dict[str, list[tuple[float, float, bool]]]
) -> None:
    for em, _, _ in clriv_runs[name]:
        assert abs(em) < 0.01, f"{name}: m error {em:+.2%}"


@pytest.mark.parametrize("name", ["base", "gain_x2", "heavy_fast_0.5um", "dur_150ms"])
def test_not_worse_than_prefiltered_rls_baseline(
    name: str, clriv_runs: dict[str, list[tuple[float, float, bool]]]
) -> None:
    cell = _BY_NAME[name]
    ours = clriv_runs.get(name) or _run(cell, "clriv")
    base = _run(cell, "rls_pf4Tm")
    assert np.median([abs(r[0]) for r in ours]) <= np.median([abs(r[0]) for r in base])
    assert np.median([abs(r[1]) for r in ours]) <= np.median([abs(r[1]) for r in base])


@pytest.mark.parametrize(
    "name", ["heavy_fast_2um_x2", "white_3um", "heavy_slow_2um_large_x0.5", "base", "gain_x0.5"]
)
def test_refined_prefilter_cuts_the_b_scatter(name: str) -> None:
    """b is the small part of the total damping (b within 10 % needs K within 0.3-0.5 %): the
    prefilter 1/(1 - a2 q^-1) weights the low-frequency rows that carry K.  With it b within 5 %
    on these cells (bench_ident, 10 seeds: worst 3.6 % at 2 um with doubled gains, 1.6 % at 3 um,
    2.7 % on slow large moves, 0.4-0.7 % on base and gain x0.5), without it up to 16.6 % and the
    median |b error| over these seeds at least twice as large."""
    cell = _BY_NAME[name]
    new, plain = [], []
    for seed in SEEDS:
        rec = generate(cell, seed)
        new.append(abs(errors(cell, METHODS["clriv"](cell, rec))[1]))
        plain.append(abs(errors(cell, METHODS["clriv_plain"](cell, rec))[1]))
    assert max(new) < 0.05, (name, new)
    assert np.median(new) < 0.5 * np.median(plain), (name, new, plain)


def test_prefiltered_sigma_is_floored_by_the_unfiltered_fit() -> None:
    """The filtered fit's own sigma misses the friction-model bias of slow moves (dur_150ms: m
    +0.8 % with truth inside +-2 sigma in 70 % of 20 runs); the reported one is never below the
    unfiltered fit's and covers it."""
    cell = _BY_NAME["dur_150ms"]
    covered = tight = 0
    for seed in SEEDS:
        rec = generate(cell, seed)
        res = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0)
        alone = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0, unfiltered_check=False)
        plain = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0, prefilter_model=False)
        assert (res.m, res.b) == (alone.m, alone.b)
        assert res.sigma_m >= max(alone.sigma_m, plain.sigma_m)
        assert res.sigma_b >= max(alone.sigma_b, plain.sigma_b)
        covered += abs(res.m - cell.truth[0]) <= 2.0 * res.sigma_m
        tight += abs(alone.m - cell.truth[0]) <= 2.0 * alone.sigma_m
    assert covered == len(SEEDS), covered
    assert tight < len(SEEDS), tight  # the mechanism: the filtered sigma alone is too tight


def test_two_sigma_coverage(clriv_runs: dict[str, list[tuple[float, float, bool]]]) -> None:
    inside = [ok for runs in clriv_runs.values() for _, _, ok in runs]
    assert np.mean(inside) >= 0.85, f"truth inside +-2 sigma in {np.mean(inside):.0%} of runs"


def test_noise_free_pid_record_is_exact() -> None:
    """No noise, default plant, PID only: the model structure is exact up to friction events."""
    from dataclasses import replace

    cell = replace(_BY_NAME["base"], noise="none")
    em, eb = errors(cell, METHODS["clriv"](cell, generate(cell, 0)))
    assert abs(em) < 0.002 and abs(eb) < 0.01


def test_without_reference_it_says_what_it_assumed() -> None:
    rec = generate(_BY_NAME["prbs"], 0)
    res = identify_batch(rec.y, rec.u, None, T, 1.0, 10.0, 10.0)
    assert res.instruments == "open-loop"
    assert any("assumed open loop" in n for n in res.notes)


def test_bad_input_is_refused() -> None:
    y = np.zeros(100)
    with pytest.raises(ValueError, match="same length"):
        identify_batch(y, np.zeros(99), None, T, 1.0, 10.0, 10.0)
    with pytest.raises(ValueError, match="finite"):
        identify_batch(np.full(100, np.nan), y, None, T, 1.0, 10.0, 10.0)


def test_plant_params_of_family_are_physical() -> None:
    # the second plant really differs from the default one (the point of the family)
    from tests.ident_family import _params

    heavy = _params(_BY_NAME["heavy_fast_0.5um"])
    assert isinstance(heavy, PlantParams) and heavy.m == 0.8 and heavy.b == 3.0
    VoiceCoilPlant(heavy, np.random.default_rng(0))


@pytest.mark.parametrize("name", ["ff_on", "heavy_ff_on"])
def test_identify_default_on_feedforward_records(name: str) -> None:
    """With a Coulomb feedforward in the loop ``vcmrig identify`` switches to the on-line default
    (clriv's b is biased there, bench_ident): m within 2 %, b within 10 %."""
    cell = _BY_NAME[name]
    for seed in SEEDS:
        rec = generate(cell, seed)
        res = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0)
        assert res.coulomb_feedforward > 0.01  # detected
        em, eb = errors(cell, METHODS["identify"](cell, rec))
        assert abs(em) < 0.02 and abs(eb) < 0.10, (name, seed, em, eb)


def test_pid_only_records_have_no_coulomb_feedforward() -> None:
    rec = generate(_BY_NAME["base"], 0)
    res = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0)
    assert abs(res.coulomb_feedforward) < 1e-4


def test_uninformative_record_says_so() -> None:
    """1 mm in 200 ms under 3 um noise (0.15 m/s^2): uncertain, and the result says so."""
    cell = _BY_NAME["dur_200ms_1mm_3um"]
    for seed in SEEDS:
        rec = generate(cell, seed)
        res = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0)
        assert any("poorly excited" in n for n in res.notes), res
    rec = generate(_BY_NAME["base"], 0)
    res = identify_batch(rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0)
    assert not any("poorly excited" in n for n in res.notes)


@pytest.mark.parametrize("name", ["base", "gain_x0.5", "gain_x2", "white_3um", "heavy_fast_2um_x2"])
def test_online_default_on_pid_only_records(name: str) -> None:
    """The on-line default takes the friction sign from its model, not from r: on PID-only
    records (the axis lags r) m within 2 % and b within 5 %; with the reference sign m was off by
    3-9 % and b by up to 34 % (bench_ident, column default_rsign)."""
    cell = _BY_NAME[name]
    for seed in SEEDS:
        rec = generate(cell, seed)
        em, eb = errors(cell, METHODS["default"](cell, rec))
        assert abs(em) < 0.02 and abs(eb) < 0.05, (name, seed, em, eb)


def test_reference_sign_was_the_closed_loop_bias() -> None:
    """Without the motion gate the reference sign put m > 4 % high on a PID-only record, the
    model sign not.  The default's gate (issue 12) skips the rows where the two differ (the move
    ends, where the axis lags r): with it the reference sign gives m -0.9 % on this record."""
    cell = _BY_NAME["base"]
    rec = generate(cell, 0)
    em_ref, _ = errors(cell, METHODS["default_rsign"](cell, rec))  # no gate
    em_model, _ = errors(cell, METHODS["default"](cell, rec))
    assert em_ref > 0.04 and abs(em_model) < 0.01
    em_ref_gated, _ = errors(cell, _online("default", sign_source="reference")(cell, rec))
    assert abs(em_ref_gated) < 0.02


#: Coverage subset: the cells where the full fit's friction-model bias showed (dwell_100ms,
#: move_1mm, heavy_slow_0.5um_small: truth inside +-2 sigma in 75-88 % of the runs without the
#: friction term, bench_ident), plus base, heavy noise, fast moves and open loop.
COVER_CELLS = [
    "base",
    "dwell_100ms",
    "move_1mm",
    "heavy_slow_0.5um_small",
    "white_3um",
    "dur_30ms",
    "prbs",
    "heavy_prbs",
]
COVER_SEEDS = range(6)


def test_identify_two_sigma_coverage_per_parameter() -> None:
    """``vcmrig identify``'s default: truth inside +-2 sigma for m, for b and for both (measured on
    this subset: 100 / 100 / 100 %, 98 / 100 / 98 % before the prefilter; bench_ident is the
    reference figure)."""
    hits = np.array(
        [
            inside(_BY_NAME[n], METHODS["identify"](_BY_NAME[n], generate(_BY_NAME[n], seed)))
            for n in COVER_CELLS
            for seed in COVER_SEEDS
        ]
    )
    cov_m, cov_b = hits.mean(axis=0)
    joint = hits.all(axis=1).mean()
    assert cov_m >= 0.90 and cov_b >= 0.90, (cov_m, cov_b)
    assert joint >= 0.85, joint
    # and not by inflating sigma without bound: the intervals stay informative
    cell = _BY_NAME["base"]
    est = METHODS["identify"](cell, generate(cell, 0))
    assert est.sm / cell.truth[0] < 0.01 and est.sb / cell.truth[1] < 0.05, est


def test_online_default_two_sigma_coverage_per_parameter() -> None:
    """The on-line default's reported +-2 sigma holds the truth for m and for b on the coverage
    subset, ``dwell_100ms`` included: before the default's motion gate its b there was ~15 %
    low and inside +-2 sigma in 0 of 10 runs (bench_ident: now 30 of 30 in every cell). The
    sigma is wide rather than calibrated (README), so it is also checked to stay informative
    where the record is: sigma_m under 2 % and sigma_b under 10 % of the truth on ``base``."""
    hits = {
        n: [
            inside(_BY_NAME[n], METHODS["default"](_BY_NAME[n], generate(_BY_NAME[n], s)))
            for s in COVER_SEEDS
        ]
        for n in COVER_CELLS
    }
    flat = np.array([h for v in hits.values() for h in v])
    cov_m, cov_b = flat.mean(axis=0)
    assert cov_m >= 0.90 and cov_b >= 0.90, (cov_m, cov_b, hits)
    assert all(b for _, b in hits["dwell_100ms"]), hits["dwell_100ms"]
    cell = _BY_NAME["base"]
    est = METHODS["default"](cell, generate(cell, 0))
    assert est.sm / cell.truth[0] < 0.02 and est.sb / cell.truth[1] < 0.10, est


def test_friction_term_restores_coverage_on_long_dwells() -> None:
    """dwell_100ms: the full (unfiltered) fit's b is biased by the rows at rest (1.2 sigma low on
    average); the friction term (difference to the fit without those rows) makes sigma say so."""
    cell = _BY_NAME["dwell_100ms"]
    with_term = without = 0
    for seed in range(16):
        rec = generate(cell, seed)
        for check in (True, False):
            res = identify_batch(
                rec.y, rec.u, rec.r, T, 1.0, 10.0, 10.0, friction_check=check, prefilter_model=False
            )
            ok = abs(res.b - cell.truth[1]) <= 2.0 * res.sigma_b
            if check:
                with_term += ok
            else:
                without += ok
    assert with_term >= 14, with_term  # measured 15 / 16
    assert without <= 13, without  # measured 12 / 16: the mechanism is still there


@pytest.mark.parametrize("name", ["base", "gain_x0.5", "gain_x2", "heavy_fast_0.5um", "ff_on"])
def test_rive_reference_on_pid_only_records(name: str) -> None:
    """rive_reference takes the Coulomb sign from its closed-loop copy on PID-only loops (the axis
    lags r): m within 1 %, b within 5 % (with the reference sign m was off by +4-7 %); with
    feedforward it keeps the reference sign (measured: m 0.6 %, b 4 % worst here)."""
    cell = _BY_NAME[name]
    for seed in SEEDS:
        em, eb = errors(cell, METHODS["rive_reference"](cell, generate(cell, seed)))
        assert abs(em) < 0.01 and abs(eb) < 0.05, (name, seed, em, eb)
