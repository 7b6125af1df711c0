"""Frequency-response measurement on the in-process closed loop (vcmrig.frf), seeded."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
from vcmrig import build, frf
from vcmrig.core.excitation import ExcitationSpec
from vcmrig.settings import load_settings, with_overrides


def _plant_dev(res: dict, f_min: float = 0.0) -> tuple[float, float, int]:
    G = frf.plant_tf(res["truth"]["K"], res["truth"]["Tm"], res["T"])
    f = np.asarray(res["measured"]["f"])
    coh = np.asarray(res["measured"]["P"]["coherence"])
    h = frf.model_response(G, f)
    mag = np.asarray(res["measured"]["P"]["mag_db"])
    ph = np.radians(res["measured"]["P"]["phase_deg"])
    ok = (coh > 0.9) & (f >= f_min)
    ratio = 10 ** ((mag - 20 * np.log10(np.abs(h))) / 20) * np.exp(1j * (ph - np.angle(h)))
    return (
        float(np.abs(20 * np.log10(np.abs(ratio[ok]))).max()),
        float(np.abs(np.degrees(np.angle(ratio[ok]))).max()),
        int(ok.sum()),
    )


def test_plant_frf_matches_the_true_G_z_without_friction() -> None:
    """Linear emulator (Coulomb 0; 1 um noise, 1 um encoder): within 1 dB / 5 deg."""
    s = with_overrides(
        load_settings(None), plant={"coulomb_pos": 0.0, "coulomb_neg": 0.0, "breakaway": 0.0}
    )
    res = frf.run_frf_sim(s, ExcitationSpec())
    db, deg, n = _plant_dev(res)
    assert n >= 45  # 50 lines, 2..400 Hz
    assert db < 1.0 and deg < 5.0
    assert res["truth"]["max_error_db"] == pytest.approx(db)
    pred, meas = res["predicted_metrics"], res["measured_metrics"]
    assert abs(pred["phase_margin_deg"] - meas["phase_margin_deg"]) < 3.0
    assert abs(pred["gain_margin_db"] - meas["gain_margin_db"]) < 1.0
    assert meas["bandwidth_hz"] == pytest.approx(pred["bandwidth_hz"], rel=0.05)
    json.dumps(res)  # JSON-ready


def test_plant_frf_with_coulomb_friction_above_10_hz() -> None:
    """Default emulator (Coulomb 0.3 N): the measured best linear approximation is within
    1 dB / 5 deg of G(z) above 10 Hz at 40 um per line; below, friction bends it (the test
    pins that this bias exists, so a change that hides it is noticed)."""
    res = frf.run_frf_sim(load_settings(None), ExcitationSpec(amplitude=40e-6))
    db, deg, n = _plant_dev(res, f_min=10.0)
    assert n >= 35 and db < 1.0 and deg < 5.0
    db_all, _, _ = _plant_dev(res)
    assert db_all > 1.0


@pytest.mark.parametrize(
    "spec",
    [
        ExcitationSpec(injection="command", amplitude=0.1),
        ExcitationSpec(kind="sweep", amplitude=30e-6, f_lo=5.0, f_hi=100.0),
        ExcitationSpec(kind="prbs", amplitude=40e-6, f_lo=5.0, f_hi=100.0, periods=10),
    ],
    ids=["command-multisine", "sweep", "prbs"],
)
def test_other_excitations_agree_with_the_model_where_coherent(spec: ExcitationSpec) -> None:
    s = with_overrides(
        load_settings(None), plant={"coulomb_pos": 0.0, "coulomb_neg": 0.0, "breakaway": 0.0}
    )
    res = frf.run_frf_sim(s, spec)
    db, deg, n = _plant_dev(res, f_min=5.0)
    assert n >= 10
    assert db < 1.5 and deg < 8.0
    S = np.asarray(res["measured"]["S"]["mag_db"])
    T = np.asarray(res["measured"]["T"]["mag_db"])
    f = np.asarray(res["measured"]["f"])
    assert S[f < 10].max() < -6.0  # integral action: small sensitivity at low frequency
    G = frf.plant_tf(res["truth"]["K"], res["truth"]["Tm"], res["T"])
    L = G * frf.pid_tf(build.pid_gains(s), res["T"]) * control.tf([1], [1, 0], res["T"])
    T_model = 20 * np.log10(np.abs(frf.model_response(control.feedback(L, 1), f)))
    ok = (np.asarray(res["measured"]["T"]["coherence"]) > 0.9) & (f <= 80.0)
    assert np.abs(T - T_model)[ok].max() < 1.5


def test_bad_excitation_fields_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown excitation field"):
        frf.spec_from_dict({"amplitud": 1e-5}, 1e-3)
    with pytest.raises(ValueError, match="band"):
        frf.spec_from_dict({"f_hi": 600.0}, 1e-3)
    with pytest.raises(ValueError, match="longest move"):
        frf.spec_from_dict({"periods": 100}, 1e-3)
    assert math.isfinite(frf.spec_from_dict({"amplitude": 1e-5}, 1e-3).amplitude)
