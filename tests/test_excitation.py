"""Excitation monitor and uncertainty of the on-line estimators (issue 12).

At rest the regressor carries no information: without the monitor the estimates drift (RLS
towards K -> 0, i.e. a huge mass; the paper's free auxiliary model diverges to NaN).  With it
(the shipped presets) they stay at their last excited value and say so.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from vcmrig.core.estimators import PRESETS, make_estimator, preset_config

from tests.ident_family import BASE, KA, KBEMF, KF, T, generate

#: Moves of 60 ms separated by 3 s at rest (PID + feedforward, 1 um white noise).
IDLE = replace(BASE, name="idle", dwell=3.0, record=10.0, ff=True)


@pytest.fixture(scope="module")
def idle_record():  # type: ignore[no-untyped-def]
    return generate(IDLE, 0)


def _trace(preset: str, rec, **over: object) -> tuple[list[float], list[bool]]:  # type: ignore[no-untyped-def]
    est = make_estimator(preset_config(preset, **over), T)
    ms, exc = [], []
    for k0 in range(0, rec.y.size, 250):
        sl = slice(k0, k0 + 250)
        est.update_many(rec.y[sl], rec.u[sl], rec.r[sl])
        ms.append(est.estimate(KA, KF, KBEMF).m)
        exc.append(est.excited)
    return ms, exc


@pytest.mark.parametrize("preset", ["default", "rls", "rive_paper"])
def test_estimates_hold_at_rest(preset: str, idle_record) -> None:  # type: ignore[no-untyped-def]
    assert PRESETS[preset].excitation_velocity > 0.0
    ms, exc = _trace(preset, idle_record)
    assert not all(exc) and any(exc)
    held = [m for m, e in zip(ms, exc, strict=True) if not e]
    assert all(math.isfinite(m) for m in held)
    # within one rest period the value does not move at all
    runs: list[list[float]] = [[]]
    for m, e in zip(ms, exc, strict=True):
        if e:
            runs.append([])
        else:
            runs[-1].append(m)
    for run in runs:
        assert len(set(run)) <= 1
    assert 0.2 < held[-1] < 1.0  # a physical, last-excited value (truth 0.5 kg)


def test_without_the_monitor_they_drift(idle_record) -> None:  # type: ignore[no-untyped-def]
    ms, _ = _trace("rls", idle_record, excitation_velocity=0.0)
    assert max(ms) / min(ms) > 2.0  # what the issue saw on an idling rig
    ms, _ = _trace("rive_paper", idle_record, excitation_velocity=0.0)
    assert not all(math.isfinite(m) and 0.2 < m < 1.0 for m in ms)


def test_fast_kernel_equals_reference_with_the_monitor(idle_record) -> None:  # type: ignore[no-untyped-def]
    """The rest (3 s after the first move) is seen in both paths.  The default's motion gate
    comes before the monitor: at rest the friction sign is 0, so the steps there count as gated
    (3854 gated, 3 idle in these 4000 samples; without the gate 3551 idle)."""
    rec = idle_record
    for preset in ("default", "rls", "rive_paper"):
        fast = make_estimator(PRESETS[preset], T)
        slow = make_estimator(replace(PRESETS[preset], fast=False), T)
        assert fast.uses_fast_path and not slow.uses_fast_path
        fast.update_many(rec.y[:4000], rec.u[:4000], rec.r[:4000])
        slow.update_many(rec.y[:4000], rec.u[:4000], rec.r[:4000])
        np.testing.assert_allclose(fast.theta_internal, slow.theta_internal, rtol=1e-6)
        assert fast.idle_samples == slow.idle_samples
        assert fast.health.gated_samples == slow.health.gated_samples
        held = fast.health.gated_samples if PRESETS[preset].motion_gate else fast.idle_samples
        assert held > 1000
        assert not fast.excited and fast.excited == slow.excited
        assert fast.residual_variance == pytest.approx(slow.residual_variance, rel=1e-6)


def test_sigma_covers_the_truth_in_open_loop() -> None:
    """The on-line default is consistent on open-loop PRBS: truth within 2 sigma."""
    from tests.ident_family import CELLS, METHODS, within

    cell = next(c for c in CELLS if c.name == "prbs")
    inside = [within(cell, METHODS["default"](cell, generate(cell, s))) for s in range(4)]
    assert sum(inside) >= 3


def test_sigma_shrinks_with_data(idle_record) -> None:  # type: ignore[no-untyped-def]
    est = make_estimator(PRESETS["default"], T)
    est.update_many(idle_record.y[:3100], idle_record.u[:3100], idle_record.r[:3100])
    s1 = est.sigma(KA, KF, KBEMF)["m"]
    est.update_many(idle_record.y[3100:], idle_record.u[3100:], idle_record.r[3100:])
    s2 = est.sigma(KA, KF, KBEMF)["m"]
    assert math.isfinite(s1) and 0.0 < s2 < s1


def test_bad_monitor_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="excitation_velocity"):
        preset_config("default", excitation_velocity=-1.0)
    with pytest.raises(ValueError, match="excitation_window"):
        preset_config("default", excitation_window=0.0)
